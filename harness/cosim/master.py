"""The fmpy co-simulation master: ArmPlant -> CollisionObserver(s), optional feedback.

Fixed communication step h. At each communication point t_k:

1. the plant's outputs of t_k (measured q, qd, tau) go to every observer, and the commanded
   q_d, qd_d to each observer whose parameter ``command_inputs`` is true;
2. each observer steps from t_k (processing that sample: r(t_k), flags);
3. optionally the first observer's ``collision`` -> plant ``stop`` and r -> plant ``r``;
4. the row of t_k is recorded; the plant steps from t_k to t_k + h.

So the observer's output in row k belongs to the sample of row k, exactly as in
the offline API, and the reaction latency is one communication step.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .fmu_host import FmuError, FmuInstance, ValueBlock


@dataclass
class ObserverSpec:
    name: str
    fmu: Path
    parameters: dict = field(default_factory=dict)


@dataclass
class CosimResult:
    time: np.ndarray
    plant: dict[str, np.ndarray]               # name -> (N,) or (N, n)
    observers: dict[str, dict[str, np.ndarray]]
    joint_names: list[str]
    log: list


PLANT_ARRAYS = ("q", "qd", "tau", "tau_ext", "tau_f", "q_true", "qd_true", "tcp", "q_d", "qd_d")
PLANT_SCALARS = ("contact_force", "tcp_speed")
OBS_ARRAYS_REAL = ("r", "tau_f")
OBS_ARRAYS_BOOL = ("collision", "contact")
OBS_SCALARS_BOOL = ("collision", "contact", "fault")


def run_cosim(plant_fmu: Path, plant_params: dict, observers: list[ObserverSpec], step: float,
              stop_time: float, connect_stop: bool = False, progress=None) -> CosimResult:
    """Run the co-simulation; returns all connected signals and ground truth per row."""
    if not step > 0:
        raise ValueError(f"communication step must be > 0, got {step}")
    N = int(round(stop_time / step)) + 1
    log: list = []
    k = 0
    t_axis = np.arange(N) * step
    plant = FmuInstance(plant_fmu, "plant", log)
    obs = [FmuInstance(o.fmu, o.name, log) for o in observers]
    try:
        plant.initialize(0.0, stop_time, plant_params)
        for o, spec in zip(obs, observers):
            o.initialize(0.0, stop_time, spec.parameters)
        p_vr = {k: plant.array_vrs(k) for k in PLANT_ARRAYS}
        p_sc = [plant.vr(k) for k in PLANT_SCALARS]
        n = len(p_vr["q"])
        at = {}                                   # column of each plant array in the output block
        col = 0
        for key in PLANT_ARRAYS:
            at[key] = col
            col += len(p_vr[key])
        cmd = [bool(spec.parameters.get("command_inputs")) for spec in observers]
        o_in = [o.array_vrs("q") + o.array_vrs("qd") + o.array_vrs("tau")
                + (o.array_vrs("q_d") + o.array_vrs("qd_d") if c else []) for o, c in zip(obs, cmd)]
        # per observer: the plant-output columns it is fed (measurement, then the command)
        o_cols = [np.r_[0:3 * n, at["q_d"]:at["q_d"] + n, at["qd_d"]:at["qd_d"] + n] if c else np.s_[:3 * n]
                  for c in cmd]
        o_real = [o.array_vrs("r") + o.array_vrs("tau_f") + o.array_vrs("F_est") for o in obs]
        o_int = [[o.vr("contact_link")] for o in obs]
        o_bool = [o.array_vrs("collision") + o.array_vrs("contact") + [o.vr(k) for k in OBS_SCALARS_BOOL]
                  for o in obs]
        all_p = [v for k in PLANT_ARRAYS for v in p_vr[k]] + p_sc
        stop_vr = plant.vr("stop")
        r_in_vr = plant.array_vrs("r")
        p_out = ValueBlock(plant, all_p)
        o_in_b = [ValueBlock(o, vrs) for o, vrs in zip(obs, o_in)]
        o_real_b = [ValueBlock(o, vrs) for o, vrs in zip(obs, o_real)]
        o_bool_b = [ValueBlock(o, vrs, "Boolean") for o, vrs in zip(obs, o_bool)]
        P = np.zeros((N, len(all_p)))
        OR = [np.zeros((N, 2 * n + 3)) for _ in obs]
        OI = [np.zeros(N, dtype=int) for _ in obs]
        OB = [np.zeros((N, 2 * n + 3), dtype=bool) for _ in obs]
        for k in range(N):
            t = t_axis[k]
            pv = p_out.get()
            P[k] = pv
            for i, o in enumerate(obs):
                o_in_b[i].set(pv[o_cols[i]])
                o.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=step)
                OR[i][k] = o_real_b[i].get()
                OB[i][k] = ob = o_bool_b[i].get()
                if ob[2 * n + 1]:     # contact_link is 0 unless a contact is flagged: skip the call
                    OI[i][k] = o.fmu.getInteger(o_int[i])[0]
            if connect_stop and obs:
                plant.fmu.setBoolean([stop_vr], [bool(OB[0][k][2 * n])])
                plant.fmu.setReal(r_in_vr, list(OR[0][k][:n]))
            if k < N - 1:
                plant.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=step)
            if progress is not None:
                progress(k, N)
    except FmuError:
        raise
    except Exception as exc:
        if getattr(exc, "status", None) == 4:          # fmi2Fatal: instances must not be freed
            for inst in [plant, *obs]:
                inst.fatal = True
        msgs = "; ".join(m for *_, m in log[-3:])
        raise FmuError(f"co-simulation failed at t={t_axis[k]:.6g}: {exc} {msgs}") from None
    finally:
        plant.close()
        for o in obs:
            o.close()
    plant_out: dict[str, np.ndarray] = {}
    col = 0
    for key in PLANT_ARRAYS:
        m = len(p_vr[key])
        plant_out[key] = P[:, col:col + m]
        col += m
    for key in PLANT_SCALARS:
        plant_out[key] = P[:, col]
        col += 1
    obs_out = {}
    for i, spec in enumerate(observers):
        obs_out[spec.name] = {"r": OR[i][:, :n], "tau_f": OR[i][:, n:2 * n], "F_est": OR[i][:, 2 * n:],
                              "contact_link": OI[i],
                              "collision_joint": OB[i][:, :n], "contact_joint": OB[i][:, n:2 * n],
                              "collision": OB[i][:, 2 * n], "contact": OB[i][:, 2 * n + 1],
                              "fault": OB[i][:, 2 * n + 2]}
    names = _joint_names(plant_fmu, n)
    return CosimResult(t_axis, plant_out, obs_out, names, log)


def _joint_names(fmu: Path, n: int) -> list[str]:
    import json
    import zipfile
    with zipfile.ZipFile(fmu) as z:
        params = json.loads(z.read("resources/model/params.json"))
    return params.get("joints") or [f"joint{i + 1}" for i in range(n)]
