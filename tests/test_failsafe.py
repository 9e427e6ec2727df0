"""Fail-safe in every state (issue 23): call sequences that used to silence the observer FMUs,
through fmpy for the pythonfmu FMU (compiled step and numpy step) and the native FMU.

The principle: whenever the observer cannot vouch for its residual (not initialised, restarted, a
refused step, a non-finite value, stale inputs) ``fault`` and every collision flag are asserted
until it can again; a latched flag survives a restart until acknowledged; a restored state
restores the mode and the parameters in use; a serialized state that does not fit is refused.

The arm rests at q0 with tau = G(q0) - tau_ext + noise (the model's own gravity; r -> K tau_ext):
the numbers of the issue (a 200 N·m step, a contact relaxing from 10 to 5 N·m under a 7 N·m
threshold with a 3.5 N·m contact level, a 3 N·m contact under 0.5 N·m thresholds, 50 N·m) on
cobot6r's joint 1. The native FMU's version of the same sequences in C, under AddressSanitizer,
is tests/test_native_sanitizers.py.
"""
from __future__ import annotations

import json
import re
import zipfile

import numpy as np
import pytest
from cobot_observer.build import build_fmu, model_files
from cobot_observer.native.fmu import build_native_fmu
from cobot_observer_core import ModelError, load_model, run_offline
from fmpy.fmi1 import FMICallException
from test_fmu_lifecycle import Instance

H = 1e-3
KINDS = {"compiled": ("py", {}), "numpy": ("py", {"compiled_kernel": False}), "native": ("native", {})}


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    urdf, params = model_files("cobot6r")
    out = tmp_path_factory.mktemp("failsafe")
    return {"py": build_fmu("observer", urdf, params, out, "cobot6r"),
            "native": build_native_fmu(urdf, params, out, "cobot6r"), "model": load_model(urdf, params)}


class Rest:
    """One observer FMU instance fed a resting arm under an external torque on joint 1."""

    def __init__(self, fmus, kind: str, name: str = "rest", init: bool = True, **params):
        which, extra = KINDS[kind]
        self.kind = which
        self.I = I = Instance(fmus[which], name)
        model = fmus["model"]
        self.n = n = model.n
        self.q0 = 0.3 + 0.1 * np.arange(n)
        self.G0 = model.dynamics.gravity(self.q0)
        self.rng = np.random.default_rng(3)
        self.ivr = I.vrs("q") + I.vrs("qd") + I.vrs("tau")
        self.params = {**extra, **params}
        if init:
            I.init(self.params)

    def inputs(self, ext1: float = 0.0) -> list[float]:
        tau = self.G0 + 0.02 * self.rng.uniform(-1, 1, self.n)
        tau[0] -= ext1
        return np.concatenate([self.q0, np.zeros(self.n), tau]).tolist()

    def step(self, t: float, ext1: float = 0.0, h: float = H, x=None) -> int:
        """fmi2 status of the step (0 OK; pythonfmu refuses with 2 Discard, the native FMU with 3 Error;
        after fmi2Terminate the native FMU refuses the inputs too)."""
        try:
            self.I.fmu.setReal(self.ivr, self.inputs(ext1) if x is None else x)
        except FMICallException:
            pass
        try:
            self.I.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        except FMICallException as exc:
            return exc.status
        return 0

    def flags(self) -> tuple[bool, bool, bool]:
        """(collision on joint 1, collision, fault)."""
        I = self.I
        c1, c, f = I.fmu.getBoolean([I.vrs("collision")[0], I.vars["collision"].valueReference,
                                     I.vars["fault"].valueReference])
        return bool(c1), bool(c), bool(f)

    def get(self, name: str) -> list[float]:
        return self.I.fmu.getReal(self.I.vrs(name))

    def set(self, name: str, values) -> int:
        vals = values if isinstance(values, list) else [values] * len(self.I.vrs(name))
        try:
            self.I.fmu.setReal(self.I.vrs(name), vals)
        except FMICallException as exc:
            return exc.status
        return 0

    def close(self):
        self.I.close()


REFUSED = {"py": 2, "native": 3}          # a refused doStep: fmi2Discard (pythonfmu 0.7), fmi2Error


@pytest.mark.parametrize("kind", ["compiled", "native"])
def test_item1_a_state_saved_before_initialisation_restores_that_mode(fmus, kind):
    """Restored, it leaves the FMU uninitialised: every step is refused with the outputs fail-safe
    (no longer r = NaN silently below the threshold); initialised again, a 200 N·m step is flagged."""
    a = Rest(fmus, kind, init=False)
    f = a.I.fmu
    f.setupExperiment(startTime=0.0)
    s0 = f.getFMUState()
    f.enterInitializationMode()
    f.exitInitializationMode()
    for k in range(50):
        a.step(k * H)
    f.setFMUState(s0)
    refused = [a.step(k * H, 200.0) for k in range(50, 100)]
    assert refused == [REFUSED[a.kind]] * 50 and a.flags() == (True, True, True)
    f.enterInitializationMode()
    f.exitInitializationMode()
    flagged = []
    for k in range(100, 1100):
        assert a.step(k * H, 200.0 if k >= 300 else 0.0) == 0
        flagged.append(a.flags())
    assert a.get("K_r")[0] == 25.0
    assert all(c1 and not fault for c1, _, fault in flagged[300:])          # 700 of 700 samples
    a.close()


@pytest.mark.parametrize("kind", list(KINDS))
def test_item2_time_going_backwards_keeps_a_latched_flag_until_acknowledged(fmus, kind):
    """10 N·m relaxing to 5 N·m (threshold 7, contact level 3.5): latched before and after one
    time stamp 2 ms backwards (2000 of 2000 samples, was 0), released by acknowledge."""
    a = Rest(fmus, kind)
    ack = a.I.vars["acknowledge"].valueReference
    t, col = 0.0, []
    for k in range(4500):
        if k == 2000:
            t -= 2e-3
        if k in (4000, 4001):
            a.I.fmu.setBoolean([ack], [k == 4000])
        a.step(t, 0.0 if k < 800 else 10.0 if k < 1200 else 5.0)
        t += H
        col.append(a.flags()[0])
    a.close()
    col = np.array(col)
    assert col[1500:2000].all() and col[2000:4000].all() and not col[4001:].any()


@pytest.mark.parametrize("kind", ["compiled", "native"])
def test_item3_an_invalid_tunable_value_is_refused_and_a_refused_step_is_fail_safe(fmus, kind):
    a = Rest(fmus, kind)
    for k in range(100):
        a.step(k * H)
    status = a.set("hold_time", -1.0)
    assert status == (3 if a.kind == "native" else 0)              # pythonfmu 0.7: fmi2OK + error log
    assert a.get("hold_time") == [0.5] and "hold_time = -1" in a.I.messages(3)
    flags = []
    for k in range(100, 1600):
        assert a.step(k * H, 50.0 if 200 <= k < 700 else 0.0) == 0
        flags.append(a.flags())
    assert all(c and not fault for _, c, fault in flags[200:600])   # the 50 N·m contact, 400 of 400
    assert flags[-1] == (False, False, False)         # released hold_time 0.5 s after |r| < 3.5 N·m
    assert a.step(1.6, h=0.0) == REFUSED[a.kind] and a.flags() == (True, True, True)
    assert a.step(1.601) == 0 and a.flags() == (False, False, False)
    a.close()


@pytest.mark.parametrize("kind", ["compiled", "native"])
def test_item4_rollback_after_a_tunable_write_uses_the_restored_value(fmus, kind):
    """Thresholds 7 -> 0.5, state saved, raised to 7, state restored: 0.5 reads back and is used
    (a 3 N·m contact: flagged on every sample after the 0.1 s transient, was 0 of 599)."""
    a = Rest(fmus, kind)
    for k in range(100):
        a.step(k * H)
    a.set("threshold", 0.5)
    s = a.I.fmu.getFMUState()
    a.set("threshold", 7.0)
    a.I.fmu.setFMUState(s)
    assert a.get("threshold") == [0.5] * a.n
    flagged = []
    for k in range(100, 699):
        a.step(k * H, 3.0)
        flagged.append(a.flags()[1])
    a.close()
    assert all(flagged[100:])


@pytest.mark.parametrize("kind", ["compiled", "native"])
def test_item6_a_nan_communication_point_is_one_fault(fmus, kind):
    a, b = Rest(fmus, kind, "a"), Rest(fmus, kind, "b")
    for k in range(100):
        x = a.inputs()
        a.step(k * H, x=x)
        b.step(k * H, x=x)
    a.step(float("nan"))
    # (fmpy's logger proxy may hand a message to either instance's log)
    assert a.flags() == (True, True, True) and "not finite" in a.I.messages(1) + b.I.messages(1)
    ra, rb, faults = [], [], 0
    for k in range(101, 400):
        x = a.inputs(8.0 if k > 200 else 0.0)
        a.step(k * H, x=x)
        b.step(k * H, x=x)
        faults += a.flags()[2]
        ra.append(a.get("r"))
        rb.append(b.get("r"))
    a.close()
    b.close()
    assert faults == 0
    np.testing.assert_array_equal(ra, rb)          # as if the NaN sample had not been there


def test_item7_urdf_limits_of_zero_state_no_limit(fmus, tmp_path):
    """effort="0" velocity="0" (some exporters write them): read as no limit, not as "every
    sample is absurd"; both FMUs equal the offline observer."""
    urdf, params = model_files("cobot6r")
    text = re.sub(r'effort="[^"]*"', 'effort="0"', urdf.read_text())
    text = re.sub(r'velocity="[^"]*"', 'velocity="0"', text)
    u = tmp_path / "zero_limits.urdf"
    u.write_text(text)
    model = load_model(u, params)
    assert np.all(np.isinf(model.velocity_limit)) and np.all(np.isinf(model.effort_limit))
    built = {"py": build_fmu("observer", u, params, tmp_path, "zero_limits"),
             "native": build_native_fmu(u, params, tmp_path, "zero_limits"), "model": model}
    t = np.arange(300) * H
    for which in ("compiled", "native"):
        a = Rest(built, which)
        x = [a.inputs(10.0 if k > 150 else 0.0) for k in range(300)]
        r, faults = [], 0
        for k in range(300):
            a.step(t[k], x=x[k])
            faults += a.flags()[2]
            r.append(a.get("r"))
        a.close()
        X = np.array(x)
        off = run_offline(model, t, X[:, :6], X[:, 6:12], X[:, 12:])
        assert faults == 0
        np.testing.assert_allclose(r, off.r, rtol=0, atol=1e-9)


@pytest.mark.parametrize("kind", ["compiled", "native"])
def test_item8_corrupted_or_foreign_serialized_states_are_refused(fmus, kind):
    a = Rest(fmus, kind)
    for k in range(200):
        a.step(k * H, 12.0 if k > 100 else 0.0)
    f = a.I.fmu
    blob = bytes(f.serializeFMUState(f.getFMUState()))
    r_before = a.get("r")
    flipped = bytearray(blob)                  # one digit changed: still well-formed bytes
    k = next(i for i in range(len(blob) // 2, len(blob)) if chr(blob[i]).isdigit())
    flipped[k] = ord("7") if blob[k] != ord("7") else ord("3")
    if a.kind == "native":
        with pytest.raises(FMICallException) as exc:
            f.deserializeFMUState(bytes(flipped))
        assert exc.value.status == 3 and "checksum" in a.I.messages(3)
        with pytest.raises(FMICallException):
            f.deserializeFMUState(blob[:-8])
    else:
        f.setFMUState(f.deserializeFMUState(bytes(flipped)))
        assert "checksum mismatch" in a.I.messages(3) and a.flags()[2]
        # a state with a valid checksum but another joint count: refused by name
        outer = json.loads(blob)
        state = json.loads(outer["state"])
        state["n"] = 600
        forged = json.dumps(state, sort_keys=True)
        import hashlib
        f.setFMUState(f.deserializeFMUState(json.dumps(
            {"state": forged, "sha256": hashlib.sha256(forged.encode()).hexdigest()}).encode()))
        assert "another model" in a.I.messages(3)
    assert a.get("r") == r_before                                      # the instance as it was
    assert a.step(0.2, 12.0) == 0 and a.flags()[1] and not a.flags()[2]
    f.setFMUState(f.deserializeFMUState(blob))                         # the good bytes still restore
    assert a.step(0.2, 12.0) == 0 and a.flags()[1]
    a.close()


@pytest.mark.parametrize("kind", ["compiled", "native"])
def test_item10_outputs_before_the_first_sample_and_stale_inputs_are_fail_safe(fmus, kind):
    a = Rest(fmus, kind, init=False)
    assert a.flags() == (True, True, True)                 # instantiated: nothing processed
    a.I.init(a.params)
    assert a.flags() == (True, True, True)                 # initialised, still nothing processed
    x = a.inputs()
    fault = []
    for k in range(3000):                                  # bit-identical inputs for 3 s
        a.step(k * H, x=x)
        fault.append(a.flags()[2])
    stale = "stale inputs" in a.I.messages(1)
    for k in range(3000, 3100):
        a.step(k * H)
    back = a.flags()[2]
    a.close()
    fault = np.array(fault)
    assert not fault[:1000].any() and fault[1000:].all() and stale and not back


def test_item12_calls_after_terminate_and_the_last_successful_time(fmus):
    for kind in ("compiled", "native"):
        a = Rest(fmus, kind)
        a.step(0.0)
        a.step(H, h=2.5e-3)
        if a.kind == "native":
            assert a.I.fmu.getRealStatus(2) == pytest.approx(3.5e-3, abs=1e-15)  # fmi2LastSuccessfulTime
        a.I.fmu.terminate()
        status = a.set("threshold", 1.0)
        assert status == (3 if a.kind == "native" else 0) and "after fmi2Terminate" in a.I.messages(3)
        assert a.get("threshold") == [7.0, 7.0, 7.0, 3.0, 3.0, 3.0]
        assert a.step(0.01) == REFUSED[a.kind] and a.flags() == (True, True, True)
        a.I.fmu.freeInstance()


def test_item9_a_non_serial_urdf_is_refused_with_one_line(tmp_path):
    """A side branch (two revolute gripper fingers on the last link) would put the payload on a
    finger and make the force estimate's "next joint" one of another branch: refused by name."""
    urdf, params = model_files("cobot6r")
    text = urdf.read_text()
    last = re.findall(r'<joint name="([^"]+)" type="revolute">.*?<child link="([^"]+)"', text, re.S)[-1][1]
    fingers = "".join(f"""
  <link name="finger_{s}"><inertial><mass value="0.1"/><origin xyz="0 0 0.02"/>
    <inertia ixx="1e-5" ixy="0" ixz="0" iyy="1e-5" iyz="0" izz="1e-5"/></inertial></link>
  <joint name="finger_{s}_joint" type="revolute"><parent link="{last}"/><child link="finger_{s}"/>
    <origin xyz="0 {0.02 if s == 'left' else -0.02} 0.05"/><axis xyz="1 0 0"/>
    <limit lower="-0.5" upper="0.5" effort="5" velocity="1"/></joint>""" for s in ("left", "right"))
    u = tmp_path / "gripper.urdf"
    u.write_text(text.replace("</robot>", fingers + "\n</robot>"))
    with pytest.raises(ModelError) as exc:
        load_model(u)
    msg = str(exc.value)
    assert len(msg.splitlines()) == 1 and "not a serial chain" in msg
    assert "'finger_left_joint' and 'finger_right_joint'" in msg and "fixed" in msg
    with pytest.raises(ModelError, match="not a serial chain"):
        build_fmu("observer", u, None, tmp_path / "out")
    assert not list((tmp_path / "out").glob("*.fmu")) if (tmp_path / "out").exists() else True


def test_item5_the_fmu_documentation_states_levels_as_external_torque(fmus):
    """documentation/index.html of both FMUs: threshold / K and (threshold + widening) / K, the
    external torques (r -> K tau_ext); cobot6r joint 1: 7.368 and 8.456 N·m (the residual-unit
    8.033 understated the unseen clamp by 1/K)."""
    for which in ("py", "native"):
        with zipfile.ZipFile(fmus[which]) as z:
            html = z.read("documentation/index.html").decode()
        row = re.search(r"<tr><td>j1</td>((?:<td>[^<]*</td>)+)</tr>", html).group(1)
        cells = [float(c) for c in re.findall(r"<td>([^<]*)</td>", row)]
        assert cells == [7.0, 1.033, 8.033, 0.95, 7.368, 8.456], cells
        assert "external torque" in html
