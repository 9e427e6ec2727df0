"""Friction identification (``cobot-observer identify``), see docs/identification.md.

pipeline.py  recordings -> friction.json, table.csv, summary.json, report.md (the entry point)
data.py      recordings -> low-passed friction samples per joint and direction
fit.py       per-branch fits: the paper's eq. 17 and the Coulomb-viscous baseline
report.py    table.csv and report.md
plots.py     friction and residual plots
plant.py     identification runs on the ArmPlant FMU and the measures of the plant proof
proof.py     ``identify --plant-proof``: the plant proof as one command
"""
from .pipeline import IdentifyError, identify
from .proof import run_proof

__all__ = ["IdentifyError", "identify", "run_proof"]
