"""payload_change: a payload picked up during a recording, in the registry, the plant, the observer and
``diagnose`` (issue 22 item 4).

The concealed-change tests record the ArmPlant (noise on, 40 s of Fourier excitation at 100 Hz) whose true
parameter file is the nominal one (rotor inertia, no friction) plus a 1.2 kg point mass that the plant
puts on the last link at a known time, and diagnose against the nominal model: the change must be the
first finding, its time located within TIME_TOL and inside the reported 95 % interval, its mass within
20 %, every loaded joint's held-out RMSE at least halved, and the written parameter file must load and
reproduce the fit (also in the observer). One change is early (inside the fit part of the chronological
split, cobot6r), one late (inside the held-out part, the 7-joint iiwa14: the split moves).
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from cobot_observer.build import build_fmu, model_files
from cobot_observer.cli import main
from cobot_observer.diagnosis import diagnose
from cobot_observer.diagnosis.change import change_torque, scan
from cobot_observer.diagnosis.library import Context
from cobot_observer.diagnosis.signals import Options, make_dataset
from cobot_observer.recording import read_recording, recording_columns, write_csv
from cobot_observer_core import MomentumObserver, ModelError, kernel, load_model, run_offline
from cobot_observer_core import effects as fx
from cobot_observer_core.payload_change import point_mass_params
from cobot_observer_core.plant import Plant
from plant_runs import sample_plant
from scipy.signal import lfilter

NOISE = {"noise_tau": 0.05, "noise_q": 1e-5, "noise_qd": 1e-3}
CLEAN = {"noise_tau": 0.0, "noise_q": 0.0, "noise_qd": 0.0}
ARMS = {
    "cobot6r": {"trajectory": 2, "q_start": [0.0, -0.6, 1.2, -0.5, 0.8, 0.0],
                "fourier_amplitude": [1.0, 0.6, 0.8, 1.2, 1.2, 1.5]},
    "iiwa14": {"trajectory": 2, "q_start": [0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0],
               "fourier_amplitude": [0.8, 0.5, 0.8, 0.6, 1.0, 0.8, 1.2]},
}
FOURIER = {"fourier_frequency": 0.2, "fourier_harmonics": 6, "fourier_seed": 3, "duration": 1000.0, "seed": 1}
T_END, STEP = 40.0, 0.01
LOAD = {"mass": 1.2, "com": [0.0, 0.0, 0.05]}
#: [s] the located time's tolerance: five analysis rows at 100 Hz (measured: 5 ms, half a sample)
TIME_TOL = 0.05


def change(time: float, mass: float = LOAD["mass"]) -> dict:
    return {"effect": "payload_change", "joint": None, "parameters": {"mass": mass, "com": LOAD["com"], "time": time}}


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Per arm the nominal model (its rotor inertias, no friction) and a cached plant-recording factory."""
    root = tmp_path_factory.mktemp("payload_change")
    files, cache = {}, {}
    for arm in ARMS:
        urdf, params = model_files(arm)
        d = json.loads(Path(params).read_text())
        d["effects"] = [e for e in d["effects"] if e["effect"] == "rotor_inertia"]
        nominal = root / f"nominal_{arm}.json"
        nominal.write_text(json.dumps(d))
        files[arm] = (urdf, nominal)

    def record(arm: str, name: str, extra: list[dict], t_end=T_END, step=STEP, noise=NOISE):
        """(recording CSV, true parameter file)."""
        if name not in cache:
            urdf, nominal = files[arm]
            true = json.loads(nominal.read_text())
            true["effects"] += extra
            tp = root / f"true_{name}.json"
            tp.write_text(json.dumps(true))
            fmu = build_fmu("plant", urdf, tp, root / "fmus", f"true_{name}", reuse=True)
            n = len(ARMS[arm]["q_start"])
            a = sample_plant(fmu, t_end, step, dict(FOURIER, **ARMS[arm], **noise), n=n)
            path = root / f"rec_{name}.csv"
            write_csv(path, recording_columns(np.arange(len(a)) * step, a[:, :n], a[:, n:2 * n], a[:, 2 * n:]))
            cache[name] = (path, tp)
        return cache[name]

    return {"files": files, "record": record, "root": root}


def _diagnose(lab, arm, rec, name):
    urdf, nominal = lab["files"][arm]
    return diagnose(urdf, nominal, [rec], lab["root"] / f"out_{name}", plot=False, show_progress=False)


def _check_change_found(lab, arm, r, rec, true_time):
    """The issue's standard for a concealed change (see the module doc); returns the finding."""
    assert r["findings"], f"nothing found; steps: {r['steps'][:2]}"
    first = r["findings"][0]
    p = first["parameters"]
    print(f"\n[{arm}] {first['explanation']}\n  summary: {r['summary'][:160]}\n  held-out RMSE "
          + ", ".join(f"{j} {r['rmse_before'][j]:.3g} -> {r['rmse_after'][j]:.3g}" for j in r["joints"])
          + f"\n  change point (all rows): {r['change_point']['time']:.5g} s, sup-LM {r['change_point']['sup_lm']:.4g}, "
            f"p {r['change_point']['p']:.2g}; split: {r['data']['split']}; params file reproduces the fit to "
            f"{r['check_params_file']['max_abs_difference']:.2g} N·m")
    assert first["effect"] == "payload_change", [f["explanation"] for f in r["findings"]]
    assert abs(p["time"] - true_time) <= TIME_TOL
    lo, hi = first["uncertainty"]["time"]["ci95"]
    assert lo <= true_time <= hi and hi - lo <= 2 * TIME_TOL          # the reported interval holds the truth
    assert abs(p["mass"] - LOAD["mass"]) <= 0.2 * LOAD["mass"]
    assert first["derived"]["mass_before"] == 0.0 and first["derived"]["direction"] == "picked up"
    loaded = [j for j in r["joints"] if r["rmse_before"][j] >= 3 * r["noise_in_band"][j]]
    assert len(loaded) >= 4
    for j in loaded:                                                  # every loaded joint at least halved
        assert r["rmse_after"][j] <= 0.5 * r["rmse_before"][j], (j, r["rmse_before"][j], r["rmse_after"][j])
    for f in r["findings"][1:]:
        assert f["torque_explained"] < 0.1 * first["torque_explained"], f["explanation"]
    assert r["check_params_file"]["max_abs_difference"] < 1e-6       # the written file is the model
    # the change point of the first pass (every row): significant, at the same time
    cp = r["change_point"]
    assert cp["significant"] and cp["p"] < 0.01 and abs(cp["time"] - true_time) <= TIME_TOL
    # said in the summary and the report
    assert r["summary"].startswith("A change during the recording: 1.2 kg picked up at t = ")
    report = (lab["root"] / f"out_{arm}_{true_time:g}" / "report.md").read_text()
    assert "payload picked up at t = " in report
    # the written file in the observer: the residual after the change is the noise's, not the payload's
    urdf, nominal = lab["files"][arm]
    R = read_recording(rec, len(r["joints"]))
    late = R.time > p["time"] + 0.5
    res = {k: run_offline(load_model(urdf, f), R.time, R.q, R.qd, R.tau).r[late]
           for k, f in (("nominal", nominal), ("diagnosed", lab["root"] / f"out_{arm}_{true_time:g}" / "params.json"))}
    rms = {k: np.sqrt(np.mean(v ** 2, axis=0)) for k, v in res.items()}
    k = int(np.argmax(rms["nominal"]))
    assert rms["diagnosed"][k] < 0.1 * rms["nominal"][k], (rms["nominal"][k], rms["diagnosed"][k])
    return first


# ---------------------------------------------------------------------------------------------
# the concealed-change tests
# ---------------------------------------------------------------------------------------------
def test_payload_picked_up_early_is_located_fitted_and_modelled(lab):
    """cobot6r, picked up at 12.4 s: inside the fit part of the chronological split, which stays."""
    rec, _ = lab["record"]("cobot6r", "early", [change(12.4)])
    r = _diagnose(lab, "cobot6r", rec, "cobot6r_12.4")
    _check_change_found(lab, "cobot6r", r, rec, 12.4)
    assert r["data"]["split"].startswith("chronological") and "late" not in r["data"]["split"]


def test_payload_picked_up_late_on_a_7_joint_arm_moves_the_split(lab):
    """iiwa14, picked up at 30 s: inside the held-out part (from ~25.6 s) of the chronological split, so
    the fit rows would never see it; the split moves to the last part of the time after the change."""
    rec, _ = lab["record"]("iiwa14", "late", [change(30.0)])
    r = _diagnose(lab, "iiwa14", rec, "iiwa14_30")
    _check_change_found(lab, "iiwa14", r, rec, 30.0)
    assert "is late: held out the last 35% of the time after it" in r["data"]["split"]


# ---------------------------------------------------------------------------------------------
# no change: no change point
# ---------------------------------------------------------------------------------------------
def test_constant_payload_and_colored_noise_give_no_change_point(lab):
    """A payload carried from the start is not a change (both sides of the scan are fitted freely), and
    on AR(1) noise the sup-LM test keeps its size: at a nominal 5 %, at most twice that (correlation
    times 0.05 and 0.3 s, 60 seeds each; at 1 s and 3 s it over-rejects, docs/diagnosis.md)."""
    urdf, nominal = lab["files"]["cobot6r"]
    opt = Options()
    payload = {"effect": "payload", "joint": None, "parameters": dict(LOAD)}
    rec, _ = lab["record"]("cobot6r", "constant", [payload], t_end=30.0)
    ds = make_dataset([read_recording(rec, 6)], [], 6, opt)
    ctx = Context(ds, load_model(urdf, nominal))
    dt = float(np.median(np.diff(ds.t)))
    lag = round(opt.hac_min_window / dt)
    A = ctx.payload_Y()[:, :, :4]
    w = 1.0 / np.maximum(np.sqrt(np.mean(ctx.e ** 2, axis=0)), ds.noise)
    sc = scan(ds.t, ds.seg_id, A, ctx.e, w, lag)
    print(f"\n[constant payload] nominal residual up to {np.sqrt(np.mean(ctx.e ** 2, axis=0)).max():.3g} N·m; "
          f"sup-LM {sc.stat:.3g}, p {sc.p:.2g}; mass before {sc.theta_before[0]:.4g}, after {sc.theta_after[0]:.4g} kg")
    assert np.sqrt(np.mean(ctx.e ** 2, axis=0)).max() > 1.0           # the payload is really there
    assert sc.p > 0.05 and abs(sc.mass_change) < 0.02 * LOAD["mass"]
    # AR(1) noise on the same motion's regressor
    for tc in (0.05, 0.3):
        a = np.exp(-dt / tc)
        ps, size = [], []
        for seed in range(60):
            e = lfilter([np.sqrt(1 - a * a)], [1, -a], np.random.default_rng(seed).standard_normal((ds.N, 6)), axis=0)
            s = scan(ds.t, ds.seg_id, A, 0.05 * e, np.full(6, 20.0), lag)
            ps.append(s.p)
            size.append(float(change_torque(A, s).max()))
        rate = float(np.mean(np.array(ps) < 0.05))
        print(f"  AR(1) correlation time {tc:g} s: p < 0.05 in {rate:.0%} of 60 seeds, p < 0.01 in "
              f"{np.mean(np.array(ps) < 0.01):.0%}; largest located torque {max(size):.3g} N·m")
        assert rate <= 0.10


# ---------------------------------------------------------------------------------------------
# registry, model, plant, observer
# ---------------------------------------------------------------------------------------------
def test_registry_torque_change_is_the_last_link_regressor_times_the_point_mass(lab):
    urdf, nominal = lab["files"]["cobot6r"]
    rng = np.random.default_rng(4)
    base = json.loads(nominal.read_text())
    for mass in (1.2, -0.4):                                           # picked up; part of a payload put down
        d = dict(base, effects=base["effects"] + [{"effect": "payload", "joint": None, "parameters": dict(LOAD)},
                                                  change(5.0, mass)])
        f = lab["root"] / f"registry_{mass:g}.json"
        f.write_text(json.dumps(d))
        m = load_model(urdf, f)
        assert m.change_time() == 5.0
        last = m.dynamics_after.model.njoints - 1
        assert m.dynamics_after.model.inertias[last].mass == pytest.approx(m.dynamics.model.inertias[last].mass + mass)
        for _ in range(5):
            q, qd, qdd = rng.normal(size=(3, 6))
            dtau = m.dynamics_after.inverse_dynamics(q, qd, qdd) - m.dynamics.inverse_dynamics(q, qd, qdd)
            Y = m.dynamics.last_link_regressor(q, qd, qdd)
            np.testing.assert_allclose(dtau, Y @ point_mass_params(mass, LOAD["com"]), atol=1e-10)
    # the registry's regressor: the linear (m, m c) columns of the last link, zero before the time
    N = 50
    t = np.linspace(0.0, 10.0, N)
    Yn = rng.normal(size=(N, 6, 10))
    ctx = fx.RegressorContext(q=np.zeros((N, 6)), qd=np.zeros((N, 6)), t=t, payload_regressor=lambda: Yn)
    cols = fx.EFFECTS["payload_change"].regressor(ctx, 0, {"mass": 1.2, "com": LOAD["com"], "time": 5.0})
    for i, k in enumerate(("mass", "m_cx", "m_cy", "m_cz")):
        np.testing.assert_array_equal(cols[k], np.where((t >= 5.0)[:, None], Yn[:, :, i], 0.0))


@pytest.mark.parametrize("parameters, message", [
    ({"mass": 1.2, "com": [0, 0, 0.05]}, "missing ['time']"),
    ({"mass": 1.2, "com": [0, 0, 0.05], "time": -1.0}, "'time' must be >= 0"),
    ({"mass": 1.2, "com": [0, 0.05], "time": 3.0}, "'com' must be a list of 3 numbers"),
    ({"mass": -50.0, "com": [0, 0, 0.05], "time": 3.0}, "not a physical rigid body"),
])
def test_bad_parameters_are_refused_with_one_line(lab, tmp_path, capsys, parameters, message):
    urdf, nominal = lab["files"]["cobot6r"]
    d = json.loads(nominal.read_text())
    d["effects"].append({"effect": "payload_change", "joint": None, "parameters": parameters})
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    with pytest.raises(ModelError, match=re.escape(message)) as exc:
        load_model(urdf, bad)
    assert "\n" not in str(exc.value)
    if "physical" in message:                                          # the CLI says it in one line, writes nothing
        out = tmp_path / "fmu"
        rc = main(["build", "--kind", "observer", "--urdf", str(urdf), "--params", str(bad), "--out", str(out)])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc != 0 and len(err) == 1 and message in err[0], err
        assert not out.exists() or not any(out.iterdir())


def test_plant_changes_the_link_and_the_observer_carrying_the_change_has_no_residual(lab):
    """Noise-free plant, 1.2 kg picked up at 4 s: the observer with the plant's file explains the motion
    before and after (only a short transient at the change), the nominal one misses the payload; numpy
    streaming equals offline (both observer types) and a state taken before the change resumes exactly;
    the native FMU and the compiled kernel refuse it with one line."""
    from cobot_observer.native.generate import check_native_model
    urdf, nominal = lab["files"]["cobot6r"]
    rec, true_file = lab["record"]("cobot6r", "clean", [change(4.0)], t_end=8.0, step=0.002, noise=CLEAN)
    R = read_recording(rec, 6)
    t, q, qd, tau = R.time, R.q, R.qd, R.tau
    truth, nom = load_model(urdf, true_file), load_model(urdf, nominal)
    r_true, r_nom = run_offline(truth, t, q, qd, tau).r, run_offline(nom, t, q, qd, tau).r
    steady, onset, before = t >= 4.5, (t >= 4.0) & (t < 4.5), (t > 1.0) & (t < 4.0)
    big = np.sqrt(np.mean(r_nom[steady] ** 2, axis=0))
    small = np.sqrt(np.mean(r_true[steady] ** 2, axis=0))
    k = int(np.argmax(big))
    print(f"\n[observer vs plant] j{k + 1}: residual RMS after the change without it {big[k]:.3g}, with it "
          f"{small[k]:.3g} N·m; largest |r| at the change {np.abs(r_true[onset]).max():.3g} N·m")
    assert big[k] > 2.0 and np.all(small <= 0.05 * big[k])
    assert np.abs(r_true[onset]).max() < 0.1 * big[k]                  # the transient at the change
    np.testing.assert_allclose(r_true[before], r_nom[before], atol=1e-12)   # nothing changes before it
    # identify's model terms honour the change: tau + C^T qd - G - dp/dt (the friction it would see) is ~0
    from cobot_observer.identify.data import momentum_terms
    for mod, limit in ((truth, 0.05 * big[k]), (nom, None)):
        p, b = momentum_terms(mod, q, qd, t)
        y = np.sqrt(np.mean((tau + b - np.gradient(p, t, axis=0))[steady] ** 2, axis=0))
        assert (y[k] < limit) if limit else (y[k] > 0.5 * big[k]), (y[k], big[k])
    # the plant's DART body: +1.2 kg from 4 s on, off again after a reset
    plant = Plant(truth)
    body = plant.arm.skel.getJoint(truth.joint_names[-1]).getChildBodyNode()
    m0 = body.getMass()
    plant.sync_payload_change(4.0)
    assert body.getMass() == pytest.approx(m0 + 1.2)
    plant.reset_state()
    assert body.getMass() == pytest.approx(m0)
    # numpy step == offline, both observer types; a state taken before the change resumes exactly
    for kind in ("momentum", "kalman"):
        d = json.loads(Path(true_file).read_text())
        d["observer"] = dict(d.get("observer", {}), type=kind)
        f = lab["root"] / f"true_clean_{kind}.json"
        f.write_text(json.dumps(d))
        m = load_model(urdf, f)
        off = run_offline(m, t, q, qd, tau).r
        obs = MomentumObserver(m)
        cut = int(np.searchsorted(t, 3.0))
        stream = []
        for i in range(len(t)):
            if i == cut:
                state = json.loads(json.dumps(obs.get_state()))
            stream.append(obs.step(t[i], q[i], qd[i], tau[i]).copy())
        assert np.abs(np.array(stream) - off).max() < 1e-10
        again = MomentumObserver(m)
        again.set_state(state)
        resumed = np.array([again.step(t[i], q[i], qd[i], tau[i]).copy() for i in range(cut, len(t))])
        assert np.abs(resumed - off[cut:]).max() < 1e-10
        why = kernel.unsupported(obs)
        assert why and "payload_change" in why
    with pytest.raises(ModelError, match="payload_change") as exc:
        check_native_model(truth)
    assert "\n" not in str(exc.value) and "native" in str(exc.value)
