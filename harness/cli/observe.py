"""``cobot-observer observe --urdf U [--params P] RECORDING --out DIR [--no-plot]``."""
from __future__ import annotations


def _cmd_observe(a) -> int:
    from ..detection.observe import observe

    s = observe(a.urdf, a.params, a.recording, a.out, plot=not a.no_plot)
    ev = s["events"]
    print(f"{s['samples']} samples, {len(ev)} collision event(s); "
          + ", ".join(f"{j}: max|r| {v['max_abs']:.3g} N·m" for j, v in s["per_joint"].items()))
    if s.get("advice"):
        print(s["advice"])
    print(f"wrote {a.out}/residual.csv, summary.json" + ("" if a.no_plot else ", residual.png"))
    return 0


def _add_model_args(p, required: bool = True):
    p.add_argument("--urdf", required=required, help="robot URDF (revolute joints)")
    p.add_argument("--params", help="parameter file (JSON or TOML, cobot-observer-params v1)")


def register(sub) -> None:
    p = sub.add_parser("observe", help="run the observer over a recording CSV")
    _add_model_args(p)
    p.add_argument("recording", help="CSV: time,q[1..n],qd[1..n],tau[1..n]")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--no-plot", action="store_true", help="write no PNG plots (faster; the CSV/JSON outputs are the same)")
    p.set_defaults(func=_cmd_observe)
