"""Sim-to-real mismatch diagnosis (``cobot-observer diagnose``), see docs/diagnosis.md.

pipeline.py  recordings -> diagnosis.json, params.json, report.md (the entry point)
signals.py   recordings -> filtered, decimated analysis rows, fit/held-out split, noise level
library.py   the nominal residual and the candidate library (named regressor groups per effect)
stats.py     HAC long-run variance, Diebold-Mariano and forecast-encompassing tests, sandwich covariance
selection.py greedy forward selection under the held-out acceptance rule, ambiguity, uncertainty
findings.py  final joint refit, leave-one-out RMSE per finding, where it acts
locate.py    where/when the model misses torque; collision-like bursts
report.py    sentences, plots, report.md
"""
from .pipeline import diagnose

__all__ = ["diagnose"]
