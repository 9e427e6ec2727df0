"""CLI: observe/build happy paths and every bad-input class (one clear error, exit != 0, nothing written)."""
import json
import re

import numpy as np
import pytest

from cobot_observer.cli import main
from cobot_observer.recording import recording_columns, write_csv


def _rec(path, n=2, N=300, dt=0.002, bump=None, scale=1.0):
    t = np.arange(N) * dt
    q = scale * 0.3 * np.sin(np.outer(t, np.arange(1, n + 1)))
    qd = scale * 0.3 * np.arange(1, n + 1) * np.cos(np.outer(t, np.arange(1, n + 1)))
    tau = np.zeros((N, n))
    write_csv(path, recording_columns(t, q, qd, tau))
    return path


def _run(capsys, *args):
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_observe_writes_outputs(tmp_path, planar2r, capsys):
    rec = _rec(tmp_path / "r.csv")
    out = tmp_path / "out"
    code, _, err = _run(capsys, "observe", "--urdf", planar2r, rec, "--out", out)
    assert code == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["joints"] == ["j1", "j2"]
    assert set(s["per_joint"]["j1"]) >= {"rmse", "max_abs"}
    assert isinstance(s["events"], list)
    head = (out / "residual.csv").read_text().splitlines()[0]
    assert head == ("time,r[1],r[2],collision[1],collision[2],collision,"
                    "contact_episode[1],contact_episode[2],contact_episode")
    assert (out / "residual.png").stat().st_size > 1000


def _observe(capsys, urdf, rec, out):
    return _run(capsys, "observe", "--urdf", urdf, rec, "--out", out, "--no-plot")


def test_observe_reports_an_event_still_flagged_at_the_end(tmp_path, planar2r, capsys):
    """A flag still up at the last sample is said to be so, not to have ended there (issue 27, 8)."""
    from arms import planar_2r_analytic
    t = np.arange(1000) * 0.002                      # at rest, holding a pose against gravity
    q, qd = np.tile([0.4, -0.7], (1000, 1)), np.zeros((1000, 2))
    tau = np.tile(planar_2r_analytic(q[0], qd[0])[2], (1000, 1))
    tau += np.random.default_rng(0).normal(0, 0.05, tau.shape)   # a live sensor (frozen inputs are a fault)
    write_csv(tmp_path / "rest.csv", recording_columns(t, q, qd, tau))
    code, out, err = _observe(capsys, planar2r, tmp_path / "rest.csv", tmp_path / "o0")
    assert code == 0 and json.loads((tmp_path / "o0" / "summary.json").read_text())["events"] == [], out
    tau[200:, 0] += 60.0               # a push from t = 0.4 s to the end, far above the 7 N·m default
    write_csv(tmp_path / "push.csv", recording_columns(t, q, qd, tau))
    code, out, err = _observe(capsys, planar2r, tmp_path / "push.csv", tmp_path / "o")
    assert code == 0, err
    ev = json.loads((tmp_path / "o" / "summary.json").read_text())["events"]
    assert ev and ev[-1]["still_flagged_at_end"] and ev[-1]["end"] == pytest.approx(t[-1])
    assert not any(e["still_flagged_at_end"] for e in ev[:-1])
    assert re.search(r"collision event from 0\.4\d\d s \(j1[^)]*\): still flagged at the end of the "
                     r"recording \(1\.998 s\)", out), out
    # one that falls before the end is not (the latched flag falls hold_time after the push)
    tau[400:, 0] -= 60.0
    write_csv(tmp_path / "push2.csv", recording_columns(t, q, qd, tau))
    code, out, err = _observe(capsys, planar2r, tmp_path / "push2.csv", tmp_path / "o2")
    ev = json.loads((tmp_path / "o2" / "summary.json").read_text())["events"]
    assert code == 0 and ev and not any(e["still_flagged_at_end"] for e in ev), ev
    assert "still flagged" not in out


def _bad_csv(tmp_path, kind):
    p = tmp_path / f"{kind}.csv"
    good = _rec(tmp_path / "good.csv").read_text().splitlines()
    if kind == "missing_columns":
        p.write_text("\n".join(",".join(line.split(",")[:-1]) for line in good))
    elif kind == "wrong_joint_count":
        _rec(p, n=3)
    elif kind == "nan":
        rows = good[:]
        parts = rows[10].split(",")
        parts[3] = "nan"
        rows[10] = ",".join(parts)
        p.write_text("\n".join(rows))
    elif kind == "non_monotonic":
        rows = good[:]
        rows[20], rows[21] = rows[21], rows[20]
        p.write_text("\n".join(rows))
    elif kind == "duplicate_time":
        rows = good[:]
        rows[21] = rows[20]
        p.write_text("\n".join(rows))
    elif kind == "empty":
        p.write_text("")
    elif kind == "ragged":
        rows = good[:]
        rows[5] = rows[5] + ",1.0"
        p.write_text("\n".join(rows))
    elif kind == "text":
        rows = good[:]
        rows[7] = rows[7].replace(rows[7].split(",")[2], "abc", 1)
        p.write_text("\n".join(rows))
    return p


@pytest.mark.parametrize("kind,needle", [
    ("missing_columns", "tau"), ("wrong_joint_count", "3 joints"), ("nan", "NaN"),
    ("non_monotonic", "non-monotonic"), ("duplicate_time", "duplicate"), ("empty", "empty"),
    ("ragged", "fields"), ("text", "not a number"),
])
def test_bad_recordings(tmp_path, planar2r, capsys, kind, needle):
    out = tmp_path / "out"
    code, _, err = _run(capsys, "observe", "--urdf", planar2r, _bad_csv(tmp_path, kind), "--out", out)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cobot-observer: error:") and needle in lines[0], err
    assert not out.exists()
    assert not list(tmp_path.glob(".out.*"))


def _params_file(tmp_path, obj, name="p.json"):
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return p


@pytest.mark.parametrize("obj,needle", [
    ('{"format": "cobot-observer-params", "version": 1, "effects": [', "malformed"),
    ({"format": "cobot-observer-params", "version": 1,
      "effects": [{"effect": "magic_friction", "joint": "j1", "parameters": {}}]}, "unknown effect"),
    ({"format": "cobot-observer-params", "version": 1,
      "effects": [{"effect": "coulomb_friction", "joint": "j9", "parameters": {"fc": 1}}]}, "j9"),
    ({"format": "cobot-observer-params", "version": 1,
      "effects": [{"effect": "coulomb_friction", "joint": "j1", "parameters": {"mu": 1}}]}, "unknown parameter"),
    ({"format": "other", "version": 1}, "format"),
    ({"format": "cobot-observer-params", "version": 7}, "version"),
    ({"format": "cobot-observer-params", "version": 1, "observer": {"K_r": -1}}, "K_r"),
    ({"format": "cobot-observer-params", "version": 1, "joints": ["a", "b", "c"]}, "joints"),
    ({"format": "cobot-observer-params", "version": 1, "observer": {"thresholds": [1, 2, 3]}}, "thresholds"),
])
def test_bad_parameter_files(tmp_path, planar2r, capsys, obj, needle):
    out = tmp_path / "out"
    code, _, err = _run(capsys, "observe", "--urdf", planar2r, "--params", _params_file(tmp_path, obj),
                        _rec(tmp_path / "r.csv"), "--out", out)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and needle in err, err
    assert not out.exists()


def test_bad_urdf(tmp_path, capsys):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'>")
    out = tmp_path / "out"
    code, _, err = _run(capsys, "observe", "--urdf", bad, _rec(tmp_path / "r.csv"), "--out", out)
    assert code == 2 and "URDF" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_missing_recording_and_toml_params(tmp_path, planar2r, capsys):
    code, _, err = _run(capsys, "observe", "--urdf", planar2r, tmp_path / "nope.csv", "--out", tmp_path / "o")
    assert code == 2 and "not found" in err
    toml = _params_file(tmp_path, 'format = "cobot-observer-params"\nversion = 1\n'
                        '[[effects]]\neffect = "viscous_friction"\njoint = "j1"\n'
                        'parameters = { fv = 0.4 }\n[observer]\nthresholds = 3.0\n', "p.toml")
    code, _, err = _run(capsys, "observe", "--urdf", planar2r, "--params", toml, _rec(tmp_path / "r.csv"),
                        "--out", tmp_path / "o2", "--no-plot")
    assert code == 0, err
    s = json.loads((tmp_path / "o2" / "summary.json").read_text())
    assert s["per_joint"]["j1"]["threshold"] == 3.0


def test_build_any_urdf(tmp_path, planar2r, capsys):
    code, _, err = _run(capsys, "build", "--urdf", planar2r, "--out", tmp_path / "b", "--kind", "observer")
    assert code == 0, err
    assert (tmp_path / "b" / "CollisionObserver_planar2r.fmu").is_file()
    code, _, err = _run(capsys, "build", "--model", "no_such_model", "--out", tmp_path / "b2")
    assert code == 2 and "no bundled model" in err
