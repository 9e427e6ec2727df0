"""The ``cobot-observer`` command line: one console script, one subcommand per job.

Every error a user can cause ends in one line ``cobot-observer: error: ...``
on stderr and exit code 2; outputs are staged and only moved into place when
the command succeeds. ``--debug`` shows tracebacks of unexpected errors.
"""
from __future__ import annotations

import argparse
import sys

from ..errors import UserError
from . import registry

EXIT_USAGE = 2
EXIT_INTERNAL = 3


def make_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="cobot-observer", description=__doc__.splitlines()[0])
    ap.add_argument("--debug", action="store_true", help="show tracebacks of unexpected errors")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    registry.register(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    from cobot_observer_core.errors import InputError, ModelError

    from ..cosim.fmu_host import FmuError
    from ..recording import RecordingError

    ap = make_parser()
    a = ap.parse_args(argv)
    try:
        return a.func(a) or 0
    except (ModelError, InputError, RecordingError, UserError, FmuError) as exc:
        print(f"cobot-observer: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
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
