"""cobot-observer core: dynamics, friction, filters, the momentum observer and the
parameter format. Runs inside the FMUs; no fmpy, no plotting.

The names below are imported on first use (PEP 562), so that importing one light
submodule (``errors``, ``fmu_guard``) does not load numpy, scipy and pinocchio: an FMU
whose host lacks them can still say so (:mod:`.fmu_guard`).
"""
from importlib import import_module

from .errors import InputError, ModelError

__version__ = "0.1.0"
_LAZY = {"ArmModel": "model", "load_model": "model", "MomentumObserver": "observer",
         "ObserverResult": "observer", "run_offline": "offline", "Params": "params",
         "load_params": "params", "save_params": "params"}
__all__ = sorted(["InputError", "ModelError", *_LAZY])


def __getattr__(name):
    if name in _LAZY:
        value = getattr(import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return __all__
