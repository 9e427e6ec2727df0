"""Table 3's real-arm check: the UR10e push recording with and without friction compensation.

Each observer runs at its own *clean* thresholds (``calibrate`` with margin 1.0: per joint the
largest collision-free |r|, the widening at rest from the resting samples) over the free-motion
recordings of docs/calibration_ur10e/README.md (its calibration and held-out sets together: all
ten are free motion; ``20_01_31-load`` carries an undocumented payload and is left out). Then, on
``20_01_22-push_pose_1.csv``, per push (a torque burst, found from the torque alone, as
``calibrate`` does): the detection delay (first flag - burst start) and the residual's margin over
the threshold (peak of |r| / effective threshold during the burst).

* compensated: the diagnosed model ``docs/diagnosis_ur10e/params.json`` (friction, rotor inertia,
  load-dependent friction, link inertials of the forearm and wrist 2 found from the recordings by ``diagnose``);
* uncompensated: the nominal URDF alone (no friction, no rotor inertia).
"""
from __future__ import annotations

from pathlib import Path

from ..build import REPO

FREE_MOTION = ("20_01_22-joint_1.csv", "20_01_22-joint_2.csv", "20_01_22-joint_3.csv", "20_01_22-joint_4.csv",
               "20_01_22-joint_5.csv", "20_01_22-joint_6.csv", "20_01_31-unload.csv", "20_02_12-50sec_12harm.csv",
               "20_02_05-20sec_12harm.csv", "20_02_19_14harm50sec.csv")
PUSHES = "20_01_22-push_pose_1.csv"
DIAGNOSED = REPO / "docs" / "diagnosis_ur10e" / "params.json"
MARGIN = 1.0           # the clean threshold: no margin over the collision-free peak


def push_check(data_dir: str | Path) -> dict:
    """Both observers at their clean thresholds on the push recording (raises UserError without data)."""
    from cobot_observer_core import load_model

    from ..errors import UserError
    from . import calibrate as C
    data = Path(data_dir)
    urdf = data / "ur10e.urdf"
    rec = data / "recordings"
    paths = [rec / f for f in FREE_MOTION]
    missing = [str(p) for p in [urdf, rec / PUSHES, *paths] if not p.is_file()]
    if missing:
        raise UserError(f"--ur10e {data}: missing {', '.join(missing[:3])}" + (" ..." if len(missing) > 3 else ""))
    out = {"data": str(data), "pushes_recording": PUSHES, "free_motion": list(FREE_MOTION), "margin": MARGIN,
           "observers": {}}
    for kind, params in (("compensated", DIAGNOSED), ("uncompensated", None)):
        p, model = C.load_inputs(urdf, params)
        cal, _ = C.calibrate_recordings(model, paths, MARGIN)
        model_cal = load_model(urdf, C.calibrated_params(p, cal))
        free_check = C.validate(model_cal, C.observe_all(model_cal, paths, "check"), None)
        push = C.validate(model_cal, C.observe_all(model_cal, [rec / PUSHES], "pushes"), C.BurstSettings())[0]
        bursts = []
        for b in push["bursts"]:
            bursts.append({"start": b["start"], "end": b["end"], "flagged": b["flagged"],
                           "first_flag": b["first_flag"],
                           "delay": (b["first_flag"] - b["start"]) if b["flagged"] else None,
                           "peak_r_over_threshold": b["peak_r_over_threshold"], "peak_joint": b["peak_joint"]})
        out["observers"][kind] = {
            "model": (str(Path(params).relative_to(REPO)) if params else "nominal URDF (no parameter file)"),
            "model_sha256": C.file_digest(params) if params else None,
            "thresholds": {j: float(v) for j, v in zip(cal.joints, cal.thresholds)},
            "threshold_at_rest": {j: float(a + b) for j, a, b in zip(cal.joints, cal.thresholds, cal.standstill_margin)},
            "free_motion_quiet": all(x["quiet"] for x in free_check),
            "bursts": bursts, "all_flagged": push["all_flagged"],
            "events_outside_pushes": len(push["unmatched_events"])}
    return out


def markdown(u: dict) -> list[str]:
    obs = u["observers"]
    joints = list(obs["compensated"]["thresholds"])
    lines = ["## The real UR10e: pushes at each observer's clean threshold", "",
             "Command (the same check runs inside `collision-force --ur10e ../shared/data/ur10e`): "
             "`cobot-observer calibrate --urdf ../shared/data/ur10e/ur10e.urdf [--params "
             "docs/diagnosis_ur10e/params.json] <the ten free-motion recordings> --margin 1.0 --pushes "
             "../shared/data/ur10e/recordings/20_01_22-push_pose_1.csv --out …` (the ten: "
             + ", ".join(f"`{f}`" for f in u["free_motion"]) + "; all free motion per "
             "`docs/calibration_ur10e/README.md`, `20_01_31-load` left out for its undocumented payload).",
             "",
             "Clean thresholds (margin 1.0 over the largest collision-free |r|, moving / at rest) [N·m]:", "",
             "| observer | model | " + " | ".join(joints) + " | free motion quiet |",
             "|---|---|" + "---|" * len(joints) + "---|"]
    for k, o in obs.items():
        model = o["model"] + (f" (sha256 {o['model_sha256']})" if o.get("model_sha256") else "")
        lines.append(f"| {k} | {model} | " + " | ".join(
            f"{o['thresholds'][j]:.2f} / {o['threshold_at_rest'][j]:.2f}" for j in joints)
            + f" | {'yes' if o['free_motion_quiet'] else 'NO'} |")
    lines += ["", "Per push (torque burst) of `20_01_22-push_pose_1.csv`: detection delay = first flag − burst "
              "start; margin = peak |r| / effective threshold during the burst (> 1 is flagged).", "",
              "| push (burst) [s] | compensated: delay [s] | margin | joint | uncompensated: delay [s] | margin | joint |",
              "|---|---|---|---|---|---|---|"]
    for bc, bu in zip(obs["compensated"]["bursts"], obs["uncompensated"]["bursts"]):
        def cell(b):
            d = f"{b['delay']:.3f}" if b["delay"] is not None else "missed"
            return f"{d} | {b['peak_r_over_threshold']:.2f} | {b['peak_joint']}"
        lines.append(f"| {bc['start']:.2f}–{bc['end']:.2f} | {cell(bc)} | {cell(bu)} |")
    for k, o in obs.items():
        if o["events_outside_pushes"]:
            lines.append(f"\n{k}: {o['events_outside_pushes']} alarm event(s) outside the pushes.")
    return lines + [""]
