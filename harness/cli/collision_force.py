"""``cobot-observer collision-force [--quick] [--ur10e DATA] --out DIR`` (the paper's Table 3 experiment)."""
from __future__ import annotations


def _cmd(a) -> int:
    from pathlib import Path

    from ..detection.collision_force import run_sweep
    from ..detection.collision_force_io import load_sweep
    from ..detection.table3_report import write_outputs
    from ..errors import UserError
    from ..outputs import check_output_dir, staged_output

    for name in ("reps", "workers"):
        v = getattr(a, name)
        if v is not None and v < 1:
            raise UserError(f"--{name} must be at least 1, got {v}")
    check_output_dir(Path(a.out))
    ur10e = None
    if a.ur10e:
        from ..detection.ur10e_pushes import push_check
        ur10e = push_check(a.ur10e)
    res = load_sweep(Path(a.from_csv)) if a.from_csv else run_sweep(a.quick, workers=a.workers, reps=a.reps)
    with staged_output(a.out) as stage:
        s = write_outputs(stage, res, ur10e=ur10e)
    print("clean thresholds: " + ", ".join(f"{k} {v:g} N·m" for k, v in s["clean_threshold"].items()))
    for n in s["notes"]:
        print("-", n)
    print(f"wrote {a.out}/forces.csv, free_runs.csv, table3.md, force_vs_speed.png, summary.json "
          f"({s['runs']} impacts, {s['free_runs']} collision-free runs)")
    return 0


def register(sub) -> None:
    p = sub.add_parser("collision-force", help="Table 3: peak contact force vs TCP speed, threshold, "
                       "friction compensation and direction")
    p.add_argument("--out", required=True, help="output folder (forces.csv, table3.md, force_vs_speed.png)")
    p.add_argument("--quick", action="store_true", help="reduced sweep (2 speeds, 2 thresholds, 3 directions, 1 rep; "
                   "same structure: collision-free runs, clean thresholds, fixed and clean impacts)")
    p.add_argument("--reps", type=int, help="repetitions per cell (default 10, quick 1)")
    p.add_argument("--workers", type=int, default=2, help="parallel processes")
    p.add_argument("--from-csv", help="rebuild table and plot from an existing forces.csv (no simulation; "
                   "free_runs.csv and summary.json are read from the same folder)")
    p.add_argument("--ur10e", metavar="DATA", help="also check the real UR10e pushes (DATA = ../shared/data/ur10e): "
                   "detection delay and margin with and without compensation, each at its clean threshold")
    p.set_defaults(func=_cmd)
