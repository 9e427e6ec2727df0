"""``observe``: the observer over a recording -> residual.csv, summary.json, residual.png.

Two kinds of events: ``events``, the runs of the latched collision flag (the safety function: it
stays up while |r| is above the contact level, so a clamp stays one event for as long as it lasts,
and on a joint whose friction holds the residual above the contact level after a touch it stays
up until acknowledged), and ``contact_events``, one per contact episode (flags.py: released at the
threshold where the arm holds a pose), i.e. one per touch of an arm at rest.
"""
from __future__ import annotations

import numpy as np

from cobot_observer_core import ArmModel, load_model
from cobot_observer_core.observer import ObserverResult

from ..errors import UserError
from ..outputs import staged_output, write_json
from ..recording import (RecordingError, observe_recording, plausibility_problems, read_recording, warn,
                         write_csv)


def collision_events(t: np.ndarray, flags: np.ndarray, r: np.ndarray, joint_names: list[str]) -> list[dict]:
    """Contiguous runs of any joint's flag (collision or contact episode): start, end, joints
    flagged, peak |r|; ``still_flagged_at_end``: the run lasts to the last sample, so ``end`` is
    where the recording stops, not where the flag fell."""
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
                       "peak": float(a.max()), "peak_joint": joint_names[jj],
                       "still_flagged_at_end": j == N - 1})
        k = j + 1
    return events


def event_text(e: dict, kind: str = "collision event") -> str:
    """One event for a reader: its time span, or its start and that it is still flagged at the end."""
    joints = ", ".join(e["joints"])
    if e.get("still_flagged_at_end"):
        return (f"{kind} from {e['start']:.3f} s ({joints}): still flagged at the end of the recording "
                f"({e['end']:.3f} s)")
    return f"{kind} {e['start']:.3f}–{e['end']:.3f} s ({joints})"


def summarize(model: ArmModel, res: ObserverResult) -> dict:
    r = res.r
    return {
        "joints": model.joint_names,
        "per_joint": {name: {"rmse": float(np.sqrt(np.mean(r[:, i] ** 2))),
                             "max_abs": float(np.max(np.abs(r[:, i]))),
                             "threshold": float(model.settings.thresholds[i])}
                      for i, name in enumerate(model.joint_names)},
        "events": collision_events(res.time, res.collision, r, model.joint_names),
        "contact_events": collision_events(res.time, res.episode, r, model.joint_names),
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
    for i in range(n):
        cols[f"contact_episode[{i + 1}]"] = res.episode[:, i].astype(float)
    cols["contact_episode"] = res.episode_any.astype(float)
    return cols


def detection_levels(model: ArmModel) -> dict:
    """Per joint the levels a contact must reach, as the residual level and as external torque
    (r -> K tau_ext: level / K): the threshold while moving and the blind zone at rest."""
    from cobot_observer_core import MomentumObserver
    from cobot_observer_core.flags import as_external_torque, blind_zone_at_rest
    o = MomentumObserver(model)
    blind = blind_zone_at_rest(o.thresholds, o._margin)
    ext_th, ext_blind = as_external_torque(o.thresholds, o.K), as_external_torque(blind, o.K)
    return {name: {"threshold_external_torque": float(ext_th[i]), "blind_zone_at_rest_external_torque":
                   float(ext_blind[i]), "threshold_residual": float(o.thresholds[i]),
                   "blind_zone_at_rest_residual": float(blind[i]), "K": float(o.K[i])}
            for i, name in enumerate(model.joint_names)}


def next_commands() -> str:
    """The subcommands that tune a model, named as the user's shell reaches the program."""
    from ..invocation import program
    p = program()
    return (f"{p} identify (friction from free-motion recordings), {p} diagnose (which effects the model "
            f"misses), {p} calibrate (thresholds from collision-free recordings)")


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
    return f"note: this model has {' and '.join(issues)}; next: {next_commands()}"


def observe(urdf, params, recording, out_dir, plot: bool = True, strict: bool = False,
            rate: float | None = None) -> dict:
    """``strict``: refuse a recording whose units look wrong (RecordingError) instead of warning;
    ``rate`` [Hz]: the sample rate the user states, checked against the time stamps."""
    if rate is not None and not (np.isfinite(rate) and rate > 0):
        raise UserError(f"--rate must be a sample rate > 0 Hz, got {rate}")
    model = load_model(urdf, params)
    rec = read_recording(recording, model.n)
    problems = plausibility_problems(rec, rate)
    if strict:
        for kind, msg in problems:
            if kind in ("units", "degrees"):
                raise RecordingError(f"{msg} (observe --strict refuses it)")
    warn([m for _, m in problems])
    res = observe_recording(model, rec)
    summary = summarize(model, res)
    summary["recording"] = str(recording)
    summary["advice"] = model_advice(model)
    summary["command_inputs"] = rec.command is not None     # q_d/qd_d decide where joints rest
    summary["fault_samples"] = int(np.count_nonzero(res.fault))   # time not advancing, stale (flags asserted)
    levels = detection_levels(model)
    summary["detection_levels"] = levels
    # external torque [N*m] a resting joint carries unflagged (threshold + widening) / K
    summary["blind_zone_at_rest"] = {j: v["blind_zone_at_rest_external_torque"] for j, v in levels.items()}
    with staged_output(out_dir) as stage:
        write_csv(stage / "residual.csv", residual_columns(res, model.n))
        write_json(stage / "summary.json", summary)
        if plot:
            from ..plots import plot_residual
            plot_residual(stage / "residual.png", model, rec, res)
    return summary


