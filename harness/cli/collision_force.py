"""``cobot-observer collision-force [--quick] --out DIR`` (the paper's Table 3 experiment)."""
from __future__ import annotations


def _cmd(a) -> int:
    from pathlib import Path

    from ..detection.collision_force import read_forces, run_sweep, write_outputs
    from ..outputs import staged_output

    if a.from_csv:
        rows = read_forces(Path(a.from_csv))
    else:
        rows = run_sweep(a.quick, workers=a.workers, reps=a.reps)
    with staged_output(a.out) as stage:
        s = write_outputs(stage, rows)
    for n in s["notes"]:
        print("-", n)
    print(f"wrote {a.out}/forces.csv, table3.md, force_vs_speed.png, summary.json ({s['runs']} runs)")
    return 0


def register(sub) -> None:
    p = sub.add_parser("collision-force", help="Table 3: peak contact force vs TCP speed, threshold, "
                       "friction compensation and direction")
    p.add_argument("--out", required=True, help="output folder (forces.csv, table3.md, force_vs_speed.png)")
    p.add_argument("--quick", action="store_true", help="reduced sweep (2 speeds, 2 thresholds, 2 directions, 1 rep)")
    p.add_argument("--reps", type=int, help="repetitions per cell (default 10, quick 1)")
    p.add_argument("--workers", type=int, default=2, help="parallel processes")
    p.add_argument("--from-csv", help="rebuild table and plot from an existing forces.csv (no simulation)")
    p.set_defaults(func=_cmd)
