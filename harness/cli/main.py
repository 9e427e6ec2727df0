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


def check_inputs(a) -> None:
    """A missing URDF or recording named before any numerical import, with the message the
    loaders give (dynamics.build_pinocchio_model, recording.read_recording)."""
    from pathlib import Path

    def paths(value):
        return [] if value is None else [value] if isinstance(value, (str, Path)) else list(value)

    for p in paths(getattr(a, "urdf", None)):
        if not Path(p).exists():
            raise UserError(f"URDF {Path(p)}: file not found")
    for attr in ("recording", "recordings", "validate"):
        for p in paths(getattr(a, attr, None)):
            if isinstance(p, (str, Path)) and not Path(p).exists():
                raise UserError(f"recording {Path(p)}: file not found")


# The error types a user can cause, by module. They are looked up only in modules already loaded: an
# exception of a module that was never imported cannot have been raised, and importing them up front
# (the co-simulation package for FmuError) cost 1.2 s before the one-line message of a bad argument.
USER_ERRORS = {"cobot_observer_core.errors": ("InputError", "ModelError"),
               "cobot_observer.cosim.fmu_host": ("FmuError",),
               "cobot_observer.recording": ("RecordingError",)}


def is_user_error(exc: BaseException) -> bool:
    return any(isinstance(exc, getattr(sys.modules[mod], name))
               for mod, names in USER_ERRORS.items() if mod in sys.modules for name in names)


def main(argv: list[str] | None = None) -> int:
    ap = make_parser()
    a = ap.parse_args(argv)       # --help and usage errors end here, before any heavy import
    try:
        check_inputs(a)
        check_outputs(a)
        return a.func(a) or 0
    except ImportError as exc:     # a broken installation: say what is missing
        if a.debug:
            raise
        print(f"cobot-observer: error: cannot import {exc.name or exc} ({exc}); reinstall with "
              "pip install -e '.[test]'", file=sys.stderr)
        return EXIT_USAGE
    except UserError as exc:
        print(f"cobot-observer: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, FileExistsError, PermissionError) as exc:
        print(f"cobot-observer: error: {exc.strerror or exc}: {exc.filename}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("cobot-observer: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a user's bad input, else a bug: say so in one line unless --debug
        if is_user_error(exc):
            print(f"cobot-observer: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        if a.debug:
            raise
        print(f"cobot-observer: internal error: {type(exc).__name__}: {exc} (rerun with --debug)",
              file=sys.stderr)
        return EXIT_INTERNAL
