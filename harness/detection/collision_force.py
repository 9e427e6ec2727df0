"""The paper's collision-force experiment (Table 3) in co-simulation, with ISO/TS 15066 limits.

Each run: the cobot6r TCP accelerates (quintic ramp) to a set Cartesian speed
along a direction and runs into a compliant body region (contact spring k and
effective mass m_H of ISO/TS 15066, held in place by a soft posture spring).
The observer's ``collision`` stops the arm (reaction_mode 1: stop and hold,
like stop category 0); the peak contact force is recorded. Sweep: TCP speed x
threshold x friction compensation x direction x repetition (noise seed).
"""
from __future__ import annotations

import csv
import itertools
import json
import math
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cobot_observer_core import load_model

from ..build import build_fmu, model_files
from ..cosim.master import ObserverSpec, run_cosim
from ..cosim.scenarios import BUILD_CACHE

# ISO/TS 15066 Annex A: body-region stiffness [N/mm], effective mass [kg] (Table A.3) and
# maximum permissible quasi-static force [N] (Table A.2); transient contact allows 2x that force.
BODY_REGIONS = {
    "hand": {"stiffness_N_per_mm": 75.0, "mass_kg": 0.6, "force_quasi_static_N": 140.0},
    "lower_arm": {"stiffness_N_per_mm": 40.0, "mass_kg": 2.0, "force_quasi_static_N": 160.0},
    "chest": {"stiffness_N_per_mm": 25.0, "mass_kg": 40.0, "force_quasi_static_N": 140.0},
}
DIRECTIONS = {"vertical+": (0.0, 0.0, 1.0), "vertical-": (0.0, 0.0, -1.0),
              "lateral+": (0.0, 1.0, 0.0), "lateral-": (0.0, -1.0, 0.0)}
SPEEDS = (100, 250, 350, 450, 550)          # mm/s, the paper's Table 3
THRESHOLDS = (7.0, 20.0, 35.0)              # N.m
Q0 = (0.5, -0.2, 0.8, -0.3, 0.6, 0.2)       # rad: TCP well inside the workspace, sigma_min(J_v) = 0.26
T_START, T_RAMP, T_CONTACT, T_AFTER = 0.05, 0.10, 0.30, 0.60


@dataclass(frozen=True)
class Run:
    speed_mm_s: int
    threshold: float
    compensation: bool
    direction: str
    repetition: int
    region: str = "hand"


def plan(run: Run, model) -> dict:
    """ArmPlant parameters for one run: joint velocity for the TCP speed, obstacle ahead of the TCP."""
    dyn = model.dynamics
    q0 = np.array(Q0)
    d = np.array(DIRECTIONS[run.direction])
    J = dyn.frame_jacobian(q0, "tool0")[:3]
    qd = np.linalg.pinv(J) @ (run.speed_mm_s / 1000.0 * d)
    # position of the TCP at the planned contact time (exact: the joint path is analytic)
    tt = (T_CONTACT - T_START) / T_RAMP
    q_c = q0 + qd * T_RAMP * (0.5 + tt - 1.0)
    p_c = dyn.frame_position(q_c, "tool0")
    reg = BODY_REGIONS[run.region]
    k = reg["stiffness_N_per_mm"] * 1000.0
    m_h = reg["mass_kg"]
    hold_k = 2000.0                                  # posture: the person does not fly away
    return {
        "trajectory": 4, "q_start": list(q0), "joint_velocity": list(qd), "t_start": T_START,
        "duration": T_RAMP, "obstacle_link": "tool0", "obstacle_point": [0.0, 0.0, 0.0],
        "obstacle_plane_point": list(p_c), "obstacle_normal": list(-d), "obstacle_stiffness": k,
        "obstacle_damping": 2 * 0.1 * math.sqrt(k * m_h), "obstacle_mass": m_h,
        "obstacle_hold_stiffness": hold_k, "obstacle_hold_damping": 2 * 0.7 * math.sqrt(hold_k * m_h),
        "reaction_mode": 1, "brake_time": 0.0, "noise_q": 1e-5, "noise_qd": 1e-3, "noise_tau": 0.1,
        "seed": 1000 + run.repetition,
    }


def simulate(run: Run, plant_fmu: str, observer_fmu: str, urdf: str, params: str,
             step: float = 0.001) -> dict:
    """One co-simulated impact; returns the forces.csv row (plus diagnostics)."""
    model = load_model(urdf, params)
    pp = plan(run, model)
    obs = ObserverSpec("observer", Path(observer_fmu),
                       {"threshold": run.threshold, "contact_threshold": 0.5 * run.threshold,
                        "friction_compensation": run.compensation})
    res = run_cosim(Path(plant_fmu), pp, [obs], step, T_CONTACT + T_AFTER, connect_stop=True)
    t = res.time
    F = res.plant["contact_force"]
    col = res.observers["observer"]["collision"]
    touching = F > 1e-6
    onset = float(t[np.argmax(touching)]) if touching.any() else None
    flagged = np.flatnonzero(col)
    first_flag = float(t[flagged[0]]) if flagged.size else None
    false_alarm = first_flag is not None and (onset is None or first_flag < onset)
    detected = first_flag is not None and onset is not None and first_flag >= onset
    return {**asdict(run), "peak_force_N": float(F.max()), "detected": bool(detected),
            "detection_delay": (first_flag - onset) if detected else None,
            "false_alarm_before_contact": bool(false_alarm),
            "contact_onset": onset, "tcp_speed_at_onset": (float(res.plant["tcp_speed"][np.argmax(touching)])
                                                          if touching.any() else None)}


def sweep_runs(quick: bool, reps: int | None = None) -> list[Run]:
    if quick:
        speeds, ths, dirs, n = (100, 350), (7.0, 35.0), ("vertical+", "lateral-"), reps or 1
    else:
        speeds, ths, dirs, n = SPEEDS, THRESHOLDS, tuple(DIRECTIONS), reps or 10
    return [Run(s, th, c, d, r) for s, th, c, d, r in
            itertools.product(speeds, ths, (True, False), dirs, range(n))]


FORCE_COLUMNS = ["speed_mm_s", "threshold", "compensation", "direction", "repetition", "peak_force_N",
                 "detected", "detection_delay", "false_alarm_before_contact", "region"]


def run_sweep(quick: bool, workers: int = 2, reps: int | None = None, progress=True) -> list[dict]:
    urdf, params = model_files("cobot6r")
    plant = build_fmu("plant", urdf, params, BUILD_CACHE, "cobot6r", reuse=True)
    observer = build_fmu("observer", urdf, params, BUILD_CACHE, "cobot6r", reuse=True)
    runs = sweep_runs(quick, reps)
    rows: list[dict] = []
    from ..progress import bar
    pb = bar(total=len(runs), desc="collision-force", unit="run") if progress else None
    args = (str(plant), str(observer), str(urdf), str(params))
    if workers <= 1:
        for r in runs:
            rows.append(simulate(r, *args))
            if pb:
                pb.update(1)
    else:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            futs = [ex.submit(simulate, r, *args) for r in runs]
            for f in as_completed(futs):
                rows.append(f.result())
                if pb:
                    pb.update(1)
    if pb:
        pb.close()
    rows.sort(key=lambda x: (x["direction"], x["speed_mm_s"], not x["compensation"], x["threshold"],
                             x["repetition"]))
    return rows


def mean_table(rows: list[dict]) -> dict:
    """(direction, speed) -> {(compensation, threshold): mean peak force, n, detected share}."""
    out: dict = {}
    for r in rows:
        key = (r["direction"], r["speed_mm_s"])
        cell = out.setdefault(key, {}).setdefault((r["compensation"], r["threshold"]), [])
        cell.append(r)
    return out


def trend_notes(rows: list[dict]) -> list[str]:
    """Compare with the paper's trend (force grows with speed and threshold; compensation lowers
    it and evens it out across directions) using the measured means."""
    tab = mean_table(rows)
    notes = []

    def mean(d, s, c, th):
        cell = tab.get((d, s), {}).get((c, th), [])
        return float(np.mean([x["peak_force_N"] for x in cell])) if cell else None

    speeds = sorted({r["speed_mm_s"] for r in rows})
    ths = sorted({r["threshold"] for r in rows})
    dirs = sorted({r["direction"] for r in rows})
    mono_speed = all(np.all(np.diff([mean(d, s, True, th) for s in speeds]) > 0)
                     for d in dirs for th in ths if None not in [mean(d, s, True, th) for s in speeds])
    notes.append(f"with compensation, mean peak force {'grows' if mono_speed else 'does NOT always grow'} "
                 "with TCP speed in every direction and threshold (paper: grows)")
    mono_th = all(np.all(np.diff([mean(d, s, True, th) for th in ths]) >= 0)
                  for d in dirs for s in speeds if None not in [mean(d, s, True, th) for th in ths])
    notes.append(f"with compensation, mean peak force {'grows' if mono_th else 'does NOT always grow'} "
                 "with the threshold (paper: grows)")
    lower = [(mean(d, s, True, th), mean(d, s, False, th)) for d in dirs for s in speeds for th in ths]
    lower = [(a, b) for a, b in lower if a is not None and b is not None]
    share = np.mean([a <= b for a, b in lower]) if lower else float("nan")
    notes.append(f"compensation gives a lower or equal mean peak force in {100 * share:.0f}% of the "
                 f"{len(lower)} (direction, speed, threshold) cells (paper: lower)")
    for c in (True, False):
        spread = []
        for s in speeds:
            for th in ths:
                vals = [mean(d, s, c, th) for d in dirs]
                vals = [v for v in vals if v is not None]
                if len(vals) > 1:
                    spread.append(np.std(vals) / max(np.mean(vals), 1e-9))
        if spread:
            notes.append(f"{'with' if c else 'without'} compensation, the spread across directions "
                         f"(std/mean over directions, averaged) is {100 * np.mean(spread):.1f}%")
    if lower and share < 0.5:
        notes.append(
            "where this differs from the paper: in these head-on impacts the contact pushes against the "
            "motion, and so does friction; the uncompensated residual (r ~ -tau_f) therefore starts with a "
            "head start of the same sign as the contact torque and crosses a given threshold earlier. "
            "Compensation removes that head start, so at the SAME threshold it is not faster. Its benefit is "
            "that the threshold can be low without false alarms in any motion (simulation 2, "
            "docs/paper_sim2_variants.md) and that detection does not depend on whether the contact "
            "torque happens to add to or oppose the friction torque")
    fa = [r for r in rows if r["false_alarm_before_contact"]]
    if fa:
        by = sorted({(r["compensation"], r["threshold"]) for r in fa})
        notes.append("false alarms before contact (run stopped before touching): "
                     + ", ".join(f"{'comp' if c else 'no comp'} {th:g} N.m: "
                                 f"{sum(1 for r in fa if (r['compensation'], r['threshold']) == (c, th))}"
                                 for c, th in by))
    return notes


def read_forces(path: Path) -> list[dict]:
    """Rows of a forces.csv written by :func:`write_outputs` (to rebuild table and plot)."""
    import io

    from cobot_observer_core import ModelError
    from cobot_observer_core.params import read_text_file
    text = read_text_file(path, "forces table")
    if not text.strip():
        raise ModelError(f"forces table {path}: file is empty")
    reader = csv.DictReader(io.StringIO(text))
    missing = [c for c in FORCE_COLUMNS if c not in (reader.fieldnames or [])]
    if missing:
        raise ModelError(f"forces table {path}: missing columns {missing}")
    rows = []
    for lineno, r in enumerate(reader, start=2):
        try:
            rows.append(_force_row(r))
        except (TypeError, ValueError, KeyError):
            raise ModelError(f"forces table {path}: line {lineno} is malformed") from None
        if not np.isfinite(rows[-1]["peak_force_N"]):
            raise ModelError(f"forces table {path}: line {lineno}: peak_force_N is NaN or Inf")
    if not rows:
        raise ModelError(f"forces table {path}: no data rows")
    return rows


def _force_row(r: dict) -> dict:
    """One forces.csv row back into typed values (raises on a malformed row)."""
    return {"speed_mm_s": int(r["speed_mm_s"]), "threshold": float(r["threshold"]),
            "compensation": r["compensation"] == "True", "direction": r["direction"],
            "repetition": int(r["repetition"]), "peak_force_N": float(r["peak_force_N"]),
            "detected": r["detected"] == "True",
            "detection_delay": float(r["detection_delay"]) if r["detection_delay"] else None,
            "false_alarm_before_contact": r["false_alarm_before_contact"] == "True",
            "region": r["region"]}


def write_outputs(stage: Path, rows: list[dict], region: str = "hand") -> dict:
    with open(stage / "forces.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FORCE_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r[k] is None else r[k]) for k in FORCE_COLUMNS})
    tab = mean_table(rows)
    cols = sorted({k for cells in tab.values() for k in cells}, key=lambda x: (not x[0], x[1]))
    lines = ["| direction | TCP speed [mm/s] | " + " | ".join(
        f"{'comp' if c else 'no comp'} {th:g} N·m" for c, th in cols) + " |",
        "|---|---|" + "---|" * len(cols)]
    for (d, s) in sorted(tab, key=lambda k: (k[0], k[1])):
        cells = []
        for key in cols:
            cell = tab[(d, s)].get(key, [])
            if not cell:
                cells.append("")
                continue
            m = np.mean([x["peak_force_N"] for x in cell])
            det = sum(x["detected"] for x in cell)
            fa = sum(x["false_alarm_before_contact"] for x in cell)
            cells.append(f"{m:.1f}" + (f" ({det}/{len(cell)} det.)" if det < len(cell) else "")
                         + (f" [{fa} FA]" if fa else ""))
        lines.append(f"| {d} | {s} | " + " | ".join(cells) + " |")
    notes = trend_notes(rows)
    reg = BODY_REGIONS[region]
    (stage / "table3.md").write_text(
        "# Mean peak contact force [N] (like the paper's Table 3)\n\n"
        f"Body region: {region} (ISO/TS 15066: k = {reg['stiffness_N_per_mm']} N/mm, m_H = {reg['mass_kg']} kg, "
        f"quasi-static limit {reg['force_quasi_static_N']} N, transient 2x). Reaction: stop and hold. "
        "'det.' = runs in which the contact was detected; 'FA' = false alarm before contact.\n\n"
        + "\n".join(lines) + "\n\n## Trend against the paper\n\n" + "\n".join(f"- {n}" for n in notes) + "\n")
    plot_forces(stage / "force_vs_speed.png", rows, region)
    summary = {"runs": len(rows), "region": region, "iso": reg, "notes": notes,
               "mean_peak_force": {f"{d}|{s}|{'comp' if c else 'nocomp'}|{th:g}":
                                   float(np.mean([x["peak_force_N"] for x in cell]))
                                   for (d, s), cells in tab.items() for (c, th), cell in cells.items()}}
    (stage / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def plot_forces(path: Path, rows: list[dict], region: str) -> None:
    from ..plots import plt
    tab = mean_table(rows)
    dirs = sorted({r["direction"] for r in rows})
    ths = sorted({r["threshold"] for r in rows})
    fig, axes = plt.subplots(1, len(dirs), figsize=(4 * len(dirs), 3.6), sharey=True, squeeze=False)
    lim = BODY_REGIONS[region]["force_quasi_static_N"]
    for ax, d in zip(axes[0], dirs):
        speeds = sorted({s for (dd, s) in tab if dd == d})
        for i, th in enumerate(ths):
            for c, ls in ((True, "-"), (False, "--")):
                ys = [np.mean([x["peak_force_N"] for x in tab[(d, s)].get((c, th), [])] or [np.nan])
                      for s in speeds]
                ax.plot(speeds, ys, ls, marker="o", color=f"C{i}", lw=1.2,
                        label=f"{th:g} N·m {'comp' if c else 'no comp'}")
        ax.axhline(lim, color="k", lw=1, ls=":", label=f"ISO/TS 15066 {region} {lim:g} N (quasi-static)")
        ax.axhline(2 * lim, color="k", lw=1, ls="-.", label=f"transient {2 * lim:g} N")
        ax.set_title(d)
        ax.set_xlabel("TCP speed [mm/s]")
    axes[0][0].set_ylabel("mean peak contact force [N]")
    axes[0][-1].legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
