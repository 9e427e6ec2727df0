"""Native FMI hosts this project did not write (ecos, libcosim) and ``fmpy simulate``.

native.py    the environment native hosts need, running an FMU/SSP in ecos or libcosim
fmpy_cli.py  ``fmpy simulate`` in a fresh process, and its result
"""
from .fmpy_cli import simulate_cli
from .native import run_ecos, run_libcosim

__all__ = ["run_ecos", "run_libcosim", "simulate_cli"]
