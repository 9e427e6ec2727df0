"""``cobot-observer calibrate --tune`` (detection/tune.py, issue 14).

- the delays tune computes by superposition equal the flags of run_offline on the recording with
  the torque step really added (both types);
- on a simulated arm (stick-slip friction the observer does not model) at 1 kHz and at 100 Hz with
  jittered time stamps: --tune writes a copy of the parameter file and a report (curve plot), and
  the tuned observer flags held-out contacts faster than the paper's settings (K_r = 25,
  filter_tau = 0.05 s, calibrated on the same data) with no more false alarms on held-out free motion;
- on the shared UR10e recordings (short crops, 100 Hz jittered, current-based torques): --tune runs
  and its choice is at least as fast as the paper's on the tuning data;
- bad input: too little data (says how much), a recording holding a contact (names it), conflicting
  options: one error line, non-zero exit, nothing written; without --tune calibrate is unchanged.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from cobot_observer.cli import main
from cobot_observer.detection import tune as T
from cobot_observer.detection.observe import collision_events
from cobot_observer.recording import read_recording, recording_columns, write_csv
from cobot_observer_core import load_model, run_offline
from cobot_observer_core.params import load_params
from conftest import shared
from test_calibrate import arm, make_recording  # noqa: F401  (fixture)


def _jittered(src, dst, seed):
    """Subsample a 1 kHz recording at random steps of 4..16 ms: 100 Hz on average, jittered."""
    rec = read_recording(src)
    rng = np.random.default_rng(seed)
    idx = np.cumsum(np.concatenate([[0], rng.integers(4, 17, len(rec.time))]))
    idx = idx[idx < len(rec.time)]
    write_csv(dst, recording_columns(rec.time[idx], rec.q[idx], rec.qd[idx], rec.tau[idx]))
    return dst


def _contact(t0, size=(6.0, 4.0)):
    return lambda t: np.outer((t >= t0) & (t < t0 + 0.4), size)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """Free-motion recordings of the test arm (tuning and held out) and contact recordings."""
    import test_calibrate as tc
    from arms import planar_2r_urdf
    d = tmp_path_factory.mktemp("tune")
    urdf = planar_2r_urdf(d / "arm.urdf", friction=0.0, damping=0.0)
    params = d / "params.json"
    params.write_text(json.dumps({
        "format": "cobot-observer-params", "version": 1,
        "effects": [{"effect": "coulomb_friction", "joint": "j1", "parameters": {"fc": tc.FS[0]}},
                    {"effect": "coulomb_friction", "joint": "j2", "parameters": {"fc": tc.FS[1]}},
                    {"effect": "viscous_friction", "joint": "j1", "parameters": {"fv": 0.8}},
                    {"effect": "viscous_friction", "joint": "j2", "parameters": {"fv": 0.4}}],
        "observer": {"thresholds": 99.0, "K_r": 25.0, "filter_tau": 0.05}}))
    model = load_model(urdf, params)
    out = {"urdf": urdf, "params": params, "model": model, "dir": d}
    for rate, tag in ((1000.0, "1k"), (100.0, "jit")):
        files = {}
        for kind, seeds, ext in (("free", (1, 2, 3), None), ("held", (11, 12), None),
                                 ("contact", (21, 22), _contact(2.0))):
            fs = []
            for s in seeds:
                f = make_recording(d / f"{tag}_{kind}_{s}.csv", model, s, rate=1000.0, T=4.0, command=False,
                                   ext=ext)
                fs.append(_jittered(f, d / f"{tag}_{kind}_{s}_j.csv", s) if tag == "jit" else f)
            files[kind] = fs
        out[tag] = files
    return out


def _tune(data, tag, tmp, *extra):
    out, rep = tmp / f"tuned_{tag}.json", tmp / f"rep_{tag}"
    rc = main(["calibrate", "--urdf", str(data["urdf"]), "--params", str(data["params"]),
               *map(str, data[tag]["free"]), "--tune", "--out", str(out), "--report", str(rep), *extra])
    return rc, out, rep


def _paper(data, tag, tmp):
    out = tmp / f"paper_{tag}.json"
    assert main(["calibrate", "--urdf", str(data["urdf"]), "--params", str(data["params"]),
                 *map(str, data[tag]["free"]), "--K-r", "25", "--filter-tau", "0.05", "--observer-type",
                 "momentum", "--out", str(out)]) == 0
    return out


def _held_out(data, tag, params):
    """(false-alarm events on held-out free motion, delay per held-out contact [s] (NaN: missed))."""
    m = load_model(data["urdf"], params)
    fa = 0
    for f in data[tag]["held"]:
        rec = read_recording(f, m.n)
        res = run_offline(m, rec.time, rec.q, rec.qd, rec.tau)
        fa += len(collision_events(rec.time, res.collision, res.r, m.joint_names))
    delays = []
    for f in data[tag]["contact"]:
        rec = read_recording(f, m.n)
        res = run_offline(m, rec.time, rec.q, rec.qd, rec.tau)
        k0 = int(np.searchsorted(rec.time, 2.0))
        hit = np.flatnonzero(res.collision_any[k0:])
        delays.append(rec.time[k0 + hit[0]] - rec.time[k0] if hit.size else np.nan)
        assert not res.collision_any[:k0].any()
    return fa, np.array(delays)


@pytest.mark.parametrize("tag", ["1k", "jit"])
def test_tune_is_faster_than_the_paper_settings_at_no_more_false_alarms(data, tmp_path, tag, capsys):
    rc, out, rep = _tune(data, tag, tmp_path)
    assert rc == 0
    tuned = load_params(out)
    assert (rep / "tune.md").is_file() and (rep / "tune_curve.png").stat().st_size > 10000
    js = json.loads((rep / "tune.json").read_text())
    assert len(js["settings"]) == len(T.grid()) and js["chosen"]["score_s"] <= js["reference"]["score_s"]
    assert tuned.observer["type"] == js["chosen"]["type"] and "calibration" in tuned.extra
    paper = _paper(data, tag, tmp_path)
    fa_t, d_t = _held_out(data, tag, tuned)
    fa_p, d_p = _held_out(data, tag, load_params(paper))
    print(f"{tag}: tuned {js['chosen']['setting']}: held-out false alarms {fa_t}, contact delays {d_t}; "
          f"paper: {fa_p}, {d_p}")
    assert fa_t <= fa_p
    assert not np.isnan(d_t).any() and not np.isnan(d_p).any()
    assert np.median(d_t) < np.median(d_p)


@pytest.mark.parametrize("typ,bias", [("momentum", 0.0), ("kalman", 0.0), ("momentum", 0.2), ("kalman", 0.2)])
def test_superposed_delay_equals_the_observer_on_the_recording_with_the_step(data, typ, bias):
    """With the rest bias (0.2 s: much of a step is absorbed before it is flagged, at rest) too."""
    m0 = data["model"]
    recs = [read_recording(f, m0.n) for f in data["jit"]["free"]]
    params = load_params(data["params"])
    params.observer["rest_bias_time"] = bias
    noise = T.estimate_noise(m0, recs)
    s = T.Setting(typ, 50.0 if typ == "momentum" else None, 0.01, 100.0 if typ == "kalman" else None)
    obs = T.observer_settings(s, noise)
    ons = [T._onsets(r, 4, T.WINDOW) for r in recs]
    _, effs = T.evaluate(data["urdf"], params, s, obs, recs, ons, None, 1.2, 0.5, T.WINDOW)
    sizes = [1.5 * e for e in effs]
    ev, _ = T.evaluate(data["urdf"], params, s, obs, recs, ons, sizes, 1.2, 0.5, T.WINDOW)
    model = T._model(data["urdf"], params, obs)
    p = model.params.copy()
    p.observer["thresholds"] = ev.cal.thresholds.tolist()
    p.observer["standstill_margin"] = ev.cal.standstill_margin.tolist()
    if bias:
        p.observer["rest_bias_limit"] = ev.cal.rest_bias_limit.tolist()
    mc = load_model(data["urdf"], p)
    rec, k0 = recs[0], ons[0]
    n, checked = m0.n, 0
    got = ev.delays[:2 * len(k0) * n]                 # recording 0: sign +, then sign -; (onset, joint)
    for si, sign in enumerate((1.0, -1.0)):
        for i, k in enumerate(k0):
            for j in range(n):
                tau = rec.tau.copy()
                tau[k:, j] += sign * sizes[0][i, j]
                res = run_offline(mc, rec.time, rec.q, rec.qd, tau)
                hit = np.flatnonzero(res.collision[k:, j] & (rec.time[k:] - rec.time[k] <= T.WINDOW + 1e-12))
                want = rec.time[k + hit[0]] - rec.time[k] if hit.size else np.nan
                d = got[si * len(k0) * n + i * n + j]
                assert (np.isnan(d) and np.isnan(want)) or abs(d - want) < 1e-9, (sign, i, j, d, want)
                checked += not np.isnan(want)
    assert checked >= len(k0)
    if bias:     # the bias really acted at rest: delays differ from the same setting without it
        params.observer["rest_bias_time"] = 0.0
        plain, _ = T.evaluate(data["urdf"], params, s, obs, recs, ons, sizes, 1.2, 0.5, T.WINDOW)
        assert ev.cal.rest_bias_limit is not None and plain.cal.rest_bias_limit is None
        assert not np.array_equal(np.nan_to_num(ev.delays), np.nan_to_num(plain.delays))


def test_bad_input_one_error_line_nothing_written(data, tmp_path, capsys):
    d = data["1k"]
    base = ["calibrate", "--urdf", str(data["urdf"]), "--params", str(data["params"])]
    cases = [
        ([str(d["free"][0])], "needs at least 2 collision-free recordings"),
        ([*map(str, d["free"][:2]), str(d["contact"][0])], "looks like it holds a contact"),
        ([*map(str, d["free"]), "--K-r", "50"], "--tune chooses the observer type, K_r and filter_tau"),
        ([*map(str, d["free"]), "--tune-types", "luenberger"], "unknown observer type(s) ['luenberger']"),
    ]
    shorts = []
    for i, f in enumerate(d["free"][:2]):             # 0.8 s each: none can hold a step
        rec = read_recording(f)
        k = int(np.searchsorted(rec.time, 0.8))
        shorts.append(tmp_path / f"short{i}.csv")
        write_csv(shorts[-1], recording_columns(rec.time[:k], rec.q[:k], rec.qd[:k], rec.tau[:k]))
    cases.append(([*map(str, shorts)], "one of them >= 1 s (0.5 s settling + 0.5 s to flag) to hold a contact"))
    for i, (args, msg) in enumerate(cases):
        out, rep = tmp_path / f"o{i}.json", tmp_path / f"r{i}"
        capsys.readouterr()
        rc = main(base + args + ["--tune", "--out", str(out), "--report", str(rep)])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc != 0 and msg in err[-1] and len([e for e in err if "error" in e]) == 1, (msg, err)
        assert not out.exists() and not rep.exists()
    out = tmp_path / "x.json"
    assert main(base + [*map(str, d["free"]), "--tune-types", "kalman", "--out", str(out)]) != 0
    assert "--tune-types needs --tune" in capsys.readouterr().err and not out.exists()


def test_without_tune_calibrate_keeps_the_parameter_files_gains(data, tmp_path):
    out = tmp_path / "plain.json"
    assert main(["calibrate", "--urdf", str(data["urdf"]), "--params", str(data["params"]),
                 *map(str, data["1k"]["free"]), "--out", str(out)]) == 0
    p = load_params(out).observer
    assert p["K_r"] == 25.0 and p["filter_tau"] == 0.05 and p["type"] == "momentum"
    assert not (tmp_path / "plain_tune").exists()


def test_tune_on_shared_ur10e_recordings(tmp_path):
    """Short crops (6 s each) of four free-motion recordings, 100 Hz jittered, current-based torques."""
    D = shared("ur10e", "recordings")
    urdf = shared("ur10e", "ur10e.urdf")
    from conftest import REPO
    params = REPO / "docs" / "calibration_ur10e" / "ur10e_params.json"
    files = []
    for name in ("20_01_22-joint_2.csv", "20_01_22-joint_3.csv", "20_01_31-unload.csv", "20_02_12-50sec_12harm.csv"):
        rec = read_recording(D / name, 6)
        k = int(np.searchsorted(rec.time, 6.0))
        f = tmp_path / name
        write_csv(f, recording_columns(rec.time[:k], rec.q[:k], rec.qd[:k], rec.tau[:k]))
        files.append(f)
    out, rep = tmp_path / "ur10e_tuned.json", tmp_path / "rep"
    assert main(["calibrate", "--urdf", str(urdf), "--params", str(params), *map(str, files), "--tune",
                 "--out", str(out), "--report", str(rep)]) == 0
    js = json.loads((rep / "tune.json").read_text())
    assert js["chosen"]["score_s"] <= js["reference"]["score_s"]
    assert js["chosen"]["missed"] <= js["reference"]["missed"] or js["chosen"]["score_s"] < js["reference"]["score_s"]
    # a recording with pushes in it is refused, by name
    out2 = tmp_path / "x.json"
    assert main(["calibrate", "--urdf", str(urdf), "--params", str(params), *map(str, files),
                 str(D / "20_01_22-push_pose_1.csv"), "--tune", "--out", str(out2)]) != 0
    assert not out2.exists()


@pytest.fixture(scope="module")
def plant_recordings(tmp_path_factory):
    """ArmPlant runs (cobot6r, LuGre stick-slip truth the observer does not model), 3 s at 250 Hz:
    three free Fourier motions and one pose hold; one run with a 25 N pulse on the forearm at 2 s.
    250 Hz keeps the test short (1 kHz and 100 Hz jittered: the tests above, docs/latency/)."""
    from cobot_observer.studies.latency_plant import LINKS, plant_runs
    d = tmp_path_factory.mktemp("plant")
    specs = [{"seed": s, "duration": 3.0} for s in (1, 2, 3)] + [{"seed": 4, "duration": 3.0, "hold": True}]
    specs.append({"seed": 9, "duration": 3.0, "force": (*LINKS[0], 25.0, 2.0)})
    specs += [{"seed": s, "duration": 3.0, "hold": True} for s in (5, 6)]     # pose holding only: 3, 5, 6
    files, runs = [], plant_runs(specs, 250.0)
    for i, run in enumerate(runs):
        f = d / f"plant_{i}.csv"
        write_csv(f, recording_columns(run.rec.time, run.rec.q, run.rec.qd, run.rec.tau))
        files.append(f)
    return files, runs[4].onset


def test_tune_on_plant_runs(plant_recordings, tmp_path):
    from cobot_observer.build import model_files
    files, onset = plant_recordings
    urdf, params = model_files("cobot6r")
    out, rep = tmp_path / "tuned.json", tmp_path / "rep"
    assert main(["calibrate", "--urdf", str(urdf), "--params", str(params), *map(str, files[:4]), "--tune",
                 "--out", str(out), "--report", str(rep)]) == 0
    js = json.loads((rep / "tune.json").read_text())
    assert js["chosen"]["score_s"] <= js["reference"]["score_s"]
    assert js["chosen"]["cv_false_alarms"] <= js["reference"]["cv_false_alarms"]
    # the contact run: flagged after its known onset, not before
    m = load_model(urdf, load_params(out))
    rec = read_recording(files[4], m.n)
    res = run_offline(m, rec.time, rec.q, rec.qd, rec.tau)
    k0 = int(np.searchsorted(rec.time, onset))
    assert onset == pytest.approx(2.0, abs=5e-3)
    assert res.collision_any[k0:].any()
    # and it is refused as tuning data: it holds a contact
    assert main(["calibrate", "--urdf", str(urdf), "--params", str(params), *map(str, files[:5]), "--tune",
                 "--out", str(tmp_path / "x.json")]) != 0


def test_tune_on_pose_holding_data_only(plant_recordings, tmp_path):
    from cobot_observer.build import model_files
    files, _ = plant_recordings
    urdf, params = model_files("cobot6r")
    hold = [files[3], files[5], files[6]]
    out, rep = tmp_path / "tuned.json", tmp_path / "rep"
    assert main(["calibrate", "--urdf", str(urdf), "--params", str(params), *map(str, hold), "--tune",
                 "--tune-types", "momentum", "--out", str(out), "--report", str(rep)]) == 0
    js = json.loads((rep / "tune.json").read_text())
    ch = js["chosen"]
    assert ch["median_delay_rest_s"] == ch["median_delay_rest_s"]            # contacts at rest were flagged
    assert ch["median_delay_moving_s"] != ch["median_delay_moving_s"]        # NaN: no moving onset
    assert ch["type"] == "momentum" and len(js["settings"]) == len(T.grid(("momentum",)))
