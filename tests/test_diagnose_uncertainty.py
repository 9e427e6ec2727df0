"""Reported uncertainties against the spread over noise seeds when the truth is in the vocabulary.

Issue 12 item 7: a reported standard deviation must agree with how much the estimate really moves
when only the sensor noise changes. Here the plant carries two effects the vocabulary can name (viscous
friction on j2, a torque offset on j5) and four recordings differ only in their noise seed. The
seed spread of each magnitude must be within a factor 4 of the median reported sigma, both ways
(tests/test_diagnose_unexplained.py checks the misspecified case, where sigma may only be larger).
"""
from __future__ import annotations

import numpy as np
import pytest
from test_diagnose import _value, lab, run  # noqa: F401  (lab is a fixture)

SEEDS = (11, 12, 13, 14)
TRUTH = [("viscous_friction", "j2", {"fv": 2.0}, "fv"), ("torque_offset", "j5", {"offset": 0.5}, "offset")]
FACTOR = 4.0


@pytest.fixture(scope="module")
def seeds(lab):
    out = []
    for s in SEEDS:
        rec = lab["record"](f"sigma_s{s}", [{"effect": e, "joint": j, "parameters": p} for e, j, p, _ in TRUTH],
                            seed=s)
        out.append(run(lab, rec, f"sigma_s{s}"))
    return out


def test_reported_sigma_matches_the_seed_spread_in_vocabulary(seeds):
    rows = []
    for effect, joint, true, key in TRUTH:
        found = [next(f for f in r["findings"] if (f["effect"], f["joint"]) == (effect, joint)) for r in seeds]
        x = np.array([_value(f, key) for f in found])
        sd = np.array([f["uncertainty"][key]["std"] for f in found])
        spread, sigma = float(np.std(x, ddof=1)), float(np.median(sd))
        rows.append(f"{effect}:{joint}.{key} mean {x.mean():.5g} (true {true[key]:g}) spread {spread:.3g} "
                    f"sigma {sigma:.3g} ratio {sigma / spread:.2f}")
        assert spread <= FACTOR * sigma, rows[-1]          # not overconfident
        assert sigma <= FACTOR * spread, rows[-1]          # not uselessly wide
        assert abs(x.mean() - true[key]) <= 0.05 * abs(true[key]), rows[-1]
    print("\n[sigma vs seed spread] " + "; ".join(rows))
