"""Detection delay per observer type and setting on the shared UR10e (docs/latency/, issue 14).

    .venv/bin/python -m cobot_observer.studies.latency --out docs/latency

Tuning data: the first ``CROP`` s of the calibration recordings of docs/calibration_ur10e (free
motion). Compared, each calibrated on the same tuning data by calibrate's rule (margin 1.2):
the paper's setting (momentum, K_r = 25, filter_tau = 0.05 s), the setting ``calibrate --tune``
chooses, and the best setting of each type in the tuning grid. Held out: the two Fourier
recordings (false-alarm events) and ``push_pose_1`` (delay per push: torque-burst onset, found
from tau alone by calibrate.torque_bursts, to the first collision flag). ROC: thresholds scaled by
s (0.4..3) vs pushes flagged and false-alarm events on the held-out free motion.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from cobot_observer_core import load_model
from cobot_observer_core.params import load_params

from ..detection import tune as T
from ..detection.calibrate import BurstSettings, read_all, torque_bursts
from ..detection.observe import collision_events
from ..detection.tune_report import plot_curve
from ..recording import Recording, observe_recording

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "ur10e"
TUNING = ("20_01_22-joint_1.csv", "20_01_22-joint_2.csv", "20_01_22-joint_3.csv", "20_01_22-joint_4.csv",
          "20_01_22-joint_5.csv", "20_01_22-joint_6.csv", "20_01_31-unload.csv", "20_02_12-50sec_12harm.csv")
HELD_OUT = ("20_02_05-20sec_12harm.csv", "20_02_19_14harm50sec.csv")
PUSHES = "20_01_22-push_pose_1.csv"
CROP = 1e9            # [s] no crop: the whole recordings (a 20 s crop under-covers the motion)
SCALES = np.round(np.linspace(0.4, 3.0, 27), 3)


def _crop(rec: Recording, seconds: float) -> Recording:
    k = int(np.searchsorted(rec.time, rec.time[0] + seconds))
    return Recording(rec.path, rec.time[:k], rec.q[:k], rec.qd[:k], rec.tau[:k])


def _events(t, flags, r, names) -> int:
    return len(collision_events(t, flags, r, names))


def assess(urdf, params, ev: T.Evaluated, held: list[Recording], push: Recording, bursts: list[dict]) -> dict:
    """Held-out false alarms, per-push delay and the ROC of one tuned setting (its clean thresholds)."""
    p = params.copy()
    p.observer.update(ev.observer)
    p.observer["thresholds"] = ev.cal.thresholds.tolist()
    p.observer["standstill_margin"] = ev.cal.standstill_margin.tolist()
    m = load_model(urdf, p)
    held_res = [observe_recording(m, r) for r in held]
    pr = observe_recording(m, push)
    fa = sum(_events(r.time, o.collision, o.r, m.joint_names) for r, o in zip(held, held_res))
    delays = []
    for b in bursts:
        k0, k1 = np.searchsorted(push.time, [b["start"], b["end"] + 0.5])
        hit = np.flatnonzero(pr.collision_any[k0:k1])
        delays.append(float(push.time[k0 + hit[0]] - push.time[k0]) if hit.size else None)
    outside = 0
    ev_push = collision_events(push.time, pr.collision, pr.r, m.joint_names)
    for e in ev_push:
        if not any(b["start"] - 0.2 <= e["start"] <= b["end"] + 0.5 for b in bursts):
            outside += 1
    roc = []
    for s in SCALES:                     # raw threshold crossings at s x the effective threshold
        det = 0
        for b in bursts:
            k0, k1 = np.searchsorted(push.time, [b["start"], b["end"] + 0.5])
            eff = s * ev.cal.effective(pr.rest_weight[k0:k1])
            det += bool((np.abs(pr.r[k0:k1]) > eff).any())
        fas = 0
        for r, o in zip(held, held_res):
            raw = np.abs(o.r) > s * ev.cal.effective(o.rest_weight)
            fas += _events(r.time, raw, o.r, m.joint_names)
        roc.append({"scale": float(s), "pushes_flagged": det, "held_out_false_alarms": fas})
    return {"setting": ev.setting.label, "tuning_score_ms": 1e3 * ev.score,
            "tuning_median_delay_ms": 1e3 * ev.median(), "tuning_missed": ev.missed,
            "tuning_contacts": int(ev.delays.size), "thresholds": ev.cal.thresholds.tolist(),
            "standstill_margin": ev.cal.standstill_margin.tolist(),
            "held_out_false_alarm_events": fa, "push_delays_ms": [None if d is None else 1e3 * d for d in delays],
            "push_events_outside_bursts": outside, "roc": roc}


def plot_roc(path: Path, rows: dict, n_push: int) -> None:
    from ..plots import plt
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for k, (name, a) in enumerate(rows.items()):
        x = [r["held_out_false_alarms"] for r in a["roc"]]
        y = [r["pushes_flagged"] / max(n_push, 1) for r in a["roc"]]
        ax.plot(x, y, "o-", ms=3, color=f"C{k}", label=f"{name}: {a['setting']}")
        one = next(r for r in a["roc"] if r["scale"] == 1.0)
        ax.plot([one["held_out_false_alarms"]], [one["pushes_flagged"] / max(n_push, 1)], "*", ms=12,
                color=f"C{k}")
    ax.set_xlabel("false-alarm events on held-out free motion (raw crossings)")
    ax.set_ylabel("share of pushes flagged")
    ax.set_xscale("symlog")
    ax.set_title("UR10e: threshold scale 0.4..3 (star: the calibrated thresholds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_push_delays(path: Path, rows: dict) -> None:
    from ..plots import plt
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    w = 0.8 / len(rows)
    for k, (name, a) in enumerate(rows.items()):
        d = [np.nan if x is None else x for x in a["push_delays_ms"]]
        ax.bar(np.arange(len(d)) + k * w, d, w, color=f"C{k}", label=f"{name}: {a['setting']}")
    ax.set_xlabel("push (torque burst) in push_pose_1")
    ax.set_ylabel("delay onset -> flag [ms]")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/latency")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    urdf = DATA / "ur10e.urdf"
    params = load_params(Path(__file__).resolve().parents[2] / "docs" / "calibration_ur10e" / "ur10e_params.json")
    model = load_model(urdf, params)
    D = DATA / "recordings"
    tun = [_crop(r, CROP) for r in read_all(model, [D / f for f in TUNING])]
    held = read_all(model, [D / f for f in HELD_OUT])
    push = read_all(model, [D / PUSHES])[0]
    bursts = torque_bursts(push, BurstSettings())
    res = T.tune(urdf, params, tun, margin=1.2, rest_weight=0.5)
    plot_curve(out / "ur10e_tune_curve.png", res, "UR10e, 8 free-motion recordings (whole)")
    best = {typ: min((e for e in res.results if e.setting.type == typ), key=lambda e: e.score)
            for typ in ("momentum", "kalman")}
    rows = {"paper": assess(urdf, params, res.reference, held, push, bursts),
            "tuned": assess(urdf, params, res.chosen, held, push, bursts),
            "best kalman": assess(urdf, params, best["kalman"], held, push, bursts)}
    fast = min(res.results, key=lambda e: e.median())    # the fastest median, whatever it misses
    rows["fastest median"] = assess(urdf, params, fast, held, push, bursts)
    plot_roc(out / "ur10e_roc.png", rows, len(bursts))
    plot_push_delays(out / "ur10e_push_delays.png", rows)
    summary = {"command": "python -m cobot_observer.studies.latency --out docs/latency",
               "tuning": {"recordings": list(TUNING), "crop_s": CROP, "seconds": res.seconds,
                          "chosen": res.chosen.summary(), "reference": res.reference.summary(),
                          "settings": [e.summary() for e in res.results], "noise": res.noise},
               "bursts": bursts, "compared": rows, "runtime_s": time.time() - t0}
    (out / "ur10e.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps({k: {x: v[x] for x in ("setting", "tuning_score_ms", "tuning_median_delay_ms", "tuning_missed",
                                              "held_out_false_alarm_events", "push_delays_ms",
                                              "push_events_outside_bursts")}
                      for k, v in rows.items()}, indent=1))
    print(f"runtime {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
