"""Sensing errors (issue 22 item 4): joint_offset, joint_compliance, torque_lag and a signed time_delay.

Registry, model, plant and observer agree (noise-free plant runs: the observer carrying the plant's file
undoes every error exactly), and ``diagnose`` names each one concealed in an ArmPlant recording with sensor
noise, as tests/test_diagnose.py does for the other effects: the plant's true parameter file is the nominal
one (rotor inertia, no friction) plus the concealed error; the tool must name it (or its equivalence class),
recover its size within 20 %, at least halve every loaded joint's held-out RMSE, and write a parameter file
that the diagnosis and the observer both reproduce.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cobot_observer.build import build_fmu, model_files
from cobot_observer.cli import main
from cobot_observer.diagnosis import diagnose
from cobot_observer.recording import recording_columns, write_csv
from cobot_observer_core import MomentumObserver, ModelError, kernel, load_model, run_offline
from cobot_observer_core import effects as fx
from cobot_observer_core.sensing import Sensing
from plant_runs import sample_plant

NOISE = {"noise_tau": 0.05, "noise_q": 1e-5, "noise_qd": 1e-3}
CLEAN = {"noise_tau": 0.0, "noise_q": 0.0, "noise_qd": 0.0}
MOTION = {  # the Fourier excitation of tests/test_diagnose.py, and one for the 7-joint arm
    "cobot6r": {"q_start": [0.0, -0.6, 1.2, -0.5, 0.8, 0.0], "fourier_amplitude": [1.0, 0.6, 0.8, 1.2, 1.2, 1.5]},
    "iiwa14": {"q_start": [0.0, 0.5, 0.0, -1.2, 0.0, 0.6, 0.0],
               "fourier_amplitude": [1.0, 0.5, 1.0, 0.6, 1.2, 1.0, 1.5]}}
FOURIER = {"trajectory": 2, "fourier_frequency": 0.2, "fourier_harmonics": 6, "fourier_seed": 3,
           "duration": 1000.0, "seed": 1}
T_END, STEP = 30.0, 0.01

OFFSET = {"effect": "joint_offset", "joint": "j2", "parameters": {"offset": 0.02}}
COMPLIANCE = {"effect": "joint_compliance", "joint": "j2", "parameters": {"stiffness": 2000.0}}
LAG = {"effect": "torque_lag", "joint": None, "parameters": {"time_constant": 0.008}}
MOTION_LAG = {"effect": "time_delay", "joint": None, "parameters": {"delay": -0.01}}


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Per arm: its nominal model (rotor inertia, no friction) and a cached plant-recording factory."""
    root = tmp_path_factory.mktemp("sensing")
    cache: dict = {}

    def nominal(arm: str) -> Path:
        path = root / f"nominal_{arm}.json"
        if not path.exists():
            d = json.loads(model_files(arm)[1].read_text())
            d["effects"] = [e for e in d["effects"] if e["effect"] == "rotor_inertia"]
            path.write_text(json.dumps(d))
        return path

    def record(arm: str, name: str, extra: list[dict], t_end: float = T_END, noise: dict = NOISE):
        """(recording CSV, true parameter file, the plant's outputs q, qd, tau, q_true, qd_true (N, 5n))."""
        if name not in cache:
            urdf = model_files(arm)[0]
            true = json.loads(nominal(arm).read_text())
            true["effects"] += extra
            tp = root / f"true_{name}.json"
            tp.write_text(json.dumps(true))
            fmu = build_fmu("plant", urdf, tp, root / "fmus", f"true_{name}", reuse=True)
            n = len(true["joints"])
            a = sample_plant(fmu, t_end, STEP, dict(FOURIER, **MOTION[arm], **noise),
                             outputs=("q", "qd", "tau", "q_true", "qd_true"), n=n)
            path = root / f"rec_{name}.csv"
            write_csv(path, recording_columns(np.arange(len(a)) * STEP, a[:, :n], a[:, n:2 * n], a[:, 2 * n:3 * n]))
            cache[name] = (path, tp, a)
        return cache[name]

    def run(arm: str, name: str, rec: Path) -> dict:
        return diagnose(model_files(arm)[0], nominal(arm), [rec], root / f"out_{name}", plot=False,
                        show_progress=False)

    return {"record": record, "run": run, "nominal": nominal, "root": root}


def _split(a: np.ndarray, n: int):
    return [a[:, k * n:(k + 1) * n] for k in range(a.shape[1] // n)]


# ---------------------------------------------------------------------------------------------
# registry, model, plant, observer
# ---------------------------------------------------------------------------------------------
def test_registry_measurement_models_and_regressors():
    """Each effect's measurement model inverts Sensing.true_motion, and its regressor is the first-order
    change of the model torque (d tau/d x at x = 0) that the diagnosis fits exactly."""
    urdf, params = model_files("cobot6r")
    dyn = load_model(urdf, params).dynamics
    rng = np.random.default_rng(5)
    N, n = 40, 6
    q, qd, qdd = rng.uniform(-1.5, 1.5, (3, N, n))
    tau = np.array([dyn.inverse_dynamics(*x) for x in zip(q, qd, qdd)])
    rate, accel = rng.normal(size=(2, N, n)) * 30
    jac = [np.array(x) for x in zip(*[dyn.state_jacobian(*x) for x in zip(q, qd, qdd)])]
    ctx = fx.RegressorContext(q, qd, qdd, tau_meas=tau, tau_meas_rates=(rate, accel),
                              state_jacobian=lambda: tuple(jac), tau_model_rate=rate)
    # joint_offset: column -d tau/d q_j; the exact change ID(q - o) - ID(q) agrees to first order in o
    o, j = 1e-4, 1
    col = fx.EFFECTS["joint_offset"].regressor(ctx, j, {"offset": o})["offset"]
    shifted = q.copy()
    shifted[:, j] -= o
    exact = np.array([dyn.inverse_dynamics(*x) for x in zip(shifted, qd, qdd)]) - tau
    assert np.abs(exact - o * col).max() < 1e-3 * np.abs(exact).max() and np.abs(exact).max() > 1e-4
    # joint_compliance: linear in c = 1/stiffness, the angle, velocity and acceleration all corrected
    k = 1e5
    sense = Sensing(np.zeros(n), np.zeros(n), np.zeros(n))
    sense.compliance[j] = 1 / k
    qt, qdt = sense.true_motion(q, qd, tau, rate)
    exact = np.array([dyn.inverse_dynamics(*x) for x in zip(qt, qdt, qdd - sense.compliance * accel)]) - tau
    col = fx.EFFECTS["joint_compliance"].regressor(ctx, j, {"stiffness": k})["compliance"]
    assert np.abs(exact - col / k).max() < 1e-3 * np.abs(exact).max() and np.abs(exact).max() > 1e-4
    # the effects' own measurement models are Sensing.sensed_motion, its inverse
    qm, qdm = fx.EFFECTS["joint_compliance"].measure(q[:, j], qd[:, j], tau[:, j], rate[:, j], {"stiffness": k})
    sq, sqd = sense.sensed_motion(q, qd, tau, rate)
    np.testing.assert_allclose(qm, sq[:, j], atol=1e-15)
    np.testing.assert_allclose(qdm, sqd[:, j], atol=1e-15)
    np.testing.assert_allclose(sense.true_motion(sq, sqd, tau, rate)[0], q, atol=1e-14)
    np.testing.assert_allclose(fx.EFFECTS["joint_offset"].measure(q[:, j], {"offset": 0.02}), q[:, j] + 0.02)
    # torque_lag: 1/(T s + 1) of a sine, the exact lag of a sampled signal, is tau - T dtau/dt to first order
    t = np.arange(0.0, 20.0, 0.001)
    w, T = 2 * np.pi * 0.5, 0.004
    lagged = fx.EFFECTS["torque_lag"].measure(t, np.sin(w * t)[:, None], T)[:, 0]
    late = t > 1.0
    np.testing.assert_allclose(lagged[late], np.sin(w * t[late] - np.arctan(w * T)) / np.hypot(1, w * T), atol=1e-6)
    col = fx.EFFECTS["torque_lag"].regressor(fx.RegressorContext(q, qd, tau_model_rate=(w * np.cos(w * t))[:, None]),
                                             0, {"time_constant": T})["time_constant"]
    assert np.abs(lagged[late] - (np.sin(w * t) + T * col)[late]).max() < 1.5 * (w * T) ** 2


@pytest.mark.parametrize("entry, message", [
    ({"effect": "joint_compliance", "joint": "j2", "parameters": {"stiffness": 0.0}}, "stiffness > 0"),
    ({"effect": "joint_compliance", "joint": "j2", "parameters": {"stiffness": -5.0}}, "stiffness > 0"),
    ({"effect": "torque_lag", "joint": None, "parameters": {"time_constant": -0.01}}, "time_constant >= 0"),
    ({"effect": "joint_offset", "joint": "j2", "parameters": {"offset": 7.0}}, "outside"),
    ({"effect": "time_delay", "joint": None, "parameters": {"delay": -11.0}}, "outside"),
])
def test_bad_sensing_parameters_are_refused_with_one_line(lab, tmp_path, capsys, entry, message):
    d = json.loads(lab["nominal"]("cobot6r").read_text())
    d["effects"].append(entry)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    urdf = model_files("cobot6r")[0]
    with pytest.raises(ModelError, match=message) as exc:
        load_model(urdf, bad)
    assert "\n" not in str(exc.value)
    out = tmp_path / "fmu"
    rc = main(["build", "--kind", "observer", "--urdf", str(urdf), "--params", str(bad), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and message in err[0], err
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("entry", [OFFSET, COMPLIANCE, LAG, MOTION_LAG], ids=lambda e: e["effect"])
def test_native_build_refuses_sensing_effects_with_one_line(lab, tmp_path, capsys, entry):
    """The compiled kernel does not evaluate them (Effect.compiled False): the numpy step runs them, the
    native FMU is refused with one line naming the effect, and nothing is written."""
    d = json.loads(lab["nominal"]("cobot6r").read_text())
    d["effects"].append(entry)
    p = tmp_path / "p.json"
    p.write_text(json.dumps(d))
    urdf = model_files("cobot6r")[0]
    why = kernel.unsupported(MomentumObserver(load_model(urdf, p)))
    assert why and entry["effect"] in why
    out = tmp_path / "fmus"
    rc = main(["build", "--native", "--urdf", str(urdf), "--params", str(p), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and entry["effect"] in err[0] and "native" in err[0], err
    assert not out.exists() or not list(out.glob("*.fmu"))


def test_plant_reports_what_the_sensors_see_and_the_observer_undoes_it(lab):
    """Noise-free plant with an encoder offset (j2), a compliant j3, a whole-arm torque lag and the measured
    motion 10 ms late. Its outputs are the registry's measurement models of its true state, and the observer
    carrying its file gives the residual of the error-free recording of the same motion, 10 ms later (it
    aligns the torque with the late motion): every correction is exact up to the sampling.

    (The lag filters the torque the arm received, each 1 ms servo command held over its step: the
    reference is the error-free torque half a servo step earlier, where that held torque is centred. Without
    the shift the lag's lead differs from the sampled commands by about 0.01 N·m, the servo's own lag.)"""
    sensed = [OFFSET, dict(COMPLIANCE, joint="j3"), LAG, MOTION_LAG]
    rec, true_file, a = lab["record"]("cobot6r", "sensed_clean", sensed, 10.0, CLEAN)
    _, _, b = lab["record"]("cobot6r", "clean", [], 10.0, CLEAN)
    q, qd, tau, q_true, qd_true = _split(a, 6)
    qc, qdc, tauc, _, _ = _split(b, 6)
    np.testing.assert_allclose(q_true, _split(b, 6)[3], atol=1e-12)        # the sensors do not move the arm
    # the motion arrives one 10 ms step late; the encoder offset on j2, nothing on the joints without an error
    np.testing.assert_allclose(q[1:, 1], q_true[:-1, 1] + 0.02, atol=1e-12)
    for j in (0, 3, 4, 5):
        np.testing.assert_allclose(q[1:, j], q_true[:-1, j], atol=1e-12)
        np.testing.assert_allclose(qd[1:, j], qd_true[:-1, j], atol=1e-12)
    # compliance: tau_J / stiffness, tau_J the drive torque (what the error-free recording measures)
    np.testing.assert_allclose(q[1:, 2] - q_true[:-1, 2], tauc[:-1, 2] / 2000, atol=1e-12)
    assert np.abs(tauc[:, 2]).max() / 2000 > 0.005
    t = np.arange(len(q)) * STEP
    truth = load_model(model_files("cobot6r")[0], true_file)
    nominal = load_model(model_files("cobot6r")[0], lab["nominal"]("cobot6r"))
    assert truth.sensing.offset[1] == 0.02 and truth.sensing.compliance[2] == 1 / 2000
    assert np.all(truth.sensing.lag == 0.008) and np.all(truth.time_delay == -0.01)
    r_true = run_offline(truth, t, q, qd, tau).r
    r_nom = run_offline(nominal, t, q, qd, tau).r
    held = np.column_stack([np.interp(t - 0.0005, t, tauc[:, j]) for j in range(6)])   # see the docstring
    r_ref = run_offline(nominal, t, qc, qdc, held).r            # the error-free recording
    late = t > 2.0
    ref = np.vstack([r_ref[:1], r_ref[:-1]])                    # r_ref(t - 10 ms)
    err_true = np.sqrt(np.mean((r_true - ref)[late] ** 2, axis=0))
    err_nom = np.sqrt(np.mean((r_nom - ref)[late] ** 2, axis=0))
    print("\n[sensed plant] residual RMS vs the error-free recording, nominal observer "
          + ", ".join(f"{x:.3g}" for x in err_nom) + " | with the plant's file " + ", ".join(f"{x:.3g}" for x in err_true))
    assert np.all(err_nom[1:3] > 0.2) and np.all(err_nom > 0.003)      # the errors are really there, on every joint
    assert np.all(err_true < 0.01 * err_nom[1:3].min()) and np.all(err_true < 0.1 * err_nom), err_true
    # the streaming numpy step is the offline path (the kernel does not run these)
    obs = MomentumObserver(truth)
    stream = np.array([obs.step(t[k], q[k], qd[k], tau[k]).copy() for k in range(len(t))])
    assert np.abs(stream - r_true).max() < 1e-10


# ---------------------------------------------------------------------------------------------
# diagnosis: concealed sensing errors
# ---------------------------------------------------------------------------------------------
def _check(lab, arm: str, r: dict, rec: Path, true_file: Path, single: bool = True) -> list[str]:
    """Every loaded joint's held-out RMSE at least halved; the written file is the model (the diagnosis
    reproduces the fit with it, and the observer carrying it halves the residual on those joints); with
    ``single`` (one concealed effect) no other finding of any size."""
    loaded = [j for j in r["joints"] if r["rmse_before"][j] > 3 * r["noise_in_band"][j]]
    assert loaded
    for j in loaded:
        assert r["rmse_after"][j] <= 0.5 * r["rmse_before"][j], (j, r["rmse_before"][j], r["rmse_after"][j])
    assert r["check_params_file"]["max_abs_difference"] < 1e-6
    from cobot_observer.recording import read_recording
    urdf = model_files(arm)[0]
    R = read_recording(rec, len(r["joints"]))
    late = R.time > 0.65 * R.time[-1]
    written = run_offline(load_model(urdf, Path(r["out"]) / "params.json"), R.time, R.q, R.qd, R.tau).r[late]
    nominal = run_offline(load_model(urdf, lab["nominal"](arm)), R.time, R.q, R.qd, R.tau).r[late]
    for j in loaded:
        k = r["joints"].index(j)
        assert np.sqrt(np.mean(written[:, k] ** 2)) <= 0.5 * np.sqrt(np.mean(nominal[:, k] ** 2)), j
    first = r["findings"][0]
    for f in r["findings"][1:] if single else []:  # nothing else of any size is blamed
        assert f["torque_explained"] < 0.1 * first["torque_explained"], f["explanation"]
    print(f"\n[{first['key']}] {first['explanation']} | held-out RMSE "
          + ", ".join(f"{j} {r['rmse_before'][j]:.3g} -> {r['rmse_after'][j]:.3g}" for j in loaded))
    return loaded


def test_concealed_encoder_offset_is_named_not_a_link_inertial(lab):
    """0.02 rad on the shoulder (j2): it bends the gravity torques of j2 and the joints it carries."""
    rec, tp, _ = lab["record"]("cobot6r", "offset", [OFFSET])
    r = lab["run"]("cobot6r", "offset", rec)
    first = r["findings"][0] if r["findings"] else None
    assert first and (first["effect"], first["joint"]) == ("joint_offset", "j2"), [f["key"] for f in r["findings"]]
    assert abs(first["parameters"]["offset"] - 0.02) <= 0.2 * 0.02
    assert "encoder zero offset" in first["explanation"]
    assert {"j2", "j3"} <= set(_check(lab, "cobot6r", r, rec, tp))
    assert not [f for f in r["findings"] if f["effect"] == "link_inertial"]


def test_concealed_compliant_joint_is_named_with_its_stiffness(lab):
    rec, tp, _ = lab["record"]("cobot6r", "compliance", [COMPLIANCE])
    r = lab["run"]("cobot6r", "compliance", rec)
    first = r["findings"][0] if r["findings"] else None
    assert first and (first["effect"], first["joint"]) == ("joint_compliance", "j2"), [f["key"] for f in r["findings"]]
    k = first["parameters"]["stiffness"]
    assert abs(k - 2000.0) <= 0.2 * 2000.0, k
    assert "grows with the torque" in first["explanation"]
    assert {"j2", "j3"} <= set(_check(lab, "cobot6r", r, rec, tp))
    # the motion that tells it from an offset and from a link inertial is in the registry's words
    motions = " ".join(m.text for m in fx.EFFECTS["joint_compliance"].diagnosis.motions)
    assert "proportional to the joint's torque" in motions and "link inertial" in motions


def test_concealed_whole_arm_torque_lag_on_the_7_joint_arm(lab):
    """8 ms first-order lag of every joint's torque signal (iiwa14). It is named as a lag, or as a delay of
    the same size with the lag named as equivalent (delay ≡ lag at low frequency)."""
    rec, tp, _ = lab["record"]("iiwa14", "lag", [LAG])
    r = lab["run"]("iiwa14", "lag", rec)
    first = r["findings"][0] if r["findings"] else None
    assert first, f"nothing found; steps: {r['steps'][:1]}"
    if first["effect"] == "time_delay":
        assert "torque_lag:arm" in first["also_consistent_with"] and "delay ≡ lag" in first["explanation"]
        size = first["parameters"]["delay"]
    else:
        assert first["effect"] == "torque_lag", first["key"]
        size = first["parameters"]["time_constant"]
    assert abs(size - 0.008) <= 0.2 * 0.008, size
    assert len(_check(lab, "iiwa14", r, rec, tp)) >= 4


def test_concealed_motion_lagging_the_torque_is_a_negative_delay(lab):
    """The encoders' signal 10 ms late (time_delay = -10 ms): a signed delay, not a link inertial."""
    rec, tp, _ = lab["record"]("cobot6r", "motion_lag", [MOTION_LAG])
    r = lab["run"]("cobot6r", "motion_lag", rec)
    first = r["findings"][0] if r["findings"] else None
    assert first and first["effect"] == "time_delay", [f["key"] for f in r["findings"]]
    assert abs(first["parameters"]["delay"] + 0.01) <= 0.2 * 0.01, first["parameters"]
    assert "measured motion lags the torque" in first["explanation"]
    _check(lab, "cobot6r", r, rec, tp)
    assert not [f for f in r["findings"] if f["effect"] == "link_inertial"]


def test_plant_with_sensing_errors_rolls_back_its_state(lab):
    """FMU state of the sensors (the lag's filter, the last drive torque, the late motion's buffer) is part of
    the plant's state: a rollback, and a serialized state in a second instance, repeat the run exactly."""
    from test_fmu_lifecycle import PLANT_PARAMS, Instance, run_plant
    _, true_file, _ = lab["record"]("cobot6r", "sensed_clean", [OFFSET, dict(COMPLIANCE, joint="j3"), LAG, MOTION_LAG],
                                    10.0, CLEAN)
    fmu = build_fmu("plant", model_files("cobot6r")[0], true_file, lab["root"] / "fmus", "true_sensed_clean",
                    reuse=True)
    inst = Instance(fmu)
    inst.init(PLANT_PARAMS)
    run_plant(inst, 0, 90)
    s = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(s)
    A = run_plant(inst, 90, 160)
    inst.fmu.setFMUstate(s)
    B = run_plant(inst, 90, 160)
    inst.close()
    other = Instance(fmu, "other")
    other.init(PLANT_PARAMS)
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    C = run_plant(other, 90, 160)
    other.close()
    np.testing.assert_array_equal(A, B)
    np.testing.assert_array_equal(A, C)


def test_delay_found_with_friction_is_fitted_in_its_frame(lab):
    """An 8 ms torque delay and a Coulomb friction on j3: the delay acts on the friction torque too, so the
    final model refits the friction under it (measurement_frame.py) and the written file is that model.
    (Fitted out of step, j3 kept 0.054 N·m and the file reproduced the fit only to 0.023 N·m.)"""
    rec, tp, _ = lab["record"]("cobot6r", "delay_coulomb", [
        {"effect": "time_delay", "joint": None, "parameters": {"delay": 0.008}},
        {"effect": "coulomb_friction", "joint": "j3", "parameters": {"fc": 1.0}}])
    r = lab["run"]("cobot6r", "delay_coulomb", rec)
    found = {f["key"]: f for f in r["findings"]}
    assert {"time_delay:arm", "coulomb_friction:j3"} <= set(found), list(found)
    assert abs(found["coulomb_friction:j3"]["parameters"]["fc"] - 1.0) <= 0.2
    assert abs(found["time_delay:arm"]["parameters"]["delay"] - 0.008) <= 0.2 * 0.008
    loaded = _check(lab, "cobot6r", r, rec, tp, single=False)
    assert "j3" in loaded and r["rmse_after"]["j3"] < 2 * r["noise_in_band"]["j3"], r["rmse_after"]["j3"]


@pytest.mark.parametrize("method", ["model", "residual"])
def test_identify_corrects_the_sensing_errors_of_its_parameter_file(lab, method):
    """identify's friction estimate (harness/identify/data.py) on the sensed, friction-free plant run: with the
    plant's file it is the friction-free estimate of the error-free run; with the nominal file the sensing
    errors look like friction."""
    from cobot_observer.identify.data import Settings, signals
    from cobot_observer.recording import read_recording
    rec, true_file, _ = lab["record"]("cobot6r", "sensed_clean", [OFFSET, dict(COMPLIANCE, joint="j3"), LAG, MOTION_LAG],
                                      10.0, CLEAN)
    clean, _, _ = lab["record"]("cobot6r", "clean", [], 10.0, CLEAN)
    urdf = model_files("cobot6r")[0]
    nominal = load_model(urdf, lab["nominal"]("cobot6r"))
    s = Settings(method=method)
    ref = signals(nominal, read_recording(clean, 6), s)
    got = signals(load_model(urdf, true_file), read_recording(rec, 6), s)
    off = signals(nominal, read_recording(rec, 6), s)
    keep = ~(ref.edge | got.edge)
    err = np.sqrt(np.mean((got.y - ref.y)[keep] ** 2, axis=0))
    err_nom = np.sqrt(np.mean((off.y - ref.y)[keep] ** 2, axis=0))
    print(f"\n[identify {method}] friction estimate vs the error-free run: nominal file "
          + ", ".join(f"{x:.3g}" for x in err_nom) + " | plant's file " + ", ".join(f"{x:.3g}" for x in err))
    assert np.all(err[1:3] < 0.1 * err_nom[1:3]) and np.all(err_nom[1:3] > 0.1)
