"""Detections scored against labelled touches (``cobot-observer score``).

A touch is a labelled interval [a, b] (the first and last labelled sample: runs of a nonzero label
column, or an events file). A flag (per joint, N x n booleans) is scored per touch and per event:

* a touch is **found** when some joint's flag *rises* (false -> true) at a sample in its window
  [a - early, b + late]; its **delay** is that first rise minus a (the label's start; negative when
  the flag rose before the glove sensed the touch). A touch during which a flag raised earlier is
  still up, without a new rise, is **covered**, not found: on an arm holding a pose a flag that never
  falls says nothing about the next touch;
* an **event** is a run of the any-joint flag; a **false event** is one that starts outside every
  window (a flag raised with no touch, whatever it overlaps later).

The same rules score a comparison column (e.g. the robot's own external-torque estimate,
``tau_ext_vendor[1..n]``): its flag is max_j |x_j| > c, at the lowest c free of false events over
all the recordings scored (:func:`lowest_clean_level`, exact: the largest sample value outside every
window whose run at that level reaches no window). That level is chosen with the labels in hand, an
advantage the observer, calibrated on touch-free data only, does not get.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import UserError

LATE = 0.3     # [s] a flag rising up to this long after a touch's last labelled sample still finds it
EARLY = 0.1    # [s] ... and up to this long before its first (the label may lag the contact)


def label_intervals(t: np.ndarray, label: np.ndarray) -> np.ndarray:
    """(k, 2) [first, last] labelled time of each run of ``label != 0``."""
    on = np.asarray(label) != 0
    d = np.diff(np.concatenate([[False], on, [False]]).astype(int))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1
    return np.column_stack([t[starts], t[ends]]) if len(starts) else np.zeros((0, 2))


def read_events_file(path: str | Path) -> dict[str, np.ndarray]:
    """An events file: JSON ``{"files": {name: {"intervals": [[start, end(, label)], ...]}}}`` or
    ``{name: [[start, end], ...]}``; returns {file name: (k, 2) intervals}."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"events file {path}: {e}") from None
    files = doc.get("files", doc) if isinstance(doc, dict) else None
    if not isinstance(files, dict) or not files:
        raise UserError(f"events file {path}: expected {{\"files\": {{name: {{\"intervals\": [[start, end], "
                        "...]}}}} or {{name: [[start, end], ...]}}")
    out = {}
    for name, v in files.items():
        iv = v.get("intervals") if isinstance(v, dict) else v
        try:
            a = np.array([x[:2] for x in iv], dtype=float).reshape(-1, 2)
        except (TypeError, ValueError, IndexError):
            raise UserError(f"events file {path}: {name}: intervals must be [[start, end], ...]") from None
        if not np.all(np.isfinite(a)) or np.any(a[:, 1] < a[:, 0]):
            raise UserError(f"events file {path}: {name}: every interval needs finite start <= end")
        out[str(name)] = a[np.argsort(a[:, 0])]
    return out


def windows_mask(t: np.ndarray, touches: np.ndarray, late: float, early: float = EARLY) -> np.ndarray:
    """(N,) samples inside some touch's window [a - early, b + late]."""
    m = np.zeros(len(t), bool)
    for a, b in touches:
        m |= (t >= a - early) & (t <= b + late)
    return m


def runs(x: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) sample of each run of True in a 1-d boolean array."""
    d = np.diff(np.concatenate([[False], np.asarray(x, bool), [False]]).astype(int))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1))


@dataclass
class Score:
    """One flag on one or more recordings against their touches."""

    touches: int = 0
    found: int = 0
    covered: int = 0
    delays: list[float] = field(default_factory=list)      # [s] per found touch
    events: int = 0
    false_events: list[dict] = field(default_factory=list)  # {"recording", "start", "end"}
    per_touch: list[dict] = field(default_factory=list)     # {"recording", "start", "end", "found", ...}

    @property
    def median_delay(self) -> float:
        return float(np.median(self.delays)) if self.delays else math.nan

    def add(self, other: "Score") -> "Score":
        return Score(self.touches + other.touches, self.found + other.found, self.covered + other.covered,
                     self.delays + other.delays, self.events + other.events,
                     self.false_events + other.false_events, self.per_touch + other.per_touch)

    def summary(self) -> dict:
        return {"touches": self.touches, "found": self.found, "covered": self.covered,
                "missed": self.touches - self.found - self.covered, "events": self.events,
                "false_events": len(self.false_events), "median_delay_s": _none(self.median_delay),
                "delays_s": self.delays}


def _none(x: float):
    return None if isinstance(x, float) and math.isnan(x) else x


def score_flags(t: np.ndarray, flags: np.ndarray, touches: np.ndarray, late: float = LATE,
                recording: str = "", early: float = EARLY) -> Score:
    """Score ``flags`` (N, n) or (N,) against ``touches`` (k, 2) (module docstring)."""
    f = np.asarray(flags, bool)
    f = f[:, None] if f.ndim == 1 else f
    rise = f & ~np.vstack([np.zeros((1, f.shape[1]), bool), f[:-1]])
    rise_t = t[np.flatnonzero(rise.any(axis=1))]
    anyf = f.any(axis=1)
    s = Score(touches=len(touches))
    for a, b in touches:
        inw = (rise_t >= a - early) & (rise_t <= b + late)
        up = bool(anyf[(t >= a) & (t <= b)].any())
        item = {"recording": recording, "start": float(a), "end": float(b), "found": bool(inw.any()),
                "covered": bool(up and not inw.any()), "delay_s": None}
        if inw.any():
            s.found += 1
            item["delay_s"] = float(rise_t[inw].min() - a)
            s.delays.append(item["delay_s"])
        elif up:
            s.covered += 1
        s.per_touch.append(item)
    ev = runs(anyf)
    s.events = len(ev)
    for i, j in ev:
        if not any(a - early <= t[i] <= b + late for a, b in touches):
            s.false_events.append({"recording": recording, "start": float(t[i]), "end": float(t[j])})
    return s


def lowest_clean_level(t: np.ndarray, x: np.ndarray, touches: np.ndarray, late: float = LATE,
                       early: float = EARLY) -> float:
    """The lowest c at and above which max_j |x_j| > c raises no false event (an event starting
    outside every window): the largest value m_k of a sample outside every window whose run of
    {m >= m_k} does not reach back into a window (0 if none)."""
    m = np.abs(np.asarray(x, float)).reshape(len(t), -1).max(axis=1)
    inside = windows_mask(t, touches, late, early)
    best = 0.0
    for g0, g1 in runs(~inside):
        seg = m[g0:g1 + 1]
        # the lowest value on the way back from each sample to the window before it (-inf: none);
        # a run above c that reaches back into a window started there, inside it
        left = np.minimum.accumulate(np.concatenate([[m[g0 - 1] if g0 > 0 else -np.inf], seg]))[1:]
        bad = left < seg
        if bad.any():
            best = max(best, float(seg[bad].max()))
    return best


@dataclass
class Scored:
    """What is scored on one recording: its touches and the signals to flag."""

    name: str
    time: np.ndarray
    touches: np.ndarray
    episode: np.ndarray | None = None       # (N, n) contact episodes
    collision: np.ndarray | None = None     # (N, n) latched collision flags
    compare: np.ndarray | None = None       # (N, n) comparison column (sign applied)


def score_all(items: list[Scored], late: float = LATE, early: float = EARLY) -> dict:
    """Per flag ("episodes", "latched", "compare"): pooled Score and per-recording Scores; the
    compare column at its lowest level free of false events over all items."""
    out: dict = {}
    for key, attr in (("episodes", "episode"), ("latched", "collision")):
        if all(getattr(it, attr) is not None for it in items):
            per = [score_flags(it.time, getattr(it, attr), it.touches, late, it.name, early) for it in items]
            out[key] = {"pooled": _pool(per), "per_recording": per}
    if items and all(it.compare is not None for it in items):
        level = max(lowest_clean_level(it.time, it.compare, it.touches, late, early) for it in items)
        per = [score_flags(it.time, np.abs(it.compare) > level, it.touches, late, it.name, early) for it in items]
        out["compare"] = {"pooled": _pool(per), "per_recording": per, "level": level}
    return out


def _pool(per: list[Score]) -> Score:
    total = Score()
    for s in per:
        total = total.add(s)
    return total


# -- recordings, observer, report ---------------------------------------------------------------------
def touches_of(rec, labels: str, events: dict[str, np.ndarray] | None) -> np.ndarray:
    """A recording's touches: from the events file (by file name) or the label column ``labels``."""
    name = Path(rec.path).name
    if events is not None:
        if name not in events:
            raise UserError(f"events file has no entry for {name} (it has: {', '.join(sorted(events))})")
        return events[name]
    if labels not in rec.extra:
        raise UserError(f"recording {rec.path}: no label column {labels!r} (give a column of the recording "
                        "or an events .json file)")
    return label_intervals(rec.time, rec.extra[labels])


def compare_columns(rec, prefix: str, n: int) -> np.ndarray:
    """``prefix[1..n]`` (or the single column ``prefix``) of a recording, (N, n) or (N, 1)."""
    names = [f"{prefix}[{i}]" for i in range(1, n + 1)]
    if all(c in rec.extra for c in names):
        return np.column_stack([rec.extra[c] for c in names])
    if prefix in rec.extra:
        return rec.extra[prefix][:, None]
    have = sorted({c.split("[")[0] for c in rec.extra})
    raise UserError(f"recording {rec.path}: no comparison column {prefix}[1..{n}] or {prefix} "
                    f"(extra columns: {', '.join(have) or 'none'})")


def compare_sign(items: list[Scored], residuals: list[np.ndarray], sign: str) -> tuple[float, float]:
    """(sign applied to the comparison column, its correlation with the residual over the touches).
    ``sign`` "auto": the sign of that correlation (detection uses |x|, so only plots and the report
    depend on it)."""
    xs, rs = [], []
    for it, r in zip(items, residuals):
        m = windows_mask(it.time, it.touches, 0.0)
        x = it.compare
        if x.shape[1] == r.shape[1]:
            xs.append(x[m].ravel())
            rs.append(r[m].ravel())
    corr = math.nan
    if xs and np.concatenate(xs).size > 2:
        x, r = np.concatenate(xs), np.concatenate(rs)
        if np.std(x) > 0 and np.std(r) > 0:
            corr = float(np.corrcoef(x, r)[0, 1])
    if sign == "auto":
        return (-1.0 if corr < 0 else 1.0), corr
    return float(sign), corr


def plot_scored(path: Path, it: Scored, res, joints: list[str], compare_name: str | None,
                level: float | None) -> None:
    """Per joint: the residual with its effective threshold, the comparison column and its level,
    touches shaded, contact episodes red."""
    from ..plots import plt
    n = len(joints)
    fig, axes = plt.subplots(n, 1, figsize=(12, max(3.0, 1.5 * n)), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        for a, b in it.touches:
            ax.axvspan(a, b, color="0.85", lw=0)
        ax.plot(res.time, res.r[:, j], lw=0.8, color="C0", label="r (observer)")
        ax.plot(res.time, res.threshold[:, j], lw=0.6, color="C0", ls="--")
        ax.plot(res.time, -res.threshold[:, j], lw=0.6, color="C0", ls="--")
        if it.compare is not None and it.compare.shape[1] == n:
            ax.plot(res.time, it.compare[:, j], lw=0.7, color="C1", label=compare_name)
            ax.axhline(level, color="C1", lw=0.5, ls=":")
            ax.axhline(-level, color="C1", lw=0.5, ls=":")
        if it.episode is not None and it.episode[:, j].any():
            ax.fill_between(res.time, 0, 1, where=it.episode[:, j], transform=ax.get_xaxis_transform(),
                            color="C3", alpha=0.25, lw=0)
        ax.set_ylabel(f"{joints[j]}\n[N·m]", fontsize=7)
        ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=7, loc="upper right", ncol=2)
    axes[-1, 0].set_xlabel("time [s]   (grey: labelled touches; red: contact episodes; dashed: observer "
                           "threshold; dotted: comparison level)", fontsize=8)
    fig.suptitle(it.name, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _ms(x) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{1e3 * x:.0f}"


def lines(result: dict, compare_name: str | None) -> list[str]:
    """The comparison as printed: one row per flag, then the verdict."""
    rows = [("observer, contact episodes", result.get("episodes")),
            ("observer, latched collision flag", result.get("latched"))]
    if "compare" in result:
        rows.append((f"{compare_name} at {result['compare']['level']:.3g} (lowest level free of false events)",
                     result["compare"]))
    out = [f"{'':58s} found  covered  false events  median delay [ms]"]
    for name, r in rows:
        if r is None:
            continue
        s = r["pooled"]
        out.append(f"{name:58s} {s.found:>3d}/{s.touches:<3d} {s.covered:>5d}  {len(s.false_events):>10d}  "
                   f"{_ms(s.median_delay):>14s}")
    if "compare" in result and "episodes" in result:
        ob, cp = result["episodes"]["pooled"], result["compare"]["pooled"]
        ok = (ob.found >= cp.found and len(ob.false_events) <= len(cp.false_events)
              and not (ob.median_delay > cp.median_delay))
        out.append(f"contact episodes vs {compare_name}: {ob.found} vs {cp.found} touches found, "
                   f"{len(ob.false_events)} vs {len(cp.false_events)} false events, median delay "
                   f"{_ms(ob.median_delay)} vs {_ms(cp.median_delay)} ms: "
                   + ("at least as good on all three" if ok else "NOT at least as good on all three"))
    return out


def markdown(result: dict, command: str, compare_name: str | None, late: float, sign: float | None,
             corr: float | None, settings: str, early: float = EARLY) -> str:
    L = ["# Detections scored against labelled touches", "", f"Command: `{command}`", "", settings, "",
         (f"A touch is found when a flag rises (on any joint) in its window, from {early:g} s before the "
          f"label's start to {late:g} s after its end; delay = that rise - the label's start. Covered: a flag "
          "raised earlier is still up during the touch, no new rise (not found). An event is a run of the "
          "any-joint flag; a false event starts outside every window."), ""]
    if compare_name is not None:
        L += [(f"`{compare_name}`: flagged where max_j |x_j| > level, at its lowest level free of false events "
               f"over all recordings scored (chosen with the labels). Sign applied {sign:+g} (correlation of "
               f"the column with the observer's residual over the touches: {corr:.2f}); detection uses |x|."), ""]
    L += ["```", *lines(result, compare_name), "```", "",
          "| recording | flag | touches | found | covered | false events | median delay [ms] |",
          "|---|---|---|---|---|---|---|"]
    for key, label in (("episodes", "contact episodes"), ("latched", "latched collision"),
                       ("compare", compare_name)):
        if key not in result:
            continue
        for s in result[key]["per_recording"]:
            name = s.per_touch[0]["recording"] if s.per_touch else ""
            L.append(f"| {name} | {label} | {s.touches} | {s.found} | {s.covered} | {len(s.false_events)} | "
                     f"{_ms(s.median_delay)} |")
    falses = [(k, e) for k in ("episodes", "latched", "compare") if k in result
              for e in result[k]["pooled"].false_events]
    if falses:
        L += ["", "False events:", "", "| flag | recording | start [s] | end [s] |", "|---|---|---|---|"]
        L += [f"| {k} | {e['recording']} | {e['start']:.2f} | {e['end']:.2f} |" for k, e in falses]
    return "\n".join(L) + "\n"


def score_recordings(urdf, params, paths: list[str], *, labels: str, compare: str | None = None,
                     sign: str = "auto", late: float = LATE, early: float = EARLY, out_dir=None,
                     plot: bool = True, command: str = "") -> dict:
    """Run the observer over each recording and score it (and ``compare``) against its touches;
    with ``out_dir``: score.json, score.md and one plot per recording."""
    from cobot_observer_core import load_model

    from ..outputs import staged_output, write_json
    from ..recording import observe_recording, read_recording, warn
    for name, v in (("--late", late), ("--early", early)):
        if not (math.isfinite(v) and v >= 0):
            raise UserError(f"{name} must be a time >= 0 s, got {v}")
    model = load_model(urdf, params)
    events = read_events_file(labels) if str(labels).lower().endswith(".json") else None
    recs = [read_recording(p, model.n) for p in paths]
    items, results = [], []
    for rec in recs:
        warn(rec.warnings)
        touches = touches_of(rec, labels, events)
        if not len(touches):
            raise UserError(f"recording {rec.path}: no labelled touch")
        x = compare_columns(rec, compare, model.n) if compare else None
        res = observe_recording(model, rec)
        items.append(Scored(Path(rec.path).name, rec.time, touches, res.episode, res.collision, x))
        results.append(res)
    s, corr = 1.0, None
    if compare:
        s, corr = compare_sign(items, [r.r for r in results], sign)
        for it in items:
            it.compare = s * it.compare
    result = score_all(items, late, early)
    st = model.settings
    settings = (f"Observer: {st.type}, K_r {np.unique(st.K_r).round(4).tolist()}, filter_tau {st.filter_tau:g} s, "
                f"rest_bias_time {getattr(st, 'rest_bias_time', 0.0):g} s; thresholds "
                + ", ".join(f"{j} {v:.3g}" for j, v in zip(model.joint_names, st.thresholds)) + " N·m.")
    summary = {"command": command, "recordings": [it.name for it in items], "late_s": late, "early_s": early,
               "compare_column": compare, "compare_sign": s if compare else None, "compare_correlation": corr,
               "settings": settings}
    for key, v in result.items():
        summary[key] = {"pooled": v["pooled"].summary(), "per_recording": [p.summary() for p in v["per_recording"]],
                        "per_touch": v["pooled"].per_touch, "false_events": v["pooled"].false_events}
        if "level" in v:
            summary[key]["level"] = v["level"]
    summary["lines"] = lines(result, compare)
    if out_dir is not None:
        with staged_output(out_dir) as stage:
            write_json(stage / "score.json", summary)
            (stage / "score.md").write_text(markdown(result, command, compare, late, s, corr, settings, early))
            if plot:
                level = result.get("compare", {}).get("level")
                for it, res in zip(items, results):
                    plot_scored(stage / f"score_{Path(it.name).stem}.png", it, res, model.joint_names,
                                compare, level)
    return summary
