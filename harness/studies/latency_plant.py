"""ArmPlant runs with known contacts for the latency comparison (docs/latency/, issue 14).

The plant is cobot6r with the LuGre stick-slip friction of ``models/cobot6r/plant_stick_slip.json``
(plant-only: the observer's friction model, ``models/cobot6r/params.json``, is another law), with
encoder / torque-sensor noise. Runs: Fourier excitation trajectories and pose holding, free or with
one force pulse on a link (known onset: the plant's ``contact_force``).

    .venv/bin/python -m cobot_observer.studies.latency_plant --out docs/latency
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from cobot_observer_core import load_model
from cobot_observer_core.params import load_params

from ..build import build_fmu, model_files
from ..cosim.master import run_cosim
from ..cosim.metrics import CONTACT_EPS
from ..detection import tune as T
from ..detection.observe import collision_events
from ..detection.tune_report import plot_curve
from ..recording import Recording, observe_recording

REPO = Path(__file__).resolve().parents[2]
PLANT_PARAMS = REPO / "models" / "cobot6r" / "plant_stick_slip.json"
FORCES = (5.0, 10.0, 20.0, 40.0)           # [N] contact pulses, 0.5 s
NOISE = {"noise_q": 2e-5, "noise_qd": 2e-3, "noise_tau": 0.05}
#: (link, point in the link frame [m]): off the joint axes, so the force has a lever (campaign_small's points)
LINKS = (("forearm_link", [-0.2422, 0.0, 0.0265]), ("wrist_1_link", [0.0, 0.0, 0.0]))


@dataclass
class PlantRun:
    rec: Recording
    onset: float | None          # first sample with contact force [s], None = free


def _plant_params(seed: int, duration: float, hold: bool, force: tuple | None) -> dict:
    amp = [0.0] * 6 if hold else [0.5, 0.35, 0.45, 0.5, 0.5, 0.6]
    p = {"trajectory": 2, "q_start": [0.0, -0.3, 0.6, 0.0, 0.5, 0.0], "fourier_amplitude": amp,
         "fourier_frequency": 0.25, "fourier_harmonics": 3, "fourier_seed": seed, "t_start": 0.0,
         "duration": duration, "seed": 100 + seed, **NOISE}
    if force is not None:
        link, point, mag, start = force
        p.update({"force_link": link, "force_point": point, "force_direction": [0, 0, 1], "force_magnitude": mag,
                  "force_start": start, "force_duration": 0.5})
    return p


def plant_runs(specs: list[dict], rate: float, cache: Path | None = None) -> list[PlantRun]:
    """One co-simulation per spec ({seed, duration, hold, force: (link, N, start) | None})."""
    from ..cosim.scenarios import BUILD_CACHE
    from ..progress import bar
    urdf, params = model_files("cobot6r")
    plant = build_fmu("plant", urdf, PLANT_PARAMS, cache or BUILD_CACHE, "cobot6r_stick", reuse=True)
    observer = build_fmu("observer", urdf, params, cache or BUILD_CACHE, "cobot6r", reuse=True)
    from ..cosim.master import ObserverSpec
    out = []
    for s in bar(specs, desc="plant runs", unit="run"):
        res = run_cosim(plant, _plant_params(s["seed"], s["duration"], s.get("hold", False), s.get("force")),
                        [ObserverSpec("o", observer, {})], 1.0 / rate, s["duration"])
        P = res.plant
        on = np.flatnonzero(P["contact_force"] > CONTACT_EPS)
        out.append(PlantRun(Recording(f"plant_{len(out)}", res.time, P["q"], P["qd"], P["tau"]),
                            float(res.time[on[0]]) if on.size else None))
    return out


def standard_specs(duration: float = 6.0) -> dict[str, list[dict]]:
    tune = [{"seed": s, "duration": duration} for s in (1, 2, 3, 4, 5)] + [{"seed": 6, "duration": duration, "hold": True}]
    held = [{"seed": s, "duration": duration} for s in (11, 12, 13)] + [{"seed": 14, "duration": duration, "hold": True}]
    # forces from near the thresholds to well above (the ROC needs contacts some settings miss)
    contact = [{"seed": 20 + i, "duration": duration, "hold": i % 4 == 3,
                "force": (*LINKS[i % len(LINKS)], FORCES[i // 2], 2.0 + 0.4 * i)} for i in range(8)]
    return {"tune": tune, "held": held, "contact": contact}


def assess(urdf, params, ev: T.Evaluated, held: list[PlantRun], contact: list[PlantRun],
           scales=np.round(np.linspace(0.4, 3.0, 27), 3)) -> dict:
    p = params.copy()
    p.observer.update(ev.observer)
    p.observer["thresholds"] = ev.cal.thresholds.tolist()
    p.observer["standstill_margin"] = ev.cal.standstill_margin.tolist()
    m = load_model(urdf, p)
    hres = [observe_recording(m, r.rec) for r in held]
    cres = [observe_recording(m, r.rec) for r in contact]
    fa = sum(len(collision_events(r.rec.time, o.collision, o.r, m.joint_names)) for r, o in zip(held, hres))
    delays, pre = [], 0
    for r, o in zip(contact, cres):
        t = r.rec.time
        k0 = int(np.searchsorted(t, r.onset))
        pre += int(o.collision_any[:k0].any())
        hit = np.flatnonzero(o.collision_any[k0:np.searchsorted(t, r.onset + 1.0)])
        delays.append(float(t[k0 + hit[0]] - t[k0]) if hit.size else None)
    roc = []
    for s in scales:
        det = 0
        for r, o in zip(contact, cres):
            k0, k1 = np.searchsorted(r.rec.time, [r.onset, r.onset + 1.0])
            det += bool((np.abs(o.r[k0:k1]) > s * ev.cal.effective(o.rest_weight[k0:k1])).any())
        fas = sum(len(collision_events(r.rec.time, np.abs(o.r) > s * ev.cal.effective(o.rest_weight), o.r,
                                       m.joint_names)) for r, o in zip(held, hres))
        roc.append({"scale": float(s), "contacts_flagged": det, "held_out_false_alarms": fas})
    return {"setting": ev.setting.label, "tuning_score_ms": 1e3 * ev.score,
            "tuning_median_delay_ms": 1e3 * ev.median(), "tuning_missed": ev.missed,
            "tuning_contacts": int(ev.delays.size), "thresholds": ev.cal.thresholds.tolist(),
            "held_out_false_alarm_events": fa, "alarms_before_contact": pre,
            "contact_delays_ms": [None if d is None else 1e3 * d for d in delays], "roc": roc}


def plot_roc(path: Path, rows: dict, n: int, title: str) -> None:
    from ..plots import plt
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for k, (name, a) in enumerate(rows.items()):
        x = [r["held_out_false_alarms"] for r in a["roc"]]
        y = [r["contacts_flagged"] / n for r in a["roc"]]
        ax.plot(x, y, "o-", ms=3, color=f"C{k}", label=f"{name}: {a['setting']}")
        one = next(r for r in a["roc"] if r["scale"] == 1.0)
        ax.plot([one["held_out_false_alarms"]], [one["contacts_flagged"] / n], "*", ms=12, color=f"C{k}")
    ax.set_xscale("symlog")
    ax.set_xlabel("false-alarm events on held-out free runs (raw crossings)")
    ax.set_ylabel("share of contacts flagged")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def compare(runs: dict[str, list[PlantRun]], margin: float = 1.2) -> tuple[T.TuneResult, dict]:
    urdf, params_path = model_files("cobot6r")
    params = load_params(params_path)
    params.observer.update({"K_r": 25.0, "filter_tau": 0.05, "type": "momentum"})     # the paper's
    res = T.tune(urdf, params, [r.rec for r in runs["tune"]], margin=margin, rest_weight=0.5)
    ok = [e for e in res.results if e.cv_false_alarms <= res.reference.cv_false_alarms]
    best = {t: min((e for e in ok if e.setting.type == t), key=lambda e: e.score, default=None)
            for t in ("momentum", "kalman")}
    rows = {"paper": assess(urdf, params, res.reference, runs["held"], runs["contact"]),
            "tuned": assess(urdf, params, res.chosen, runs["held"], runs["contact"])}
    for t, e in best.items():
        if e is not None:
            rows[f"best {t}"] = assess(urdf, params, e, runs["held"], runs["contact"])
    # the stated contact size decides: tuned for contacts of 3x the threshold (--step-ratio 3)
    big = T.tune(urdf, params, [r.rec for r in runs["tune"]], margin=margin, rest_weight=0.5, step_ratio=3.0)
    rows["tuned, --step-ratio 3"] = assess(urdf, params, big.chosen, runs["held"], runs["contact"])
    return res, rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/latency")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    summary = {"command": "python -m cobot_observer.studies.latency_plant --out docs/latency", "rates": {}}
    for rate in (1000.0, 100.0):
        specs = standard_specs()
        runs = {k: plant_runs(v, rate) for k, v in specs.items()}
        res, rows = compare(runs)
        tag = f"plant_{int(rate)}hz"
        plot_curve(out / f"{tag}_tune_curve.png", res, f"ArmPlant cobot6r, LuGre stick-slip truth, {rate:g} Hz")
        plot_roc(out / f"{tag}_roc.png", rows, len(runs["contact"]),
                 f"ArmPlant {rate:g} Hz: threshold scale 0.4..3 (star: calibrated)")
        summary["rates"][tag] = {"specs": specs, "onsets": [r.onset for r in runs["contact"]],
                                 "chosen": res.chosen.summary(), "reference": res.reference.summary(),
                                 "settings": [e.summary() for e in res.results], "noise": res.noise,
                                 "compared": rows}
        print(tag, json.dumps({k: {x: v[x] for x in ("setting", "tuning_score_ms", "tuning_missed",
                                                      "held_out_false_alarm_events", "alarms_before_contact",
                                                      "contact_delays_ms")} for k, v in rows.items()}, indent=1))
    summary["runtime_s"] = time.time() - t0
    (out / "plant.json").write_text(json.dumps(summary, indent=1))
    print(f"runtime {summary['runtime_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
