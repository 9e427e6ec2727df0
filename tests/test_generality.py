"""URDFs and recordings the project did not make: the shared Panda and UR10e (skip if absent)."""
import json
import subprocess
import sys

from conftest import shared

from cobot_observer.cli import main


def test_panda_build_validate_observe(tmp_path, capsys):
    urdf = shared("panda_gaz", "panda.urdf")
    rec = shared("panda_gaz", "exciting_traj_1.csv")
    assert main(["build", "--urdf", str(urdf), "--out", str(tmp_path / "b")]) == 0
    for fmu in ("CollisionObserver_panda.fmu", "ArmPlant_panda.fmu"):
        cp = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(tmp_path / "b" / fmu)],
                            capture_output=True, text=True)
        assert cp.returncode == 0, cp.stdout + cp.stderr
    assert main(["observe", "--urdf", str(urdf), str(rec), "--out", str(tmp_path / "o"), "--no-plot"]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["joints"] == [f"panda_joint{i}" for i in range(1, 8)]
    assert s["samples"] > 20000


def test_ur10e_observe_flags_pushes(tmp_path, capsys):
    urdf = shared("ur10e", "ur10e.urdf")
    rec = shared("ur10e", "recordings", "20_01_22-push_pose_1.csv")
    assert main(["observe", "--urdf", str(urdf), str(rec), "--out", str(tmp_path / "o")]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    # the pushes near t = 5, 8.5 and 12.8 s load the shoulder and elbow far above 7 N.m
    starts = [e["start"] for e in s["events"] if "shoulder_lift_joint" in e["joints"]]
    for t_push in (5.0, 8.5, 12.8):
        assert any(abs(t0 - t_push) < 1.0 for t0 in starts), starts


def test_prefilter_study_quick(tmp_path):
    from cobot_observer.studies.prefilter import run_study, write_study
    rows = run_study(rates=(200.0,), taus=(0.0, 0.05), stop_time=6.0, progress=False)
    write_study(tmp_path, rows)
    assert len(rows) == 4 and (tmp_path / "prefilter.png").is_file()
    by = {(r["filter_tau"], r["friction_velocity"]): r for r in rows}
    # without a filter the two friction evaluation points are the same computation
    assert by[(0.0, "raw")]["max_quiet"] == by[(0.0, "filtered")]["max_quiet"]
    # with the filter, evaluating friction on the filtered velocity distorts it near reversals
    assert by[(0.05, "raw")]["rms_near_reversal"] < by[(0.05, "filtered")]["rms_near_reversal"]
