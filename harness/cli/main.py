"""The cobot-observer command line: one console script, one subcommand per job.

Every error a user can cause ends in one line ``cobot-observer: error: ...``
on stderr and exit code 2; outputs are staged and only moved into place when
the command succeeds. ``--debug`` shows tracebacks of unexpected errors.

Imports stay lazy: building the parser loads no numpy, scipy, pinocchio or fmpy
(``cobot-observer --help`` in well under a second); a subcommand imports what it needs.
"""
from __future__ import annotations

import argparse
import sys

from ..errors import UserError
from . import registry

EXIT_USAGE = 2
EXIT_INTERNAL = 3


DESCRIPTION = ("Collision detection for cobots with a momentum observer: build FMUs, observe recordings, "
               "co-simulate, identify friction, diagnose model mismatch, calibrate thresholds. "
               "Start with: cobot-observer demo")


def make_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="cobot-observer", description=DESCRIPTION)
    ap.add_argument("--debug", action="store_true", help="show tracebacks of unexpected errors")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    registry.register(sub)
    _describe(ap)
    return ap


def _describe(ap: argparse.ArgumentParser) -> None:
    """Every subcommand's --help opens with its one-line summary, as plain text (no RST markup)."""
    for act in ap._actions:
        if isinstance(act, argparse._SubParsersAction):
            summary = {c.dest: c.help for c in act._choices_actions}
            for name, sp in act.choices.items():
                if sp.description is None:
                    sp.description = summary.get(name)
                if sp.description:
                    sp.description = sp.description.replace("``", "")
                _describe(sp)


def check_outputs(a) -> None:
    """Refuse unusable output paths before any computation (one ``error:`` line, exit 2).

    ``--out`` (and ``--report``) are folders unless the subcommand sets ``out_is_file``
    (``calibrate --out PARAMS``); see :func:`cobot_observer.outputs.check_output_dir`.
    """
    from ..outputs import check_output_dir, check_output_file

    out = getattr(a, "out", None)
    if out is not None:
        if getattr(a, "out_is_file", False):
            check_output_file(out, "--out")
        else:
            check_output_dir(out, "--out")
    if getattr(a, "report", None):
        check_output_dir(a.report, "--report")


def main(argv: list[str] | None = None) -> int:
    ap = make_parser()
    a = ap.parse_args(argv)       # --help and usage errors end here, before any heavy import
    try:
        from cobot_observer_core.errors import InputError, ModelError

        from ..cosim.fmu_host import FmuError
        from ..recording import RecordingError
    except ImportError as exc:     # a broken installation: say what is missing
        print(f"cobot-observer: error: cannot import {exc.name or exc} ({exc}); reinstall with "
              "pip install -e '.[test]'", file=sys.stderr)
        return EXIT_USAGE
    try:
        check_outputs(a)
        return a.func(a) or 0
    except (ModelError, InputError, RecordingError, UserError, FmuError) as exc:
        print(f"cobot-observer: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, FileExistsError, PermissionError) as exc:
        print(f"cobot-observer: error: {exc.strerror or exc}: {exc.filename}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("cobot-observer: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: say so in one line unless --debug
        if a.debug:
            raise
        print(f"cobot-observer: internal error: {type(exc).__name__}: {exc} (rerun with --debug)",
              file=sys.stderr)
        return EXIT_INTERNAL
