"""docs/latency/README.md from the studies' JSON (so the numbers there are the committed ones).

    .venv/bin/python -m cobot_observer.studies.latency_readme --out docs/latency
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def _ms(x) -> str:
    return "missed" if x is None else f"{x:.0f}"


def _med(xs) -> str:
    v = [x for x in xs if x is not None]
    return f"{np.median(v):.0f}" if v else "-"


def _roc_rows(rows: dict, key: str, n: int) -> list[str]:
    out = ["| scale s | " + " | ".join(f"{k} ({v['setting']})" for k, v in rows.items()) + " |",
           "|---|" + "---|" * len(rows)]
    scales = [r["scale"] for r in next(iter(rows.values()))["roc"]]
    for i, s in enumerate(scales):
        if s in (0.6, 0.8, 1.0, 1.2, 1.5, 2.0, 3.0):
            out.append(f"| {s:g} | " + " | ".join(f"{v['roc'][i][key]}/{n}, {v['roc'][i]['held_out_false_alarms']} FA"
                                                for v in rows.values()) + " |")
    return out


def render(u: dict, p: dict) -> str:
    ur = u["compared"]
    L = ["# Detection delay per observer type and setting (issue 14)", "",
         "Regenerate (repository root; needs `../shared/data/ur10e/`; about "
         f"{(u['runtime_s'] + p['runtime_s']) / 60:.0f} min on 2 cores):", "", "```sh",
         ".venv/bin/python -m cobot_observer.studies.latency --out docs/latency        # UR10e",
         ".venv/bin/python -m cobot_observer.studies.latency_plant --out docs/latency  # ArmPlant",
         ".venv/bin/python -m cobot_observer.studies.latency_readme --out docs/latency # this file", "```", "",
         "Both tune with `detection/tune.py`, the code of `cobot-observer calibrate --tune`: 45 settings (momentum "
         "observer `K_r` 10..400 1/s x `filter_tau` 0..0.05 s; Kalman observer bandwidth 25..400 rad/s x `filter_tau` "
         "0, 0.01, 0.02 s, noise estimated from the data), each calibrated by calibrate's rule (margin 1.2), asked to "
         "flag torque steps of 1.5x the paper setting's threshold added to the tuning recordings (12 onsets per "
         "recording x joints x both signs, at rest and moving), and checked for false alarms with each tuning "
         "recording left out of the calibration in turn. The choice: the lowest mean delay (a miss counts as "
         "500 ms) among settings with no more left-out false alarms than the paper's setting "
         "(momentum, K_r = 25 1/s, filter_tau = 0.05 s), which is the reference in every table.", "",
         "## Real UR10e (100 Hz, jittered time stamps, current-based torques)", "",
         f"Tuning: the eight free-motion recordings of `docs/calibration_ur10e` ({u['tuning']['seconds']:.0f} s). "
         "Held out: `20_02_05-20sec_12harm.csv`, `20_02_19_14harm50sec.csv` (false-alarm events) and "
         f"`20_01_22-push_pose_1.csv`: {len(u['bursts'])} pushes found from the torque alone "
         "(`calibrate.torque_bursts`), delay = burst onset -> first collision flag.", "",
         "| | setting | tuning: mean delay [ms] | tuning: median [ms] | tuning: missed | left-out FA | held-out FA "
         "events | delay per push [ms] |", "|---|---|---|---|---|---|---|---|"]
    sets = {e["setting"]: e for e in u["tuning"]["settings"] + [u["tuning"]["reference"]]}
    for k, v in ur.items():
        cv = sets.get(v["setting"], {}).get("cv_false_alarms", "-")
        L.append(f"| {k} | {v['setting']} | {v['tuning_score_ms']:.0f} | {v['tuning_median_delay_ms']:.0f} | "
                 f"{v['tuning_missed']}/{v['tuning_contacts']} | {cv} | {v['held_out_false_alarm_events']} | "
                 + ", ".join(_ms(x) for x in v["push_delays_ms"]) + " |")
    same = ur["tuned"]["setting"] == ur["paper"]["setting"]
    L += ["", ("**The tuned setting is the paper's**: on these noisy current-based torques no setting of the grid "
               "is faster on the stated contacts; every faster one needs a higher clean threshold and misses more of "
               "them (curve). The tuned observer is therefore not faster than the paper's here, at equal held-out "
               "false alarms. `fastest median` is the setting quickest on the contacts it does flag: it misses most.")
          if same else "The tuned setting differs from the paper's: see the table.", "",
          "![UR10e: delay vs clean threshold](ur10e_tune_curve.png)", "",
          "ROC (each setting's calibrated thresholds x s; raw crossings; pushes flagged / held-out false-alarm events):",
          ""]
    L += _roc_rows(ur, "pushes_flagged", len(u["bursts"]))
    L += ["", "![UR10e ROC](ur10e_roc.png) ![UR10e push delays](ur10e_push_delays.png)", ""]
    for tag, v in p["rates"].items():
        rate = tag.split("_")[1]
        c = v["specs"]["contact"]
        L += [f"## ArmPlant, {rate} (cobot6r, LuGre stick-slip truth `models/cobot6r/plant_stick_slip.json`)", "",
              f"Tuning: {len(v['specs']['tune'])} free runs of {v['specs']['tune'][0]['duration']:g} s (one holds a pose); "
              f"held out: {len(v['specs']['held'])} free runs; {len(c)} contact runs, 0.5 s force pulses at known onsets "
              "(the plant's contact force): " + ", ".join(f"{s['force'][2]:g} N on {s['force'][0]}"
                                                         + (" (holding)" if s.get("hold") else "") for s in c)
              + ". Torque noise 0.05 N·m (a torque-sensing arm), the observer's friction model is not the plant's.", "",
              "| | setting | tuning: mean delay [ms] | tuning: missed | left-out FA | held-out FA events | alarms "
              "before the contact | delay per contact [ms] | median |", "|---|---|---|---|---|---|---|---|---|"]
        sets = {e["setting"]: e for e in v["settings"] + [v["reference"]]}
        for k, r in v["compared"].items():
            L.append(f"| {k} | {r['setting']} | {r['tuning_score_ms']:.0f} | {r['tuning_missed']}/{r['tuning_contacts']} | "
                     f"{sets.get(r['setting'], {}).get('cv_false_alarms', '-')} | {r['held_out_false_alarm_events']} | "
                     f"{r['alarms_before_contact']} | " + ", ".join(_ms(x) for x in r["contact_delays_ms"])
                     + f" | {_med(r['contact_delays_ms'])} |")
        L += ["", f"![{tag} curve]({tag}_tune_curve.png) ![{tag} ROC]({tag}_roc.png)", "",
              "ROC (contacts flagged / held-out false-alarm events):", ""]
        L += _roc_rows(v["compared"], "contacts_flagged", len(c))
        L.append("")
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/latency")
    out = Path(ap.parse_args(argv).out)
    u = json.loads((out / "ur10e.json").read_text())
    p = json.loads((out / "plant.json").read_text())
    text = render(u, p)
    notes = out / "FINDINGS.md"
    (out / "README.md").write_text(text + ("\n" + notes.read_text() if notes.is_file() else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
