"""The report of ``calibrate --tune`` (detection/tune.py): tune.md, tune.json, tune_curve.png."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .tune import TuneResult


def plot_curve(path: Path, res: TuneResult, title: str = "") -> None:
    """Detection delay vs the setting's smallest clean threshold, every setting tried."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for typ, mk in (("momentum", "o"), ("kalman", "s")):
        ev = [e for e in res.results if e.setting.type == typ]
        if not ev:
            continue
        x = [e.mean_threshold for e in ev]
        y = [1e3 * e.score for e in ev]
        c = [e.missed / max(e.delays.size, 1) for e in ev]
        bad = [e.cv_false_alarms > res.reference.cv_false_alarms for e in ev]
        sc = ax.scatter(x, y, c=c, cmap="viridis_r", vmin=0, vmax=1, marker=mk, label=typ,
                        edgecolors=["tab:red" if b else "k" for b in bad], linewidths=[1.6 if b else 0.4 for b in bad])
    fig.colorbar(sc, ax=ax, label="share of contacts missed")
    r, ch = res.reference, res.chosen
    ax.scatter([r.mean_threshold], [1e3 * r.score], marker="*", s=220, c="tab:red",
               label=f"parameter file: {r.setting.label}")
    ax.scatter([ch.mean_threshold], [1e3 * ch.score], marker="P", s=200, facecolors="none",
               edgecolors="tab:blue", linewidths=2, label=f"chosen: {ch.setting.label}")
    ax.set_xlabel("smallest clean threshold, mean over joints [N·m]")
    ax.set_ylabel("mean detection delay [ms] (a miss counts as the window)")
    ax.set_title((title or f"contact = {res.step_ratio:g}x the parameter file's threshold")
                 + "\nred edge: more left-out false alarms than the parameter file (not eligible)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(res: TuneResult, command: str) -> str:
    ch, r = res.chosen, res.reference
    lines = ["# Observer tuning for detection delay (`calibrate --tune`)", "", f"Command: `{command}`", "",
             f"Collision-free data: {res.seconds:.1f} s. Per setting: clean thresholds by calibrate's rule "
             f"(margin {res.margin:g}: no false alarm on these recordings), then torque steps of "
             f"{res.step_ratio:g}x the parameter file's own effective threshold (at rest: widened) added to the "
             f"recordings on one joint at a time, both signs, at {ch.delays.size // 2} (onset, joint) pairs; "
             f"delay = onset sample -> first flagged sample; not flagged within {ch.window:g} s = missed; "
             f"score = mean delay, a miss counting as {ch.window:g} s. Out-of-sample false alarms: each "
             "recording left out in turn, thresholds from the others, alarm events on it counted. `K` is not "
             "searched (it scales residual and thresholds alike).", "",
             f"**Chosen: {ch.setting.label}**: score {1e3 * ch.score:.0f} ms, median delay "
             f"{1e3 * ch.median():.0f} ms (at rest {1e3 * ch.median(ch.at_rest):.0f}, moving "
             f"{1e3 * ch.median(~ch.at_rest):.0f}), {ch.missed}/{ch.delays.size} missed; the parameter "
             f"file's {r.setting.label}: score {1e3 * r.score:.0f} ms, median {1e3 * r.median():.0f} ms, "
             f"{r.missed} missed, {r.cv_false_alarms} left-out false alarms. Why: the lowest score of the "
             f"{len(res.results)} settings tried among those with no more left-out false alarms than the parameter "
             f"file's ({ch.cv_false_alarms} <= {r.cv_false_alarms}); a faster setting with a higher clean "
             "threshold misses more of the same contacts.", ""]
    lines += [f"- {n}" for n in res.notes]
    lines += ["", "![delay vs threshold](tune_curve.png)", "",
              "| setting | score [ms] | median delay [ms] | at rest | moving | missed | left-out false alarms "
              "| mean threshold [N·m] |", "|---|---|---|---|---|---|---|---|"]
    for e in sorted(res.results + [r], key=lambda e: e.score):
        tag = " (parameter file)" if e is r else (" **chosen**" if e is ch else "")
        lines.append(f"| {e.setting.label}{tag} | {1e3 * e.score:.0f} | {1e3 * e.median():.0f} | "
                     f"{1e3 * e.median(e.at_rest):.0f} | {1e3 * e.median(~e.at_rest):.0f} | {e.missed}/{e.delays.size} | "
                     f"{e.cv_false_alarms} | {e.mean_threshold:.2f} |")
    lines += ["", "Kalman noise estimated from the data (per joint): torque "
              + ", ".join(f"{x:.3g}" for x in res.noise["torque"]) + " N·m, momentum "
              + ", ".join(f"{x:.3g}" for x in res.noise["momentum"]) + " N·m·s (median step "
              f"{1e3 * res.noise['h']:.2f} ms).", ""]
    return "\n".join(lines)


def write(stage: Path, res: TuneResult, command: str) -> None:
    stage = Path(stage)
    (stage / "tune.md").write_text(markdown(res, command))
    (stage / "tune.json").write_text(json.dumps({
        "command": command, "chosen": res.chosen.summary(), "reference": res.reference.summary(),
        "settings": [e.summary() for e in res.results], "noise": res.noise, "step_ratio": res.step_ratio,
        "margin": res.margin, "seconds": res.seconds, "notes": res.notes}, indent=1,
        default=lambda x: None if isinstance(x, float) and np.isnan(x) else str(x)))
    plot_curve(stage / "tune_curve.png", res)
