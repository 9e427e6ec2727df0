"""Observer types (``observer.type``, issue 14): "momentum" (eq. 13/20) and "kalman" (observer_kalman.py).

- the parameter file selects the type; an unknown one is one error naming the allowed types;
- the default is today's observer, bit for bit;
- per type: streaming == offline, compiled kernel == numpy to 1e-10 (uniform and jittered time),
  pythonfmu and native FMU == offline (observer_type chosen in the FMU or by the parameter file);
- the Kalman observer estimates a torque step (its disturbance state converges to it) and its
  covariance follows the actual step h (jittered time stamps).
"""
from __future__ import annotations

import numpy as np
import pytest
from cobot_observer.build import build_fmu, compile_kernel, model_files
from cobot_observer.native.fmu import build_native_fmu
from cobot_observer_core import effects as fx
from cobot_observer_core import MomentumObserver, ModelError, kernel, load_model, run_offline
from cobot_observer_core.observer_kalman import KalmanState, kalman_step
from cobot_observer_core.params import load_params, params_from_dict
from arms import EVERY_EFFECT
from test_fmu_lifecycle import motion
from test_native_fmu import Driver, assert_same

# what the compiled kernel evaluates (the delay line and the friction of the joint torque / of time: numpy only)
EFFECTS = [e for e in EVERY_EFFECT if fx.EFFECTS[e["effect"]].compiled]
KALMAN = {"type": "kalman", "kalman_torque_noise": 0.5, "kalman_momentum_noise": 0.02,
          "kalman_disturbance_intensity": 2e4}


def _model(urdf, **observer):
    p = params_from_dict({"format": "cobot-observer-params", "version": 1, "effects": EFFECTS,
                          "observer": {"thresholds": 3.0, "filter_tau": 0.01, **observer}}, "test")
    return load_model(urdf, p)


def _signals(N, n, jitter, seed=1):
    rng = np.random.default_rng(seed)
    t = (np.arange(N) * 0.001 if not jitter
         else np.concatenate([[0], np.cumsum(rng.uniform(0.0005, 0.004, N - 1))]))
    w = np.linspace(0.3, 1.8, n)
    q, qd = np.sin(np.outer(t, w)), w * np.cos(np.outer(t, w))
    qd[100:200] = 0.0
    return t, q, qd, rng.normal(size=(N, n)) * 5


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    return kernel.load_library(compile_kernel(tmp_path_factory.mktemp("kernel")))


def test_unknown_type_is_one_error_naming_the_allowed_types():
    with pytest.raises(ModelError, match=r"unknown observer type 'luenberger' \(allowed: momentum, kalman\)"):
        params_from_dict({"format": "cobot-observer-params", "version": 1,
                          "observer": {"type": "luenberger"}}, "p")
    with pytest.raises(ModelError, match="kalman_momentum_noise must be > 0"):
        params_from_dict({"format": "cobot-observer-params", "version": 1,
                          "observer": {"type": "kalman", "kalman_momentum_noise": 0}}, "p")


def test_default_type_is_the_first_order_observer_bit_for_bit(ur10e_urdf):
    t, q, qd, tau = _signals(800, 6, True)
    a = run_offline(_model(ur10e_urdf), t, q, qd, tau).r
    b = run_offline(_model(ur10e_urdf, type="momentum"), t, q, qd, tau).r
    k = run_offline(_model(ur10e_urdf, **KALMAN), t, q, qd, tau).r
    assert np.array_equal(a, b)
    assert np.abs(a - k).max() > 1.0          # the other type is another observer


@pytest.mark.parametrize("typ", ["momentum", "kalman"])
@pytest.mark.parametrize("jitter", [False, True])
def test_kernel_equals_numpy_and_offline_per_type(lib, ur10e_urdf, typ, jitter):
    m = _model(ur10e_urdf, **(KALMAN if typ == "kalman" else {"type": "momentum"}), standstill_margin="auto")
    t, q, qd, tau = _signals(1200, m.n, jitter)
    o = MomentumObserver(m)
    ref = np.array([o.step(t[k], q[k], qd[k], tau[k]).copy() for k in range(len(t))])
    cs = kernel.CompiledStep(lib, MomentumObserver(m))
    got = []
    for k in range(len(t)):
        cs.io.inputs[:] = np.concatenate([q[k], qd[k], tau[k]])
        assert cs.step(t[k]) == kernel.OK
        got.append(cs.io.r.copy())
    assert np.abs(ref).max() > 20.0
    np.testing.assert_allclose(np.array(got), ref, rtol=0, atol=1e-10)
    off = run_offline(m, t, q, qd, tau)
    np.testing.assert_allclose(off.r, ref, rtol=0, atol=1e-9)
    # the kernel's state in the observer's format continues the numpy observer exactly
    o2 = cs.to_observer(MomentumObserver(m))
    assert o2.type == typ
    np.testing.assert_allclose(o2.kalman.P_pp, o.kalman.P_pp, rtol=1e-12, atol=0)


def test_kalman_tracks_a_torque_step_and_its_covariance_follows_the_step():
    n = 1
    st = KalmanState(n)
    sp, stau, qd = np.array([0.01]), np.array([0.2]), np.array([1e4])
    st.start(np.zeros(n), sp)
    d, p, t_ext = np.zeros(n), 0.0, 10.0
    rng = np.random.default_rng(0)
    hs = rng.uniform(0.002, 0.02, 400)
    for h in hs:                     # dp/dt = beta + d with beta = 0: p ramps at the external torque
        p += t_ext * h
        d = kalman_step(st, d, float(h), np.array([p]), np.zeros(n), np.zeros(n), stau, sp, qd)
    assert abs(d[0] - t_ext) < 0.05
    # same filter, one step of 2 h in place of two of h: a different covariance (h is used, not cached)
    a, b = KalmanState(n), KalmanState(n)
    for s in (a, b):
        s.start(np.zeros(n), sp)
    kalman_step(a, np.zeros(n), 0.02, np.zeros(n), np.zeros(n), np.zeros(n), stau, sp, qd)
    kalman_step(b, np.zeros(n), 0.01, np.zeros(n), np.zeros(n), np.zeros(n), stau, sp, qd)
    assert a.P_dd[0] > b.P_dd[0] > 0


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    urdf, params = model_files("cobot6r")
    d = load_params(params).to_dict()
    d["observer"].update(KALMAN)
    kal = params_from_dict(d, "kalman")
    out = tmp_path_factory.mktemp("types")
    pf = out / "kalman.json"
    from cobot_observer_core.params import save_params
    save_params(kal, pf)
    return {"urdf": urdf, "params": params, "kalman_params": pf, "model": load_model(urdf, kal),
            "py": build_fmu("observer", urdf, pf, out / "py", "cobot6r"),
            "native": build_native_fmu(urdf, pf, out / "nat", "cobot6r"),
            "py_default": build_fmu("observer", urdf, params, out / "py0", "cobot6r")}


def test_fmus_with_the_kalman_type_equal_offline(fmus):
    m = fmus["model"]
    t, q, qd, tau = motion(m, 800, 3)
    tau[400:600, 1] += 30.0                         # a contact on joint 2
    a, b = Driver(fmus["py"], "py"), Driver(fmus["native"], "native")
    # the default-params FMU switched to the Kalman type by its parameters
    c = Driver(fmus["py_default"], "py0", {"observer_type": 1, **{k: v for k, v in KALMAN.items() if k != "type"}})
    for k in range(len(t)):
        x = np.concatenate([q[k], qd[k], tau[k]])
        for drv in (a, b, c):
            drv.step(t[k], x)
    assert str(a.I.vars["observer_type"].start) == "1"          # from the parameter file's observer.type
    assert a.I.vars["kalman_momentum_noise[1]"].unit == "N.m.s"
    assert a.I.vars["kalman_disturbance_intensity[1]"].unit == "N2.m2/s"
    assert_same(a, b, m.n)
    off = run_offline(m, t, q, qd, tau)
    for drv in (a, b):
        r, _, _, flags, _ = drv.arrays(m.n)
        np.testing.assert_allclose(r, off.r, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(flags[:, :m.n], off.collision)
    rc = c.arrays(m.n)[0]
    np.testing.assert_allclose(rc, off.r, rtol=0, atol=1e-9)
    assert off.collision[:, 1].any() and np.abs(off.r[:, 1]).max() > 20


def test_fmu_refuses_an_unknown_observer_type(fmus):
    from test_fmu_lifecycle import Instance
    for fmu in ("py_default", "native"):
        inst, raised = Instance(fmus[fmu], fmu), False
        try:                     # native: fmi2Error at initialisation; pythonfmu: at the first step
            inst.init({"observer_type": 7})
            inst.fmu.setReal(inst.vrs("q"), [0.0] * 6)
            inst.fmu.doStep(0.0, 0.002)
        except Exception:
            raised = True
        assert raised and any("observer_type = 7 is invalid" in m for _, m in inst.log), fmu


def test_campaign_takes_the_type(tmp_path):
    """The tiny CI campaign (tests/test_campaign.py, which runs it with the momentum type) with the Kalman
    type: the spec's observer.type reaches the observer FMUs (observer_type), the summary and the
    calibrated parameter file, and the ROC is that of the Kalman observer (side by side in docs/latency)."""
    import json as _json
    from cobot_observer.cli import main
    from cobot_observer.detection.campaign_spec import expand, load_campaign
    from test_campaign import _spec
    kal = {"K_r": 25.0, "K": 0.95, "type": "kalman", "kalman_torque_noise": 0.05,
           "kalman_momentum_noise": 0.002, "kalman_disturbance_intensity": 400.0}
    sp = load_campaign(_spec(tmp_path, observer=kal))
    runs = expand(sp, ("plant.fmu", "observer.fmu"))
    assert all(r["observers"]["compensated"]["observer_type"] == 1 for r in runs)
    with pytest.raises(ModelError, match="observer.type 'x' is unknown"):
        load_campaign(_spec(tmp_path, observer={"type": "x"}))
    auc = {}
    for typ, obs in (("kalman", kal),):
        d = tmp_path / typ
        d.mkdir()
        out = d / "out"
        assert main(["campaign", str(_spec(d, observer=obs)), "--out", str(out), "--workers", "1"]) == 0
        s = _json.loads((out / "summary.json").read_text())
        assert s["observer_type"] == typ
        assert load_params(out / "calibrated_params.json").observer["type"] == typ
        auc[typ] = s["roc"]["compensated"]["auc"]
        assert (out / "roc.png").is_file()
    assert all(0.0 <= a <= 1.0 for a in auc.values())
    print(f"campaign ROC AUC (threshold scale): {auc}")


def test_kalman_fmu_state_rollback_repeats_the_same_outputs(fmus):
    """get/set FMU state holds the Kalman filter's state (momentum estimate, covariance) too."""
    m = fmus["model"]
    t, q, qd, tau = motion(m, 300, 5)
    tau[150:, 2] += 15.0
    for fmu in ("py", "native"):
        drv = Driver(fmus[fmu], fmu)
        for k in range(150):
            drv.step(t[k], np.concatenate([q[k], qd[k], tau[k]]))
        st = drv.I.fmu.getFMUstate()
        for k in range(150, 300):
            drv.step(t[k], np.concatenate([q[k], qd[k], tau[k]]))
        first = drv.arrays(m.n)[0][150:].copy()
        drv.I.fmu.setFMUstate(st)
        drv.rows = drv.rows[:150]
        for k in range(150, 300):
            drv.step(t[k], np.concatenate([q[k], qd[k], tau[k]]))
        again = drv.arrays(m.n)[0][150:]
        assert np.abs(first[:, 2]).max() > 5.0
        np.testing.assert_array_equal(again, first)
