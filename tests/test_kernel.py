"""The compiled observer step (observer_kernel.c via kernel.CompiledStep) against the numpy reference.

Directly (every effect the kernel supports, both friction-velocity modes, uniform and
jittered time, standstill, compensation off) and inside the FMU (``compiled_kernel``
true vs false: every output, faults, repeated samples, rollback, tunable changes).
"""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from cobot_observer import build as build_mod
from cobot_observer.build import build_fmu, compile_kernel, model_files
from cobot_observer_core import MomentumObserver, load_model, run_offline
from cobot_observer_core import effects as fx
from cobot_observer_core import kernel
from cobot_observer_core.params import params_from_dict
from arms import EVERY_EFFECT
from test_fmu_lifecycle import DT, Instance, motion

# the delay line and the friction of the joint torque / of time run in numpy (Effect.compiled False)
EFFECTS = [e for e in EVERY_EFFECT if fx.EFFECTS[e["effect"]].compiled]


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    return kernel.load_library(compile_kernel(tmp_path_factory.mktemp("kernel")))


def _model(urdf, **observer):
    p = params_from_dict({"format": "cobot-observer-params", "version": 1, "effects": EFFECTS,
                          "observer": {"thresholds": 3.0, **observer}}, "test")
    return load_model(urdf, p)


def _signals(t, n, seed):
    rng = np.random.default_rng(seed)
    w = np.linspace(0.3, 1.8, n)
    q, qd = np.sin(np.outer(t, w)), w * np.cos(np.outer(t, w))
    qd[100:200] = 0.0                       # standstill: the widened thresholds
    qd[300:310] = 1e-4                      # inside the zero-velocity band
    return q, qd, rng.normal(size=(len(t), n)) * 5


def _run_both(lib, m, t, q, qd, tau):
    o = MomentumObserver(m)
    ref = [(o.step(t[k], q[k], qd[k], tau[k]).copy(), o.collision.copy(), o.contact.copy(),
            o.tau_f.copy(), o.contact_link, o.force.copy(), o.episode.copy()) for k in range(len(t))]
    cs = kernel.CompiledStep(lib, MomentumObserver(m))
    io = cs.io
    got = []
    for k in range(len(t)):
        io.inputs[:] = np.concatenate([q[k], qd[k], tau[k]])
        assert cs.step(t[k]) == kernel.OK
        got.append((io.r.copy(), io.collision.copy(), io.contact.copy(), io.tau_f.copy(), int(io.link[0]),
                    io.F.copy(), io.episode.copy()))
    return ref, got, o, cs


@pytest.mark.parametrize("friction_velocity", ["raw", "filtered"])
@pytest.mark.parametrize("timing", ["uniform", "jittered"])
def test_compiled_step_equals_numpy_step(lib, ur10e_urdf, friction_velocity, timing):
    m = _model(ur10e_urdf, friction_velocity=friction_velocity, zero_velocity_band=0.01,
               standstill_margin="auto", filter_tau=0.01)
    N = 1500
    rng = np.random.default_rng(1)
    t = (np.arange(N) * 0.001 if timing == "uniform"
         else np.concatenate([[0], np.cumsum(rng.uniform(0.0005, 0.004, N - 1))]))
    q, qd, tau = _signals(t, m.n, 2)
    ref, got, o, cs = _run_both(lib, m, t, q, qd, tau)
    r_ref, r_got = np.array([x[0] for x in ref]), np.array([x[0] for x in got])
    assert np.abs(r_ref).max() > 50.0                         # not a trivial comparison
    np.testing.assert_allclose(r_got, r_ref, rtol=0, atol=1e-10)
    for i in (1, 2, 6):                                      # flags, where |r| is not at a threshold
        a, b = np.array([x[i] for x in ref]), np.array([x[i] for x in got])
        assert (a != b).sum() <= 2 and a.sum() > 100 and (~a).sum() > 100
    np.testing.assert_allclose(np.array([x[3] for x in got]), np.array([x[3] for x in ref]),
                               rtol=0, atol=1e-12)
    links = np.array([[x[4] for x in ref], [x[4] for x in got]])
    assert (links[0] != links[1]).sum() <= 2 and np.all(links[0] >= 0)
    same = links[0] == links[1]
    np.testing.assert_allclose(np.array([x[5] for x in got])[same], np.array([x[5] for x in ref])[same],
                               rtol=0, atol=1e-8)
    # the state, moved back into a MomentumObserver, is the reference's state
    s_ref, s_got = o.get_state(), cs.to_observer(MomentumObserver(m)).get_state()
    for key in ("p_prev", "beta_prev", "r_prime", "tau_f", "q_filtered", "qd_filtered"):
        np.testing.assert_allclose(s_got[key], s_ref[key], rtol=0, atol=1e-9)
    np.testing.assert_allclose(s_got["filter"]["y"], s_ref["filter"]["y"], rtol=0, atol=1e-12)
    assert s_got["t_prev"] == s_ref["t_prev"] and s_got["h"] == pytest.approx(s_ref["h"], rel=1e-9)


def test_compiled_step_without_compensation_and_at_rest(lib, ur10e_urdf):
    m = _model(ur10e_urdf, friction_compensation=False, filter_tau=0.0)
    t = np.arange(400) * 0.002
    q, qd, tau = _signals(t, m.n, 3)
    ref, got, _, _ = _run_both(lib, m, t, q, qd, tau)
    np.testing.assert_array_equal(np.array([x[3] for x in got]), 0.0)
    np.testing.assert_allclose(np.array([x[0] for x in got]), np.array([x[0] for x in ref]), rtol=0, atol=1e-10)


def _state(cs, m) -> str:
    """The kernel's state in the observer's format, as text (NaN forces compare equal)."""
    return json.dumps(cs.to_observer(MomentumObserver(m)).get_state())


def test_compiled_step_refuses_bad_input_and_repeated_time_without_changing_state(lib, ur10e_urdf):
    m = _model(ur10e_urdf)
    n = m.n
    limit = np.concatenate([np.full(n, 100.0), np.full(n, 10.0), np.full(n, 1000.0)])
    cs = kernel.CompiledStep(lib, MomentumObserver(m), input_limit=limit)
    cs.io.inputs[:] = 0.1
    assert cs.step(0.0) == kernel.OK and cs.step(0.001) == kernel.OK
    before = _state(cs, m)
    for bad in (np.nan, np.inf, 101.0):
        cs.io.inputs[3] = bad
        assert cs.step(0.002) == kernel.FAULT
    cs.io.inputs[3] = 0.1
    assert cs.step(0.001) == kernel.SKIP                 # an exact repeat of the last sample
    assert _state(cs, m) == before
    cs.io.inputs[4] = 0.2
    assert cs.step(0.001) == kernel.TIME_FAULT           # same time, other inputs
    assert _state(cs, m) == before
    assert cs.step(0.0005) == kernel.TIME_FAULT          # time went backwards: restart pending
    after = json.loads(_state(cs, m))
    assert after["restart_after"] == 0.0005 and json.dumps(dict(after, restart_after=None)) == before
    assert cs.step(0.0004) == kernel.TIME_FAULT          # still not after the faulty sample
    assert cs.step(0.0006) == kernel.OK                  # later than it: a fresh start
    assert cs.t_prev == 0.0006 and not np.any(cs.to_observer(MomentumObserver(m)).r_prime)


def test_time_faults_streaming_offline_and_compiled_agree(lib, ur10e_urdf):
    """Clock restart and repeated times: the numpy step, the offline path and the kernel give
    the same residual, flags and fault rows, and no sample after the fault is dropped silently."""
    m = _model(ur10e_urdf)
    n = m.n
    rng = np.random.default_rng(3)
    t = np.concatenate([np.arange(0, 0.3, 0.001), np.arange(0.0, 0.3, 0.001)])   # master restarts
    t = np.insert(t, 100, t[99])                          # a repeated time, other inputs
    N = len(t)
    phase = np.arange(N)[:, None] * 0.001 + np.arange(n)
    q, qd = 0.3 + 0.1 * np.sin(phase), 0.1 * np.cos(phase)       # slow: inertial torques ~0
    tau = np.array([m.dynamics.gravity(x) for x in q]) + m.friction_torque(q, qd)
    tau += 20.0 * (np.arange(N)[:, None] > 350) + 0.05 * rng.standard_normal((N, n))
    off = run_offline(m, t, q, qd, tau)
    ref, ker = MomentumObserver(m), kernel.CompiledStep(lib, MomentumObserver(m))
    for k in range(N):
        ref.step(t[k], q[k], qd[k], tau[k])
        ker.io.inputs[:] = np.concatenate([q[k], qd[k], tau[k]])
        st = ker.step(t[k])
        assert (st == kernel.TIME_FAULT) == ref.fault == bool(off.fault[k]), k
        if not ref.fault:
            np.testing.assert_allclose(ker.r, ref.r, atol=1e-10)
            np.testing.assert_allclose(off.r[k], ref.r, atol=1e-10)
            assert np.array_equal(off.collision[k], ref.collision)
        else:
            assert off.collision[k].all() and ref.collision.all()
    assert list(np.flatnonzero(off.fault)) == [100, 301]
    assert not off.collision[302:340].any()               # restarted cleanly, no contact yet
    assert off.collision[500:].all()                      # the 20 N·m step after the restart is seen


def test_restart_stale_inputs_and_episodes_numpy_compiled_offline_agree(lib):
    """Issue 23: a contact relaxing from 12 to 6 N·m (threshold 7, contact level 3.5) stays latched
    through a 2 ms backwards time stamp; 0.8 s of frozen inputs fault from stale_input_time 0.3 s on;
    a NaN time is one fault. The numpy step, the kernel and the offline path agree on every sample."""
    from cobot_observer.build import model_files
    m = load_model(*model_files("cobot6r"))
    m.settings.stale_input_time = 0.3
    N = 3000
    t = np.arange(N) * 0.002
    phase = t[:, None] + np.arange(m.n)
    q, qd = 0.3 + 0.4 * np.sin(phase), 0.4 * np.cos(phase)
    tau = np.array([m.dynamics.gravity(x) for x in q]) + m.friction_torque(q, qd)
    tau += np.random.default_rng(2).normal(0, 0.05, tau.shape)
    tau[1000:2500, 0] += 12.0
    tau[1700:2500, 0] -= 6.0
    t[1800] = t[1799] - 0.002                              # one time stamp backwards
    q[2600:], qd[2600:], tau[2600:] = q[2600], qd[2600], tau[2600]     # frozen from 5.2 s
    off = run_offline(m, t, q, qd, tau)
    o, cs = MomentumObserver(m), kernel.CompiledStep(lib, MomentumObserver(m))
    fault_np, fault_c = [], []
    for k in range(N):
        o.step(t[k], q[k], qd[k], tau[k])
        cs.io.inputs[:] = np.concatenate([q[k], qd[k], tau[k]])
        st = cs.step(t[k])
        fault_np.append(o.fault)
        fault_c.append(st in (kernel.TIME_FAULT, kernel.STALE))
        if not o.fault:
            np.testing.assert_allclose(cs.io.r, o.r, rtol=0, atol=1e-10)
            np.testing.assert_allclose(off.r[k], o.r, rtol=0, atol=1e-10)
            assert np.array_equal(cs.io.collision, o.collision) and np.array_equal(off.collision[k], o.collision)
            assert np.array_equal(cs.io.episode, o.episode) and np.array_equal(off.episode[k], o.episode)
    assert fault_np == fault_c == off.fault.tolist()
    assert np.flatnonzero(off.fault).tolist() == [1800] + list(range(2750, N))
    assert off.collision[1100:2500, 0].all()                # latched through the restart at 1800
    cs.io.inputs[:] = np.concatenate([q[0], qd[0], tau[0]])
    assert cs.step(float("nan")) == kernel.TIME_FAULT and o.time_check(float("nan"), cs.io.inputs)


def test_unsupported_models_and_foreign_libraries_are_refused(lib, ur10e_urdf, tmp_path):
    p = params_from_dict({"format": "cobot-observer-params", "version": 1, "effects": [
        {"effect": "time_delay", "joint": None, "parameters": {"delay": 0.003}}]}, "t")
    obs = MomentumObserver(load_model(ur10e_urdf, p))
    assert "time_delay" in kernel.unsupported(obs)
    with pytest.raises(ValueError, match="time_delay"):
        kernel.CompiledStep(lib, obs)
    with pytest.raises(OSError):
        kernel.load_library(tmp_path / "missing.so")
    import ctypes.util
    libm = ctypes.util.find_library("m")
    if libm:
        with pytest.raises(OSError, match="not an observer kernel"):
            kernel.load_library(libm)


# -- inside the FMU ------------------------------------------------------------------------------
OUT_REAL = ("r", "tau_f", "F_est")
OUT_BOOL = ("collision", "contact", "fault")


def _fmu_run(fmu, compiled: bool, t, q, qd, tau, bad: dict, repeat: set, rollback_at: int, retune_at: int):
    inst = Instance(fmu, f"c{int(compiled)}")
    inst.init({"compiled_kernel": compiled, "filter_tau": 0.01})
    ivr = inst.vrs("q") + inst.vrs("qd") + inst.vrs("tau")
    rvr = sum((inst.vrs(b) for b in OUT_REAL), [])
    n = len(ivr) // 3
    bvr = [inst.vars[f"{b}[{i}]"].valueReference for b in ("collision", "contact") for i in range(1, n + 1)]
    bvr += [inst.vars[b].valueReference for b in OUT_BOOL]
    lvr = inst.vrs("contact_link")
    rows, saved = [], None
    k = 0
    while k < len(t):
        x = np.concatenate([q[k], qd[k], tau[k]])
        if k in bad:
            x[bad[k][0]] = bad[k][1]
        if k == retune_at:
            inst.fmu.setReal(inst.vrs("threshold"), [2.0] * n)
        inst.fmu.setReal(ivr, x.tolist())
        tk = t[k - 1] if k in repeat else t[k]           # a time stamp repeated with new inputs
        inst.fmu.doStep(currentCommunicationPoint=tk, communicationStepSize=DT)
        rows.append(inst.fmu.getReal(rvr) + [float(b) for b in inst.fmu.getBoolean(bvr)]
                    + [float(v) for v in inst.fmu.getInteger(lvr)])
        if k == rollback_at and saved is None:
            saved = inst.fmu.getFMUstate()
        if k == rollback_at + 40 and saved is not None and not isinstance(saved, bool):
            inst.fmu.setFMUstate(saved)           # redo 40 samples from the saved state
            inst.fmu.freeFMUstate(saved)
            saved = True
            k = rollback_at
        k += 1
    log = inst.messages()
    inst.close()
    return np.array(rows), log


def test_fmu_compiled_and_numpy_steps_give_the_same_outputs(tmp_path):
    urdf, params = model_files("cobot6r")
    fmu = build_fmu("observer", urdf, params, tmp_path, "cobot6r")
    model = load_model(urdf, params)
    t, q, qd, tau = motion(model, 600, seed=2)
    bad = {100: (0, np.nan), 101: (8, np.inf), 250: (14, 1e9)}
    args = (t, q, qd, tau, bad, {180, 181}, 300, 420)
    A, log_a = _fmu_run(fmu, True, *args)
    B, log_b = _fmu_run(fmu, False, *args)
    assert "observer step: compiled" in log_a and "observer step: numpy reference" in log_b
    n = model.n
    nr = 2 * n + 3
    np.testing.assert_allclose(A[:, :nr], B[:, :nr], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(A[:, nr:], B[:, nr:])              # every flag and the contact link
    fault = A[:, nr + 2 * n + 2].astype(bool)
    # 180: the previous sample's time with other inputs is a fault; 181 (t[180], later than the
    # last processed t[179]) is a normal sample again
    assert sorted(np.flatnonzero(fault)) == [100, 101, 180, 250]
    assert A[:, nr + 2 * n].astype(bool).sum() > 20                  # collisions were flagged
    assert "input q[1] = nan" in log_a and "input q[1] = nan" in log_b


def test_build_without_a_compiler_ships_the_numpy_step(tmp_path, monkeypatch):
    monkeypatch.setattr(build_mod, "c_compiler", lambda: None)
    urdf, params = model_files("cobot6r")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fmu = build_fmu("observer", urdf, params, tmp_path, "cobot6r")
    assert any("numpy step" in str(w.message) and "no C compiler" in str(w.message) for w in caught)
    inst = Instance(fmu)
    inst.init()
    model = load_model(urdf, params)
    t, q, qd, tau = motion(model, 50, contact=False)
    from test_fmu_lifecycle import feed
    R, _, fault = feed(inst, t, q, qd, tau)
    msgs = inst.messages()
    inst.close()
    assert "observer step: numpy reference; no usable compiled kernel" in msgs
    assert not fault.any() and np.isfinite(R).all()


@pytest.mark.parametrize("typ", ["momentum", "kalman"])
def test_rest_bias_numpy_compiled_offline_agree(lib, typ):
    """The rest bias (rest_bias.py) through a stretch at rest, a contact relaxing from 12 to 6 N·m, a
    backwards time stamp (the bias is kept), stale inputs and its limit: the numpy step, the kernel
    and the offline path agree on r (= r - b), the bias taken out and every flag, on every sample."""
    from cobot_observer.build import model_files
    m = load_model(*model_files("cobot6r"))
    s = m.settings
    s.stale_input_time, s.rest_bias_time, s.type = 0.3, 0.5, typ
    s.rest_bias_limit = np.full(m.n, 2.0)
    N = 3000
    t = np.arange(N) * 0.002
    phase = t[:, None] + np.arange(m.n)
    amp = np.where((t > 1.0) & (t < 2.0), 0.0, 0.4)[:, None]      # at rest from 1 to 2 s
    q, qd = 0.3 + amp * np.sin(phase), amp * np.cos(phase)
    tau = np.array([m.dynamics.gravity(x) for x in q]) + m.friction_torque(q, qd)
    tau += np.random.default_rng(2).normal(0, 0.05, tau.shape) + 1.0    # a static offset
    tau[1000:2500, 0] += 12.0
    tau[1700:2500, 0] -= 6.0
    t[1800] = t[1799] - 0.002
    q[2600:], qd[2600:], tau[2600:] = q[2600], qd[2600], tau[2600]
    off = run_offline(m, t, q, qd, tau)
    o, cs = MomentumObserver(m), kernel.CompiledStep(lib, MomentumObserver(m))
    for k in range(N):
        o.step(t[k], q[k], qd[k], tau[k])
        cs.io.inputs[:] = np.concatenate([q[k], qd[k], tau[k]])
        cs.step(t[k])
        if not o.fault:
            np.testing.assert_allclose(cs.io.r, o.r, rtol=0, atol=1e-10)
            np.testing.assert_allclose(off.r[k], o.r, rtol=0, atol=1e-10)
            np.testing.assert_allclose(cs.io.bias, o.bias_used, rtol=0, atol=1e-10)
            np.testing.assert_allclose(off.bias[k], o.bias_used, rtol=0, atol=1e-10)
            for a, b in ((cs.io.collision, o.collision), (cs.io.episode, o.episode), (off.episode[k], o.episode),
                         (off.collision[k], o.collision)):
                assert np.array_equal(a, b), k
    assert np.abs(off.bias).max() == 2.0                   # the limit binds somewhere
    assert off.collision[1100:2500, 0].all()                # latched through the restart at 1800
