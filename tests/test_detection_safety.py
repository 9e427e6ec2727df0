"""Detection safety against physics the observer does not share (issue: a clamp at rest).

The plant (DART, cobot6r) has LuGre stick-slip friction on joint 1 (fc 6 N·m, breakaway
fs 8.4 N·m, Stribeck velocity 0.05 rad/s, bristle states); the observer's model has plain
Coulomb + viscous friction (fc 6 N·m) and 7 N·m thresholds, whose "auto" widening at rest is
the model's static level (6 N·m). A stiff obstacle touches a point 0.3 m from joint 1's axis
on link 1 (only joint 1 is loaded, the contact link is 1), and the controller pins the arm
against it with 10.5 N·m = 1.5x the moving threshold:

* started while moving: joint 1 swings into the obstacle at 0.25 rad/s (P2P ending 1.5x-
  threshold's worth of servo error beyond it);
* started at rest: the arm rests touching the obstacle for 2 s, then its command moves
  slowly into it.

Flagged >= 90 % of the clamp, with and without command inputs, except the one case the
README states as the blind zone: a stiff clamp at rest without command inputs is seen only
above threshold + widening (here 13 N·m); a compliant one is seen through the joint's drift.
"""
from __future__ import annotations

import math
import threading

import numpy as np
import pytest

pytest.importorskip("dartpy")

from cobot_observer.build import REPO  # noqa: E402
from cobot_observer_core import MomentumObserver, load_model, run_offline  # noqa: E402
from cobot_observer_core.params import params_from_dict  # noqa: E402
from cobot_observer_core.plant import P2P, Plant, Trajectory  # noqa: E402

URDF = REPO / "models" / "cobot6r" / "cobot6r.urdf"
TH = 7.0
CLAMP = 1.5 * TH                    # N·m on joint 1
R_ARM = 0.3                         # m, obstacle point from joint 1's axis
POINT = [R_ARM, 0.0, 0.0]
DT = 1e-3
ROTOR = [0.499, 0.499, 0.499, 0.1925, 0.1925, 0.1925]


def _params(plant: bool) -> dict:
    rotor = [{"effect": "rotor_inertia", "joint": f"j{i + 1}", "parameters": {"inertia": x}}
             for i, x in enumerate(ROTOR)]
    if plant:
        s0 = 8.4 / 2e-4
        fr = {"effect": "lugre_friction", "joint": "j1", "parameters": {
            "fc": 6.0, "fs": 8.4, "vs": 0.05, "sigma0": s0, "sigma1": 2 * math.sqrt(s0 * ROTOR[0]), "fv": 1.0}}
        return {"format": "cobot-observer-params", "version": 1, "effects": [fr] + rotor}
    return {"format": "cobot-observer-params", "version": 1, "effects": rotor + [
        {"effect": "coulomb_friction", "joint": "j1", "parameters": {"fc": 6.0}},
        {"effect": "viscous_friction", "joint": "j1", "parameters": {"fv": 1.2}}],
        "observer": {"thresholds": TH}}


@pytest.fixture(scope="module")
def models():
    return (load_model(URDF, params_from_dict(_params(True), "plant")),
            load_model(URDF, params_from_dict(_params(False), "observer")))


Q0 = np.array([0.0, -1.2, 1.4, -0.2, 1.57, 0.0])


def _setup(truth, q_contact: float, stiffness: float):
    plant = Plant(truth)
    plant.meas.noise_qd, plant.meas.noise_tau = 0.002, 0.05
    plant.meas.rng = np.random.default_rng(5)
    q = Q0.copy()
    q[0] = q_contact
    plant.reset_state(q)
    p = plant.arm.link_point_world("shoulder_link", np.array(POINT))
    tangent = plant.arm.point_jacobian("shoulder_link", np.array(POINT))[:, 0]
    plant.arm.set_obstacle("shoulder_link", np.array(POINT), p, -tangent / np.linalg.norm(tangent), stiffness, 0.0)
    M11 = truth.dynamics.mass_matrix(q)[0, 0]
    # servo error for the clamp torque, plus the obstacle's compression at that torque
    overshoot = CLAMP / (plant.Kp[0] * M11) + CLAMP / (stiffness * R_ARM ** 2)
    return plant, overshoot


def _run(plant, T: float):
    plant.tau_d = plant.control(0.0)            # the servo holds from the first sample on
    rows = []
    for k in range(int(round(T / DT)) + 1):
        t = k * DT
        q_d, qd_d, _ = plant.desired(t)
        qm, qdm, taum = plant.meas.measure(plant.arm.q, plant.arm.qd, plant.measured_torque())
        rows.append((t, qm, qdm, taum, q_d, qd_d, plant.arm.obstacle_force.copy()))
        plant.advance(DT)
    t, q, qd, tau, q_d, qd_d, F = (np.array(x) for x in zip(*rows))
    return t, q, qd, tau, q_d, qd_d, np.linalg.norm(F, axis=1)


def _clamp_moving(truth, stiffness=75e3):
    q_c = 0.4
    plant, over = _setup(truth, q_c, stiffness)
    span = over / 0.05                      # the obstacle at 95 % of the path: ~0.61 span/T there
    q_start = Q0.copy()
    q_start[0] = q_c - 0.95 * span
    q_end = q_start.copy()
    q_end[0] = q_start[0] + span
    T = 0.61 * span / 0.25
    plant.reset_state(q_start)
    plant.traj = Trajectory(P2P, q_start, q_end, t_start=0.3, duration=T)
    return _run(plant, 0.3 + T + 3.0)


def _clamp_at_rest(truth, stiffness):
    q_c = 0.4
    plant, over = _setup(truth, q_c, stiffness)
    q_end = plant.arm.q.copy()
    q_end[0] += over
    # the command presses into the obstacle within 50 ms (faster than standstill_velocity)
    plant.traj = Trajectory(P2P, plant.arm.q.copy(), q_end, t_start=2.0, duration=0.05)
    return _run(plant, 6.0)


def _fraction_flagged(obs_model, run, command: bool):
    t, q, qd, tau, q_d, qd_d, F = run
    kw = {"q_d": q_d, "qd_d": qd_d} if command else {}
    res = run_offline(obs_model, t, q, qd, tau, **kw)
    # the clamp: in contact and the servo pushes with more than half the clamp torque (at rest,
    # stiction may take part of it from the obstacle: the residual sees the servo, as a user would)
    push = np.abs(tau[:, 0] - np.array([obs_model.dynamics.gravity(x)[0] for x in q]))
    clamp = (F > 0) & (push > 0.5 * CLAMP)
    assert clamp.sum() > 1000                 # > 1 s of clamp
    return float(res.collision[clamp, 0].mean()), res, clamp


@pytest.fixture(scope="module")
def moving(models):
    return _clamp_moving(models[0])


@pytest.mark.parametrize("command", [True, False])
def test_clamp_started_while_moving_is_flagged_for_as_long_as_it_lasts(models, moving, command):
    frac, res, clamp = _fraction_flagged(models[1], moving, command)
    r1 = res.r[clamp, 0]
    # the residual sees the pinning torque (the motor's effort into the obstacle)
    assert np.median(np.abs(r1)) > 0.9 * 0.95 * CLAMP * 0.9
    assert frac >= 0.9, frac


@pytest.mark.parametrize("command", [True, False])
def test_compliant_clamp_started_at_rest_is_flagged(models, command):
    """The obstacle gives 1.6 mrad at 10.5 N·m: the command (q far from q_d) or, without one, the
    drift from where the joint came to rest ends the rest, so no widening hides the clamp."""
    frac, _, _ = _fraction_flagged(models[1], _clamp_at_rest(models[0], 75e3), command)
    assert frac >= 0.9, frac


def test_stiff_clamp_at_rest_blind_zone_without_command(models):
    """A clamp that neither moves the joint by the position tolerance nor exceeds threshold +
    widening is invisible without command inputs (the stated blind zone); with them it is seen."""
    run = _clamp_at_rest(models[0], 3e6)
    frac_cmd, _, _ = _fraction_flagged(models[1], run, True)
    frac_none, res, clamp = _fraction_flagged(models[1], run, False)
    assert frac_cmd >= 0.9, frac_cmd
    blind = TH + min(models[1].settings.standstill_margin[0], models[1].static_friction_level()[0])
    assert np.all(np.abs(res.r[clamp, 0]) < blind)          # inside the blind zone ...
    assert frac_none < 0.1                                   # ... and not flagged: as stated


@pytest.mark.parametrize("command", [True, False])
def test_holding_a_pose_with_stick_slip_raises_no_false_alarm(models, command):
    truth, obs_model = models
    plant = Plant(truth)
    plant.meas.noise_qd, plant.meas.noise_tau = 0.002, 0.05
    plant.meas.rng = np.random.default_rng(8)
    plant.reset_state(Q0)
    plant.traj = Trajectory(P2P, Q0.copy(), Q0.copy(), t_start=0.0, duration=1.0)
    t, q, qd, tau, q_d, qd_d, F = _run(plant, 5.0)
    kw = {"q_d": q_d, "qd_d": qd_d} if command else {}
    res = run_offline(obs_model, t, q, qd, tau, **kw)
    assert not res.collision_any.any(), np.abs(res.r).max(axis=0)


def test_stopping_with_stick_slip_raises_no_false_alarm_with_command_inputs(models):
    """After a motion, stiction holds the joint with a servo error (here 3.2 mrad, 7.6 N·m): with
    the command the joint is at rest at its command and widened at once. Without command inputs
    it is not widened during the dwell, so this residual (above the 7 N·m threshold) would be
    flagged: the price of the dwell, which calibrate's thresholds then cover (test_calibrate)."""
    command = True
    truth, obs_model = models
    plant = Plant(truth)
    plant.meas.noise_qd, plant.meas.noise_tau = 0.002, 0.05
    plant.meas.rng = np.random.default_rng(9)
    q_end = Q0.copy()
    q_end[0] += 0.6
    q_end[1] += 0.3
    plant.reset_state(Q0)
    plant.traj = Trajectory(P2P, Q0.copy(), q_end, t_start=1.0, duration=1.5)   # hold, move, hold
    t, q, qd, tau, q_d, qd_d, F = _run(plant, 6.0)
    assert not F.any()
    kw = {"q_d": q_d, "qd_d": qd_d} if command else {}
    res = run_offline(obs_model, t, q, qd, tau, **kw)
    assert not res.collision_any.any(), np.abs(res.r).max(axis=0)
    # stick-slip is really there: the plant's friction at rest is not the model's (0 at rest)
    assert np.abs(res.r[t > 3.0, 0]).max() > 0.05


# -- force estimate ------------------------------------------------------------------------------
@pytest.mark.parametrize("model_name", ["cobot6r", "iiwa14"])
def test_force_estimate_on_three_links(model_name):
    """tau_ext = J_v(p)^T F at the distal end of links 3..n; the observer's estimator returns F
    from r = K tau_ext (not K F), on the right link, and NaN on links 1-2 (undefined)."""
    from cobot_observer.build import model_files
    m = load_model(*model_files(model_name))
    obs = MomentumObserver(m)
    fe = obs.force_estimator
    rng = np.random.default_rng(1)
    q = rng.uniform(-1.0, 1.0, m.n) + 0.3
    K = obs.K
    tested = 0
    for link in range(3, m.n + 1):
        F = rng.normal(0.0, 20.0, 3)
        J = fe.point_jacobian(q, link)
        tau_ext = J.T @ F
        assert np.all(tau_ext[link:] == 0.0)          # only joints up to the link carry it
        est = fe.estimate(q, (K * tau_ext) / K, link)
        if np.linalg.matrix_rank(J, tol=1e-9) < 3:    # e.g. iiwa link 3: joint 3's axis meets its end
            assert np.all(np.isnan(est))
            continue
        np.testing.assert_allclose(est, F, rtol=1e-6, atol=1e-6)
        tested += 1
    assert tested >= 3
    assert np.all(np.isnan(fe.estimate(q, np.ones(m.n), 2)))


def test_force_estimate_through_the_observer_uses_the_contact_link(models):
    """Offline: the residual of the moving clamp (contact on link 1) gives NaN (undefined);
    a synthetic contact on link 4 gives F within 5 % through the whole chain r = K tau_ext."""
    _, obs_model = models
    from cobot_observer.build import model_files
    m = load_model(*model_files("cobot6r"))
    obs = MomentumObserver(m)
    q = Q0.copy()
    J = obs.force_estimator.point_jacobian(q, 4)
    F = 40.0 * J[:, 3] / np.linalg.norm(J[:, 3]) + np.array([5.0, 10.0, -10.0])
    tau_ext = J.T @ F
    assert np.abs(tau_ext[3]) > m.settings.contact_thresholds[3] / 0.9   # link 4 is isolable
    N = 400
    t = np.arange(N) * 1e-3
    G = m.dynamics.gravity(q) + m.friction_torque(q, np.zeros(m.n))
    tau = np.tile(G, (N, 1))
    tau[100:] -= tau_ext             # a static arm under tau_ext: the motor holds tau = G - tau_ext
    res = run_offline(m, t, np.tile(q, (N, 1)), np.zeros((N, m.n)), tau)
    # (M qdd + C qd + G + tau_f = tau + tau_ext, observer.py) and r -> K tau_ext
    k = N - 1
    assert res.contact_link[k] == 4
    np.testing.assert_allclose(res.force[k], F, rtol=0.05, atol=0.5)


# -- threads -------------------------------------------------------------------------------------
def test_two_observers_of_one_model_in_two_threads_equal_sequential():
    from cobot_observer.build import model_files
    m = load_model(*model_files("cobot6r"))
    rng = np.random.default_rng(4)
    N = 3000
    t = np.arange(N) * 1e-3
    runs = []
    for s in range(2):
        ph = np.arange(N)[:, None] * 1e-3 * (1 + s) + np.arange(m.n)
        q, qd = 0.5 * np.sin(ph), 0.5 * (1 + s) * np.cos(ph)
        tau = rng.normal(0, 3, (N, m.n)) + 10 * s
        runs.append((q, qd, tau))

    def go(obs, run, out):
        q, qd, tau = run
        out.append(np.array([obs.step(t[k], q[k], qd[k], tau[k]).copy() for k in range(N)]))

    seq = []
    for run in runs:
        go(MomentumObserver(m), run, seq)
    par = [[], []]
    th = [threading.Thread(target=go, args=(MomentumObserver(m), run, out)) for run, out in zip(runs, par)]
    for x in th:
        x.start()
    for x in th:
        x.join()
    for a, b in zip(seq, par):
        assert np.array_equal(a, b[0])


# -- the FMU: time, fixed parameters, dependencies, command inputs ----------------------------------
@pytest.fixture(scope="module")
def observer_fmu(tmp_path_factory):
    from cobot_observer.build import build_fmu, model_files
    return build_fmu("observer", *model_files("cobot6r"), tmp_path_factory.mktemp("obs"), "cobot6r")


@pytest.mark.parametrize("compiled", [True, False])
def test_fmu_clock_restart_is_a_fault_then_recovers_and_sees_the_contact(observer_fmu, compiled):
    """A master restarts its time without restoring a state: the step is a fault (flags asserted,
    warning logged), the observer restarts at the next later sample, and a 20 N·m contact after
    the restart is flagged. A repeated time stamp with other inputs is a fault too."""
    from cobot_observer.build import model_files
    from test_fmu_lifecycle import Instance
    m = load_model(*model_files("cobot6r"))
    inst = Instance(observer_fmu, f"clock{int(compiled)}")
    inst.init({"compiled_kernel": compiled})
    ivr = inst.vrs("q") + inst.vrs("qd") + inst.vrs("tau")
    fault_vr, col_vr = inst.vrs("fault"), inst.vrs("collision")
    q = Q0.copy()
    G = m.dynamics.gravity(q)
    times = list(np.arange(150) * 1e-3) + list(np.arange(400) * 1e-3)      # restart at row 150
    times.insert(60, times[59])                                                # a repeated time
    faults, flags = [], []
    for k, t in enumerate(times):
        tau = G.copy()
        if k >= 300:
            tau[1] -= 20.0
        if k == 60:
            tau[0] += 0.5                                                      # other inputs
        inst.fmu.setReal(ivr, list(q) + [0.0] * m.n + list(tau))
        inst.fmu.doStep(currentCommunicationPoint=float(t), communicationStepSize=1e-3)
        faults.append(inst.fmu.getBoolean(fault_vr)[0])
        flags.append(inst.fmu.getBoolean(col_vr)[0])
    log = inst.messages(1)
    inst.close()
    assert [k for k, f in enumerate(faults) if f] == [60, 151]
    assert flags[60] and flags[151]                       # fail-safe on the faulty samples
    assert not any(flags[152:300])                        # restarted cleanly, no contact yet
    assert all(flags[420:])                               # the contact after the restart is seen
    assert "time" in log and "backwards" in log or "does not advance" in log


def test_fmu_fixed_parameter_after_init_is_refused_and_reads_back_the_value_in_use(observer_fmu):
    from test_fmu_lifecycle import Instance
    inst = Instance(observer_fmu, "fixed")
    inst.init({})
    vr = inst.vrs("K_r")[:1]
    inst.fmu.setReal(vr, [50.0])                          # no fmi2Fatal (pythonfmu), refused
    assert inst.fmu.getReal(vr) == [25.0]
    inst.fmu.setReal(inst.vrs("threshold")[:1], [3.0])    # a tunable one is taken
    assert inst.fmu.getReal(inst.vrs("threshold")[:1]) == [3.0]
    inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
    errors = [msg for s, msg in inst.log if s >= 3]
    inst.close()
    assert any("K_r[1]" in msg and "fixed" in msg for msg in errors)


def test_model_description_declares_no_direct_feedthrough(observer_fmu):
    from fmpy import read_model_description
    md = read_model_description(str(observer_fmu))
    assert md.outputs and all(u.dependencies == [] for u in md.outputs)


@pytest.mark.parametrize("compiled", [True, False])
def test_fmu_with_command_inputs_equals_offline_and_acknowledge_releases(models, moving, tmp_path, compiled):
    """The moving clamp through the FMU with q_d/qd_d connected: the same flags as the offline
    path (compiled and numpy steps); acknowledge releases a latched flag the residual no longer
    raises."""
    from cobot_observer.build import build_fmu
    from test_fmu_lifecycle import Instance
    _, obs_model = models
    t, q, qd, tau, q_d, qd_d, F = moving
    import json
    pfile = tmp_path / "obs.json"
    pfile.write_text(json.dumps(_params(False)))
    fmu = build_fmu("observer", URDF, pfile, tmp_path, "clamp")
    off = run_offline(obs_model, t, q, qd, tau, q_d=q_d, qd_d=qd_d)
    inst = Instance(fmu, f"cmd{int(compiled)}")
    inst.init({"compiled_kernel": compiled, "command_inputs": True})
    ivr = inst.vrs("q") + inst.vrs("qd") + inst.vrs("tau") + inst.vrs("q_d") + inst.vrs("qd_d")
    cvr, rvr, ack = [inst.vars["collision[1]"].valueReference], inst.vrs("r"), inst.vrs("acknowledge")
    cols, rs = [], []
    for k in range(len(t)):
        inst.fmu.setReal(ivr, list(np.concatenate([q[k], qd[k], tau[k], q_d[k], qd_d[k]])))
        inst.fmu.doStep(currentCommunicationPoint=float(t[k]), communicationStepSize=1e-3)
        cols.append(inst.fmu.getBoolean(cvr)[0])
        rs.append(inst.fmu.getReal(rvr))
    np.testing.assert_allclose(np.array(rs), off.r, atol=1e-9)
    assert cols == list(off.collision[:, 0])
    # after the run: the residual stays at the clamp; pretend it fell below the threshold but above
    # the contact level: the flag holds until acknowledged
    x = np.concatenate([q[-1], qd[-1], tau[-1], q_d[-1], qd_d[-1]])
    G = obs_model.dynamics.gravity(q[-1])
    x[2 * obs_model.n:3 * obs_model.n] = G
    x[2 * obs_model.n] += 5.0 / 0.95 * np.sign(off.r[-1, 0])     # |r| -> 5 N·m: held, not raised
    tk = t[-1]
    for _ in range(400):
        tk += 1e-3
        inst.fmu.setReal(ivr, list(x))
        inst.fmu.doStep(currentCommunicationPoint=float(tk), communicationStepSize=1e-3)
    held = inst.fmu.getBoolean(cvr)[0]
    inst.fmu.setBoolean(ack, [True])
    tk += 1e-3
    inst.fmu.doStep(currentCommunicationPoint=float(tk), communicationStepSize=1e-3)
    released = not inst.fmu.getBoolean(cvr)[0]
    inst.close()
    assert held and released


@pytest.mark.parametrize("link", [3, 4, 5])
def test_force_estimate_from_a_dart_plant_contact_on_three_links(link):
    """A known force at the distal end of link 3, 4 or 5 of the DART plant holding a pose (not the
    TCP: cobot6r's tool0 lies on joint 6's axis, where a force gives joint 6 no torque, so such a
    contact isolates to link 5):
    the offline observer's F_est (from the measured torques only) recovers it within 3 %. Contact
    levels low enough that the contact joint is isolated, no widening (the arm rests)."""
    import pinocchio as pin
    from cobot_observer.build import model_files
    from cobot_observer_core.params import load_params
    urdf, pfile = model_files("cobot6r")
    p = load_params(pfile)
    p.observer.update({"thresholds": 0.5, "contact_thresholds": 0.1, "standstill_margin": 0.0})
    m = load_model(urdf, p)
    plant = Plant(m, friction=False)
    plant.reset_state(Q0)
    plant.traj = Trajectory(P2P, Q0.copy(), Q0.copy(), t_start=0.0, duration=1.0)
    pm = m.dynamics.model
    # the next joint's origin, in the frame of the child link of joint `link`
    child = next(f.name for f in pm.frames if f.parentJoint == link and f.type == pin.FrameType.BODY)
    point = np.array(pm.jointPlacements[link + 1].translation)
    F = np.array([20.0, -25.0, 15.0])
    plant.force = (child, point, F / np.linalg.norm(F), float(np.linalg.norm(F)), 0.5, 2.0)
    t, q, qd, tau, q_d, qd_d, _ = _run(plant, 2.5)
    res = run_offline(m, t, q, qd, tau)
    win = (t > 1.2) & (t < 2.4)
    assert np.all(res.contact_link[win] == link)
    est = np.median(res.force[win], axis=0)
    np.testing.assert_allclose(est, F, rtol=0, atol=0.03 * np.linalg.norm(F))
