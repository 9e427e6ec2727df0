"""CollisionObserver FMU: the pythonfmu slave class (behaviour: the core's observer_fmu).

``cobot-observer build`` copies this file and the core package into the FMU
under names unique to the build (``core_package.txt`` says which), so two
FMUs of this project, or a host's own modules, never clash in one process.
"""
import importlib
from pathlib import Path

from pythonfmu import Fmi2Slave

_pkg_file = Path(__file__).with_name("core_package.txt")
_pkg = _pkg_file.read_text().strip() if _pkg_file.exists() else "cobot_observer_core"
try:    # a host's Python without pinocchio/numpy/...: __init__ logs what is missing (fmu_guard)
    _impl, _fmi, _missing = importlib.import_module(_pkg + ".observer_fmu"), importlib.import_module(_pkg + ".fmi"), None
except ImportError as _exc:
    _impl = _fmi = None
    _missing = _exc


class CollisionObserver(Fmi2Slave):
    author = "cobot-observer"
    description = ("Generalised-momentum collision observer with Stribeck+Fourier friction and "
                   "rotor-inertia compensation; inputs q, qd, tau; outputs residual r and flags")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if _missing is not None:
            return importlib.import_module(_pkg + ".fmu_guard").refuse(self, "CollisionObserver", _missing)
        self.impl = _impl.ObserverFmu(self, self.resources)

    def do_step(self, current_time, step_size):  # replaced by delegate_to_impl
        raise NotImplementedError


if _fmi is not None:
    _fmi.delegate_to_impl(CollisionObserver)
