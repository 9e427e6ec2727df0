"""``cobot-observer score --urdf U [--params P] RECORDING... --labels COLUMN|EVENTS.json [--compare COL]
--out DIR``: the observer's detections against labelled touches (detection/score.py)."""
from __future__ import annotations

import shlex


def _command_line(a) -> str:
    q = shlex.quote
    parts = ["cobot-observer score", "--urdf", q(str(a.urdf))]
    if a.params:
        parts += ["--params", q(a.params)]
    parts += [q(r) for r in a.recordings] + ["--labels", q(a.labels)]
    if a.compare:
        parts += ["--compare", q(a.compare), "--compare-sign", a.compare_sign]
    parts += ["--early", f"{a.early:g}", "--late", f"{a.late:g}", "--out", q(str(a.out))]
    return " ".join(parts)


def _cmd_score(a) -> int:
    from ..detection.score import score_recordings
    s = score_recordings(a.urdf, a.params, a.recordings, labels=a.labels, compare=a.compare,
                         sign=a.compare_sign, late=a.late, early=a.early, out_dir=a.out, plot=not a.no_plot,
                         command=_command_line(a))
    n = sum(p["touches"] for p in s["episodes"]["per_recording"])
    print(f"{n} labelled touches in {len(s['recordings'])} recording(s)")
    for line in s["lines"]:
        print(line)
    print(f"wrote {a.out}/score.md, score.json" + ("" if a.no_plot else ", plots"))
    return 0


def register(sub) -> None:
    p = sub.add_parser("score", help="score the observer's detections (and a comparison column) against "
                                     "labelled touches")
    p.add_argument("--urdf", required=True, help="robot URDF (revolute joints)")
    p.add_argument("--params", help="parameter file (e.g. written by calibrate)")
    p.add_argument("recordings", nargs="+", metavar="RECORDING", help="recording CSVs with touches")
    p.add_argument("--labels", required=True, metavar="COLUMN|EVENTS.json",
                   help="the touches: a label column of the recordings (nonzero = touch) or an events file "
                        "({\"files\": {name: {\"intervals\": [[start, end], ...]}}})")
    p.add_argument("--compare", metavar="COLUMN",
                   help="also score this column (COLUMN[1..n], e.g. tau_ext_vendor) at its lowest level free "
                        "of false events")
    p.add_argument("--compare-sign", choices=("auto", "1", "-1"), default="auto",
                   help="sign applied to the comparison column for plots and report (auto: that of its "
                        "correlation with the residual; Franka's tau_ext is -1); detection uses |x|")
    p.add_argument("--early", type=float, default=0.1,
                   help="a flag rising up to this long [s] before a touch's first labelled sample finds it (0.1; "
                        "a label may lag the contact)")
    p.add_argument("--late", type=float, default=0.3,
                   help="a flag rising up to this long [s] after a touch's last labelled sample finds it (0.3)")
    p.add_argument("--out", required=True, help="output folder (score.md, score.json, plots)")
    p.add_argument("--no-plot", action="store_true", help="write no plots")
    p.set_defaults(func=_cmd_score)
