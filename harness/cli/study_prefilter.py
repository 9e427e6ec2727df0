"""``cobot-observer study-prefilter --out DIR``: measure the prefilter at 100 Hz and 1 kHz."""
from __future__ import annotations


def _cmd(a) -> int:
    from ..outputs import staged_output
    from ..studies.prefilter import run_study, write_study

    rows = run_study(stop_time=a.stop_time)
    with staged_output(a.out) as stage:
        write_study(stage, rows)
    print((__import__("pathlib").Path(a.out) / "prefilter.md").read_text().split("## Reading")[1])
    return 0


def register(sub) -> None:
    p = sub.add_parser("study-prefilter", help="residual vs prefilter tau and friction evaluation point")
    p.add_argument("--out", required=True, help="output folder (prefilter.md and plots)")
    p.add_argument("--stop-time", type=float, default=12.0, help="length of each simulated run [s] (default 12)")
    p.set_defaults(func=_cmd)
