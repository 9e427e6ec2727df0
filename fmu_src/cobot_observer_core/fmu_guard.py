"""What a slave does when the Python running its FMU cannot import what the core needs.

The slaves (fmu_src/slaves/*.py) import the core's FMU behaviour inside ``try``; on an
ImportError (pinocchio, numpy or dartpy missing in the host's Python) instantiation still
succeeds, so that pythonfmu hands the host one log message at fmi2Error level naming what is
missing, and every later call (setup, initialisation, get/set, doStep) fails with that same
message. pythonfmu drops the messages an ``__init__`` logs before it raises, so raising
there would leave the host with a bare "failed to instantiate". Standard library only: this
module must import where nothing else does.
"""
from __future__ import annotations

import sys

#: the pythonfmu slave methods a host's calls reach (every one refuses to run)
CALLS = ("exit_initialization_mode", "do_step", "get_real", "get_integer", "get_boolean", "get_string",
         "set_real", "set_integer", "set_boolean", "set_string", "get_fmu_state", "set_fmu_state")


def missing_message(kind: str, exc: ImportError) -> str:
    what = exc.name or str(exc)
    return (f"{kind} cannot start: the Python running this FMU ({sys.executable}) cannot import {what} "
            f"({exc}); install the packages of the FMU's resources/requirements.txt into that Python "
            "(for a native host: the cobot-observer venv, see cobot-observer hosts env)")


def refuse(slave, kind: str, exc: ImportError) -> None:
    """Log what is missing at fmi2Error and make every later call raise it."""
    from pythonfmu.enums import Fmi2Status

    message = missing_message(kind, exc)
    slave.log(message, Fmi2Status.error)

    def unavailable(*args, **kwargs):
        raise ImportError(message)
    for name in CALLS:
        setattr(slave, name, unavailable)
