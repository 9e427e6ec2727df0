"""``campaign``: a tiny spec on a Dask LocalCluster (2 processes), resumability, and the derivations."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from cobot_observer.detection.calibrate import calibrate_residuals
from cobot_observer.detection.campaign_spec import OBSERVERS, load_campaign, truth_params
from cobot_observer.detection.campaign_stats import min_detectable_force, roc, run_statistics
from cobot_observer.cli import main
from cobot_observer_core import load_model
from cobot_observer_core.params import load_params

TINY = {
    "format": "cobot-observer-campaign", "version": 1, "description": "CI: 2 trajectories x (free + 40 N)",
    "model": "cobot6r", "truth": {"friction_scale": 1.1}, "step": 0.001, "stop_time": 1.3,
    "plant": {"friction": True, "noise_qd": 0.002, "noise_tau": 0.05},
    "trajectories": {"kind": "p2p", "count": 2, "seed": 3, "span": {"deg": 25}, "t_start": 0.2,
                     "duration": [0.9, 1.0]},
    "contacts": [{"link": "wrist_1_link", "point": [0, 0, 0]}],
    "directions": [[0, 0, 1]], "forces": [40.0], "force_start": 0.5, "force_duration": 0.3,
    "noise_seeds": [1], "observer": {"K_r": 25.0, "K": 0.95}, "calibration": {"margin": 1.2, "holdout": 0.5},
}


def _spec(tmp_path, **changes):
    sp = json.loads(json.dumps(TINY))
    sp.update(changes)
    path = tmp_path / "spec.json"
    path.write_text(json.dumps(sp))
    return path


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("campaign")
    spec, out = _spec(tmp), tmp / "out"
    assert main(["campaign", str(spec), "--out", str(out), "--workers", "2"]) == 0
    return spec, out


def _rows(out):
    with open(out / "results.csv") as f:
        return list(csv.DictReader(f))


def test_runs_table_and_calibrated_parameter_files(campaign):
    spec, out = campaign
    rows = _rows(out)
    assert len(rows) == 4
    assert sorted((r["kind"], r["split"]) for r in rows) == [
        ("collision", "calibration"), ("collision", "held-out"),
        ("free", "calibration"), ("free", "held-out")]
    s = json.loads((out / "summary.json").read_text())
    assert s["execution"]["computed"] == 4 and not s["execution"]["failed"]
    model = load_campaign(spec)["_model"]
    for name, fname, comp in (("compensated", "calibrated_params.json", True),
                              ("uncompensated", "calibrated_params_uncompensated.json", False)):
        p = load_params(out / fname)
        assert p.observer["friction_compensation"] is comp
        per = s["calibration"][name]["per_joint"]
        assert p.observer["thresholds"] == {j: per[j]["threshold"] for j in model.joint_names}
        load_model(model.urdf_path, p)                     # a working observer configuration
        # calibrated on its own collision-free run: no false alarm there, by construction
        assert s["summary"][name]["false_alarms_calibration_free_runs"] == 0
    # friction compensation must make the calibrated thresholds tighter on the friction-dominated joints
    tc = s["calibration"]["compensated"]["per_joint"]
    tu = s["calibration"]["uncompensated"]["per_joint"]
    assert tc["j1"]["threshold"] < tu["j1"]["threshold"] and tc["j2"]["threshold"] < tu["j2"]["threshold"]
    for r in rows:
        if r["kind"] == "collision":          # 40 N at the wrist is far above any threshold
            assert r["compensated_alarm_in_window"] == "True"
            assert float(r["max_contact_force"]) == pytest.approx(40.0)
            # a detection needs the alarm off just before the contact; on the calibration trajectory the
            # motion before the contact is that of the calibration run itself, so it is
            assert (r["compensated_detected"] == "True") == (float(r["compensated_rho_pre"]) <= 1.0)
            if r["split"] == "calibration":
                assert r["compensated_detected"] == "True" and 0.0 < float(r["compensated_delay"]) < 0.1
        else:
            assert float(r["max_contact_force"]) == 0.0
    for f in ("roc.png", "roc_uniform.png", "min_force.png", "delays.png", "report.md"):
        assert (out / f).stat().st_size > 0


def test_roc_is_monotone_and_rerun_is_resumed(campaign, capsys):
    spec, out = campaign
    s = json.loads((out / "summary.json").read_text())
    for n in OBSERVERS:
        for key in ("roc", "roc_uniform"):
            dr, far = np.array(s[key][n]["detection_rate"]), np.array(s[key][n]["false_alarm_rate"])
            assert np.all(np.diff(dr) <= 0) and np.all(np.diff(far) <= 0)     # thresholds ascending
            assert dr[0] == 1.0 and far[-1] == 0.0
    runs = sorted((out / "runs").glob("*.npz"))
    stamps = [p.stat().st_mtime_ns for p in runs]
    before = (out / "results.csv").read_text()
    assert main(["campaign", str(spec), "--out", str(out)]) == 0
    assert "0 computed, 4 already done" in capsys.readouterr().out
    assert [p.stat().st_mtime_ns for p in runs] == stamps
    assert (out / "results.csv").read_text() == before


def test_bad_spec_and_scheduler_give_one_clear_error(tmp_path, capsys):
    bad = _spec(tmp_path, contacts=[{"link": "no_such_link"}])
    assert main(["campaign", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "contacts[0]" in capsys.readouterr().err and not (tmp_path / "o").exists()
    late = _spec(tmp_path, force_start=1.2)
    assert main(["campaign", str(late), "--out", str(tmp_path / "o")]) == 2
    assert "stop_time" in capsys.readouterr().err
    ok = _spec(tmp_path)
    assert main(["campaign", str(ok), "--out", str(tmp_path / "o"), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert "cannot connect" in capsys.readouterr().err


def test_truth_scales_friction_but_not_its_shape(tmp_path):
    sp = load_campaign(_spec(tmp_path))
    p0, p1 = load_params(sp["_params"]), load_params(truth_params(sp, tmp_path))
    e0 = next(e for e in p0.effects if e.effect == "stribeck_fourier")
    e1 = next(e for e in p1.effects if e.effect == "stribeck_fourier" and e.joint == e0.joint)
    assert e1.parameters["a_pos"] == pytest.approx(1.1 * e0.parameters["a_pos"])
    assert e1.parameters["d_pos"] == e0.parameters["d_pos"]          # nonlinear (Stribeck velocity) kept
    r0 = [e for e in p0.effects if e.effect == "rotor_inertia"]
    assert r0 == [e for e in p1.effects if e.effect == "rotor_inertia"]


def test_run_statistics_roc_and_min_force_on_known_signals():
    n, N, h = 2, 1000, 0.001
    cal = calibrate_residuals([(np.full((10, n), 1.0), np.zeros((10, n)))], ["a", "b"], margin=1.0,
                              standstill_velocity=0.05)   # rest weight 0 (moving): threshold 1.0, no widening
    contact = np.zeros(N, bool)
    contact[400:500] = True
    r = np.zeros((N, n))
    r[420:480, 1] = 3.0                         # flagged 20 ms after onset on joint b
    r[900, 0] = 0.5                             # quiet part stays below
    d = {"contact": contact, "qd_filtered": np.ones((N, n)), "r_compensated": r, "r_uncompensated": r * 0.2}
    st = run_statistics(d, {"compensated": cal, "uncompensated": cal}, h, settle=0.1)
    c, u = st["compensated"], st["uncompensated"]
    assert c["rho_det"] == pytest.approx(3.0) and c["rho_quiet"] == pytest.approx(0.5)
    assert c["detected"] and not c["false_alarm"] and c["delay"] == pytest.approx(0.020)
    assert not u["detected"] and u["delay"] is None
    assert c["rho_pre"] == 0.0
    # an alarm already on before the contact (raised by the motion) is not a detection
    r2 = r.copy()
    r2[380:420, 0] = 2.0
    d2 = dict(d, r_compensated=r2)
    c2 = run_statistics(d2, {"compensated": cal, "uncompensated": cal}, h, settle=0.1)["compensated"]
    assert c2["rho_pre"] == pytest.approx(2.0) and c2["rho_quiet"] == pytest.approx(2.0)
    assert c2["alarm_in_window"] and not c2["detected"] and c2["delay"] is None and c2["false_alarm"]
    meta = [{"kind": "collision", "split": "held-out", "link": "L", "force": 10.0},
            {"kind": "free", "split": "held-out", "link": "", "force": 0.0}]
    stats = [st, {k: {**v, "rho_quiet": 2.0, "detected": False} for k, v in st.items()}]
    rc = roc(stats, meta, "rho_det", "rho_quiet", np.array([0.1, 1.0, 2.5, 4.0]), "compensated")
    assert rc["detection_rate"] == [1.0, 1.0, 1.0, 0.0]
    assert rc["false_alarm_rate"] == [1.0, 0.5, 0.0, 0.0]   # held-out quiet peaks 0.5 and 2.0
    assert min_detectable_force(stats, meta, "compensated")["L"]["min_force"] == 10.0
    assert min_detectable_force(stats, meta, "uncompensated")["L"]["min_force"] is None


def test_committed_specs_expand():
    from cobot_observer.build import REPO
    from cobot_observer.detection.campaign_spec import expand
    for name, runs, free in (("campaign_small.json", 18, 2), ("campaign_full.json", 504, 24)):
        sp = load_campaign(REPO / "models" / "scenarios" / name)
        rs = expand(sp, ("plant", "observer"))
        assert len(rs) == runs and sum(r["kind"] == "free" for r in rs) == free
        assert len({r["key"] for r in rs}) == runs                    # every run its own result file
        assert {r["split"] for r in rs} == {"calibration", "held-out"}
        col = [r for r in rs if r["kind"] == "collision"]
        assert all(abs(np.linalg.norm(r["plant"]["force_direction"]) - 1) < 1e-12 for r in col)
        assert all(r["plant"]["force_start"] + r["plant"]["force_duration"] + sp["_settle"] <= sp["stop_time"]
                   for r in col)
