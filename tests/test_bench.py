"""``cobot-observer bench --quick``: structure and internal consistency of bench.json (never timings)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from cobot_observer.bench.measure import QUICK
from cobot_observer.bench.steppers import build_trivial_fmu
from cobot_observer.cli import main


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "out"
    assert main(["bench", "--quick", "--out", str(out)]) == 0
    return out, json.loads((out / "bench.json").read_text())


def _finite_pos(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


@pytest.mark.parametrize("bulk", [False, True])
def test_trivial_fmu_has_the_observer_interface(tmp_path, bulk):
    from fmpy import read_model_description
    md = read_model_description(str(build_trivial_fmu(7, tmp_path, bulk=bulk)))
    kinds = [(v.type, v.causality) for v in md.modelVariables]
    assert kinds.count(("Real", "input")) == 21
    assert kinds.count(("Real", "output")) == 14
    assert kinds.count(("Boolean", "output")) == 17
    names = {v.name for v in md.modelVariables}
    assert {"q[7]", "qd[1]", "tau[7]", "r[7]", "tau_f[1]", "collision", "contact[7]", "fault"} <= names


def test_fmu_step_section(bench):
    _, b = bench
    assert b["format"] == "cobot-observer-bench" and b["quick"] is True
    for name, n in (("cobot6r", 6), ("iiwa14", 7)):
        s = b["fmu_step"][name]
        assert s["joints"] == n
        assert s["interface"] == {"real_inputs": 3 * n, "real_outputs": 2 * n, "boolean_outputs": 2 * n + 3}
        # the FMU and the direct call must compute the same thing for the comparison to mean anything
        assert s["fmu_vs_direct_max_abs_diff_r"] < 1e-9
        assert s["compiled_vs_numpy_max_abs_diff_r"] < 1e-9
        # the timed FMU runs the compiled step (CI installs a compiler); its twin the numpy one
        assert s["observer_step"].startswith("observer step: compiled")
        assert s["observer_step_numpy"].startswith("observer step: numpy reference")
        for k in ("fmu", "fmu_numpy", "direct_compiled", "direct", "trivial_fmu", "trivial_bulk_fmu",
                  "pinocchio"):
            t = s[k]
            assert t["rounds"] == QUICK.fmu_rounds
            assert _finite_pos(t["min_us"]) and t["min_us"] <= t["median_us"] <= t["max_us"]
        # a ratio of per-round ratios lies between the extreme ratios of the two series
        r = s["ratios"]["fmu_over_trivial_fmu"]
        lo = s["fmu"]["min_us"] / s["trivial_fmu"]["max_us"]
        hi = s["fmu"]["max_us"] / s["trivial_fmu"]["min_us"]
        assert lo * (1 - 1e-9) <= r <= hi * (1 + 1e-9)


def test_native_step_section(bench):
    _, b = bench
    for name, n in (("cobot6r", 6), ("iiwa14", 7)):
        s = b["native_step"][name]
        assert s["joints"] == n and s["observer_step"].startswith("observer step: native")
        assert s["native_vs_pythonfmu_max_abs_diff_r"] < 1e-9
        assert s["collision_stream"]["collision_at_end"] and s["collision_stream"]["contact_link_at_end"] == n - 1
        for k in ("native", "native_collision", "trivial_native", "pythonfmu"):
            assert s[k]["rounds"] == QUICK.fmu_rounds and _finite_pos(s[k]["median_us"])


def test_offline_cosim_memory_sections(bench):
    _, b = bench
    o = b["offline"]
    assert o["joints"] == 7 and o["samples"] == QUICK.offline_samples
    assert o["samples_per_s"] == pytest.approx(1e6 / o["run_offline"]["median_us"], rel=1e-9)
    assert math.isfinite(o["max_abs_r_consistent_data"])
    for name, obs in (("paper_sim1", 1), ("paper_sim2_iiwa", 2), ("paper_sim1_plant_only", 0)):
        c = b["cosim"][name]
        assert c["observers"] == obs and c["simulated_s"] == QUICK.cosim_stop
        assert c["steps"] == round(QUICK.cosim_stop / c["step_s"]) + 1
        assert c["realtime_factor"] == pytest.approx(c["simulated_s"] / c["wall_s_median"])
    m = b["memory"]
    steps = [s for s, _ in m["rss_samples"]]
    assert steps[0] == 0 and steps[-1] == QUICK.memory_steps and np.all(np.diff(steps) > 0)
    assert all(_finite_pos(r) for _, r in m["rss_samples"])
    assert m["rss_end_bytes"] == m["rss_samples"][-1][1]


def test_targets_and_report(bench):
    out, b = bench
    rows = b["targets"]
    assert len(rows) == 7
    for t in rows:
        assert isinstance(t["pass"], bool) and math.isfinite(t["measured"])
        if not t["what"].startswith("memory"):
            ok = t["measured"] <= t["target"] if t["op"] == "<=" else t["measured"] >= t["target"]
            assert t["pass"] == ok
    assert rows[0]["measured"] == b["fmu_step"]["iiwa14"]["ratios"]["fmu_over_trivial_fmu"]
    assert rows[3]["measured"] == b["cosim"]["paper_sim1"]["realtime_factor"]
    for p in b["profile"].values():
        assert sum(g["share"] for g in p["by_group"]) == pytest.approx(1.0, abs=1e-6)
        assert p["top_functions"]
    md = (out / "bench.md").read_text()
    assert md.count("**PASS**") + md.count("**FAIL**") == 7
    assert rows[6]["measured"] == b["native_step"]["iiwa14"]["ratios"]["native_over_trivial_native"]
    assert "cobot-observer bench --quick" in md
