"""``observe``: the observer over a recording -> residual.csv, summary.json, residual.png."""
from __future__ import annotations

import numpy as np

from cobot_observer_core import ArmModel, load_model
from cobot_observer_core.observer import ObserverResult

from ..outputs import staged_output, write_json
from ..recording import observe_recording, read_recording, warn, write_csv


def collision_events(t: np.ndarray, flags: np.ndarray, r: np.ndarray, joint_names: list[str]) -> list[dict]:
    """Contiguous runs of any-joint collision: start, end, joints flagged, peak |r|."""
    anyf = flags.any(axis=1)
    events = []
    k, N = 0, len(t)
    while k < N:
        if not anyf[k]:
            k += 1
            continue
        j = k
        while j + 1 < N and anyf[j + 1]:
            j += 1
        seg = slice(k, j + 1)
        a = np.abs(r[seg])
        jj = int(np.argmax(a.max(axis=0)))
        events.append({"start": float(t[k]), "end": float(t[j]),
                       "joints": [joint_names[i] for i in np.flatnonzero(flags[seg].any(axis=0))],
                       "peak": float(a.max()), "peak_joint": joint_names[jj]})
        k = j + 1
    return events


def summarize(model: ArmModel, res: ObserverResult) -> dict:
    r = res.r
    return {
        "joints": model.joint_names,
        "per_joint": {name: {"rmse": float(np.sqrt(np.mean(r[:, i] ** 2))),
                             "max_abs": float(np.max(np.abs(r[:, i]))),
                             "threshold": float(model.settings.thresholds[i])}
                      for i, name in enumerate(model.joint_names)},
        "events": collision_events(res.time, res.collision, r, model.joint_names),
        "samples": int(len(res.time)),
        "duration": float(res.time[-1] - res.time[0]),
        "settings": {"K_r": model.settings.K_r, "K": model.settings.K,
                     "filter_tau": model.settings.filter_tau,
                     "friction_compensation": model.settings.friction_compensation,
                     "friction_velocity": model.settings.friction_velocity},
    }


def residual_columns(res: ObserverResult, n: int) -> dict[str, np.ndarray]:
    cols = {"time": res.time}
    for i in range(n):
        cols[f"r[{i + 1}]"] = res.r[:, i]
    for i in range(n):
        cols[f"collision[{i + 1}]"] = res.collision[:, i].astype(float)
    cols["collision"] = res.collision_any.astype(float)
    return cols


NEXT_COMMANDS = ("cobot-observer identify (friction from free-motion recordings), cobot-observer diagnose "
                 "(which effects the model misses), cobot-observer calibrate (thresholds from collision-free "
                 "recordings)")


def model_advice(model: ArmModel) -> str | None:
    """One line when the model is still the untuned default: no friction effects and/or the
    default thresholds (params.OBSERVER_DEFAULTS, i.e. no calibration), else None."""
    from cobot_observer_core.params import OBSERVER_DEFAULTS
    issues = []
    if not any(model.friction_terms):
        issues.append("no friction effects (the residual carries all the friction)")
    if model.params.observer.get("thresholds", OBSERVER_DEFAULTS["thresholds"]) == OBSERVER_DEFAULTS["thresholds"]:
        issues.append(f"the default {OBSERVER_DEFAULTS['thresholds']:g} N·m thresholds, not calibrated")
    if not issues:
        return None
    return f"note: this model has {' and '.join(issues)}; next: {NEXT_COMMANDS}"


def observe(urdf, params, recording, out_dir, plot: bool = True) -> dict:
    model = load_model(urdf, params)
    rec = read_recording(recording, model.n)
    warn(rec.warnings)
    res = observe_recording(model, rec)
    summary = summarize(model, res)
    summary["recording"] = str(recording)
    summary["advice"] = model_advice(model)
    summary["command_inputs"] = rec.command is not None     # q_d/qd_d decide where joints rest
    summary["fault_samples"] = int(np.count_nonzero(res.fault))   # time not advancing (flags asserted)
    from cobot_observer_core import MomentumObserver
    from cobot_observer_core.flags import blind_zone_at_rest
    o = MomentumObserver(model)
    summary["blind_zone_at_rest"] = dict(zip(model.joint_names, blind_zone_at_rest(o.thresholds, o._margin).tolist()))
    with staged_output(out_dir) as stage:
        write_csv(stage / "residual.csv", residual_columns(res, model.n))
        write_json(stage / "summary.json", summary)
        if plot:
            from ..plots import plot_residual
            plot_residual(stage / "residual.png", model, rec, res)
    return summary


