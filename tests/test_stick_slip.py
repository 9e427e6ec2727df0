"""Stick-slip (LuGre) friction in the ArmPlant: it sticks, breaks away, slips; the observer never sees it."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("dartpy")

from cobot_observer.build import REPO, build_fmu, model_files  # noqa: E402
from cobot_observer.cosim.fmu_host import FmuInstance  # noqa: E402
from cobot_observer_core import ModelError, load_model  # noqa: E402
from cobot_observer_core import effects as fx  # noqa: E402
from cobot_observer_core.dart_arm import DartArm  # noqa: E402
from cobot_observer_core.params import load_params  # noqa: E402
from cobot_observer_core.plant import P2P, Plant, Trajectory  # noqa: E402
from cobot_observer_core.stick_slip import StickSlip  # noqa: E402

COBOT = REPO / "models" / "cobot6r"
IIWA = REPO / "models" / "iiwa14"
IR6 = np.array([0.499, 0.499, 0.499, 0.1925, 0.1925, 0.1925])
FC, FS, ZB = 2.0, 3.0, 2e-4          # Coulomb, breakaway [N m], bristle deflection at breakaway [rad]
SPEC = fx.EFFECTS["lugre_friction"]


def _lugre(fc=FC, fs=FS, fv=0.5):
    terms = []
    for ir in IR6:
        s0 = fs / ZB
        terms.append([(SPEC, SPEC.validate({"fc": fc, "fs": fs, "vs": 0.05, "sigma0": s0,
                                            "sigma1": 2 * np.sqrt(s0 * ir), "fv": fv}, "test"))])
    return StickSlip(terms)


def _arm(**kw):
    return DartArm(str(COBOT / "cobot6r.urdf"), gravity=False, rotor_inertia=IR6, internal_dt=1e-3, **kw)


def test_registry_entry_is_plant_only_and_validated():
    assert SPEC.plant_only and not isinstance(SPEC, fx.FrictionEffect)
    assert set(SPEC.units) == {"fc", "fs", "vs", "sigma0", "sigma1", "fv"}
    with pytest.raises(ModelError, match="fs >= fc"):
        SPEC.validate({"fc": 2.0, "fs": 1.0, "vs": 0.05, "sigma0": 1e4, "sigma1": 0, "fv": 0}, "t")
    with pytest.raises(ModelError, match="outside"):
        SPEC.validate({"fc": 1.0, "fs": 1.0, "vs": 0.0, "sigma0": 1e4, "sigma1": 0, "fv": 0}, "t")
    with pytest.raises(ModelError, match="plant-only"):
        SPEC.regressor(fx.RegressorContext(np.zeros((3, 1)), np.zeros((3, 1))), 0, dict(SPEC.default))


def test_observer_model_does_not_include_plant_only_friction():
    truth = load_model(IIWA / "iiwa14.urdf", IIWA / "plant_stick_slip.json")
    obs = load_model(IIWA / "iiwa14.urdf", IIWA / "params.json")
    assert truth.has_plant_only_effects() and not obs.has_plant_only_effects()
    assert [len(t) for t in truth.plant_only_friction] == [1] * 7
    assert not any(truth.friction_terms)                       # LuGre only: nothing in the observer's basis
    q = np.zeros(7)
    assert np.all(truth.friction_torque(q, np.full(7, 0.3)) == 0.0)
    assert np.all(truth.settings.standstill_margin == 0.0)     # the observer knows no static friction here
    with pytest.raises(ModelError, match="plant-only"):
        truth.require_observer_expressible("identify")
    obs.require_observer_expressible("identify")


@pytest.mark.parametrize("integrator", ["euler", "rk2", "rk4"])
def test_held_joint_sticks_below_breakaway_and_breaks_away_above(integrator):
    def run(frac, **kw):
        arm = _arm(integrator=integrator, **kw)
        tau = np.zeros(6)
        tau[0] = frac * FS
        q = []
        for _ in range(2000):
            arm.step(tau, 1e-3)
            q.append(arm.q[0])
        return np.array(q), arm

    q, arm = run(0.8, stick_slip=_lugre())
    assert abs(q[-1]) < 5 * ZB                         # presliding only: a few bristle deflections
    assert abs(q[-1] - q[299]) < 0.1 * ZB              # and no creep once settled (1.7 s)
    assert arm.tau_f[0] == pytest.approx(0.8 * FS, rel=1e-3)   # friction holds the drive exactly
    assert 0 < arm.bristle[0] < ZB
    q, _ = run(1.2, stick_slip=_lugre())
    assert q[-1] > 0.3                                  # broke away and slides
    # the observer's kind of law (Coulomb blended over 0.01 rad/s) creeps under the same 0.8 fs
    band = 0.01
    q, _ = run(0.8, friction=lambda q, qd: FS * np.clip(qd / band, -1, 1))
    assert q[-1] - q[299] > 0.5 * 0.8 * band * 1.7      # creeps at ~0.8 band rad/s: > 40x the bristle


def test_stick_slip_under_a_slow_drive_through_a_spring():
    def run(stick):
        arm = _arm(integrator="rk2", stick_slip=stick)
        k, vd, dt = 200.0, 0.01, 1e-3
        qd = []
        for i in range(6000):
            tau = np.zeros(6)
            tau[0] = k * (vd * i * dt - arm.q[0])
            arm.step(tau, dt)
            qd.append(arm.qd[0])
        return np.array(qd[1000:]) / vd          # after the first breakaway

    v = run(_lugre())
    stuck, slipping = np.abs(v) < 0.1, v > 1.5       # at rest / faster than the drive
    sticks = np.count_nonzero(np.diff(stuck.astype(int)) == 1)
    slips = np.count_nonzero(np.diff(slipping.astype(int)) == 1)
    assert sticks >= 3 and slips >= 3, (sticks, slips)
    assert stuck.mean() > 0.1
    # no stiction (fs = fc): the same drive never stops (a lightly damped oscillation about vd)
    v = run(_lugre(fc=FC, fs=FC))
    assert v[2000:].min() > 0.3


def _plant_run(params, stop=2.0):
    m = load_model(IIWA / "iiwa14.urdf", params)
    p = Plant(m)
    q0 = np.radians([0, 20, 0, -70, 0, 60, 0])
    p.traj = Trajectory(P2P, q0, q0 + np.radians([20, 10, 10, -10, 10, -10, 15]), 0.2, 1.0)
    p.reset_state(q0)
    p.tau_d = p.control(0.0)
    tf = []
    for _ in range(int(round(stop / 1e-3))):
        p.advance(1e-3)
        tf.append(p.arm.tau_f)
    return np.array(tf), p


def test_plant_with_stick_slip_truth_differs_from_the_observers_law():
    tf_truth, p_truth = _plant_run(IIWA / "plant_stick_slip.json")
    tf_obs, p_obs = _plant_run(IIWA / "params.json")
    assert np.abs(tf_truth - tf_obs).max() > 2.0
    fc = np.array([12.17, 12.86, 5.86, 5.86, 3.66, 1.43, 1.64])
    # after the motion (t > 1.2 s + settling) the truth's arm is stuck and friction holds the controller's
    # remaining torque (up to fs = 1.4 fc); the blended law has let it slide to the target (friction ~ 0)
    assert np.abs(tf_truth[-1]).max() > 0.5 * fc.max()
    assert np.abs(tf_obs[-1]).max() < 0.05 * np.abs(tf_truth[-1]).max()
    assert np.all(np.abs(tf_truth[-1]) <= 1.4 * fc * (1 + 1e-3))
    assert np.all(np.abs(p_truth.arm.qd) < 1e-4)


def test_campaign_truth_can_be_a_parameter_file_of_its_own(tmp_path):
    from cobot_observer.detection.campaign_spec import load_campaign, truth_params
    sp = load_campaign(REPO / "models" / "scenarios" / "campaign_small.json")
    assert sp["truth"]["params"] == "../cobot6r/plant_stick_slip.json"
    p = load_params(truth_params(sp, tmp_path))
    assert {e.effect for e in p.effects} >= {"lugre_friction", "position_ripple", "rotor_inertia"}
    sp["truth"]["friction_scale"] = 2.0
    p2 = load_params(truth_params(sp, tmp_path / "x2"))
    a, b = (next(e.parameters for e in pp.effects if e.effect == "lugre_friction") for pp in (p, p2))
    assert b["fs"] == pytest.approx(2 * a["fs"]) and b["fv"] == pytest.approx(2 * a["fv"])
    assert b["sigma0"] == a["sigma0"] and b["vs"] == a["vs"]
    sp["truth"] = {"param": "x"}
    with pytest.raises(ModelError, match="unknown key"):
        truth_params(sp, tmp_path)


@pytest.fixture(scope="module")
def stick_plant_fmu(tmp_path_factory):
    urdf, _ = model_files("cobot6r")
    return build_fmu("plant", urdf, COBOT / "plant_stick_slip.json", tmp_path_factory.mktemp("ss"),
                     "cobot6r_plant_stick_slip")


def test_plant_fmu_outputs_the_command_and_validates(stick_plant_fmu):
    cp = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(stick_plant_fmu)], capture_output=True,
                        text=True)
    assert cp.returncode == 0 and "No problems found" in cp.stdout, cp.stdout + cp.stderr
    from fmpy import read_model_description
    md = {v.name: v for v in read_model_description(str(stick_plant_fmu)).modelVariables}
    assert md["q_d[1]"].unit == "rad" and md["qd_d[6]"].unit == "rad/s"
    assert md["q_d[1]"].causality == "output"
    q0, q1 = np.radians([0, -60, 60, -90, -90, 0]), np.radians([30, -40, 30, -60, -70, 20])
    traj = Trajectory(P2P, q0, q1, 0.1, 0.5)
    h, steps = 0.001, 500
    for mode in (0, 4):
        fmu = FmuInstance(stick_plant_fmu, "plant")
        try:
            fmu.initialize(0.0, steps * h, {"trajectory": 1, "q_start": q0.tolist(), "q_end": q1.tolist(),
                                            "t_start": 0.1, "duration": 0.5, "reaction_mode": mode})
            names = [f"{b}[{i}]" for b in ("q_d", "qd_d", "q", "tau_f") for i in range(1, 7)]
            vrs = [fmu.vr(nm) for nm in names]
            rows = []
            for k in range(steps):
                if k == 300:
                    fmu.set("stop", True)
                rows.append(np.array(fmu.fmu.getReal(vrs)))
                fmu.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        finally:
            fmu.close()
        a = np.array(rows)
        want = np.array([np.concatenate(traj(k * h)[:2]) for k in range(steps)])
        if mode == 0:       # no reaction: the trajectory throughout
            np.testing.assert_allclose(a[:, :12], want, atol=1e-12)
        else:               # floating after the stop at t = 0.3: measured q and zero velocity
            np.testing.assert_allclose(a[:301, :12], want[:301], atol=1e-12)
            np.testing.assert_allclose(a[302:, :6], a[302:, 12:18], atol=1e-12)
            assert np.all(a[302:, 6:12] == 0.0)
        assert np.abs(a[:, 18:]).max() > 0.05          # the FMU's plant has (stick-slip) friction


def test_identify_and_diagnose_refuse_a_plant_only_file_with_one_clear_error(tmp_path):
    from cobot_observer.diagnosis.pipeline import diagnose
    from cobot_observer.identify import identify
    urdf, params = IIWA / "iiwa14.urdf", IIWA / "plant_stick_slip.json"
    with pytest.raises(ModelError, match="plant-only effect.*lugre_friction on iiwa_joint_1"):
        identify(urdf, params, [tmp_path / "rec.csv"], tmp_path / "id", plot=False, progress=False, quiet=True)
    with pytest.raises(ModelError, match="diagnose: .*plant-only"):
        diagnose(urdf, params, [tmp_path / "rec.csv"], tmp_path / "dg", plot=False, show_progress=False)
