"""cobot-observer harness: drives the FMUs from outside, one package per capability.

cli/        the ``cobot-observer`` command line, one module per subcommand
cosim/      co-simulation of the FMUs (fmpy master, scenarios, SSP export, FMU host)
hosts/      native FMI hosts (ecos, libcosim) and ``fmpy simulate``
identify/   friction identification from recordings
diagnosis/  sim-to-real mismatch diagnosis
detection/  collision detection: offline observer runs, thresholds, campaigns, collision force
bench/      speed and memory benchmark of the observer
studies/    measurement studies (the prefilter)

Shared modules: build.py (FMU build), recording.py (recording CSV format), outputs.py
(staged outputs), plots.py, progress.py, errors.py.
"""
__version__ = "0.1.0"
