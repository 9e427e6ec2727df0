"""Sim-to-real mismatch diagnosis (``cobot-observer diagnose``), see docs/diagnosis.md.

pipeline.py  recordings -> diagnosis.json, params.json, report.md (the entry point)
signals.py   recordings -> filtered, decimated analysis rows, fit/held-out split, noise level
library.py   the nominal residual and the candidate library (named regressor groups per effect)
change.py    when the payload changed: change-point scan, its test and interval, the split at a late change
stats.py     HAC long-run variance, Diebold-Mariano and forecast-encompassing tests, sandwich covariance
fitting.py   weighted least squares of candidates (grid + refine for nonlinear parameters, payload NLS)
uncertainty.py HAC sandwich parameter uncertainty, rule (e): is a magnitude resolved
acceptance.py  rules for an out-of-vocabulary truth: dissipative friction, no joint significantly worse, stability
selection.py greedy forward selection under the held-out acceptance rule, ambiguity
findings.py  final joint refit, leave-one-out RMSE per finding, where it acts
unexplained.py what stays unexplained per joint: size, above noise, where, HAC-tested structure; summary sentence
locate.py    where/when the model misses torque; collision-like bursts
report.py    sentences, plots, report.md
"""
from .pipeline import diagnose

__all__ = ["diagnose"]
