"""``cobot-observer campaign SPEC --out DIR [--scheduler tcp://...] [--workers N]``."""
from __future__ import annotations

import shlex


def _cmd_campaign(a) -> int:
    from pathlib import Path

    from ..detection.campaign import run_campaign
    from ..detection.campaign_report import LABELS
    from ..detection.campaign_spec import OBSERVERS
    from ..errors import UserError
    if Path(a.out).exists() and not Path(a.out).is_dir():
        raise UserError(f"--out {a.out} exists and is not a folder")

    command = " ".join(["cobot-observer campaign", shlex.quote(a.spec), "--out", shlex.quote(a.out)]
                       + (["--scheduler", a.scheduler] if a.scheduler else [])
                       + ([] if a.scheduler else ["--workers", str(a.workers)]))
    summary, ex = run_campaign(a.spec, a.out, scheduler=a.scheduler, workers=a.workers, command=command)
    print(f"{summary['runs_present']}/{summary['runs_total']} runs ({ex.done} computed, "
          f"{ex.skipped} already done, {len(ex.failed)} failed) on {ex.where}")
    for n in OBSERVERS:
        s = summary["summary"][n]
        fa = (f"{s['false_alarms_held_out']}/{s['held_out_runs']} held-out runs with a false alarm "
              f"({s['false_alarms_held_out_free']}/{s['held_out_free_runs']} of the collision-free ones)"
              if s["held_out_runs"] else "no held-out runs")
        det = (f"{s['detected']}/{s['collision_runs']} collisions detected" if s["collision_runs"]
               else "no collisions")
        print(f"[{LABELS[n]}] {det}, {fa}")
    for f in ex.failed:
        print(f"cobot-observer: error: run {f['key']} failed: {f['error']}")
    print(f"wrote {a.out}/results.csv, calibrated_params.json, summary.json, report.md, roc.png")
    return 1 if ex.failed else 0


def register(sub) -> None:
    p = sub.add_parser("campaign",
                       help="many co-simulations on a Dask cluster: thresholds, ROC, minimum force")
    p.add_argument("spec", help="campaign spec JSON (models/scenarios/campaign_*.json)")
    p.add_argument("--out", required=True,
                   help="output folder (runs/ inside it makes the campaign resumable)")
    p.add_argument("--scheduler", help="address of a running Dask scheduler (tcp://host:8786); "
                                       "default: a LocalCluster. Workers must see the FMU paths and have "
                                       "cobot-observer installed")
    p.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    p.set_defaults(func=_cmd_campaign)
