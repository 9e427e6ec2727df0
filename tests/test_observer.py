import numpy as np
import pytest

from arms import EVERY_EFFECT, pendulum_urdf, planar_2r_urdf, simulate
from cobot_observer_core import MomentumObserver, load_model, run_offline
from cobot_observer_core.params import params_from_dict


def _params(**observer):
    return params_from_dict({"format": "cobot-observer-params", "version": 1,
                             "observer": observer}, "test")


@pytest.mark.parametrize("arm", ["pendulum", "planar2r"])
def test_residual_follows_first_order_response_to_torque_step(tmp_path, arm):
    urdf = (pendulum_urdf(tmp_path / "p.urdf") if arm == "pendulum"
            else planar_2r_urdf(tmp_path / "p.urdf"))
    model = load_model(urdf, _params(K_r=25.0, K=0.95, filter_tau=0.0))
    n = model.n
    dyn = model.dynamics
    t_s, tau_c = 0.5, np.array([3.0, -2.0][:n])

    def drive(t, q, qd):  # gravity compensation + a smooth motion
        return dyn.gravity(q) + 0.8 * np.sin(3 * t + np.arange(n))

    def ext(t, q, qd):
        return tau_c if t >= t_s - 1e-9 else np.zeros(n)

    t, q, qd, tau = simulate(urdf, 1.5, 0.001, drive, ext)
    res = run_offline(model, t, q, qd, tau)
    expect = np.where(t[:, None] >= t_s - 1e-9,
                      0.95 * tau_c * (1 - np.exp(-25.0 * np.clip(t[:, None] - t_s, 0, None))), 0.0)
    err = np.abs(res.r - expect).max(axis=0)
    assert np.all(err <= 0.01 * np.abs(tau_c)), err
    # sanity: it is not trivially zero
    assert np.all(np.abs(res.r[-1]) > 0.9 * np.abs(tau_c))


def test_offline_equals_streaming_with_every_effect(ur10e_urdf):
    from cobot_observer_core.effects import EFFECTS
    effects = EVERY_EFFECT
    assert {e["effect"] for e in effects} == set(EFFECTS)
    for fv in ("raw", "filtered"):
        p = params_from_dict({"format": "cobot-observer-params", "version": 1, "effects": effects,
                              "observer": {"friction_velocity": fv}}, "t")
        m = load_model(ur10e_urdf, p)
        rng = np.random.default_rng(0)
        N = 1500
        for t in (np.arange(N) * 0.002, np.concatenate([[0], np.cumsum(rng.uniform(0.001, 0.004, N - 1))])):
            w = np.arange(1, 7)
            q, qd = np.sin(np.outer(t, w)), w * np.cos(np.outer(t, w))
            tau = rng.normal(size=(N, 6)) * 5
            res = run_offline(m, t, q, qd, tau)
            o = MomentumObserver(m)
            R = np.array([o.step(t[k], q[k], qd[k], tau[k]).copy() for k in range(N)])
            assert np.abs(R - res.r).max() < 1e-9
            assert np.abs(res.r).max() > 1.0


def test_no_contact_no_friction_gives_zero_residual(planar2r):
    model = load_model(planar2r, _params(filter_tau=0.0))
    dyn = model.dynamics
    t, q, qd, tau = simulate(planar2r, 1.0, 0.001, lambda t, q, qd: dyn.gravity(q) + np.sin(5 * t))
    res = run_offline(model, t, q, qd, tau)
    assert np.abs(res.r).max() < 2e-3


def test_friction_compensation_removes_friction_from_residual(tmp_path):
    urdf = planar_2r_urdf(tmp_path / "f.urdf")
    effects = [{"effect": "stribeck_fourier", "joint": j, "parameters": {
        **{f"{k}_pos": v for k, v in zip("abcdefgh", [0.8, 0.6, 0.4, 20.0, 0.1, 0.3, 0.05, 0.1])},
        **{f"{k}_neg": v for k, v in zip("abcdefgh", [0.8, -0.6, -0.4, 20.0, 0.1, 0.25, 0.05, 0.1])}}}
        for j in ("j1", "j2")]
    base = {"format": "cobot-observer-params", "version": 1, "effects": effects}
    on = load_model(urdf, params_from_dict({**base, "observer": {"filter_tau": 0.0}}, "t"))
    off = load_model(urdf, params_from_dict(
        {**base, "observer": {"filter_tau": 0.0, "friction_compensation": False}}, "t"))
    dyn = on.dynamics
    t, q, qd, tau = simulate(urdf, 2.0, 0.001,
                             lambda t, q, qd: dyn.gravity(q) + 3 * np.sin(2 * t + np.array([0, 1])),
                             friction=lambda q, qd: on.friction_torque(q, qd))
    r_on = run_offline(on, t, q, qd, tau).r
    r_off = run_offline(off, t, q, qd, tau).r
    steady = t > 0.3
    assert np.abs(r_off[steady]).max() > 0.5
    assert np.abs(r_on[steady]).max() < 0.05 * np.abs(r_off[steady]).max()
