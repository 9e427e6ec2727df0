"""Every subcommand, in ``--help`` order. Each lives in its own module of this package
(``cli/<module>.py``) with a ``register(sub)`` function; this file only lists them.
A listed module that is missing is an ImportError, never a silently absent command."""
from __future__ import annotations

import importlib

COMMAND_MODULES = ("build", "observe", "cosim", "identify", "diagnose", "collision_force", "bench",
                   "calibrate", "score", "campaign", "demo", "hosts", "study_prefilter")


def register(sub) -> None:
    for name in COMMAND_MODULES:
        importlib.import_module(f"{__package__}.{name}").register(sub)
