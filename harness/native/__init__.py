"""The native CollisionObserver FMU: the observer in C, no Python in the host (docs/native_fmu.md).

generate.py   the model-specific C (constants of one URDF + parameter file, the FMU's variables)
fmu.py        ``build_native_fmu``: sources, modelDescription, buildDescription, binary, archive
c/            the C every native FMU shares: cobs_dynamics.c (G, M, C^T qd, the contact Jacobian),
              fmi2_observer.c (the FMI 2.0 co-simulation layer around observer_kernel.c; compiled
              with -DCOBS_TRIVIAL the same interface doing nothing: the benchmark's wrapper floor)
"""
