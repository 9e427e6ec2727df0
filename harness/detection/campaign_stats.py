"""What a campaign's runs show: thresholds, per-run detection statistics, ROC curves, the minimum
detectable force."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from cobot_observer_core import ModelError
from cobot_observer_core.params import Params

from .calibrate import Calibration, calibrate_residuals, calibrated_params
from ..cosim.metrics import regions
from .campaign_runs import load_run
from .campaign_spec import OBSERVERS, SCALES


# -- derivation ------------------------------------------------------------------------------------
def _first(mask: np.ndarray) -> int | None:
    return int(np.argmax(mask)) if mask.any() else None


def run_statistics(d: dict, cal: dict[str, Calibration], step: float, settle: float) -> dict:
    """Per observer: peak normalised residual in the detection window / quiet part, delay at s = 1.

    At the calibrated thresholds a contact counts as ``detected`` only if the alarm was off at the
    sample before the onset (``rho_pre`` <= 1): an alarm the motion raised earlier is a false alarm,
    not a detection (``alarm_in_window`` is the plain criterion the ROC uses).
    """
    contact = d["contact"].astype(bool)
    t = np.arange(len(contact)) * step
    _, det, quiet = regions(t, contact, settle)
    k0 = _first(contact)
    onset = t[k0] if k0 is not None else None
    w = d["rest_weight"] if "rest_weight" in d else np.zeros_like(d["qd_filtered"], dtype=float)
    out = {}
    for name in OBSERVERS:
        r = np.abs(d[f"r_{name}"].astype(float))
        rho = (r / cal[name].effective(w)).max(axis=1)
        rmax = r.max(axis=1)
        pre = float(rho[k0 - 1]) if k0 else 0.0
        pre_u = float(rmax[k0 - 1]) if k0 else 0.0
        hit = _first(det & (rho > 1.0))
        o = {"rho_det": float(rho[det].max()) if det.any() else 0.0,
             "rho_quiet": float(rho[quiet].max()) if quiet.any() else 0.0, "rho_pre": pre,
             "peak_det": float(rmax[det].max()) if det.any() else 0.0,
             "peak_quiet": float(rmax[quiet].max()) if quiet.any() else 0.0, "peak_pre": pre_u}
        o["alarm_in_window"] = o["rho_det"] > 1.0
        o["detected"] = bool(o["alarm_in_window"] and pre <= 1.0)
        o["delay"] = float(t[hit] - onset) if o["detected"] and hit is not None else None
        o["false_alarm"] = o["rho_quiet"] > 1.0
        out[name] = o
    return out


def roc(stats: list[dict], meta: list[dict], key_det: str, key_quiet: str, grid: np.ndarray,
        name: str) -> dict:
    """Detection rate over collision runs (an alarm in the detection window) and false-alarm rate over
    held-out runs (an alarm in the quiet part), per grid value. An alarm already on before a contact
    counts on both axes: as a detection and, through the quiet part, as a false alarm."""
    hits = np.array([s[name][key_det] for s, m in zip(stats, meta) if m["kind"] == "collision"])
    held = [s[name][key_quiet] for s, m in zip(stats, meta) if m["split"] == "held-out"]
    in_sample = not held
    quiet = np.array(held if held else [s[name][key_quiet] for s in stats])
    dr = np.array([(hits > g).mean() if hits.size else np.nan for g in grid])
    far = np.array([(quiet > g).mean() if quiet.size else np.nan for g in grid])
    o = np.lexsort((dr, far))           # along the curve: false-alarm rate, then detection rate, ascending
    auc = (float(np.trapezoid(np.r_[0.0, dr[o], 1.0], np.r_[0.0, far[o], 1.0]))
           if hits.size and quiet.size else None)
    return {"grid": grid.tolist(), "detection_rate": dr.tolist(), "false_alarm_rate": far.tolist(),
            "auc": auc, "collision_runs": int(hits.size), "quiet_runs": int(quiet.size),
            "false_alarms_in_sample": in_sample}


def min_detectable_force(stats: list[dict], meta: list[dict], name: str) -> dict:
    """Per link: detection rate per force at the calibrated thresholds; the smallest force from which
    every run (all points, directions, trajectories, seeds) is detected."""
    out = {}
    links = sorted({m["link"] for m in meta if m["kind"] == "collision"})
    for link in links:
        rows = [(m["force"], s[name]["detected"]) for s, m in zip(stats, meta) if m["link"] == link]
        forces = sorted({f for f, _ in rows})
        rate = {f: float(np.mean([d for ff, d in rows if ff == f])) for f in forces}
        ok = [f for i, f in enumerate(forces) if all(rate[g] == 1.0 for g in forces[i:])]
        out[link] = {"detection_rate": {f"{f:g}": rate[f] for f in forces},
                     "min_force": ok[0] if ok else None, "runs": len(rows)}
    return out


def derive(sp: dict, runs: list[dict], runs_dir: Path, params_in: Params) -> dict:
    """Thresholds, per-run table, ROC, minimum force, delays (plus the parameter files to write)."""
    model = sp["_model"]
    c = sp["_calibration"]
    present = [r for r in runs if (runs_dir / f"{r['key']}.npz").is_file()]
    free_cal = [r for r in present if r["kind"] == "free" and r["split"] == "calibration"]
    if not free_cal:
        raise ModelError("no finished collision-free run of the calibration trajectories: cannot calibrate")
    v_s = model.settings.standstill_velocity
    cal = {}
    for name in OBSERVERS:
        pairs = []
        for r in free_cal:
            d = load_run(runs_dir / f"{r['key']}.npz", model, r["step"])
            pairs.append((d[f"r_{name}"].astype(float), d["rest_weight"]))
        cal[name] = calibrate_residuals(pairs, model.joint_names, c["margin"], v_s, c["rest_weight"],
                                        [f"campaign run {r['key']}" for r in free_cal],
                                        cap=model.static_friction_level())
    stats, meta = [], []
    for r in present:
        d = load_run(runs_dir / f"{r['key']}.npz", model, r["step"])
        stats.append(run_statistics(d, cal, r["step"], sp["_settle"]))
        meta.append({**{k: r[k] for k in ("key", "kind", "split", "trajectory", "noise_seed", "link", "point",
                                          "direction", "force", "force_start", "force_duration")},
                     **{k: d["meta"][k] for k in ("max_contact_force", "max_abs_tau_ext", "faults")}})
    out = {"calibration": {n: cal[n].to_dict() for n in OBSERVERS}, "stats": stats, "meta": meta, "cal": cal}
    peak_all = max(max(s[n]["peak_det"], s[n]["peak_quiet"]) for s in stats for n in OBSERVERS)
    uniform = np.geomspace(0.05, max(1.0, 1.2 * peak_all), 321)
    out["roc"] = {n: roc(stats, meta, "rho_det", "rho_quiet", SCALES, n) for n in OBSERVERS}
    out["roc_uniform"] = {n: roc(stats, meta, "peak_det", "peak_quiet", uniform, n) for n in OBSERVERS}
    out["min_force"] = {n: min_detectable_force(stats, meta, n) for n in OBSERVERS}
    col = [i for i, m in enumerate(meta) if m["kind"] == "collision"]
    summary = {}
    for n in OBSERVERS:
        delays = np.array([stats[i][n]["delay"] for i in col if stats[i][n]["delay"] is not None])
        held = [i for i, m in enumerate(meta) if m["split"] == "held-out"]
        calq = [i for i, m in enumerate(meta) if m["split"] == "calibration" and m["kind"] == "free"]
        # collision runs of one trajectory and seed share the motion before the contact, so their
        # false alarms are not independent; the collision-free held-out runs are
        held_free = [i for i in held if meta[i]["kind"] == "free"]
        summary[n] = {
            "detection_rate": float(np.mean([stats[i][n]["detected"] for i in col])) if col else None,
            "detected": int(sum(stats[i][n]["detected"] for i in col)), "collision_runs": len(col),
            "alarm_already_on_at_contact": int(sum(stats[i][n]["alarm_in_window"]
                                                   and not stats[i][n]["detected"] for i in col)),
            "false_alarm_rate_held_out": (float(np.mean([stats[i][n]["false_alarm"] for i in held]))
                                          if held else None),
            "false_alarms_held_out": int(sum(stats[i][n]["false_alarm"] for i in held)),
            "held_out_runs": len(held),
            "false_alarms_held_out_free": int(sum(stats[i][n]["false_alarm"] for i in held_free)),
            "held_out_free_runs": len(held_free),
            "false_alarms_calibration_free_runs": int(sum(stats[i][n]["false_alarm"] for i in calq)),
            "delay_s": ({"median": float(np.median(delays)), "p95": float(np.percentile(delays, 95)),
                         "min": float(delays.min()), "max": float(delays.max()), "count": int(delays.size)}
                        if delays.size else None),
            "delays": delays.tolist(),
        }
    out["summary"] = summary
    params_in = params_in.copy()
    params_in.observer["type"] = sp["_observer_type"]       # the type the runs' observers ran
    for k in ("kalman_torque_noise", "kalman_momentum_noise", "kalman_disturbance_intensity"):
        if k in sp["_observer"]:
            params_in.observer[k] = sp["_observer"][k]
    out["observer_type"] = sp["_observer_type"]
    p_comp = calibrated_params(params_in, cal["compensated"])
    p_unc = params_in.copy()
    p_unc.observer["friction_compensation"] = False
    p_unc = calibrated_params(p_unc, cal["uncompensated"])
    for p in (p_comp, p_unc):
        p.extra["calibration"]["sources"] = [(f"campaign {sp['_path'].name}: {len(free_cal)} "
                                             "collision-free runs of the calibration trajectories")]
    out["params"] = {"compensated": p_comp, "uncompensated": p_unc}
    out["runs_present"], out["runs_total"] = len(present), len(runs)
    return out
