"""``cobot-observer cosim SCENARIO --out DIR``."""
from __future__ import annotations


def _cmd_cosim(a) -> int:
    from ..cosim.scenarios import run_scenario

    s = run_scenario(a.scenario, a.out, stop_time=a.stop_time, step=a.step, plot=not a.no_plot,
                     ssp_check=a.ssp_check, overrides=a.set)
    if "fmpy_check" in s.get("ssp", {}):
        c = s["ssp"]["fmpy_check"]
        print(f"SSP via fmpy: max |r - r_fmpy| = {c['max_abs_diff']:.3g} N·m after t={c['compared_from_t']} s "
              f"({c['rows_compared']} rows; max |r| {c['max_abs_r']:.3g})")
    for name, o in s["observers"].items():
        print(f"[{name}] detected={o['detected']} delay={o['detection_delay']} "
              f"false_alarms={o['false_alarms']} clean_threshold={o['clean_threshold']:.3g} "
              f"detected_at_clean_threshold={o['detected_at_clean_threshold']}")
    print(f"wrote {a.out}/result.csv, summary.json, system.ssp and plots")
    return 0


def register(sub) -> None:
    p = sub.add_parser("cosim", help="co-simulate ArmPlant + CollisionObserver FMUs for a scenario")
    p.add_argument("scenario", help="scenario JSON (models/scenarios/)")
    p.add_argument("--out", required=True, help="output folder (result.csv, summary.json, system.ssp, plots)")
    p.add_argument("--stop-time", type=float, help="override the scenario's stop time [s]")
    p.add_argument("--step", type=float, help="override the communication step [s]")
    p.add_argument("--no-plot", action="store_true", help="write no PNG plots (faster; the CSV/JSON outputs are the same)")
    p.add_argument("--ssp-check", action="store_true",
                   help="also simulate the written system.ssp with fmpy's SSP master and compare")
    p.add_argument("--set", action="append", metavar="KEY=JSON",
                   help="override a parameter: plant.NAME=..., observer.NAME=... or observers.OBS.NAME=... "
                        "(e.g. --set 'plant.force_direction=[1,0,0]')")
    p.set_defaults(func=_cmd_cosim)
