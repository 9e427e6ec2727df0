"""ArmPlant FMU ground truth and the paper's two simulations, end to end through fmpy."""
import numpy as np
import pytest

from cobot_observer.build import build_fmu, model_files
from cobot_observer.cosim import ObserverSpec, run_cosim
from cobot_observer.cosim.fmu_host import FmuInstance
from cobot_observer.cosim.scenarios import REPO, run_scenario
from cobot_observer_core import load_model
from cobot_observer_core.plant import P2P, Trajectory

SCEN = REPO / "models" / "scenarios"


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    out = tmp_path_factory.mktemp("cosim_fmus")
    urdf, params = model_files("cobot6r")
    return (build_fmu("plant", urdf, params, out, "cobot6r"),
            build_fmu("observer", urdf, params, out, "cobot6r"), urdf, params)


def _run_plant(fmu, params, steps, h=0.001):
    p = FmuInstance(fmu, "plant")
    try:
        p.initialize(0.0, steps * h, params)
        names = [f"{b}[{i}]" for b in ("q_true", "qd_true", "tau", "tau_ext") for i in range(1, 7)]
        vrs = [p.vr(nm) for nm in names]
        rows = []
        for k in range(steps):
            rows.append(p.fmu.getReal(vrs))
            p.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        rows.append(p.fmu.getReal(vrs))
    finally:
        p.close()
    a = np.array(rows)
    return a[:, :6], a[:, 6:12], a[:, 12:18], a[:, 18:24]


def test_static_known_force_gives_JT_F(fmus):
    plant, _, urdf, params = fmus
    q0 = [0.3, -0.4, 0.8, -0.5, 0.6, 0.2]
    F = np.array([12.0, -5.0, 7.0])
    point = [0.02, -0.01, 0.05]
    q, qd, tau, tau_ext = _run_plant(plant, {"trajectory": 0, "q_start": q0, "friction": False,
                                             "force_link": "wrist_3_link", "force_point": point,
                                             "force_direction": list(F / np.linalg.norm(F)),
                                             "force_magnitude": float(np.linalg.norm(F)),
                                             "force_start": 0.0, "force_duration": 10.0}, 50)
    dyn = load_model(urdf, params).dynamics
    for k in (0, 10, 50):
        J = dyn.frame_jacobian(q[k], "wrist_3_link", point)
        np.testing.assert_allclose(tau_ext[k], J[:3].T @ F, atol=1e-9)
    assert np.abs(tau_ext[0]).max() > 1.0


def test_measured_torque_equals_controller_torque(fmus):
    plant, _, urdf, params = fmus
    q0, q1 = np.array([0, 0.2, 0.4, 0, 0.3, 0]), np.array([0.5, -0.2, 0.9, 0.4, -0.3, 1.0])
    prm = {"trajectory": 1, "q_start": list(q0), "q_end": list(q1), "t_start": 0.0, "duration": 0.5}
    q, qd, tau, _ = _run_plant(plant, prm, 300)
    m = load_model(urdf, params)
    from cobot_observer_core.dynamics import RigidBodyModel
    ctrl = RigidBodyModel(urdf, rotor_inertia=m.rotor_inertia)
    traj = Trajectory(P2P, q0, q1, 0.0, 0.5)
    Kp, Kd = (2 * np.pi * 8.0) ** 2, 4 * np.pi * 8.0
    for k in (0, 57, 150, 299):
        qdes, qddes, qdddes = traj(k * 0.001)
        a = qdddes + Kp * (qdes - q[k]) + Kd * (qddes - qd[k])
        np.testing.assert_allclose(tau[k], ctrl.inverse_dynamics(q[k], qd[k], a), atol=1e-8)


def test_no_friction_no_force_residual_within_noise(fmus):
    plant, observer, *_ = fmus
    sigma = 0.05
    res = run_cosim(plant, {"trajectory": 1, "q_start": [0] * 6, "q_end": [0.8, -0.4, 1.2, 0.6, -0.8, 1.5],
                            "t_start": 0.2, "duration": 2.0, "friction": False, "noise_tau": sigma,
                            "noise_q": 1e-5, "noise_qd": 1e-4, "seed": 3},
                    [ObserverSpec("o", observer, {"friction_compensation": False})], 0.001, 2.5)
    r = res.observers["o"]["r"]
    # prefilter + observer average the torque noise; the bound is the noise std itself
    assert np.abs(r[200:]).max() < sigma, np.abs(r).max(axis=0)
    assert np.abs(r[200:]).max() > 1e-4   # the noise is really there


def test_paper_sim1(tmp_path):
    s = run_scenario(SCEN / "paper_sim1.json", tmp_path / "s1", progress=False)
    assert s["detected"] and s["false_alarms"] == 0
    for j in ("j2", "j3"):
        pj = s["per_joint"][j]
        assert pj["peak_external_torque"] > 1.0
        assert pj["tracking_error"] <= 0.10 * pj["peak_external_torque"], pj
        assert pj["detected"]
    assert s["detection_delay"] < 0.1
    for f in ("result.csv", "summary.json", "system.ssp", "residual_observer.png", "trajectory.png"):
        assert (tmp_path / "s1" / f).is_file()


def test_paper_sim1_ssp_matches_fmpy_ssp_master(tmp_path):
    s = run_scenario(SCEN / "paper_sim1.json", tmp_path / "s1", stop_time=4.0, progress=False,
                     plot=False, ssp_check=True)
    c = s["ssp"]["fmpy_check"]
    assert c["rows_compared"] > 2000 and c["max_abs_r"] > 1.0
    assert c["max_abs_diff"] < 1e-8


def test_paper_sim2_iiwa(tmp_path):
    s = run_scenario(SCEN / "paper_sim2_iiwa.json", tmp_path / "s2", progress=False, plot=False, ssp=False)
    comp, unc = s["observers"]["compensated"], s["observers"]["uncompensated"]
    # with compensation a 1 N.m threshold detects the 8 N contact
    assert comp["detected"] and comp["detection_delay"] < 0.1
    # the plant's truth is LuGre stick-slip (plant_stick_slip.json), the observer compensates Coulomb +
    # viscous: no inverse crime, the residual keeps the unmodelled stiction (the arm sticks short of the
    # target with up to fs = 1.4 fc held by friction), far above the 0.045 N.m of a plant with the
    # observer's own law
    assert 1.0 < comp["clean_threshold"] < 1.4 * 12.86 * 1.01
    # without, the smallest threshold free of false alarms misses it
    assert unc["clean_threshold"] > 8.0
    assert not unc["detected_at_clean_threshold"]
    assert unc["false_alarms"] > 0      # the paper's 8 N.m threshold is not free of false alarms here


def test_paper_sim2_as_published(tmp_path):
    # the paper's setting: the plant's friction is the observer's own Coulomb + viscous law
    s = run_scenario(SCEN / "paper_sim2_iiwa_as_published.json", tmp_path / "s2p", progress=False, plot=False,
                     ssp=False)
    comp, unc = s["observers"]["compensated"], s["observers"]["uncompensated"]
    # the paper: "after compensation, the threshold value was set much lower (i.e. 1 Nm), and the collision
    # was able to be detected" -- detected, no false alarm, and 1 N.m is above the contact-free residual
    assert comp["detected"] and comp["false_alarms"] == 0 and comp["detection_delay"] < 0.1
    assert comp["clean_threshold"] < 1.0 and comp["detected_at_clean_threshold"]
    # the paper: "the small collision force never reached the threshold value of 8 Nm" (uncompensated):
    # the 8 N contact's torque stays below 8 N.m on every joint, and above the contact-free residual
    # (friction) the contact is not detected
    assert max(pj["peak_external_torque"] for pj in unc["per_joint"].values()) < 8.0
    assert unc["clean_threshold"] > 8.0 and not unc["detected_at_clean_threshold"]
    # this arm's friction (up to 12.2 N.m Coulomb on joint 1) alone crosses 8 N.m during the motion: the
    # flag is already up when the contact starts (delay 0), so `detected` here is friction's, not the contact's
    assert unc["false_alarms"] >= 1 and unc["detection_delay"] == 0.0


def test_paper_sim2_ssp_keeps_both_observers_apart(tmp_path):
    s = run_scenario(SCEN / "paper_sim2_iiwa.json", tmp_path / "s2", stop_time=2.5, progress=False,
                     plot=False, ssp_check=True)
    c = s["ssp"]["fmpy_check"]
    assert set(c["observers"]) == {"compensated", "uncompensated"}
    assert c["max_abs_diff"] < 1e-8 and c["max_abs_r"] > 5.0
