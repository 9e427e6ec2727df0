"""Co-simulation: the ArmPlant and CollisionObserver FMUs under this project's fmpy master.

master.py     the fixed-step master (plant -> observers, optional feedback)
scenarios.py  scenario files (models/scenarios/*.json) and the ``cosim`` command's run
metrics.py    detection metrics against the simulation's ground truth (summary.json keys)
ssp.py        SSP 1.0 export of a scenario (system.ssp)
fmu_host.py   named, typed access to one FMU instance (fmpy)
plots.py      plots of a run
"""
from .master import ObserverSpec, run_cosim
from .scenarios import run_scenario

__all__ = ["ObserverSpec", "run_cosim", "run_scenario"]
