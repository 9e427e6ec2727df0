"""Contact episodes beside the latched collision flag, on an arm holding a pose (issue 23, Build 4).

The plant (DART, cobot6r) is ``models/cobot6r/plant_stick_slip.json``: LuGre stick-slip on every
joint (breakaway 1.4x Coulomb), which the observer (``params.json``, eq. 17 friction) does not
model. The arm holds a pose; a hand touches the forearm six times (half-sine 60 N pushes of 0.3 s,
0.6 s apart, longer than hold_time), then clamps it for 2 s. After each touch stiction holds joint
2 where the push left it, and the residual at -1.43 N·m: above the contact level 1.25 N·m of a
2.5 N·m threshold (as on the real Panda, where thresholds calibrated at rest are small), so the
latched flag rises at the first touch and never falls. The contact episodes release at the
threshold where the joint holds a pose: each touch is its own episode and event, and the clamp is
flagged (latched and as an episode) for as long as it lasts. With and without command inputs,
offline, through ``observe`` and through both FMUs.

On the real Panda recordings (``../shared/data/panda_touches``, thresholds 1.5x the largest
residual of each recording's touch-free start): every labelled touch is its own contact event,
none outside a touch, while the latched flag makes one event per recording.

And the stated detection level at rest is the external torque (threshold + widening) / K: a
frictionless plant arm holding a pose under 0.97x / 1.03x that torque is not / is flagged.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("dartpy")

from cobot_observer.build import REPO, build_fmu  # noqa: E402
from cobot_observer.detection.observe import collision_events, observe  # noqa: E402
from cobot_observer.native.fmu import build_native_fmu  # noqa: E402
from cobot_observer.recording import read_recording, recording_columns, write_csv  # noqa: E402
from cobot_observer_core import load_model, run_offline  # noqa: E402
from cobot_observer_core.flags import as_external_torque, blind_zone_at_rest  # noqa: E402
from cobot_observer_core.params import load_params, save_params  # noqa: E402
from cobot_observer_core.plant import P2P, Plant, Trajectory  # noqa: E402
from test_fmu_lifecycle import Instance  # noqa: E402

URDF = REPO / "models" / "cobot6r" / "cobot6r.urdf"
DT = 1e-3
Q0 = np.array([0.0, -1.2, 1.4, -0.2, 1.57, 0.0])
TOUCHES = [(1.0 + 0.9 * i, 0.3) for i in range(6)]       # (start, duration) [s]
CLAMP = (6.3, 2.0)
T_END = 9.0
TH = 2.5


def _push(t: float) -> float:
    """The hand's force [N]: half-sine touches, then a clamp (0.1 s ramp)."""
    for a, d in TOUCHES:
        if a <= t < a + d:
            return 60.0 * np.sin(np.pi * (t - a) / d)
    a, d = CLAMP
    return 60.0 * min(1.0, (t - a) / 0.1) if a <= t < a + d else 0.0


def _hold_pose(truth, force, seed: int, T: float, link: str, point, direction, q0=Q0, friction=True):
    """The plant holding q0 with noise; ``force(t)`` [N] along ``direction`` at ``point`` of ``link``."""
    plant = Plant(truth, friction=friction)
    plant.meas.noise_q, plant.meas.noise_qd, plant.meas.noise_tau = 1e-5, 0.002, 0.05
    plant.meas.rng = np.random.default_rng(seed)
    plant.reset_state(q0)
    plant.traj = Trajectory(P2P, q0.copy(), q0.copy(), t_start=0.0, duration=1.0)
    plant.tau_d = plant.control(0.0)
    rows = []
    for k in range(int(round(T / DT)) + 1):
        t = k * DT
        f = force(t)
        plant.arm.set_contact_force(link if f else None, np.asarray(point, float),
                                    np.asarray(direction, float) * f)
        q_d, qd_d, _ = plant.desired(t)
        qm, qdm, taum = plant.meas.measure(plant.arm.q, plant.arm.qd, plant.measured_torque())
        rows.append((t, qm, qdm, taum, q_d, qd_d, plant.arm.tau_ext.copy()))
        plant.advance(DT)
    return tuple(np.array(x) for x in zip(*rows))


@pytest.fixture(scope="module")
def touches():
    truth = load_model(URDF, REPO / "models" / "cobot6r" / "plant_stick_slip.json")
    params = load_params(REPO / "models" / "cobot6r" / "params.json")
    params.observer["thresholds"] = TH
    t, q, qd, tau, q_d, qd_d, tau_ext = _hold_pose(truth, _push, 5, T_END, "forearm_link", [0.0, 0.0, 0.2],
                                                   [0.0, 0.0, -1.0])
    return {"params": params, "model": load_model(URDF, params), "t": t, "q": q, "qd": qd, "tau": tau,
            "q_d": q_d, "qd_d": qd_d, "tau_ext": tau_ext}


def _runs(flag: np.ndarray, t: np.ndarray) -> list[tuple[float, float]]:
    return [(e["start"], e["end"]) for e in collision_events(t, flag[:, None], np.zeros((len(t), 1)), ["j"])]


def _check_episodes(t, episode, collision):
    ep = _runs(episode, t)
    assert len(ep) == len(TOUCHES) + 1, ep                     # one per touch, one for the clamp
    for (a, d), (start, end), nxt in zip(TOUCHES, ep, TOUCHES[1:] + [CLAMP]):
        assert a <= start < a + d and end < nxt[0], ((a, d), (start, end))
    clamp = (t >= CLAMP[0] + 0.1) & (t < CLAMP[0] + CLAMP[1])
    assert episode[clamp].mean() >= 0.9 and collision[clamp].mean() >= 0.9
    # the latch: raised at the first touch, never falls (stiction holds |r| above the contact level)
    lat = _runs(collision, t)
    assert len(lat) == 1 and TOUCHES[0][0] <= lat[0][0] < sum(TOUCHES[0]) and lat[0][1] == t[-1], lat


@pytest.mark.parametrize("command", [True, False])
def test_each_touch_of_a_held_pose_is_its_own_episode_while_the_latch_stays(touches, command):
    d = touches
    kw = {"q_d": d["q_d"], "qd_d": d["qd_d"]} if command else {}
    res = run_offline(d["model"], d["t"], d["q"], d["qd"], d["tau"], **kw)
    t = d["t"]
    after = np.zeros(len(t), bool)
    for a, dur in TOUCHES[1:]:
        after |= (t > a - 0.3) & (t < a)                       # just before the 2nd..6th touch
    assert np.all(np.abs(res.r[after, 1]) > d["model"].settings.contact_thresholds[1])   # stiction holds r
    assert np.all(np.abs(d["tau_ext"][after]) < 1e-9)                                  # ... without contact
    _check_episodes(t, res.episode_any, res.collision_any)


def test_observe_and_both_fmus_give_the_same_episodes(touches, tmp_path):
    d = touches
    t = d["t"]
    rec = tmp_path / "touches.csv"
    write_csv(rec, recording_columns(t, d["q"], d["qd"], d["tau"], d["q_d"], d["qd_d"]))
    save_params(d["params"], tmp_path / "params.json")
    s = observe(URDF, tmp_path / "params.json", rec, tmp_path / "obs", plot=False)
    assert len(s["contact_events"]) == len(TOUCHES) + 1 and len(s["events"]) == 1
    assert all(e["joints"] == ["j2"] for e in s["contact_events"])
    ref = run_offline(d["model"], t, d["q"], d["qd"], d["tau"], q_d=d["q_d"], qd_d=d["qd_d"])
    fmus = {"py": build_fmu("observer", URDF, tmp_path / "params.json", tmp_path, "touches"),
            "native": build_native_fmu(URDF, tmp_path / "params.json", tmp_path, "touches")}
    X = np.hstack([d["q"], d["qd"], d["tau"]]).tolist()
    C = np.hstack([d["q_d"], d["qd_d"]]).tolist()
    for kind, fmu in fmus.items():
        inst = Instance(fmu, kind)
        inst.init({"command_inputs": True})
        f = inst.fmu
        ivr, cvr = inst.vrs("q") + inst.vrs("qd") + inst.vrs("tau"), inst.vrs("q_d") + inst.vrs("qd_d")
        evr = [inst.vars[f"contact_episode[{i}]"].valueReference for i in range(1, 7)]
        E = []
        for k in range(len(t)):
            f.setReal(ivr, X[k])
            f.setReal(cvr, C[k])
            f.doStep(currentCommunicationPoint=t[k], communicationStepSize=DT)
            E.append(f.getBoolean(evr))
        inst.close()
        np.testing.assert_array_equal(np.array(E, dtype=bool), ref.episode, err_msg=kind)


def test_panda_touches_are_one_contact_event_each(tmp_path):
    """Real Panda holding a pose, 61 labelled touches in four recordings (no command columns)."""
    from conftest import shared
    root = shared("panda_touches")
    urdf = shared("panda_gaz", "panda.urdf")
    files = json.loads((root / "events.json").read_text())["files"]
    base = load_model(urdf)
    hits = false = latched = 0
    for name, info in sorted(files.items()):
        rec = read_recording(root / name, base.n)
        iv = np.array(info["intervals"])[:, :2]
        free = rec.time < iv[0, 0] - 0.3
        r0 = run_offline(base, rec.time, rec.q, rec.qd, rec.tau).r
        params = base.params.copy()
        params.observer["thresholds"] = np.maximum(1.5 * np.abs(r0[free]).max(axis=0), 0.2).tolist()
        res = run_offline(load_model(urdf, params), rec.time, rec.q, rec.qd, rec.tau)
        ep = _runs(res.episode_any, rec.time)
        touched = [[i for i, (a, b) in enumerate(iv) if s <= b + 0.3 and e >= a] for s, e in ep]
        false += sum(not x for x in touched)
        assert all(len(x) <= 1 for x in touched), (name, ep)               # no two touches merged
        hit = [i for x in touched for i in x]
        assert len(hit) == len(set(hit)), (name, ep)                       # no touch split in two
        hits += len(set(hit))
        latched += len(_runs(res.collision_any, rec.time))
    print(f"Panda: {hits} of 61 touches each their own contact event, {false} events outside touches; "
          f"latched collision events: {latched}")
    assert hits == 61 and false == 0 and latched == 4


def test_blind_zone_at_rest_is_the_stated_external_torque():
    """A frictionless plant arm holds a pose (command inputs: at rest within the command tolerance,
    so the widening applies) under a steady external torque on joint 1: 0.97x the stated
    (threshold + widening) / K is not flagged, 1.03x is. The residual-unit level (8.03 N·m on
    cobot6r j1) understated it: 0.97 x 8.46 = 8.2 N·m goes unseen."""
    obs = load_model(URDF, REPO / "models" / "cobot6r" / "params.json")
    from cobot_observer_core import MomentumObserver
    o = MomentumObserver(obs)
    stated = float(as_external_torque(blind_zone_at_rest(o.thresholds, o._margin), o.K)[0])
    assert stated == pytest.approx(8.456, abs=1e-3)
    q0, point = np.array([0.4, -1.2, 1.4, -0.2, 1.57, 0.0]), np.array([0.3, 0.0, 0.0])
    probe = Plant(obs, friction=False)
    probe.reset_state(q0)
    J1 = probe.arm.point_jacobian("shoulder_link", point)[:, 0]   # tangent at the point: only joint 1 loaded
    fractions = {}
    for factor in (0.97, 1.03):
        tau1 = factor * stated
        t, q, qd, tau, q_d, qd_d, tau_ext = _hold_pose(
            obs, lambda s: tau1 / np.linalg.norm(J1) * min(1.0, max(0.0, (s - 1.0) / 0.1)), 7, 2.5,
            "shoulder_link", point, -J1 / np.linalg.norm(J1), q0=q0, friction=False)
        steady = t > 1.6
        # the plant's truth (the arm yields a little: the lever changes by < 1e-4)
        assert np.abs(np.abs(tau_ext[steady, 0]) / tau1 - 1).max() < 1e-4
        assert np.abs(tau_ext[steady, 1:]).max() < 1e-9
        res = run_offline(obs, t, q, qd, tau, q_d=q_d, qd_d=qd_d)
        # at rest: widened (by the margin times a weight just below 1: the measured qd is noisy)
        assert o._margin[0] >= res.widening[steady, 0].min() > 0.97 * o._margin[0]
        fractions[factor] = float(res.collision[steady, 0].mean())
    assert fractions[0.97] == 0.0 and fractions[1.03] == 1.0, fractions
