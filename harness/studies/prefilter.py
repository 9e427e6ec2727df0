"""Measure what the prefilter does at a given sample rate (the paper chose tau = 0.05 s at 100 Hz).

The paper filters q, qd and tau with Q(s) = 1/(tau s + 1) before the observer. Friction is a
nonlinear function of qd, and filtering qd before evaluating it distorts the friction estimate
near velocity reversals; filtering tau - tau_f_hat(raw qd) instead keeps the estimate exact while
still averaging the noise. This study runs the DART plant once per sample rate (friction, sensor
noise, velocity reversals, one contact) and evaluates the observer offline for each filter time
constant and both places of the friction evaluation.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from cobot_observer_core import load_model, run_offline
from cobot_observer_core.params import load_params

from ..build import build_fmu, model_files
from ..cosim.master import ObserverSpec, run_cosim
from ..cosim.metrics import CONTACT_EPS, regions, segments
from ..cosim.scenarios import BUILD_CACHE

TAUS = (0.0, 0.005, 0.01, 0.02, 0.05, 0.1)
RATES = (100.0, 1000.0)


def plant_run(rate: float, stop_time: float) -> dict:
    """cobot6r with its friction, noise at encoder/current-sensor level, reversals and a contact."""
    urdf, params = model_files("cobot6r")
    plant = build_fmu("plant", urdf, params, BUILD_CACHE, "cobot6r", reuse=True)
    observer = build_fmu("observer", urdf, params, BUILD_CACHE, "cobot6r", reuse=True)
    pp = {"trajectory": 2, "q_start": [0.0, -0.3, 0.6, 0.0, 0.5, 0.0],
          "fourier_amplitude": [0.6, 0.4, 0.5, 0.6, 0.6, 0.8], "fourier_frequency": 0.25,
          "fourier_harmonics": 3, "fourier_seed": 7, "t_start": 0.0, "duration": stop_time,
          "force_link": "wrist_1_link", "force_direction": [0, 0, 1], "force_magnitude": 15.0,
          "force_start": 0.6 * stop_time, "force_duration": 0.5,
          "noise_q": 2e-5, "noise_qd": 2e-3, "noise_tau": 0.3, "seed": 11}
    res = run_cosim(plant, pp, [ObserverSpec("o", observer, {})], 1.0 / rate, stop_time)
    P = res.plant
    return {"t": res.time, "q": P["q"], "qd": P["qd"], "tau": P["tau"], "tau_ext": P["tau_ext"],
            "contact": P["contact_force"] > CONTACT_EPS, "qd_true": P["qd_true"], "tau_f": P["tau_f"]}


def evaluate(run: dict, tau: float, friction_velocity: str) -> dict:
    urdf, params = model_files("cobot6r")
    p = load_params(params)
    p.observer["filter_tau"] = tau
    p.observer["friction_velocity"] = friction_velocity
    p.observer["standstill_margin"] = 0.0          # measure the raw residual, no widening
    model = load_model(urdf, p)
    res = run_offline(model, run["t"], run["q"], run["qd"], run["tau"])
    t = run["t"]
    transient = 1.0 / model.settings.K_r + tau
    in_c, det_win, quiet = regions(t, run["contact"], 5 * float(np.max(transient)))
    quiet &= t > 1.0
    r = res.r
    rev = np.abs(run["qd_true"]) < 0.05             # near velocity reversals (per joint)
    err = r - run["tau_ext"]
    seg = segments(in_c)[0]
    track = np.zeros_like(in_c)
    track[seg[0]:seg[1]] = t[seg[0]:seg[1]] >= t[seg[0]] + np.max(transient)
    clean = np.max(np.abs(r[quiet]), axis=0)
    thr = 1.2 * clean
    above = np.abs(r) > thr
    first = np.flatnonzero(above.any(axis=1) & det_win)
    return {
        "filter_tau": tau, "friction_velocity": friction_velocity,
        "rms_quiet": float(np.sqrt(np.mean(r[quiet] ** 2))),
        "max_quiet": float(clean.max()),
        "rms_near_reversal": float(np.sqrt(np.mean(err[quiet[:, None] & rev] ** 2))),
        "tracking_error": float(np.sqrt(np.mean(err[track] ** 2))),
        "detection_delay_at_1.2x_clean": (float(t[first[0]] - t[seg[0]]) if first.size else None),
    }


def run_study(rates=RATES, taus=TAUS, stop_time: float = 12.0, progress=True) -> list[dict]:
    rows = []
    from ..progress import bar
    pb = bar(total=len(rates) * len(taus) * 2, desc="prefilter study", unit="case") if progress else None
    for rate in rates:
        run = plant_run(rate, stop_time)
        for tau in taus:
            for fv in ("raw", "filtered"):
                rows.append({"rate_hz": rate, **evaluate(run, tau, fv)})
                if pb:
                    pb.update(1)
        rows[-1]["_run"] = run
    if pb:
        pb.close()
    return rows


def write_study(out: Path, rows: list[dict]) -> None:
    from ..plots import plt
    cols = ["rate_hz", "filter_tau", "friction_velocity", "rms_quiet", "max_quiet", "rms_near_reversal",
            "tracking_error", "detection_delay_at_1.2x_clean"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join("n/a" if r[c] is None else (f"{r[c]:.4g}" if isinstance(r[c], float)
                                                                  else str(r[c])) for c in cols) + " |")
    best = {}
    for rate in sorted({r["rate_hz"] for r in rows}):
        cand = [r for r in rows if r["rate_hz"] == rate]
        b = min(cand, key=lambda r: r["max_quiet"])
        best[rate] = b
    text = ["# Prefilter study", "", "Generated by `cobot-observer study-prefilter --out docs/prefilter`.",
            "", "Residual statistics of the cobot6r observer (friction compensated, no standstill widening) "
            "on one DART plant run per sample rate (Fourier excitation through velocity reversals, "
            "noise: q 2e-5 rad, qd 2e-3 rad/s, tau 0.3 N·m; 15 N contact for 0.5 s). `max_quiet` is the "
            "smallest threshold free of false alarms; `rms_near_reversal` is the residual error where "
            "|qd| < 0.05 rad/s; delay at 1.2 x the clean threshold.", "", *lines, "",
            "## Reading", ""]
    for rate, b in best.items():
        text.append(f"- {rate:g} Hz: the lowest clean threshold ({b['max_quiet']:.3g} N·m) comes with "
                    f"filter_tau = {b['filter_tau']:g} s, friction on {b['friction_velocity']} qd.")
    for rate in sorted({r["rate_hz"] for r in rows}):
        for tau in sorted({r["filter_tau"] for r in rows if r["filter_tau"] > 0}):
            raw = next(r for r in rows if r["rate_hz"] == rate and r["filter_tau"] == tau
                       and r["friction_velocity"] == "raw")
            fil = next(r for r in rows if r["rate_hz"] == rate and r["filter_tau"] == tau
                       and r["friction_velocity"] == "filtered")
            if tau == 0.05:
                text.append(f"- {rate:g} Hz, tau = 0.05 s: near reversals the residual error is "
                            f"{raw['rms_near_reversal']:.3g} N·m with friction on raw qd and "
                            f"{fil['rms_near_reversal']:.3g} N·m on filtered qd.")
    (out / "prefilter.md").write_text("\n".join(text) + "\n")
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), squeeze=False)
    for ax, key in zip(axes[0], ("max_quiet", "detection_delay_at_1.2x_clean")):
        for rate in sorted({r["rate_hz"] for r in rows}):
            for fv, ls in (("raw", "-"), ("filtered", "--")):
                pts = [(r["filter_tau"], r[key]) for r in rows if r["rate_hz"] == rate
                       and r["friction_velocity"] == fv and r[key] is not None]
                if pts:
                    x, y = zip(*pts)
                    ax.plot(x, y, ls, marker="o", label=f"{rate:g} Hz, friction on {fv} qd")
        ax.set_xlabel("prefilter tau [s]")
        ax.set_ylabel({"max_quiet": "smallest clean threshold [N·m]",
                       "detection_delay_at_1.2x_clean": "detection delay [s]"}[key])
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "prefilter.png", dpi=110)
    plt.close(fig)
    import json
    (out / "prefilter.json").write_text(json.dumps([{k: v for k, v in r.items() if k != "_run"}
                                                    for r in rows], indent=2) + "\n")
