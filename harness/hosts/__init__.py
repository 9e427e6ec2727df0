"""Run this project's FMUs and SSPs in FMI importers it did not write.

Two native hosts install from PyPI:

- ``ecos`` (C++ command-line tool shipped in the ``ecospy`` wheel; needs Debian's
  ``libtbb12``). It is a separate process that loads the FMUs' shared
  libraries, so it needs the environment :func:`native_env` builds.
- DNV's libcosim (``libcosimpy``, C++ behind ctypes). It runs inside a Python
  process, so the FMUs' embedded Python is that process's interpreter and no
  extra environment is needed. Its times are integer nanoseconds.

What a native (non-Python) host needs for a pythonfmu FMU (docs/interop.md):

1. libpython loaded: the FMU's binary does not link it (``LD_PRELOAD`` on Linux);
2. this environment's ``bin`` first on ``PATH``: the embedded interpreter finds
   its prefix through the ``python3`` it finds on ``PATH`` and so reads the
   venv's ``pyvenv.cfg`` and site-packages (with their ``.pth`` files, which
   pinocchio's cmeel packaging needs; ``PYTHONPATH`` skips ``.pth`` files);
3. optionally the *pyinit shim* (:func:`pyinit_shim`): a tiny preload library
   that initialises Python before the FMU does. pythonfmu then never calls
   ``Py_Finalize`` from the FMU library's destructor at process exit, which is
   what makes native hosts crash at exit once scipy.interpolate/stats are loaded.

environment.py  the environment native hosts need (libpython, PATH, pyinit shim, malloc tunable)
ecos.py         ecos: run an FMU or SSP, read its results
libcosim.py     libcosim: run an FMU, an SSP or a plant/observer pair
runs.py         what every run shares: HostError, HostRun, checks, recording inputs, probe FMUs
compare.py      ``hosts compare``: our fmpy master vs the native hosts on one SSP
fmpy_cli.py     ``fmpy simulate`` (a Python host) in a fresh process, and its result
"""
from .ecos import run_ecos
from .environment import native_env
from .fmpy_cli import simulate_cli
from .libcosim import run_libcosim

__all__ = ["native_env", "run_ecos", "run_libcosim", "simulate_cli"]
