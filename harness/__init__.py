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
import os

# One BLAS thread unless the user chose otherwise. The harness's linear algebra is many small problems
# (per-joint normal equations, 60x60 least-squares steps, HAC sums): with OpenBLAS's threads each call
# pays a synchronisation that dominates it: on this project's 2-core machine under load a 78x60 SVD
# (scipy.linalg.svd) took 83 ms with 2 threads and 5.7 ms with one, a 20000x60 Gram matrix 25 vs 6 ms,
# and one whole-arm inertial fit 26.7 vs 3.9 s. Set before numpy is imported; a user who imported
# numpy first keeps numpy's own setting.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
