"""Regenerate only the real-UR10e push section of docs/collision_force/ (table3.md, summary.json).

The section depends on ``docs/diagnosis_ur10e/params.json``; when that diagnosis is regenerated, this reruns the
same check ``cobot-observer collision-force --ur10e`` runs (``detection.ur10e_pushes.push_check``) and writes
its section with the same code, without rerunning the simulated Table 3 sweep (which does not depend on it).

    python scripts/refresh_ur10e_pushes.py ../shared/data/ur10e
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from cobot_observer.detection.ur10e_pushes import markdown, push_check

HEAD = "## The real UR10e: pushes at each observer's clean threshold"


def main(argv=None) -> int:
    data = Path((argv or sys.argv[1:] or ["../shared/data/ur10e"])[0])
    out = Path(__file__).resolve().parents[1] / "docs" / "collision_force"
    u = push_check(data)
    md = (out / "table3.md").read_text()
    cut = md.index(HEAD) if HEAD in md else len(md)
    (out / "table3.md").write_text(md[:cut] + "\n".join(markdown(u)))
    s = json.loads((out / "summary.json").read_text())
    s["ur10e_pushes"] = u
    (out / "summary.json").write_text(json.dumps(s, indent=2, default=float) + "\n")
    print("\n".join(markdown(u)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
