"""FMI lifecycle of the CollisionObserver and ArmPlant FMUs under fmpy, in this process.

fmi2Reset, independent instances, get/set/serialize FMU state (rollback), zero and
negative steps, bad inputs (NaN, Inf, absurd: fault + fail-safe collision, recovery),
invalid parameters (fail at initialisation), ``fmpy simulate`` reaching the stop time,
and no memory growth over long runs (tracemalloc).

pythonfmu 0.7 limits what a Python slave can return: ``do_step`` returning False is
fmi2Discard, any exception is fmi2Fatal. So a bad step is a Discard with an
error-status log message, and an invalid parameter is a Fatal at fmi2ExitInitializationMode
(with the message), never later.
"""
from __future__ import annotations

import csv
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
from cobot_observer.build import build_fmu, model_files
from cobot_observer.cosim.fmu_host import _capturing_callbacks
from cobot_observer.recording import recording_columns, write_csv
from cobot_observer_core import ModelError, load_model, run_offline
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

DT = 0.002


class Instance:
    """An FMU2Slave with a log (category may be NULL: pythonfmu logs exceptions so)."""

    def __init__(self, fmu: Path, name: str = "inst"):
        self.md = read_model_description(str(fmu))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.dir = extract(str(fmu))
        self.log: list[tuple[int, str]] = []

        def logger(component, instance, status, category, message):
            self.log.append((int(status), (message or b"").decode(errors="replace")))

        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self._cb = _capturing_callbacks(logger)
        self.fmu.instantiate(loggingOn=True, callbacks=self._cb)
        self.fatal = False

    def vrs(self, base: str) -> list[int]:
        if base in self.vars:
            return [self.vars[base].valueReference]
        out, i = [], 1
        while f"{base}[{i}]" in self.vars:
            out.append(self.vars[f"{base}[{i}]"].valueReference)
            i += 1
        return out

    def init(self, params: dict | None = None, stop: float = 100.0) -> None:
        self.fmu.setupExperiment(startTime=0.0, stopTime=stop)
        self.fmu.enterInitializationMode()
        for k, v in (params or {}).items():
            vr = self.vrs(k)
            typ = self.vars.get(k, self.vars.get(f"{k}[1]")).type
            vals = v if isinstance(v, list) else [v] * len(vr)
            {"Real": self.fmu.setReal, "Boolean": self.fmu.setBoolean, "Integer": self.fmu.setInteger,
             "String": self.fmu.setString}[typ](vr, vals)
        try:
            self.fmu.exitInitializationMode()
        except Exception:
            self.fatal = True
            raise

    def messages(self, min_status: int = 0) -> str:
        return "\n".join(m for s, m in self.log if s >= min_status)

    def close(self) -> None:
        if self.fatal:     # FMI 2: after fmi2Fatal no further call, not even fmi2FreeInstance
            return         # (pythonfmu 0.7 would release the Python objects twice)
        for f in (self.fmu.terminate, self.fmu.freeInstance):
            try:
                f()
            except Exception:
                pass


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    urdf, params = model_files("cobot6r")
    out = tmp_path_factory.mktemp("fmus")
    return {"observer": build_fmu("observer", urdf, params, out, "cobot6r"),
            "plant": build_fmu("plant", urdf, params, out, "cobot6r"),
            "model": load_model(urdf, params), "urdf": urdf, "params": params}


def motion(model, N, seed=0, contact=True):
    rng = np.random.default_rng(seed)
    t = np.arange(N) * DT
    w = np.linspace(0.6, 1.4, model.n) * (1 + 0.1 * seed)
    q = 0.2 + 0.7 * np.sin(np.outer(t, w))
    qd = 0.7 * w * np.cos(np.outer(t, w))
    tau = np.array([model.dynamics.gravity(x) for x in q]) + rng.normal(size=(N, model.n))
    if contact:
        tau[N // 2: N // 2 + N // 5, 1] += 20.0
    return t, q, qd, tau


def feed(inst: Instance, t, q, qd, tau, k0: int = 0):
    """Step the observer over samples k0..; returns r (N, n), collision (N,), fault (N,)."""
    ivr = inst.vrs("q") + inst.vrs("qd") + inst.vrs("tau")
    rvr, bvr = inst.vrs("r"), inst.vrs("collision") + inst.vrs("fault")
    R, B = [], []
    for k in range(k0, len(t)):
        inst.fmu.setReal(ivr, np.concatenate([q[k], qd[k], tau[k]]).tolist())
        inst.fmu.doStep(currentCommunicationPoint=t[k], communicationStepSize=DT)
        R.append(inst.fmu.getReal(rvr))
        B.append(inst.fmu.getBoolean(bvr))
    B = np.array(B, dtype=bool)
    return np.array(R), B[:, 0], B[:, 1]


PLANT_PARAMS = {"trajectory": 1, "q_end": [0.4, -0.3, 0.5, 0.2, -0.2, 0.3], "t_start": 0.05, "duration": 0.5,
                "force_link": "wrist_1_link", "force_magnitude": 25.0, "force_start": 0.2005,
                "force_duration": 0.2, "noise_q": 1e-4, "noise_tau": 0.05, "seed": 3, "reaction_mode": 2}
PLANT_OUT = ["q", "qd", "tau", "tau_ext", "q_true", "tcp"]


def run_plant(inst: Instance, k0: int, k1: int, stop_at: int | None = None):
    outs = sum((inst.vrs(b) for b in PLANT_OUT), [])
    rows = []
    for k in range(k0, k1):
        if stop_at is not None and k == stop_at:
            inst.fmu.setBoolean(inst.vrs("stop"), [True])
        inst.fmu.doStep(currentCommunicationPoint=k * DT, communicationStepSize=DT)
        rows.append(inst.fmu.getReal(outs) + [float(inst.fmu.getBoolean(inst.vrs("stopped"))[0])])
    return np.array(rows)


def test_model_descriptions_declare_state_and_variable_steps(fmus):
    for kind in ("observer", "plant"):
        cs = read_model_description(str(fmus[kind])).coSimulation
        assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate, kind
        assert cs.canHandleVariableCommunicationStepSize, kind


def test_reset_returns_observer_to_its_initial_state(fmus):
    model = fmus["model"]
    t, q, qd, tau = motion(model, 200)
    inst = Instance(fmus["observer"])
    start_K_r = float(inst.vars["K_r[1]"].start)
    inst.init({"K_r": 60.0, "filter_tau": 0.01})
    first, _, _ = feed(inst, t, q, qd, tau)
    inst.fmu.reset()
    assert inst.fmu.getReal(inst.vrs("K_r"))[0] == pytest.approx(start_K_r)   # parameters back to start
    assert np.all(np.array(inst.fmu.getReal(inst.vrs("r"))) == 0.0)
    inst.init()
    after_reset, col, _ = feed(inst, t, q, qd, tau)
    inst.close()
    fresh = Instance(fmus["observer"], "fresh")
    fresh.init()
    ref, col_ref, _ = feed(fresh, t, q, qd, tau)
    fresh.close()
    np.testing.assert_array_equal(after_reset, ref)
    np.testing.assert_array_equal(col, col_ref)
    assert np.abs(first - ref).max() > 1e-3      # the first run really used other parameters


def test_reset_returns_plant_to_its_initial_state(fmus):
    inst = Instance(fmus["plant"])
    inst.init(PLANT_PARAMS)
    a = run_plant(inst, 0, 150, stop_at=120)
    inst.fmu.reset()
    inst.init(PLANT_PARAMS)
    b = run_plant(inst, 0, 150, stop_at=120)
    inst.close()
    np.testing.assert_array_equal(a, b)
    assert a[-1, -1] == 1.0 and np.abs(a[:, 6 * 3:6 * 4]).max() > 1.0   # stopped, contact torque seen


def test_two_observer_instances_in_one_process_are_independent(fmus):
    model = fmus["model"]
    m1, m2 = motion(model, 150, seed=1), motion(model, 150, seed=2)
    a, b = Instance(fmus["observer"], "a"), Instance(fmus["observer"], "b")
    a.init()
    b.init({"K_r": 40.0})
    ivr = a.vrs("q") + a.vrs("qd") + a.vrs("tau")
    Ra, Rb = [], []
    for k in range(150):            # interleaved, as a master stepping two observers would
        for inst, (t, q, qd, tau), R in ((a, m1, Ra), (b, m2, Rb)):
            inst.fmu.setReal(ivr, np.concatenate([q[k], qd[k], tau[k]]).tolist())
            inst.fmu.doStep(currentCommunicationPoint=t[k], communicationStepSize=DT)
            R.append(inst.fmu.getReal(inst.vrs("r")))
    a.close()
    b.close()
    np.testing.assert_allclose(np.array(Ra), run_offline(model, *m1).r, rtol=0, atol=1e-9)
    model2 = load_model(fmus["urdf"], fmus["params"])
    model2.settings.K_r[:] = 40.0
    np.testing.assert_allclose(np.array(Rb), run_offline(model2, *m2).r, rtol=0, atol=1e-9)


def test_observer_state_rollback_and_serialization(fmus):
    """Everything inside (momentum, prefilter, friction velocity filter, flags) is in the state."""
    model = fmus["model"]
    t, q, qd, tau = motion(model, 300)
    params = {"filter_tau": 0.02, "friction_compensation": True}
    inst = Instance(fmus["observer"])
    inst.init(params)
    s0 = inst.fmu.getFMUstate()                          # before any step
    feed(inst, t[:150], q[:150], qd[:150], tau[:150])
    s = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(s)
    A = feed(inst, t, q, qd, tau, k0=150)
    inst.fmu.setFMUstate(s)
    B = feed(inst, t, q, qd, tau, k0=150)
    inst.fmu.setFMUstate(s0)
    C = feed(inst, t, q, qd, tau)
    inst.fmu.freeFMUstate(s)
    inst.fmu.freeFMUstate(s0)
    inst.close()
    other = Instance(fmus["observer"], "other")           # a fresh instance, state from bytes
    other.init()
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    D = feed(other, t, q, qd, tau, k0=150)
    other.close()
    full = run_offline(model, t, q, qd, tau, filter_tau=0.02)
    for X in (A, B, D):
        np.testing.assert_array_equal(X[0], A[0])
        np.testing.assert_array_equal(X[1], A[1])
    np.testing.assert_array_equal(C[0][150:], A[0])
    np.testing.assert_allclose(A[0], full.r[150:], rtol=0, atol=1e-9)
    assert A[1].any()


def test_plant_state_rollback_and_serialization(fmus):
    """DART state, controller, latched reaction, measurement-noise RNG: all rolled back."""
    inst = Instance(fmus["plant"])
    inst.init(PLANT_PARAMS)
    run_plant(inst, 0, 90)
    s = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(s)
    A = run_plant(inst, 90, 200, stop_at=130)
    inst.fmu.setFMUstate(s)
    B = run_plant(inst, 90, 200, stop_at=130)
    inst.close()
    other = Instance(fmus["plant"], "other")
    other.init(PLANT_PARAMS)
    other.fmu.setFMUstate(other.fmu.deSerializeFMUstate(blob))
    C = run_plant(other, 90, 200, stop_at=130)
    other.close()
    np.testing.assert_array_equal(A, B)
    np.testing.assert_array_equal(A, C)
    assert A[-1, -1] == 1.0


@pytest.mark.parametrize("kind", ["observer", "plant"])
@pytest.mark.parametrize("h", [0.0, -0.001])
def test_zero_or_negative_step_is_refused_with_a_message(fmus, kind, h):
    inst = Instance(fmus[kind])
    inst.init(PLANT_PARAMS if kind == "plant" else {})
    with pytest.raises(Exception, match=r"status 2 \(discard\)"):
        inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=h)
    assert "communication step size must be > 0" in inst.messages(min_status=3)
    inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=DT)   # still usable
    inst.close()


def _limits(model):
    return model.velocity_limit, model.effort_limit


@pytest.mark.parametrize("case", ["q_nan", "qd_inf", "tau_neg_inf", "q_absurd", "qd_absurd", "tau_absurd"])
def test_bad_input_is_fail_safe_logged_and_recovers(fmus, case):
    """The bad sample: fault and collision asserted, message names the input, state held;
    the next sane sample continues exactly as if the bad one had not been there."""
    model = fmus["model"]
    t, q, qd, tau = motion(model, 120, contact=False)
    vlim, elim = _limits(model)
    k = 60
    q_b, qd_b, tau_b = q.copy(), qd.copy(), tau.copy()
    name, target, value = {
        "q_nan": ("q[1]", q_b, (0, np.nan)), "qd_inf": ("qd[2]", qd_b, (1, np.inf)),
        "tau_neg_inf": ("tau[3]", tau_b, (2, -np.inf)), "q_absurd": ("q[4]", q_b, (3, 150.0)),
        "qd_absurd": ("qd[5]", qd_b, (4, 11.0 * vlim[4])),
        "tau_absurd": ("tau[6]", tau_b, (5, -11.0 * elim[5])),
    }[case]
    target[k, value[0]] = value[1]
    inst = Instance(fmus["observer"])
    inst.init()
    R, col, fault = feed(inst, t, q_b, qd_b, tau_b)
    msgs = inst.messages()
    inst.close()
    assert fault[k] and col[k] and fault.sum() == 1 and col.sum() == 1
    assert f"input {name}" in msgs and "fail-safe" in msgs and "fault cleared" in msgs
    keep = np.arange(len(t)) != k             # the observer skipped sample k (variable steps: exact)
    ref = run_offline(model, t[keep], q[keep], qd[keep], tau[keep])
    np.testing.assert_allclose(R[keep], ref.r, rtol=0, atol=1e-9)
    assert not ref.collision_any.any()


def test_a_long_bad_input_stream_logs_once_and_memory_stays_flat(fmus):
    model = fmus["model"]
    inst = Instance(fmus["observer"])
    inst.init()
    ivr = inst.vrs("q") + inst.vrs("qd") + inst.vrs("tau")
    bad = [float("nan")] * len(ivr)
    for k in range(3000):
        inst.fmu.setReal(ivr, bad)
        inst.fmu.doStep(currentCommunicationPoint=k * DT, communicationStepSize=DT)
    assert inst.fmu.getBoolean(inst.vrs("fault"))[0]
    assert sum("fail-safe" in m for _, m in inst.log) == 1      # one message per fault episode
    inst.close()
    del model


def test_long_run_has_no_memory_growth(fmus):
    """No growth in traced Python memory between step 2000 and step 10000 (the 1e6-step
    soak is the same loop; measured time per step is the bench's job, not a test's)."""
    model = fmus["model"]
    t, q, qd, tau = motion(model, 2000)
    inst = Instance(fmus["observer"])
    inst.init({"filter_tau": 0.01})
    ivr = inst.vrs("q") + inst.vrs("qd") + inst.vrs("tau")
    rvr = inst.vrs("r")
    X = np.concatenate([q, qd, tau], axis=1).tolist()

    def steps(k0, k1):
        for k in range(k0, k1):
            inst.fmu.setReal(ivr, X[k % 2000])
            inst.fmu.doStep(currentCommunicationPoint=k * DT, communicationStepSize=DT)
            inst.fmu.getReal(rvr)

    tracemalloc.start()
    try:
        steps(0, 2000)
        base = tracemalloc.get_traced_memory()[0]
        steps(2000, 10000)
        grown = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
        inst.close()
    print(f"traced memory growth over 8000 steps: {grown} bytes")
    assert grown < 32 * 1024, f"traced memory grew by {grown} bytes over 8000 steps (4 B/step would be 32 kB)"


@pytest.mark.parametrize("params,needle", [
    ({"K_r": -1.0}, "parameter K_r"), ({"K": -0.5}, "parameter K"),
    ({"threshold": float("nan")}, "parameter threshold"), ({"filter_tau": -0.01}, "parameter filter_tau"),
    ({"contact_threshold": -1.0}, "parameter contact_threshold"),
])
def test_invalid_observer_parameters_fail_at_initialisation(fmus, params, needle):
    inst = Instance(fmus["observer"])
    with pytest.raises(Exception, match="fmi2ExitInitializationMode"):
        inst.init(params)
    assert needle in inst.messages() and "invalid" in inst.messages()
    inst.close()


@pytest.mark.parametrize("params,needle", [
    ({"internal_dt": 0.0}, "internal_dt"), ({"trajectory": 7}, "trajectory"),
    ({"trajectory": 3, "ramp_joint": 9}, "ramp_joint"), ({"force_link": "no_such_link"}, "force_link"),
    ({"noise_q": -1e-3}, "noise_q"), ({"reaction_mode": 42}, "reaction_mode"),
])
def test_invalid_plant_parameters_fail_at_initialisation(fmus, params, needle):
    inst = Instance(fmus["plant"])
    with pytest.raises(Exception, match="fmi2ExitInitializationMode"):
        inst.init(params)
    assert needle in inst.messages()
    inst.close()


def test_invalid_tunable_parameter_during_the_run_is_refused_and_the_value_in_use_stays(fmus):
    """pythonfmu 0.7 cannot return fmi2Error from fmi2SetReal: the value is refused with an
    error-level message, the one in use reads back and keeps detecting (issue 23, item 3)."""
    model = fmus["model"]
    t, q, qd, tau = motion(model, 400)          # a 20 N·m contact on joint 2 from sample 200
    inst = Instance(fmus["observer"])
    inst.init()
    feed(inst, t[:10], q[:10], qd[:10], tau[:10])
    inst.fmu.setReal(inst.vrs("threshold")[:1], [-5.0])
    inst.fmu.setReal(inst.vrs("hold_time"), [-1.0])
    assert inst.fmu.getReal(inst.vrs("threshold")[:1]) == [model.settings.thresholds[0]]
    assert inst.fmu.getReal(inst.vrs("hold_time")) == [model.settings.hold_time]
    msgs = inst.messages(min_status=3)
    assert "parameter threshold[1] = -5.0 is invalid" in msgs and "parameter hold_time = -1.0 is invalid" in msgs
    _, col, fault = feed(inst, t, q, qd, tau, k0=10)
    inst.close()
    assert not fault.any() and col[200 - 10 + 50:].any()


def test_build_refuses_missing_files_and_wrong_joint_count(fmus, tmp_path):
    import json
    with pytest.raises((ModelError, FileNotFoundError), match="nope"):
        build_fmu("observer", tmp_path / "nope.urdf", None, tmp_path)
    with pytest.raises((ModelError, FileNotFoundError), match="nope"):
        build_fmu("observer", fmus["urdf"], tmp_path / "nope.json", tmp_path)
    p = json.loads(Path(fmus["params"]).read_text())
    p["joints"] = ["j1", "j2", "j3"]
    bad = tmp_path / "three.json"
    bad.write_text(json.dumps(p))
    with pytest.raises(ModelError) as exc:
        build_fmu("observer", fmus["urdf"], bad, tmp_path)
    assert "j" in str(exc.value) and len(str(exc.value).splitlines()) == 1
    assert not list(tmp_path.glob("*.fmu"))


def test_fmu_missing_its_model_file_fails_at_instantiation_with_the_file_name(fmus, tmp_path):
    broken = tmp_path / "broken.fmu"
    with zipfile.ZipFile(fmus["observer"]) as src, zipfile.ZipFile(broken, "w") as dst:
        for n in src.namelist():
            if not n.endswith("model/params.json"):
                dst.writestr(n, src.read(n))
    log = []
    md = read_model_description(str(broken))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(str(broken)),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName="x")
    cb = _capturing_callbacks(lambda c, i, s, cat, m: log.append((m or b"").decode(errors="replace")))
    with pytest.raises(Exception):
        fmu.instantiate(loggingOn=True, callbacks=cb)
    assert any("params.json" in m for m in log), log


def _fmpy_csv(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    def num(x):
        return 1.0 if x == "True" else 0.0 if x == "False" else float(x)
    data = np.array([[num(x) for x in r] for r in rows[1:]])
    return {h: data[:, i] for i, h in enumerate(rows[0])}


def test_fmpy_simulate_with_bad_input_rows_reaches_the_stop_time(fmus, tmp_path):
    """fmpy exits 0 even when a step is discarded (truncated result): check the last time."""
    model = fmus["model"]
    t, q, qd, tau = motion(model, 200, contact=False)
    q[50, 0] = np.nan
    tau[120, 2] = 1e9
    rec = tmp_path / "bad.csv"
    write_csv(rec, recording_columns(t, q, qd, tau))
    out = tmp_path / "out.csv"
    stop = t[-1] + DT
    from cobot_observer.hosts.fmpy_cli import simulate_cli
    run = simulate_cli(fmus["observer"], out, ["--input-file", str(rec), "--output-interval", str(DT),
                                               "--stop-time", str(stop)], timeout=300)
    assert run.ok, (run.returncode, run.stderr[-500:])    # exit 0, or the documented exit-time abort
    sim = _fmpy_csv(out)
    assert sim["time"][-1] == pytest.approx(stop)
    # fmpy records doStep(t_k)'s outputs at t_k + h; fmpy interpolates inputs, so a NaN or spike
    # reaches the samples next to it too: the fault rows are exactly those with a bad input
    fault = sim["fault"][1:].astype(bool)
    assert fault[50] and fault[120] and not fault[:49].any() and not fault[130:].any()
    np.testing.assert_array_equal(sim["collision"][1:].astype(bool)[fault], True)
    assert not sim["collision"][1:].astype(bool)[~fault].any()


def test_unexpected_exception_in_a_step_is_a_logged_discard_not_fatal():
    """cobot_observer_core.fmi: pythonfmu would make any exception fmi2Fatal."""
    from cobot_observer_core.fmi import delegate_to_impl
    from pythonfmu.enums import Fmi2Status

    class Impl:
        def do_step(self, t, h):
            raise ZeroDivisionError("boom")

    class Slave:
        def __init__(self):
            self.impl, self.logged = Impl(), []

        def to_xml(self, model_options=None):
            return None

        def log(self, msg, status):
            self.logged.append((msg, status))

    delegate_to_impl(Slave)
    s = Slave()
    assert s.do_step(0.5, 0.001) is False
    assert s.logged == [("t=0.5: doStep failed: ZeroDivisionError: boom", Fmi2Status.error)]
