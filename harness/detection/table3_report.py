"""Table 3's outputs: forces.csv, free_runs.csv, table3.md (the paper's layout next to ours and the
paper's four claims checked with numbers), force_vs_speed.png and summary.json."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from .collision_force import (BODY_REGIONS, CLEAN_CHECK_BELOW, FORCE_COLUMNS, KINDS, SWEEP_PARAMS,
                              SWEEP_TRUTH, SweepResult, mean_table, write_free)

# The paper's Table 3 (average of 10 measurements, N): (direction, TCP speed) -> compensated at 7,
# 20, 35 N.m and uncompensated at its "set separately" threshold of 16 N.m
PAPER_TABLE3 = {
    ("vertical+", 100): (14.92, 16.87, 23.17, 19.28),
    ("vertical+", 250): (21.25, 22.13, 27.43, 25.37),
    ("vertical+", 350): (31.74, 35.47, 40.58, 33.53),
    ("vertical+", 450): (40.43, 40.58, 52.60, 46.73),
    ("vertical+", 550): (49.36, 56.87, 59.77, 51.64),
    ("vertical-", 350): (34.13, 39.62, 47.67, 49.75),
    ("lateral+", 350): (36.77, 37.68, 49.18, 58.37),
    ("lateral-", 350): (34.91, 37.73, 48.75, 38.16),
}
PAPER_CLEAN = 16.0
PAPER_THRESHOLDS = (7.0, 20.0, 35.0)
PAIRS = (("vertical+", "vertical-"), ("lateral+", "lateral-"))


class Cells:
    """Mean peak force and counts per (direction, speed) and column (compensation, kind, threshold)."""

    def __init__(self, rows: list[dict]):
        self.tab = mean_table(rows)
        self.dirs = sorted({r["direction"] for r in rows})
        self.speeds = sorted({r["speed_mm_s"] for r in rows})
        self.fixed = sorted({r["threshold"] for r in rows if r["threshold_kind"] == "fixed"})
        cl = sorted({r["threshold"] for r in rows if r["threshold_kind"] == "clean"})
        self.clean = cl[0] if cl else None

    def get(self, d, s, comp: bool, kind: str = "fixed", th: float | None = None) -> dict | None:
        cells = self.tab.get((d, s), {})
        if kind == "clean":
            cell = next((v for (c, k, _), v in cells.items() if c == comp and k == "clean"), None)
        else:
            cell = cells.get((comp, "fixed", th))
        if not cell:
            return None
        f = [x["peak_force_N"] for x in cell]
        return {"mean": float(np.mean(f)), "n": len(cell), "detected": sum(x["detected"] for x in cell),
                "false_alarms": sum(x["false_alarm_before_contact"] for x in cell),
                "delay": (float(np.mean([x["detection_delay"] for x in cell if x["detected"]]))
                          if any(x["detected"] for x in cell) else None)}

    def mean(self, *a, **k) -> float | None:
        c = self.get(*a, **k)
        return None if c is None else c["mean"]

    def valid(self, *a, **k) -> bool:
        """Every run of the cell touched and was detected (no false alarm, no miss)."""
        c = self.get(*a, **k)
        return c is not None and c["false_alarms"] == 0 and c["detected"] == c["n"]

    def columns(self):
        """(label, comp, kind, threshold) of every column the rows have."""
        cols = [(f"comp {th:g} N·m", True, "fixed", th) for th in self.fixed]
        cols += [(f"no comp {th:g} N·m", False, "fixed", th) for th in self.fixed]
        if self.clean is not None:
            cols.append((f"no comp clean {self.clean:g} N·m", False, "clean", None))
        return cols


def fmt_cell(c: dict | None) -> str:
    if c is None:
        return ""
    s = f"{c['mean']:.1f}"
    if c["detected"] < c["n"] - c["false_alarms"]:
        s += f" ({c['detected']}/{c['n']} det.)"
    if c["false_alarms"]:
        s += f" [{c['false_alarms']} FA]"
    return s


def _rel(a: float, b: float) -> float:
    return abs(a - b) / (0.5 * (a + b))


# -- where the threshold is crossed: the static force that trips the observer -----------------------
def contact_torque_per_newton(direction: str, speed: int, model) -> np.ndarray:
    """J_v(q_c)^T n per N of contact force at the planned contact pose (n = the obstacle's normal,
    pushing back against the motion): the external torque per joint a 1 N contact puts into r."""
    from .collision_force import T_CONTACT, T_RAMP, T_START, Run, plan
    pp = plan(Run(speed, 7.0, True, direction, 0), model)
    q_c = np.array(pp["q_start"]) + np.array(pp["joint_velocity"]) * T_RAMP * (0.5 + (T_CONTACT - T_START) / T_RAMP - 1.0)
    J = model.dynamics.frame_jacobian(q_c, "tool0")[:3]
    return J.T @ np.array(pp["obstacle_normal"])


def trip_force(r_c: np.ndarray, g: np.ndarray, th: float) -> tuple[float, int, bool]:
    """(force [N], joint, aligned): the smallest contact force that takes some |r_j| above ``th``
    quasi-statically, starting from the residual r_c at contact; ``aligned``: on that joint the
    contact torque has the sign r_c already has (the head start). <= 0: above before contact."""
    r_c, g = np.asarray(r_c, float), np.asarray(g, float)
    ok = np.abs(g) > 1e-9
    same = np.sign(g) == np.sign(r_c)
    need = np.where(same, th - np.abs(r_c), th + np.abs(r_c)) / np.where(ok, np.abs(g), np.inf)
    need = np.where(ok, need, np.inf)
    j = int(np.argmin(need))
    return float(need[j]), j, bool(same[j])


def trip_table(res: SweepResult, C: "Cells") -> dict:
    """Per (direction, speed): mean trip force compensated at 7 N.m and uncompensated at its clean
    threshold (from the collision-free runs' residual at the planned contact time), with the joint
    that trips and whether the friction residual there has the contact torque's sign."""
    from cobot_observer_core import load_model

    from .collision_force import SWEEP_URDF
    if "r_at_contact" not in res.free[0]["compensated"]:
        return {}
    model = load_model(SWEEP_URDF, SWEEP_PARAMS)
    out = {}
    ths = {"compensated": 7.0, "uncompensated": res.clean["uncompensated"]["threshold"]}
    for d in C.dirs:
        for s in C.speeds:
            g = contact_torque_per_newton(d, s, model)
            cell = {}
            for k in KINDS:
                fr = [f for f in res.free if f["direction"] == d and f["speed_mm_s"] == s]
                if not fr:
                    continue
                trips = [trip_force(f[k]["r_at_contact"], g, ths[k]) for f in fr]
                js = [t[1] for t in trips]
                j = max(set(js), key=js.count)
                cell[k] = {"threshold": ths[k], "trip_force": float(np.mean([t[0] for t in trips])),
                           "joint": res.joints[j], "aligned": bool(np.mean([t[2] for t in trips]) >= 0.5),
                           "r_at_contact": float(np.mean([f[k]["r_at_contact"][j] for f in fr])),
                           "torque_per_N": float(g[j])}
            out[f"{d}|{s}"] = cell
    return out


# -- the paper's four claims -----------------------------------------------------------------------
def claim_growth(C: Cells) -> dict:
    """(1) the force grows with TCP speed and with the threshold (on cells that detect every run and
    raise no false alarm)."""
    speed_series, speed_up, speed_bad = 0, 0, []
    for d in C.dirs:
        for label, comp, kind, th in C.columns():
            sp = [s for s in C.speeds if C.valid(d, s, comp, kind, th)]
            if len(sp) < 2:
                continue
            ys = [C.mean(d, s, comp, kind, th) for s in sp]
            speed_series += 1
            if np.all(np.diff(ys) > 0):
                speed_up += 1
            else:
                speed_bad.append(f"{d} {label}: " + ", ".join(f"{s}: {y:.1f}" for s, y in zip(sp, ys)))
    th_series, th_up, th_bad = 0, 0, []
    for d in C.dirs:
        for s in C.speeds:
            for comp in (True, False):
                cols = [(th, kind) for label, c, kind, th in C.columns() if c == comp]
                pts = sorted(((C.clean if kind == "clean" else th), C.mean(d, s, comp, kind, th))
                             for th, kind in cols if C.valid(d, s, comp, kind, th))
                if len(pts) < 2:
                    continue
                th_series += 1
                if np.all(np.diff([p[1] for p in pts]) >= 0):
                    th_up += 1
                else:
                    th_bad.append(f"{d} {s} mm/s {'comp' if comp else 'no comp'}: "
                                  + ", ".join(f"{t:g} N·m: {y:.1f}" for t, y in pts))
    holds = speed_series > 0 and speed_up == speed_series and th_up == th_series
    return {"claim": 1, "holds": bool(holds), "speed_series": speed_series, "speed_increasing": speed_up,
            "speed_exceptions": speed_bad, "threshold_series": th_series, "threshold_non_decreasing": th_up,
            "threshold_exceptions": th_bad}


def claim_comp_vs_clean(C: Cells) -> dict:
    """(2) compensated at 7 N.m gives lower forces than uncompensated at its clean threshold."""
    if C.clean is None or 7.0 not in C.fixed:
        return {"claim": 2, "holds": None, "cells": 0}
    cells = []
    for d in C.dirs:
        for s in C.speeds:
            a, b = C.get(d, s, True, "fixed", 7.0), C.get(d, s, False, "clean")
            if a and b:
                cells.append({"direction": d, "speed_mm_s": s, "comp7": a["mean"], "clean": b["mean"],
                              "ratio": a["mean"] / b["mean"] if b["mean"] > 0 else None,
                              "comp7_false_alarms": a["false_alarms"], "comp7_delay": a["delay"],
                              "clean_delay": b["delay"]})
    lower = [c for c in cells if c["comp7"] < c["clean"]]
    ratios = [c["ratio"] for c in cells if c["ratio"]]
    paper = [c for c in cells if (c["direction"], c["speed_mm_s"]) in PAPER_TABLE3]
    return {"claim": 2, "holds": bool(cells) and len(lower) == len(cells), "cells": len(cells),
            "lower": len(lower), "mean_ratio": float(np.mean(ratios)) if ratios else None,
            "min_ratio": float(np.min(ratios)) if ratios else None,
            "max_ratio": float(np.max(ratios)) if ratios else None,
            "paper_cells": paper, "paper_cells_lower": sum(c["comp7"] < c["clean"] for c in paper),
            "all_cells": cells}


def claim_direction(C: Cells) -> dict:
    """(3) with compensation the force barely depends on the direction of motion (relative difference
    between the two senses of a direction, |F+ - F-| / mean, at most 10 % on average), without it
    it does (at least twice as large)."""
    out = {"claim": 3}
    for name, comp, kind, th in (("compensated_7", True, "fixed", 7.0), ("uncompensated_clean", False, "clean", None),
                                 ("uncompensated_7", False, "fixed", 7.0), ("compensated_20", True, "fixed", 20.0),
                                 ("uncompensated_20", False, "fixed", 20.0)):
        per = {}
        for p, m in PAIRS:
            for s in C.speeds:
                a, b = C.get(p, s, comp, kind, th), C.get(m, s, comp, kind, th)
                if a and b and a["false_alarms"] == 0 and b["false_alarms"] == 0:
                    per[f"{p.rstrip('+')}|{s}"] = {"plus": a["mean"], "minus": b["mean"],
                                                   "relative_difference": _rel(a["mean"], b["mean"])}
        out[name] = {"pairs": per, "mean_relative_difference":
                     float(np.mean([v["relative_difference"] for v in per.values()])) if per else None}
    c, u = out["compensated_7"]["mean_relative_difference"], out["uncompensated_clean"]["mean_relative_difference"]
    out["holds"] = None if c is None or u is None else bool(c <= 0.10 and u >= 2 * c)
    out["paper"] = {"compensated_7": {"vertical|350": _rel(31.74, 34.13), "lateral|350": _rel(36.77, 34.91)},
                    "uncompensated_16": {"vertical|350": _rel(33.53, 49.75), "lateral|350": _rel(58.37, 38.16)}}
    return out


def claim_iso(C: Cells, region: str) -> dict:
    """(4) every mean stays below the ISO/TS 15066 limit of the body region (quasi-static; transient 2x)."""
    lim = BODY_REGIONS[region]["force_quasi_static_N"]
    per_col = {}
    for label, comp, kind, th in C.columns():
        ms = [(d, s, C.mean(d, s, comp, kind, th)) for d in C.dirs for s in C.speeds
              if C.get(d, s, comp, kind, th) is not None]
        if ms:
            worst = max(ms, key=lambda x: x[2])
            per_col[label] = {"max_mean": worst[2], "at": f"{worst[0]} {worst[1]} mm/s",
                              "above_quasi_static": sum(m[2] >= lim for m in ms),
                              "above_transient": sum(m[2] >= 2 * lim for m in ms), "cells": len(ms)}
    paper_cols = [k for k in per_col if k.startswith("comp ") or "clean" in k]
    paper_rows = {}
    for (d, s) in PAPER_TABLE3:
        vals = [C.mean(d, s, comp, kind, th) for _, comp, kind, th in C.columns()
                if (comp or kind == "clean")]
        vals = [v for v in vals if v is not None]
        if vals:
            paper_rows[f"{d}|{s}"] = max(vals)
    holds = all(per_col[k]["above_quasi_static"] == 0 for k in paper_cols) if paper_cols else None
    return {"claim": 4, "holds": holds, "limit_quasi_static_N": lim, "limit_transient_N": 2 * lim,
            "columns": per_col, "paper_columns": paper_cols,
            "paper_rows_max": max(paper_rows.values()) if paper_rows else None,
            "paper_rows_above_quasi_static": sum(v >= lim for v in paper_rows.values())}


def claims(C: Cells, region: str) -> list[dict]:
    return [claim_growth(C), claim_comp_vs_clean(C), claim_direction(C), claim_iso(C, region)]


def _yes(h) -> str:
    return {True: "**holds**", False: "**does not hold**", None: "not testable here"}[h]


def claim_lines(cl: list[dict], C: Cells, clean: dict) -> list[str]:
    """The four claims in words, with their numbers and, where one fails, the physics."""
    c1, c2, c3, c4 = cl
    out = []
    t = (f"**(1) Force grows with TCP speed and with the threshold** — {_yes(c1['holds'])}: the mean peak "
         f"force rises with speed in {c1['speed_increasing']} of {c1['speed_series']} (direction, threshold) "
         f"series and does not fall with the threshold in {c1['threshold_non_decreasing']} of "
         f"{c1['threshold_series']} (direction, speed, observer) series (cells where every run touched and was "
         "detected).")
    if c1["speed_exceptions"] or c1["threshold_exceptions"]:
        t += " Exceptions: " + "; ".join((c1["speed_exceptions"] + c1["threshold_exceptions"])[:6]) + "."
    out.append(t)
    pr = [v[0] / v[3] for v in PAPER_TABLE3.values()]
    pr_lower = sum(x < 1 for x in pr)
    if c2["holds"] is not None:
        pc = ", ".join(f"{c['direction']} {c['speed_mm_s']}: {c['comp7']:.1f} vs {c['clean']:.1f} N"
                       for c in c2["paper_cells"])
        t = (f"**(2) Compensated at 7 N·m gives lower forces than uncompensated at its clean threshold "
             f"({clean['uncompensated']['threshold']:g} N·m)** — {_yes(c2['holds'])}: lower in {c2['lower']} of "
             f"{c2['cells']} cells, force ratio compensated/uncompensated {c2['mean_ratio']:.2f} on average "
             f"({c2['min_ratio']:.2f}–{c2['max_ratio']:.2f}); in the paper's cells {c2['paper_cells_lower']} of "
             f"{len(c2['paper_cells'])} ({pc}). Paper: lower in {pr_lower} of {len(PAPER_TABLE3)} rows, "
             f"ratio {min(pr):.2f}–{max(pr):.2f}.")
        out.append(t)
    a, b = c3["compensated_7"]["mean_relative_difference"], c3["uncompensated_clean"]["mean_relative_difference"]
    if a is not None and b is not None:
        def pr(name, key):
            v = c3[name]["pairs"].get(key)
            return f"{v['plus']:.1f}/{v['minus']:.1f} N" if v else "–"
        out.append(
            f"**(3) With compensation the force barely depends on the direction of motion, without it it does** — "
            f"{_yes(c3['holds'])} (criterion: |F₊ − F₋|/mean ≤ 10 % with compensation and at least twice that "
            f"without): mean relative difference between the two senses {100 * a:.1f} % compensated at 7 N·m vs "
            f"{100 * b:.1f} % uncompensated at its clean threshold (at 7 N·m uncompensated "
            + (f"{100 * c3['uncompensated_7']['mean_relative_difference']:.1f} %"
               if c3['uncompensated_7']['mean_relative_difference'] is not None else "–")
            + f"); at 350 mm/s vertical {pr('compensated_7', 'vertical|350')} vs {pr('uncompensated_clean', 'vertical|350')}, "
            f"lateral {pr('compensated_7', 'lateral|350')} vs {pr('uncompensated_clean', 'lateral|350')}. "
            f"Paper at 350 mm/s: vertical {100 * c3['paper']['compensated_7']['vertical|350']:.1f} % vs "
            f"{100 * c3['paper']['uncompensated_16']['vertical|350']:.1f} %, lateral "
            f"{100 * c3['paper']['compensated_7']['lateral|350']:.1f} % vs "
            f"{100 * c3['paper']['uncompensated_16']['lateral|350']:.1f} %.")
    cols = "; ".join(f"{k}: max {v['max_mean']:.1f} N ({v['at']}), {v['above_quasi_static']} of {v['cells']} "
                     f"cells ≥ {c4['limit_quasi_static_N']:g} N" for k, v in c4["columns"].items())
    out.append(f"**(4) Every mean stays below the ISO/TS 15066 limit of the body region** "
               f"({c4['limit_quasi_static_N']:g} N quasi-static, {c4['limit_transient_N']:g} N transient, hand) — "
               f"{_yes(c4['holds'])} for the paper's columns (compensated 7/20/35 N·m, uncompensated clean) over the "
               f"whole grid; in the paper's eight rows the largest mean is {c4['paper_rows_max']:.1f} N. Per column: "
               f"{cols}.")
    return out


def physics_notes(cl: list[dict], C: Cells, res: SweepResult, trips: dict, region: str) -> list[str]:
    """Why each claim holds or not, from the measured quantities (not from tuning)."""
    import math
    c1, c2, c3, c4 = cl
    reg = BODY_REGIONS[region]
    out = []
    cu, cc = res.clean["uncompensated"], res.clean["compensated"]
    from cobot_observer_core import load_model

    from .collision_force import SWEEP_URDF, Run, plan
    model = load_model(SWEEP_URDF, SWEEP_PARAMS)

    def jv(c):
        r = c["run"]
        v = plan(Run(r["speed_mm_s"], 7.0, True, r["direction"], 0), model)["joint_velocity"]
        return v[res.joints.index(c["joint"])]
    out.append(
        f"Clean thresholds: without compensation {cu['threshold']:g} N·m, set by {cu['joint']}'s friction at "
        f"{jv(cu):+.2f} rad/s ({cu['run']['direction']} {cu['run']['speed_mm_s']} mm/s; the paper's \"set separately\" "
        f"value is {PAPER_CLEAN:g} N·m); with compensation {cc['threshold']:g} N·m, set by {cc['joint']} "
        f"({cc['run']['direction']} {cc['run']['speed_mm_s']} mm/s, commanded at {jv(cc):+.3f} rad/s, at "
        f"{cc['time']:.3f} s): a joint that hardly moves sticks in the LuGre truth and holds coupling torque "
        "that the model, which claims no friction at rest, does not predict; the widening at rest starts only "
        "after the 0.5 s dwell. Both observers' residuals carry the same measurement noise (0.1 N·m).")
    if trips:
        tc = [v["compensated"]["trip_force"] for v in trips.values() if "compensated" in v]
        tu = [v["uncompensated"]["trip_force"] for v in trips.values() if "uncompensated" in v]
        al = [v["uncompensated"]["aligned"] for v in trips.values() if "uncompensated" in v]
        hs = [abs(v["uncompensated"]["r_at_contact"]) for v in trips.values() if "uncompensated" in v]
        lower = sum(b < a for a, b in zip(tc, tu))
        out.append(
            f"Head start (claims 2, 3): in these head-on impacts the contact force opposes the motion, and on the "
            f"joint that trips so does friction; the uncompensated residual enters the contact already at "
            f"{min(hs):.1f}–{max(hs):.1f} N·m of friction with the contact torque's sign (in {sum(al)} of {len(al)} "
            f"motions). The static contact force that trips it at {cu['threshold']:g} N·m is "
            f"{min(tu):.1f}–{max(tu):.1f} N (mean {np.mean(tu):.1f}), against {min(tc):.1f}–{max(tc):.1f} N (mean "
            f"{np.mean(tc):.1f}) for the compensated observer at 7 N·m; the uncompensated one trips at the lower "
            f"force in {lower} of {len(tc)} motions: the "
            f"{cu['threshold'] - 7.0:.1f} N·m the clean threshold is higher is mostly already used up by friction "
            "at the moment of contact, and more so the faster the motion (friction grows with speed; the clean "
            "threshold is set by the fastest). "
            + ("The mechanism the paper names for its direction dependence, a contact torque *opposing* the "
               "friction torque, therefore does not occur on the tripping joint of any of these head-on impacts; "
               "it needs a contact that pushes a joint along its motion (e.g. struck from behind, or from the "
               "side while the joint turns towards the obstacle)." if all(al) else
               f"In {len(al) - sum(al)} motions the contact torque opposes the friction on the tripping joint "
               "(the paper's mechanism for its direction dependence)."))
    # transient peaks: equal forces at different detection times
    eq = []
    for d in C.dirs:
        for sp in C.speeds:
            a, b = C.get(d, sp, True, "fixed", 7.0), C.get(d, sp, False, "clean")
            if a and b and a["delay"] is not None and b["delay"] is not None and abs(a["mean"] - b["mean"]) <= 0.01 * a["mean"]:
                eq.append((d, sp, a, b))
    if eq:
        quarter = 0.5 * math.pi * math.sqrt(reg["mass_kg"] / (reg["stiffness_N_per_mm"] * 1000.0))
        out.append(
            f"Impact transient (claims 2, 3): in {len(eq)} of {len(c2.get('all_cells', []))} cells the compensated "
            "force at 7 N·m and the uncompensated one at its clean threshold are equal within 1 % although the "
            f"observers flag at different times (e.g. {eq[0][0]} {eq[0][1]} mm/s: {1000 * eq[0][2]['delay']:.0f} vs "
            f"{1000 * eq[0][3]['delay']:.0f} ms after contact, both {eq[0][2]['mean']:.1f} N). There the peak is the "
            f"impact of the hand's {reg['mass_kg']:g} kg on its {reg['stiffness_N_per_mm']:g} N/mm contact spring, "
            f"reached within a quarter period (π/2·√(m/k) ≤ {1000 * quarter:.1f} ms, m the reduced mass of hand and "
            "arm) after touching, long before any "
            "observer with K_r = 25 1/s and a 0.05 s prefilter can flag; no threshold below the one that sets the "
            "quasi-static push after the transient changes it. The paper's forces still rise with the threshold at "
            "550 mm/s (49.4 → 59.8 N), so its contact (a push-pull dynamometer) was softer or its peak later.")
    if c1["speed_exceptions"]:
        out.append(
            "Claim 1's exceptions are uncompensated series: the faster the motion, the more friction the residual "
            "carries into the contact (the head start above), which offsets the faster force rise, so the force "
            "can stay flat or drop with speed; with compensation every series rises.")
    if c3.get("holds") is False or c3.get("holds") is None:
        out.append(
            "Direction (claim 3): with compensation the two senses differ only by geometry and dynamics (the "
            "contact torque per newton and the arm's inertia at the two contact poses, and which joint trips), "
            "not by friction; without it the difference comes from this arm's friction asymmetry (§9 of "
            "models/cobot6r/README.md: Coulomb 6.8 vs 8.8 N·m on j2, 7.1 vs 6.3 N·m on j1), which changes the "
            "head start on the tripping joint (vertical 100 mm/s: j2 enters the contact at "
            + (f"{abs(trips['vertical+|100']['uncompensated']['r_at_contact']):.1f} vs "
               f"{abs(trips['vertical-|100']['uncompensated']['r_at_contact']):.1f} N·m, trip force "
               f"{trips['vertical+|100']['uncompensated']['trip_force']:.1f} vs "
               f"{trips['vertical-|100']['uncompensated']['trip_force']:.1f} N"
               if trips.get('vertical+|100') and trips.get('vertical-|100') else "–")
            + "). Both senses get a head start, so the uncompensated direction dependence stays moderate, and at "
            "high speed the transient sets both senses' force. The paper's 58 vs 38 N needs the opposing case.")
    if c4["holds"] is False:
        lever = {}
        for v in trips.values():
            if "compensated" in v:
                lever.setdefault(v["compensated"]["joint"], []).append(abs(v["compensated"]["torque_per_N"]))
        lv = ", ".join(f"{j}: {min(x):.2f}–{max(x):.2f} m" for j, x in sorted(lever.items()))
        bad = [k for k in c4["paper_columns"] if c4["columns"][k]["above_quasi_static"]]
        ok = [k for k in c4["paper_columns"] if not c4["columns"][k]["above_quasi_static"]]
        out.append(
            f"ISO/TS 15066 (claim 4): below {c4['limit_quasi_static_N']:g} N in every cell for {', '.join(ok) or 'no column'}; "
            f"above it at high speed for {', '.join(bad)}. A threshold T trips at a static force of T over the "
            f"tripping joint's lever |Jᵀn| ({lv}), i.e. {35.0 / max(max(x) for x in lever.values()):.0f}–"
            f"{35.0 / min(min(x) for x in lever.values()):.0f} N at 35 N·m before anything builds up during the "
            "observer's lag and the stop; the paper's 35 N·m column (≤ 59.8 N) implies longer levers on its arm "
            "or a softer contact. Every mean stays below the transient limit "
            f"({c4['limit_transient_N']:g} N) in the paper's columns: "
            + ("yes" if all(c4["columns"][k]["above_transient"] == 0 for k in c4["paper_columns"]) else "no") + ".")
    return out


# -- table3.md -------------------------------------------------------------------------------------
def paper_layout(C: Cells) -> list[str]:
    cl = f"{C.clean:g}" if C.clean is not None else "–"
    lines = ["| direction | TCP speed [mm/s] | comp 7 N·m: paper | ours | comp 20: paper | ours | "
             f"comp 35: paper | ours | no comp: paper (16 N·m) | ours (clean {cl} N·m) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for (d, s), pv in PAPER_TABLE3.items():
        ours = [fmt_cell(C.get(d, s, True, "fixed", th)) for th in PAPER_THRESHOLDS]
        ours.append(fmt_cell(C.get(d, s, False, "clean")))
        name = ("Vertical " if d.startswith("vertical") else "Lateral ") + ("(+)" if d.endswith("+") else "(−)")
        cells = []
        for p, o in zip(pv, ours):
            cells += [f"{p:.2f}", o or "–"]
        lines.append(f"| {name} | {s} | " + " | ".join(cells) + " |")
    return lines


def grid_table(C: Cells) -> list[str]:
    cols = C.columns()
    lines = ["| direction | TCP speed [mm/s] | " + " | ".join(c[0] for c in cols) + " |",
             "|---|---|" + "---|" * len(cols)]
    for d in C.dirs:
        for s in C.speeds:
            lines.append(f"| {d} | {s} | " + " | ".join(fmt_cell(C.get(d, s, c, k, th)) for _, c, k, th in cols) + " |")
    return lines


def clean_lines(clean: dict, joints: list[str], n_free: int) -> list[str]:
    lines = ["| observer | clean threshold [N·m] | " + " | ".join(joints) + " | set by | check |",
             "|---|---|" + "---|" * len(joints) + "---|---|"]
    for k in KINDS:
        c = clean[k]
        chk = c.get("check") or []
        if len(chk) == 2:
            at, below = chk
            ctext = (f"at {at['threshold']:g}: {'alarm' if at['alarm'] else 'no alarm'}; at {below['threshold']:g} "
                     f"({100 * (1 - CLEAN_CHECK_BELOW):.1f} % below): "
                     + (f"alarm at {below['first_alarm']:.3f} s" if below["alarm"] else "no alarm"))
        else:
            ctext = "not re-run"
        r = c["run"]
        lines.append(f"| {k} | {c['threshold']:.3f} | " + " | ".join(f"{c['per_joint'][j]:.2f}" for j in joints)
                     + f" | {c['joint']} at {c['time']:.3f} s, {r['direction']} {r['speed_mm_s']} mm/s, seed "
                     f"{r['repetition']} | {ctext} |")
    return lines


def write_outputs(stage: Path, res: SweepResult, region: str = "hand", ur10e: dict | None = None) -> dict:
    rows = res.rows
    with open(stage / "forces.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FORCE_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r[k] is None else r[k]) for k in FORCE_COLUMNS})
    write_free(stage / "free_runs.csv", res.free, res.joints)
    C = Cells(rows)
    cl = claims(C, region)
    words = claim_lines(cl, C, res.clean)
    reg = BODY_REGIONS[region]
    reps = max(r["repetition"] for r in rows) + 1
    md = [
        "# Table 3: mean peak contact force [N], the paper's experiment in co-simulation",
        "",
        "Regenerate: `cobot-observer collision-force --ur10e ../shared/data/ur10e --out docs/collision_force` "
        "(table and plot only, no simulation: `--from-csv docs/collision_force/forces.csv`).",
        "",
        f"Arm: cobot6r with friction of a real arm's size per direction (`{SWEEP_PARAMS.relative_to(SWEEP_PARAMS.parents[2])}`: "
        "the UR10e's identified Coulomb + viscous friction per direction, scaled by rated torque); the plant's "
        f"truth is LuGre stick-slip derived from it (`{SWEEP_TRUTH.relative_to(SWEEP_TRUTH.parents[2])}`: breakaway "
        "1.4× Coulomb, Stribeck velocity 0.05 rad/s, viscous 0.9×), which the observer does not model. Sources: "
        "`models/cobot6r/README.md` §9. Body region: "
        f"{region} (ISO/TS 15066: k = {reg['stiffness_N_per_mm']:g} N/mm, m_H = {reg['mass_kg']:g} kg, quasi-static "
        f"limit {reg['force_quasi_static_N']:g} N, transient 2×). Reaction: stop and hold. {len(rows)} impacts "
        f"({reps} noise seeds per cell) and {len(res.free)} collision-free runs. 'det.' = runs in which the contact "
        "was detected; 'FA' = false alarm before contact (the arm stopped before touching: force 0).",
        "",
        "## The paper's layout",
        "",
        "The paper's numbers in their own columns; ours next to them. The paper's uncompensated threshold was "
        "\"set separately\" (16 N·m); ours is the uncompensated observer's clean threshold, found by the tool (below).",
        "",
        *paper_layout(C),
        "",
        "## Clean thresholds (the paper's \"set separately\")",
        "",
        f"The smallest single threshold (all joints) with no false alarm over the {len(res.free)} collision-free runs of "
        "the same motions and noise seeds: the largest |r| − widening at rest over runs, joints and samples, rounded "
        f"up to 0.001 N·m (per joint below). Checked by re-running the run that sets it with the observer stopping "
        "the arm, at the threshold and 0.5 % below it.",
        "",
        *clean_lines(res.clean, res.joints, len(res.free)),
        "",
        "## The paper's claims",
        "",
        *[f"- {w}" for w in words],
        "",
    ]
    trips = trip_table(res, C)
    if trips:
        md += ["## Where the threshold is crossed", "",
               "The static contact force that trips each observer, from the collision-free residual at the planned "
               "contact time r(t_c) and the contact torque per newton Jᵀn at the contact pose (n: the obstacle's "
               "normal): min over joints of (threshold ∓ |r_j(t_c)|)/|Jᵀn|_j, − where the contact torque has the sign "
               "r_j already has (a head start), + where it opposes it. Means over the noise seeds; the real peak "
               "force adds what builds up during the observer's lag (1/K_r + prefilter ≈ 0.09 s) and the stop.", "",
               "| direction | TCP speed [mm/s] | comp 7 N·m: trip force [N] | joint | r_j(t_c) [N·m] | (Jᵀn)_j [N·m/N] "
               f"| no comp clean {res.clean['uncompensated']['threshold']:g} N·m: trip force [N] | joint | r_j(t_c) | (Jᵀn)_j | head start |",
               "|---|---|---|---|---|---|---|---|---|---|---|"]
        for key, cell in trips.items():
            d, sp = key.split("|")
            a, b = cell.get("compensated"), cell.get("uncompensated")
            if a and b:
                md.append(f"| {d} | {sp} | {a['trip_force']:.1f} | {a['joint']} | {a['r_at_contact']:+.2f} | "
                          f"{a['torque_per_N']:+.3f} | {b['trip_force']:.1f} | {b['joint']} | {b['r_at_contact']:+.2f} | "
                          f"{b['torque_per_N']:+.3f} | {'yes' if b['aligned'] else 'no'} |")
        md.append("")
    physics = physics_notes(cl, C, res, trips, region)
    md += ["## Why (physics)", "", *[f"- {p}" for p in physics], ""]
    md += ["## The whole grid", "", *grid_table(C), ""]
    if ur10e:
        from .ur10e_pushes import markdown as ur10e_md
        md += ur10e_md(ur10e)
    (stage / "table3.md").write_text("\n".join(md))
    plot_forces(stage / "force_vs_speed.png", C, region)
    mean_pf = {}
    for d in C.dirs:
        for s in C.speeds:
            for label, comp, kind, th in C.columns():
                m = C.mean(d, s, comp, kind, th)
                if m is not None:
                    mean_pf[f"{d}|{s}|{'comp' if comp else 'nocomp'}|{'clean' if kind == 'clean' else f'{th:g}'}"] = m
    summary = {"runs": len(rows), "free_runs": len(res.free), "region": region, "iso": reg,
               "arm": {"observer_params": str(SWEEP_PARAMS.relative_to(SWEEP_PARAMS.parents[2])),
                       "plant_truth": str(SWEEP_TRUTH.relative_to(SWEEP_TRUTH.parents[2]))},
               "clean_threshold": {k: res.clean[k]["threshold"] for k in KINDS},
               "clean_threshold_detail": res.clean,
               "claims": cl, "notes": words, "physics": physics, "mean_peak_force": mean_pf,
               "paper": {f"{d}|{s}": dict(zip(("comp|7", "comp|20", "comp|35", "nocomp|16"), v))
                         for (d, s), v in PAPER_TABLE3.items()}}
    if trips:
        summary["trip_force"] = trips
    if ur10e:
        summary["ur10e_pushes"] = ur10e
    (stage / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return summary


def plot_forces(path: Path, C: Cells, region: str) -> None:
    from ..plots import plt
    fig, axes = plt.subplots(1, len(C.dirs), figsize=(4 * len(C.dirs), 3.8), sharey=True, squeeze=False)
    lim = BODY_REGIONS[region]["force_quasi_static_N"]
    for ax, d in zip(axes[0], C.dirs):
        palette = {7.0: "C0", 20.0: "C1", 35.0: "C2"}
        for i, (label, comp, kind, th) in enumerate(C.columns()):
            cells = [C.get(d, s, comp, kind, th) for s in C.speeds]
            # a cell whose every run stopped on a false alarm before touching has no contact force to show
            ys = [np.nan if c is None or c["false_alarms"] == c["n"] else c["mean"] for c in cells]
            if all(np.isnan(ys)):
                label += " (false alarm in every run)"
            color = "k" if kind == "clean" else palette.get(th, f"C{3 + C.fixed.index(th)}")
            ax.plot(C.speeds, ys, "-" if comp else ("--" if kind == "fixed" else "-."), marker="o", ms=3,
                    color=color, lw=1.6 if kind == "clean" else 1.1, label=label)
        for j, (lab, col) in enumerate((("paper comp 7", "C0"), ("paper comp 20", "C1"), ("paper comp 35", "C2"),
                                        ("paper no comp 16", "k"))):
            pts = [(s, v[j]) for (dd, s), v in PAPER_TABLE3.items() if dd == d]
            if pts:
                ax.plot(*zip(*pts), "x" if j < 3 else "+", color=col, ms=7, ls="none", label=lab)
        ax.axhline(lim, color="grey", lw=1, ls=":", label=f"ISO/TS 15066 {region} {lim:g} N")
        ax.set_title(d)
        ax.set_xlabel("TCP speed [mm/s]")
    axes[0][0].set_ylabel("mean peak contact force [N]")
    axes[0][-1].legend(fontsize=5.5, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
