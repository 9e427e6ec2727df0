"""What the benchmark steps: the observer FMU through fmpy, the same code called directly, its
compiled step, pinocchio's per-sample floor and the trivial FMUs (``trivial_fmus/``)."""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
from cobot_observer_core import ArmModel, ModelError, kernel
from cobot_observer_core.observer import MomentumObserver

from ..cosim.fmu_host import FmuError, FmuInstance
from .measure import RATE


TRIVIAL_SLAVE = Path(__file__).resolve().parent / "trivial_fmus" / "TrivialSlave.py"
TRIVIAL_BULK_SLAVE = TRIVIAL_SLAVE.with_name("TrivialBulkSlave.py")


class FmuStepper:
    """One observer-interface FMU through fmpy's standard API: setReal, doStep, getReal, getBoolean.

    (run_cosim itself uses preallocated buffers, fmu_host.ValueBlock; this keeps the comparison with
    the trivial FMU on the API every fmpy user calls.)
    """

    def __init__(self, path: Path, name: str, rows: list[list[float]], h: float = 1.0 / RATE,
                 parameters: dict | None = None):
        self.inst = FmuInstance(path, name)
        self.inst.initialize(0.0, 1e7, parameters or {})
        said = [m[-1] for m in self.inst.log if str(m[-1]).startswith("observer step:")]
        self.observer_step = said[-1] if said else None   # which step the observer FMU runs
        i = self.inst
        self.vin = i.array_vrs("q") + i.array_vrs("qd") + i.array_vrs("tau")
        self.vr = i.array_vrs("r") + i.array_vrs("tau_f")
        self.vb = (i.array_vrs("collision") + i.array_vrs("contact")
                   + [i.vr("collision"), i.vr("contact"), i.vr("fault")])
        self.rows = rows
        self.h = h
        self.k = 0          # time only moves forward, across warm-up and rounds

    def __call__(self, steps: int) -> None:
        fmu, vin, vr, vb, rows, h = self.inst.fmu, self.vin, self.vr, self.vb, self.rows, self.h
        m = len(rows)
        try:
            for k in range(self.k, self.k + steps):
                fmu.setReal(vin, rows[k % m])
                fmu.doStep(k * h, h)
                fmu.getReal(vr)
                fmu.getBoolean(vb)
        except Exception as exc:  # noqa: BLE001 - any failure inside the FMU: name it, with its log
            msgs = "; ".join(str(x[-1]) for x in self.inst.log[-3:])
            raise FmuError(f"{Path(self.inst.path).name} failed at step {k}: {exc} {msgs}") from None
        self.k += steps

    def outputs(self) -> list[float]:
        return self.inst.fmu.getReal(self.vr)

    def close(self) -> None:
        self.inst.close()


def direct_stepper(model: ArmModel, q, qd, tau, h: float = 1.0 / RATE):
    obs = MomentumObserver(model)
    state = {"k": 0}
    m = len(q)

    def block(steps: int) -> None:
        step = obs.step
        k0 = state["k"]
        for k in range(k0, k0 + steps):
            i = k % m
            step(k * h, q[i], qd[i], tau[i])
        state["k"] = k0 + steps
    block.observer = obs
    return block


def compiled_stepper(lib, model: ArmModel, q, qd, tau, h: float = 1.0 / RATE):
    """The FMU's compiled step called directly: copy the sample in, ``CompiledStep.step``."""
    cs = kernel.CompiledStep(lib, MomentumObserver(model))
    rows = np.hstack([q, qd, tau])
    state = {"k": 0}
    m = len(rows)

    def block(steps: int) -> None:
        step, inputs = cs.step, cs.io.inputs
        k0 = state["k"]
        for k in range(k0, k0 + steps):
            inputs[:] = rows[k % m]
            step(k * h)
        state["k"] = k0 + steps
    block.step = cs
    return block


def pinocchio_floor(model: ArmModel, q, qd):
    """pinocchio's own per-sample calls for M, C (-> C^T qd) and G, on cached model/data."""
    pm, pd = model.dynamics.model, model.dynamics.data
    crba, cor, grav = pin.crba, pin.computeCoriolisMatrix, pin.computeGeneralizedGravity
    state = {"k": 0}
    m = len(q)

    def block(steps: int) -> None:
        k0 = state["k"]
        for k in range(k0, k0 + steps):
            i = k % m
            crba(pm, pd, q[i])
            cor(pm, pd, q[i], qd[i])
            grav(pm, pd, q[i])
        state["k"] = k0 + steps
    return block


def build_trivial_fmu(n: int, out_dir: Path, bulk: bool = False) -> Path:
    """The no-op slave for n joints, built with pythonfmu: default per-variable getters/setters (the
    target's floor), or with ``bulk`` one call per get/set (fmpy + C wrapper only, informational)."""
    from pythonfmu.builder import FmuBuilder
    slave = TRIVIAL_BULK_SLAVE if bulk else TRIVIAL_SLAVE
    if not slave.is_file():
        raise ModelError(f"the benchmark's trivial slave {slave} is missing from this installation")
    src = Path(out_dir) / f"src_{slave.stem}_{n}"
    src.mkdir(parents=True, exist_ok=True)
    script = src / slave.name
    shutil.copy2(slave, script)
    (src / "n_joints.txt").write_text(f"{n}\n")
    dest = Path(out_dir) / f"{slave.stem}_{n}.fmu"
    try:
        FmuBuilder.build_FMU(script, dest=dest, project_files=[src / "n_joints.txt"])
    finally:
        sys.modules.pop(script.stem, None)
        if str(src) in sys.path:
            sys.path.remove(str(src))
    return dest
