"""One ArmPlant FMU run sampled at fixed communication steps (shared by the diagnosis tests)."""
from __future__ import annotations

import numpy as np
from cobot_observer.cosim.fmu_host import FmuInstance


def sample_plant(fmu, t_end: float, step: float, parameters: dict, outputs=("q", "qd", "tau"), n: int = 6):
    """Rows (N, len(outputs) * n) of the plant's outputs ``<name>[1..n]`` at t = 0, step, ..., t_end."""
    inst = FmuInstance(fmu, "plant")
    try:
        inst.initialize(0.0, t_end, parameters)
        vrs = [inst.vr(f"{b}[{i}]") for b in outputs for i in range(1, n + 1)]
        N = round(t_end / step) + 1
        rows = []
        for k in range(N):
            rows.append(inst.fmu.getReal(vrs))
            if k < N - 1:
                inst.fmu.doStep(currentCommunicationPoint=k * step, communicationStepSize=step)
    finally:
        inst.close()
    return np.array(rows)
