"""Real touches on a Panda holding a pose, scored against the glove's labels (docs/panda_touches/, issue 25).

    .venv/bin/python -m cobot_observer.studies.panda_touches --out docs/panda_touches

Data: the four shared recordings ``../shared/data/panda_touches/`` (one pose each, 15-16 touches
each, a label column and the robot's own estimate ``tau_ext_vendor[1..7]``), nominal model
``panda_gaz/panda.urdf``. Every case runs the two commands a user runs:

1. ``calibrate --tune --touch-free events.json`` on the *tuning* recordings: thresholds and the
   observer setting from their touch-free parts only (0.1 s before to 1 s after each touch left out);
2. ``score`` on the *scored* recordings: per touch found or not and its delay from the label's
   start, false events, the same for ``tau_ext_vendor`` at its lowest level free of false events on
   the scored recordings (chosen with their labels: the vendor's best case).

Cases, each with the rest bias (``--rest-bias 1``) and without: ``all`` (tuned on the touch-free
parts of all four, scored on all four: poses seen, touches not), the pose transfer (tuned on two
recordings, scored on the other two, both ways; pooled over the four scored recordings) and leave one
out (``loo``: tuned on three, scored on the fourth, each in turn; pooled).
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from ..cli.main import main as cli

DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data"
RECS = ("link2_f4.csv", "link4_d5.csv", "link5_c6.csv", "link7_a5.csv")
SPLITS = {"all": (RECS, RECS),
          "transfer_24_to_57": (RECS[:2], RECS[2:]),
          "transfer_57_to_24": (RECS[2:], RECS[:2]),
          **{f"loo_{r.split('_')[0]}": (tuple(x for x in RECS if x != r), (r,)) for r in RECS}}
VARIANTS = {"bias": ["--rest-bias", "1"], "plain": []}


def run_case(out: Path, tune_on, score_on, extra: list[str], plots: bool) -> dict:
    """calibrate --tune on ``tune_on`` (touch-free parts), score on ``score_on``; score.json."""
    rel = Path(os.path.relpath(DATA))              # the commands in the reports name relative paths
    root, urdf = rel / "panda_touches", str(rel / "panda_gaz" / "panda.urdf")
    events = str(root / "events.json")
    params = out / "tuned.json"
    rc = cli(["calibrate", "--urdf", urdf, *[str(root / r) for r in tune_on], "--tune", *extra,
              "--touch-free", events, "--out", str(params), "--report", str(out / "tune")])
    if rc:
        raise SystemExit(f"calibrate failed ({rc}) for {out}")
    rc = cli(["score", "--urdf", urdf, "--params", str(params), *[str(root / r) for r in score_on],
              "--labels", events, "--compare", "tau_ext_vendor", "--out", str(out / "score")]
             + ([] if plots else ["--no-plot"]))
    if rc:
        raise SystemExit(f"score failed ({rc}) for {out}")
    return json.loads((out / "score" / "score.json").read_text())


def pooled(scores: list[dict], key: str) -> dict:
    """Found, touches, false events and median delay over several score.json (one flag)."""
    per_touch = [p for s in scores for p in s[key]["per_touch"]]
    delays = [p["delay_s"] for p in per_touch if p["found"]]
    return {"touches": len(per_touch), "found": sum(p["found"] for p in per_touch),
            "false_events": sum(len(s[key]["false_events"]) for s in scores),
            "median_delay_ms": float(1e3 * np.median(delays)) if delays else None}


def summary_table(results: dict[str, dict[str, list[dict]]]) -> list[str]:
    rows = ["| case | rest bias | flag | found | false events | median delay [ms] |",
            "|---|---|---|---|---|---|"]
    for case, by_variant in results.items():
        for variant, scores in by_variant.items():
            for key, name in (("episodes", "contact episodes"), ("latched", "latched collision"),
                              ("compare", "tau_ext_vendor")):
                if key == "compare" and variant != "bias":
                    continue       # the vendor's column does not depend on our variant
                p = pooled(scores, key)
                d = "–" if p["median_delay_ms"] is None else f"{p['median_delay_ms']:.0f}"
                vb = "–" if key == "compare" else ("1 s" if variant == "bias" else "off")
                rows.append(f"| {case} | {vb} | {name} | {p['found']}/{p['touches']} | {p['false_events']} "
                            f"| {d} |")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, type=Path)
    a = ap.parse_args(argv)
    if not all((DATA / "panda_touches" / r).is_file() for r in RECS):
        raise SystemExit(f"the panda_touches recordings are not under {DATA / 'panda_touches'}")
    results: dict[str, dict[str, list[dict]]] = {}
    t0 = time.time()
    for case, (tune_on, score_on) in SPLITS.items():
        for variant, extra in VARIANTS.items():
            s = run_case(a.out / case / variant, tune_on, score_on, extra,
                         plots=(case == "all" and variant == "plain"))
            print(f"[{time.time() - t0:.0f} s] {case} {variant}:", *s["lines"], sep="\n  ", flush=True)
            key = case.split("_")[0]
            results.setdefault(key, {}).setdefault(variant, []).append(s)
    table = summary_table(results)
    (a.out / "summary.json").write_text(json.dumps(
        {c: {v: {k: pooled(ss, k) for k in ("episodes", "latched", "compare")} for v, ss in bv.items()}
         for c, bv in results.items()}, indent=1))
    (a.out / "summary.md").write_text("\n".join(table) + "\n")
    print("\n".join(table))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
