"""ArmPlant FMU: the pythonfmu slave class (behaviour: the core's plant_fmu, physics: DART).

Built like CollisionObserver: a private copy of the core package, named in
``core_package.txt``, and the URDF + parameter file in resources/model/.
"""
import importlib
from pathlib import Path

from pythonfmu import Fmi2Slave

_pkg_file = Path(__file__).with_name("core_package.txt")
_pkg = _pkg_file.read_text().strip() if _pkg_file.exists() else "cobot_observer_core"
try:    # a host's Python without pinocchio/numpy/...: __init__ logs what is missing (fmu_guard)
    _impl, _fmi, _missing = importlib.import_module(_pkg + ".plant_fmu"), importlib.import_module(_pkg + ".fmi"), None
except ImportError as _exc:
    _impl = _fmi = None
    _missing = _exc


class ArmPlant(Fmi2Slave):
    author = "cobot-observer"
    description = ("DART model of a serial arm with friction, rotor inertia, injected contact force or "
                   "compliant obstacle, joint controller, reactions and a measurement model")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        if _missing is not None:
            return importlib.import_module(_pkg + ".fmu_guard").refuse(self, "ArmPlant", _missing)
        self.impl = _impl.PlantFmu(self, self.resources)

    def do_step(self, current_time, step_size):  # replaced by delegate_to_impl
        raise NotImplementedError


if _fmi is not None:
    _fmi.delegate_to_impl(ArmPlant)
