"""Identification runs on the ArmPlant FMU, and the measures of the plant proof.

The plant's friction is its own parameter file (for the bundled ``cobot6r``:
``stribeck_fourier`` per joint with known coefficients), so what ``identify``
recovers can be compared with the truth:

* :func:`coefficient_errors`: recovered vs true eq. 17 coefficients, with the
  scale rule of :data:`COEF_RULE`;
* :func:`curve_error`: RMS of (identified - true) friction over the run's
  states, relative to the RMS of the true friction;
* :func:`residual_peaks`: peak |r| of the observer on a separate
  collision-free motion, with the identified compensation and without.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from cobot_observer_core import load_model, run_offline
from cobot_observer_core.params import Params, load_params, save_params

from ..cosim.fmu_host import FmuInstance
from ..recording import recording_columns, write_csv

SIGNALS = ("q", "qd", "tau", "q_true", "qd_true", "tau_f")
VELOCITY_COEFS = ("a", "b", "c", "d")
FOURIER_COEFS = ("e", "f", "g", "h")
COEF_RULE = ("a, b, c, d: |x_hat - x| <= tol * |x|; e, f, g, h (the angle part, often tiny): "
             "|x_hat - x| <= tol * max(|x|, A) with A = sqrt(e^2 + f^2 + g^2 + h^2) of the true "
             "branch, i.e. relative to the size of that branch's Fourier part")


@dataclass
class Ramp:
    """One single-joint identification run (the plant's trajectory 3)."""

    vmax: float        # [rad/s]
    accel: float       # [rad/s^2]
    cycles: int = 1

    @property
    def sweep(self) -> float:
        """Angle covered by one sweep [rad]."""
        return self.vmax ** 2 / self.accel

    @property
    def duration(self) -> float:
        return 2 * self.cycles * 2 * self.vmax / self.accel


#: Two accelerations per joint: angle and velocity are coupled along one sweep
#: (q = qd^2 / 2a while accelerating), a second acceleration decouples them.
DEFAULT_RAMPS = (Ramp(2.4, 1.0), Ramp(1.6, 0.45))


@dataclass
class PlantRun:
    time: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)


def run_plant(fmu: Path, parameters: dict, stop_time: float, step: float = 0.01) -> PlantRun:
    """Step the ArmPlant alone (no observer) and record measured and true signals."""
    p = FmuInstance(fmu, "plant")
    try:
        p.initialize(0.0, stop_time, parameters)
        vrs = {k: p.array_vrs(k) for k in SIGNALS}
        flat = [v for k in SIGNALS for v in vrs[k]]
        N = int(round(stop_time / step)) + 1
        rows = np.empty((N, len(flat)))
        for k in range(N):
            rows[k] = p.fmu.getReal(flat)
            if k < N - 1:
                p.fmu.doStep(currentCommunicationPoint=k * step, communicationStepSize=step)
    finally:
        p.close()
    out, col = {}, 0
    for k in SIGNALS:
        m = len(vrs[k])
        out[k] = rows[:, col:col + m]
        col += m
    return PlantRun(np.arange(N) * step, out)


def write_plant_recording(path: Path, run: PlantRun) -> Path:
    """Recording CSV (time, q, qd, tau) plus the plant's truth as extra columns."""
    s = run.signals
    cols = recording_columns(run.time, s["q"], s["qd"], s["tau"])
    for k in ("q_true", "qd_true", "tau_f"):
        for i in range(s[k].shape[1]):
            cols[f"{k}_plant[{i + 1}]" if k == "tau_f" else f"{k}[{i + 1}]"] = s[k][:, i]
    write_csv(path, cols)
    return path


def ramp_parameters(joint: int, ramp: Ramp, n: int, hold=None, noise: dict | None = None,
                    t_start: float = 0.5, seed: int = 0) -> dict:
    """ArmPlant parameters for a ramp of ``joint`` (0-based) centred on angle 0."""
    q0 = [0.0] * n if hold is None else list(hold)
    q0[joint] = -ramp.sweep / 2.0
    prm = {"trajectory": 3, "ramp_joint": joint + 1, "ramp_vmax": ramp.vmax, "ramp_accel": ramp.accel,
           "ramp_cycles": ramp.cycles, "q_start": q0, "t_start": t_start, "seed": seed}
    prm.update(noise or {})
    return prm


def ramp_recordings(fmu: Path, out_dir: Path, joints, ramps=DEFAULT_RAMPS, n: int = 6,
                    noise: dict | None = None, step: float = 0.01, seed: int = 0,
                    progress=None) -> list[Path]:
    """One recording per joint (0-based) and ramp; returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for j in joints:
        for i, ramp in enumerate(ramps):
            prm = ramp_parameters(j, ramp, n, noise=noise, seed=seed + 100 * j + i)
            run = run_plant(fmu, prm, prm["t_start"] + ramp.duration + 0.5, step)
            paths.append(write_plant_recording(out_dir / f"ramp_j{j + 1}_{i + 1}.csv", run))
            if progress is not None:
                progress(paths[-1])
    return paths


def nominal_params(true_params: Path, dest: Path) -> Path:
    """The plant's parameter file without its friction: what a user knows before identifying."""
    p = load_params(true_params)
    p.effects = [e for e in p.effects
                 if e.effect not in ("coulomb_friction", "viscous_friction", "stribeck_friction",
                                     "position_ripple", "stribeck_fourier")]
    save_params(p, dest)
    return dest


def true_coefficients(true_params: Params | Path, joint: str) -> dict[str, dict[str, float]]:
    """{"pos": {a..h}, "neg": {a..h}} of a joint's stribeck_fourier effect."""
    p = true_params if isinstance(true_params, Params) else load_params(true_params)
    e = p.find("stribeck_fourier", joint)
    if e is None:
        raise KeyError(f"no stribeck_fourier effect for {joint}")
    v = e.parameters
    return {d: {k: v.get(k, v.get(f"{k}_{d}")) for k in "abcdefgh"} for d in ("pos", "neg")}


def coefficient_errors(found: dict, true: dict) -> dict[str, float]:
    """Error of each coefficient as a fraction of its scale (:data:`COEF_RULE`)."""
    amp = float(np.sqrt(sum(true[k] ** 2 for k in FOURIER_COEFS)))
    out = {}
    for k in VELOCITY_COEFS:
        out[k] = abs(found[k] - true[k]) / abs(true[k])
    for k in FOURIER_COEFS:
        out[k] = abs(found[k] - true[k]) / max(abs(true[k]), amp)
    return out


def curve_error(identified: Path, truth: Path, urdf: Path, q, qd, j: int,
                min_velocity: float = 0.02) -> dict[str, float]:
    """Relative RMS error of joint j's identified friction over the states (q, qd) of a run."""
    m_id, m_true = load_model(urdf, identified), load_model(urdf, truth)
    mv = np.abs(qd[:, j]) >= min_velocity
    f_id = m_id.friction_torque(q[mv], qd[mv])[:, j]
    f_true = m_true.friction_torque(q[mv], qd[mv])[:, j]
    err = float(np.sqrt(np.mean((f_id - f_true) ** 2)))
    scale = float(np.sqrt(np.mean(f_true ** 2)))
    return {"rms_error": err, "rms_true": scale, "relative": err / scale}


def residual_peaks(recording, urdf: Path, params: Path, skip: float = 0.0) -> dict[str, np.ndarray]:
    """Peak |r| per joint, with the parameter file's friction compensation and without."""
    from ..recording import read_recording
    base = load_params(params)
    out = {}
    for key, comp in (("compensated", True), ("uncompensated", False)):
        p = base.copy()
        p.observer["friction_compensation"] = comp
        m = load_model(urdf, p)
        rec = read_recording(recording, m.n)
        res = run_offline(m, rec.time, rec.q, rec.qd, rec.tau)
        keep = rec.time >= rec.time[0] + skip
        out[key] = np.max(np.abs(res.r[keep]), axis=0)
        out[key + "_r"] = res.r
        out["time"] = rec.time
    return out


def excitation_parameters(joints, n: int = 6, amplitude: float = 1.2, frequency: float = 0.2,
                          harmonics: int = 5, duration: float = 10.0, noise: dict | None = None,
                          seed: int = 7) -> dict:
    """A collision-free Fourier excitation of ``joints`` (0-based); the others hold 0."""
    amp = [amplitude if i in joints else 0.0 for i in range(n)]
    prm = {"trajectory": 2, "q_start": [0.0] * n, "fourier_amplitude": amp,
           "fourier_frequency": frequency, "fourier_harmonics": harmonics, "fourier_seed": seed,
           "t_start": 0.0, "duration": duration, "seed": seed}
    prm.update(noise or {})
    return prm


# ---------------------------------------------------------------------------
# the proof: identify from ramps, compare with the plant's truth
# ---------------------------------------------------------------------------
#: measurement noise of the "noisy" runs (std per sample at 100 Hz)
DEFAULT_NOISE = {"noise_tau": 0.2, "noise_qd": 0.01, "noise_q": 1e-4}
#: "position-dependent friction exists" on a branch when the true Fourier part's RMS over the
#: branch's states is at least this fraction of the true friction's RMS
POSITION_SHARE = 0.10
#: shorter ramps (sweeps of ~4 rad) for CI
SHORT_RAMPS = (Ramp(2.0, 1.0), Ramp(1.4, 0.5))


def _rmse_reduction(summary: dict) -> dict:
    out = {}
    for j in summary["identified"]:
        sf, cv = summary["rmse"]["stribeck_fourier"][j], summary["rmse"]["coulomb_viscous"][j]
        out[j] = {d: 1.0 - sf[d] / cv[d] for d in ("pos", "neg")}
    return out


def position_share(truth: Params, joint: str, q, qd) -> dict[str, float]:
    """Per direction: RMS of the true Fourier part over the states, relative to the true friction's RMS."""
    tc = true_coefficients(truth, joint)
    out = {}
    for d, sign in (("pos", 1.0), ("neg", -1.0)):
        m = sign * qd > 0
        c = tc[d]
        four = (c["e"] * np.sin(q[m]) + c["f"] * np.cos(q[m]) + c["g"] * np.sin(2 * q[m])
                + c["h"] * np.cos(2 * q[m]))
        total = (c["a"] * qd[m] + c["b"] + c["c"] * np.exp(-c["d"] * qd[m] ** 2) + four)
        out[d] = float(np.sqrt(np.mean(four ** 2)) / np.sqrt(np.mean(total ** 2)))
    return out


def plant_proof(out_dir: Path, work_dir: Path, joints=(0, 1, 2, 3, 4, 5), ramps=DEFAULT_RAMPS,
                noise: dict | None = None, model: str = "cobot6r", excitation_duration: float = 10.0,
                progress: bool = True, settings=None) -> dict:
    """Generate ramp runs on the ArmPlant, identify, and measure the four claims (see docs).

    Recordings and the FMU go to ``work_dir``; the identification outputs
    (``noise_free/``, ``noisy/``) and the residual plot to ``out_dir``.
    """
    from ..build import build_fmu, model_files
    from .pipeline import identify
    from .data import Settings
    from ..recording import read_recording

    noise = dict(DEFAULT_NOISE if noise is None else noise)
    out_dir, work_dir = Path(out_dir), Path(work_dir)
    urdf, truth_path = model_files(model)
    truth = load_params(truth_path)
    names = load_model(urdf, truth).joint_names
    n = len(names)
    fmu = build_fmu("plant", urdf, truth_path, work_dir / "fmu", model, reuse=True)
    nominal = nominal_params(truth_path, work_dir / "nominal.json")
    say = (lambda p: print(f"simulated {p}", file=__import__("sys").stderr)) if progress else None
    result: dict = {"model": model, "joints": [names[j] for j in joints], "noise": noise,
                    "ramps": [{"vmax": r.vmax, "accel": r.accel, "cycles": r.cycles, "sweep_rad": r.sweep}
                              for r in ramps],
                    "coefficient_rule": COEF_RULE,
                    "method": (settings or Settings()).method, "filter_tau": (settings or Settings()).filter_tau}
    runs = {}
    for tag, nz, seed in (("noise_free", None, 0), ("noisy", noise, 11)):
        recs = ramp_recordings(fmu, work_dir / tag, joints, ramps, n, nz, seed=seed,
                               progress=say)
        s = identify(urdf, nominal, recs, out_dir / tag, settings=settings or Settings(),
                     progress=progress, quiet=not progress)
        runs[tag] = (recs, s)
    # (1) noise-free coefficients
    _, s_nf = runs["noise_free"]
    coef = {}
    for j in joints:
        name = names[j]
        tc = true_coefficients(truth, name)
        coef[name] = {d: {"errors": coefficient_errors(s_nf["joints"][name][d]["stribeck_fourier"], tc[d]),
                          "found": s_nf["joints"][name][d]["stribeck_fourier"], "true": tc[d]}
                      for d in ("pos", "neg")}
    result["coefficients_noise_free"] = coef
    result["max_coefficient_error"] = max(v for c in coef.values() for d in c.values()
                                          for v in d["errors"].values())
    # (2) noisy: curve error over the true states of each joint's own runs
    recs_nz, _ = runs["noisy"]
    ident_nz = out_dir / "noisy" / "friction.json"
    curve = {}
    for j in joints:
        name = names[j]
        qs, qds = [], []
        for p in recs_nz:
            if Path(p).name.startswith(f"ramp_j{j + 1}_"):
                rec = read_recording(p, n)
                qs.append(np.column_stack([rec.extra[f"q_true[{i + 1}]"] for i in range(n)]))
                qds.append(np.column_stack([rec.extra[f"qd_true[{i + 1}]"] for i in range(n)]))
        q, qd = np.vstack(qs), np.vstack(qds)
        curve[name] = curve_error(ident_nz, truth_path, urdf, q, qd, j)
        curve[name]["position_share"] = position_share(truth, name, q[:, j], qd[:, j])
    result["curve_noisy"] = curve
    result["max_curve_error"] = max(c["relative"] for c in curve.values())
    # (3) eq. 17 vs Coulomb-viscous
    result["rmse"] = {tag: s["rmse"] for tag, (_, s) in runs.items()}
    result["rmse_reduction"] = {tag: _rmse_reduction(s) for tag, (_, s) in runs.items()}
    result["position_share_threshold"] = POSITION_SHARE
    result["min_rmse_reduction_position_dependent"] = {
        tag: min([red[names[j]][d] for j in joints for d in ("pos", "neg")
                  if curve[names[j]]["position_share"][d] >= POSITION_SHARE], default=None)
        for tag, red in result["rmse_reduction"].items()}
    # (4) collision-free residual on a separate (noisy) excitation
    prm = excitation_parameters(list(joints), n, duration=excitation_duration, noise=noise)
    run = run_plant(fmu, prm, excitation_duration)
    exc = write_plant_recording(work_dir / "excitation.csv", run)
    peaks = {}
    for tag in runs:
        pk = residual_peaks(exc, urdf, out_dir / tag / "friction.json")
        peaks[tag] = {names[j]: {"compensated": float(pk["compensated"][j]),
                                 "uncompensated": float(pk["uncompensated"][j]),
                                 "ratio": float(pk["uncompensated"][j] / pk["compensated"][j])}
                      for j in joints}
        if tag == "noisy":
            _plot_residuals(out_dir / "residual_excitation.png", pk, names, joints)
    result["residual_peaks"] = peaks
    result["min_residual_ratio"] = min(v["ratio"] for p in peaks.values() for v in p.values())
    return result


def _plot_residuals(path: Path, pk: dict, names, joints) -> None:
    from ..plots import plot_signals
    t = pk["time"]
    sel = list(joints)
    plot_signals(path, t, {"no compensation": pk["uncompensated_r"][:, sel],
                           "identified compensation": pk["compensated_r"][:, sel]},
                 [names[j] for j in sel],
                 "collision-free excitation: observer residual r with and without the identified friction",
                 ylabel="N·m")
