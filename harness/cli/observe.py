"""``cobot-observer observe --urdf U [--params P] RECORDING --out DIR [--no-plot]``."""
from __future__ import annotations


def _cmd_observe(a) -> int:
    from ..detection.observe import event_text, observe

    s = observe(a.urdf, a.params, a.recording, a.out, plot=not a.no_plot, strict=a.strict, rate=a.rate)
    ev = s["events"]
    print(f"{s['samples']} samples, {len(ev)} collision event(s) (latched), {len(s['contact_events'])} contact "
          "episode(s); " + ", ".join(f"{j}: max|r| {v['max_abs']:.3g} N·m" for j, v in s["per_joint"].items()))
    for kind, events in (("collision event", ev), ("contact episode", s["contact_events"])):
        for e in events:            # summary.json's "end" of such an event is the last sample, not a fall
            if e["still_flagged_at_end"]:
                print(event_text(e, kind))
    print("detection level as external torque (threshold / K; blind zone at rest / K) [N·m]: "
          + ", ".join(f"{j} {v['threshold_external_torque']:.3g}; {v['blind_zone_at_rest_external_torque']:.3g}"
                      for j, v in s["detection_levels"].items()))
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
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="the recording's sample rate: its median time step must be 1/HZ (within 25 %%)")
    p.add_argument("--strict", action="store_true",
                   help="refuse a recording whose units look wrong (time in ms, deg/s, qd not the "
                        "derivative of q) instead of warning")
    p.set_defaults(func=_cmd_observe)
