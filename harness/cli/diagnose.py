"""``cobot-observer diagnose --urdf U [--params P] RECORDING... --out DIR``: sim-to-real mismatch diagnosis."""
from __future__ import annotations

import shlex


def _command(a) -> str:
    """The command line that regenerates this run (written into the report)."""
    parts = ["cobot-observer", "diagnose", "--urdf", str(a.urdf)]
    if a.params:
        parts += ["--params", str(a.params)]
    parts += [str(r) for r in a.recording]
    if a.validate:
        parts += ["--validate"] + [str(r) for r in a.validate]
    for flag, value, default in (("--holdout", a.holdout, 0.35), ("--cutoff", a.cutoff, 10.0),
                                 ("--alpha", a.alpha, 0.01), ("--min-gain", a.min_gain, 0.02),
                                 ("--min-rel-gain", a.min_rel_gain, 0.05), ("--noise-floor", a.noise_floor, 1.0),
                                 ("--max-delay", a.max_delay, 0.05)):
        if value != default:
            parts += [flag, f"{value:g}"]
    if a.effects:
        parts += ["--effects", a.effects]
    if a.compare:
        parts += ["--compare", str(a.compare)]
    if a.no_plot:
        parts.append("--no-plot")
    if a.force:
        parts.append("--force")
    parts += ["--out", str(a.out)]
    return " ".join(shlex.quote(p) for p in parts)


def _cmd_diagnose(a) -> int:
    from ..cost import Meter
    meter = Meter()                # the cost line at the end: wall, CPU, peak memory of the whole command
    from ..errors import UserError

    # the arguments first, before the numerical imports (a bad one ends in a fraction of a second)
    if not 0.05 <= a.holdout <= 0.8:
        raise UserError(f"--holdout must be in [0.05, 0.8], got {a.holdout:g}")
    if not a.cutoff > 0:
        raise UserError(f"--cutoff must be > 0 Hz, got {a.cutoff:g}")
    if not 0 < a.alpha < 1:
        raise UserError(f"--alpha must be in (0, 1), got {a.alpha:g}")
    if a.min_gain < 0 or a.min_rel_gain < 0 or a.noise_floor < 0:
        raise UserError("--min-gain, --min-rel-gain and --noise-floor must be >= 0")
    if not 0 < a.max_delay <= 10:
        raise UserError(f"--max-delay must be in (0, 10] s, got {a.max_delay:g}")
    from ..diagnosis.library import VOCABULARY
    from ..diagnosis.pipeline import diagnose
    from ..diagnosis.signals import Options
    effects = None
    if a.effects:
        effects = tuple(e.strip() for e in a.effects.split(",") if e.strip())
        bad = [e for e in effects if e not in VOCABULARY]
        if bad or not effects:
            raise UserError(f"--effects: unknown effect(s) {bad} (known: {', '.join(VOCABULARY)})")
    opt = Options(cutoff=a.cutoff, holdout=a.holdout, alpha=a.alpha, min_gain=a.min_gain,
                  min_rel_gain=a.min_rel_gain, noise_floor=a.noise_floor, max_delay=a.max_delay, effects=effects)
    r = diagnose(a.urdf, a.params, a.recording, a.out, validate=a.validate or [], compare=a.compare, opt=opt,
                 plot=not a.no_plot, command=_command(a), force=a.force)
    for f in r["findings"]:
        print(f["explanation"])
    for amb in r["ambiguous"]:
        print(f"{amb['text']} -> {amb['separating_motion']}")
    print(r["summary"])
    ev = r["collision_like_events"]
    if ev:
        print(f"{len(ev)} collision-like event(s) excluded: "
              + ", ".join(f"{e['recording']} {e['t_start']:.2f}-{e['t_end']:.2f} s" for e in ev))
    print("held-out RMSE [N·m] nominal -> diagnosed: "
          + ", ".join(f"{j} {r['rmse_before'][j]:.3g} -> {r['rmse_after'][j]:.3g}" for j in r["joints"]))
    for w in r["dropped"]:
        print(f"dropped in the final refit: {w['effect']} on {w['joint'] or 'the arm'} ({w['reason']})")
    print(f"wrote {a.out}/diagnosis.json, params.json, report.md" + ("" if a.no_plot else " and plots"))
    print("next: " + "\n      ".join(r["next_steps"][:2]))
    print(f"cost: {meter.cost().text()}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("diagnose", help="find, name and model the physics a model misses (sim-to-real)")
    p.add_argument("--urdf", required=True, help="robot URDF (revolute joints; <dynamics> counts as nominal friction)")
    p.add_argument("--params", help="nominal parameter file (JSON or TOML, cobot-observer-params v1)")
    p.add_argument("recording", nargs="+", help="recording CSV(s) of the real arm to fit on")
    p.add_argument("--validate", nargs="+", metavar="RECORDING",
                   help="separate held-out recording(s); default: the last --holdout of each recording")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--holdout", type=float, default=0.35,
                   help="held-out fraction at the end of each recording (without --validate; default 0.35)")
    p.add_argument("--cutoff", type=float, default=10.0, help="analysis low-pass [Hz] (default 10)")
    p.add_argument("--alpha", type=float, default=0.01, help="significance level (default 0.01)")
    p.add_argument("--min-gain", type=float, default=0.02,
                   help="smallest held-out RMSE gain worth a finding [N·m] (default 0.02)")
    p.add_argument("--min-rel-gain", type=float, default=0.05,
                   help="smallest held-out RMSE gain relative to the joint's residual (default 0.05)")
    p.add_argument("--noise-floor", type=float, default=1.0,
                   help="smallest held-out RMSE gain in multiples of the joint's in-band torque noise (default 1)")
    p.add_argument("--max-delay", type=float, default=0.05, help="largest |time_delay| and torque_lag considered [s] (default 0.05)")
    p.add_argument("--effects", help="comma-separated candidate effects (default: the whole vocabulary)")
    p.add_argument("--compare", help="a parameter file to score on the same held-out data (e.g. published values)")
    p.add_argument("--force", action="store_true",
                   help="use recordings that look implausible (angles beyond two turns: degrees?)")
    p.add_argument("--no-plot", action="store_true", help="write no PNG plots (faster; the CSV/JSON outputs are the same)")
    p.set_defaults(func=_cmd_diagnose)
