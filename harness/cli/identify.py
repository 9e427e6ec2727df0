"""``cobot-observer identify --urdf U [--params P] RECORDING... --out DIR`` (and ``--plant-proof``)."""
from __future__ import annotations

import shlex
import sys


def _settings(a):
    from ..identify.data import Settings
    return Settings(filter_tau=a.filter_tau, method=a.method, min_velocity=a.min_velocity,
                    reversal_window=a.reversal_window, mad_k=a.mad_k, min_sweeps=a.min_sweeps)


def _cmd_identify(a) -> int:
    from ..identify.pipeline import IdentifyError as UserError  # a ModelError: one line, exit 2

    command = "cobot-observer " + " ".join(shlex.quote(x) for x in sys.argv[1:]) \
        if sys.argv and sys.argv[0].endswith("cobot-observer") else None
    if a.plant_proof:
        if a.recordings or a.urdf:
            raise UserError("--plant-proof generates its own recordings on the bundled plant; "
                            "give no --urdf or RECORDING")
        from ..identify.proof import run_proof
        r = run_proof(a.out, joints=a.proof_joints, short=a.proof_short, command=command,
                      work_dir=a.keep_recordings, settings=_settings(a))
        print(f"max coefficient error (noise-free) {100 * r['max_coefficient_error']:.2f}% · "
              f"max curve error (noisy) {100 * r['max_curve_error']:.2f}% · "
              f"min residual peak ratio {r['min_residual_ratio']:.1f}x")
        print(f"wrote {a.out}/proof.json, README.md, residual_excitation.png, noise_free/, noisy/")
        return 0
    if not a.urdf:
        raise UserError("identify needs --urdf (or --plant-proof)")
    if not a.recordings:
        raise UserError("identify needs at least one RECORDING (CSV: time,q[1..n],qd[1..n],tau[1..n])")
    if a.rigid_body:
        from ..identify.rigid_body import identify_rigid_body
        s = identify_rigid_body(a.urdf, a.params, a.recordings, a.out, validate=a.validate or (),
                                plot=not a.no_plot, command=command, force=a.force)
        b = s["base_parameters"]
        print(f"base parameters: {b['count']} of {b['of']} inertial parameters excited by the motion")
        print("held-out RMSE [N·m] nominal -> identified: " + ", ".join(
            f"{j} {s['rmse_held_out']['nominal'][j]:.3g} -> {s['rmse_held_out']['identified'][j]:.3g}"
            for j in s["joints"]))
        print(f"wrote {a.out}/params.json, summary.json, report.md" + ("" if a.no_plot else ", rigid_body.png"))
        return 0
    from ..identify.pipeline import identify
    s = identify(a.urdf, a.params, a.recordings, a.out, settings=_settings(a), active=a.model,
                 plot=not a.no_plot, reference=a.compare, command=command, validate=a.validate or (),
                 force=a.force)
    for rec, d in s.get("validation", {}).items():
        print(f"held-out {rec}: residual RMS " + "; ".join(
            f"{v} " + "/".join(f"{x:.3g}" for x in m["rms"].values()) for v, m in d.items()) + " N·m")
    for j in s["identified"]:
        rm = s["rmse"]
        print(f"{j}: RMSE eq. 17 +{rm['stribeck_fourier'][j]['pos']:.3g} / -{rm['stribeck_fourier'][j]['neg']:.3g}"
              f" N·m, Coulomb-viscous +{rm['coulomb_viscous'][j]['pos']:.3g} / "
              f"-{rm['coulomb_viscous'][j]['neg']:.3g} N·m")
    if s["not_identified"]:
        print(f"not identified: {', '.join(s['not_identified'])} (see warnings)")
    print(f"wrote {a.out}/friction.json (active: {s['active_model']}), table.csv, summary.json, "
          f"report.md" + ("" if a.no_plot else ", friction_*.png"))
    return 0


def _joints(text: str) -> list[int]:
    try:
        out = [int(x) - 1 for x in text.split(",") if x.strip()]
    except ValueError:
        import argparse
        raise argparse.ArgumentTypeError(f"expected joint numbers like 1,3,5, got {text!r}") from None
    return out


def register(sub) -> None:
    p = sub.add_parser("identify", help="identify joint friction (eq. 17 and Coulomb-viscous) from "
                                        "free-motion recordings")
    p.add_argument("recordings", nargs="*", metavar="RECORDING",
                   help="CSV recordings of free motion without contact: single-joint sweeps "
                        "(uniform acceleration/deceleration, both directions) or excitation runs")
    p.add_argument("--urdf", help="robot URDF (revolute joints)")
    p.add_argument("--params", help="parameter file: rotor inertia, payload, measurement effects "
                                    "used for the model torque; the output keeps its other entries")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--rigid-body", action="store_true",
                   help="identify every link's inertial (physical, regularised toward the URDF) with Coulomb and "
                        "viscous friction, rotor inertia and torque offsets, all at once (harness/identify/rigid_body.py)")
    p.add_argument("--model", choices=["stribeck_fourier", "coulomb_viscous"], default="stribeck_fourier",
                   help="friction model written as active into friction.json (default: the paper's eq. 17)")
    p.add_argument("--method", choices=["model", "residual"], default="model",
                   help="friction = tau minus model torque (default) or the uncompensated observer residual")
    p.add_argument("--filter-tau", type=float, default=0.05,
                   help="low-pass time constant [s] (eq. 19; default 0.05)")
    p.add_argument("--min-velocity", type=float, default=0.02,
                   help="drop samples slower than this [rad/s] (default 0.02)")
    p.add_argument("--reversal-window", type=float,
                   help="drop samples this close to a reversal or stop [s] (default 4 * filter tau)")
    p.add_argument("--mad-k", type=float, default=5.0,
                   help="robust outliers: |residual - median| > k * 1.4826 MAD (default 5; 0 = off)")
    p.add_argument("--min-sweeps", type=int, default=2,
                   help="warn when a direction has fewer sweeps than this (default 2)")
    p.add_argument("--compare", metavar="PARAMS",
                   help="a reference parameter file (e.g. a published friction model): its RMSE on "
                        "the same data is reported next to the fits")
    p.add_argument("--validate", action="append", metavar="RECORDING",
                   help="a held-out recording: compare the observer residual without compensation, with "
                        "the identified friction and with --compare (repeatable)")
    p.add_argument("--no-plot", action="store_true", help="write no PNG plots (faster; the CSV/JSON outputs are the same)")
    p.add_argument("--force", action="store_true",
                   help="use recordings that look implausible (angles beyond two turns: degrees?)")
    p.add_argument("--plant-proof", action="store_true",
                   help="generate ramp runs on the bundled cobot6r ArmPlant (friction known), identify "
                        "them and measure the recovered coefficients, curves and residuals into --out")
    p.add_argument("--proof-joints", type=_joints, default=list(range(6)),
                   help="joints for --plant-proof, e.g. 1,3,6 (default all)")
    p.add_argument("--proof-short", action="store_true",
                   help="shorter ramps for --plant-proof (the CI configuration)")
    p.add_argument("--keep-recordings", metavar="DIR",
                   help="--plant-proof: keep the generated recordings (and the plant FMU) in DIR")
    p.set_defaults(func=_cmd_identify)
