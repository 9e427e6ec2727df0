"""The native CollisionObserver FMU (``cobot-observer build --native``, docs/native_fmu.md).

- its generated model terms (G, M, C^T qd, the contact Jacobian and force) equal pinocchio's and
  ``contact.ForceEstimator``'s to 1e-10 on random states;
- it validates (``fmpy validate``) and declares the pythonfmu FMU's variables;
- over paper simulation 1's inputs and a robustness sequence (NaN/Inf/absurd inputs, repeated and
  backwards times, a retune, get/set-state rollback, a state serialized into another instance)
  its outputs equal the pythonfmu FMU's and the offline API's (r within 1e-9 N·m, flags identical),
  through fmpy, ecos and libcosim, and on the UR10e push recording;
- its FMI behaviour: fmi2Error for bad steps and parameters (the instance stays usable), fixed
  parameters refused after initialisation, reset, two instances, sources that compile elsewhere;
- no exit abort over 30 ``fmpy simulate`` runs.
"""
from __future__ import annotations

import ctypes
import importlib.util
import json
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from cobot_observer.build import build_fmu, model_files
from cobot_observer.native.fmu import build_native_fmu, compile_dynamics_library
from cobot_observer.recording import read_recording, recording_columns, write_csv
from cobot_observer_core import load_model, run_offline
from cobot_observer_core.contact import ForceEstimator
from cobot_observer_core.params import load_params, params_from_dict
from fmpy.fmi1 import FMICallException
from test_fmu_lifecycle import Instance, motion

HAVE = {h: importlib.util.find_spec(m) is not None for h, m in (("ecos", "ecospy"), ("libcosim", "libcosimpy"))}
TOL = {"ecos": 1e-6, "libcosim": 1e-9, "fmpy": 1e-9}
CLI = "import sys; from cobot_observer.cli import main; sys.exit(main(sys.argv[1:]))"
SIM1 = Path(__file__).resolve().parents[1] / "models" / "scenarios" / "paper_sim1.json"
PARAMS_SIM1 = {"K_r": 25.0, "K": 0.95, "friction_compensation": False, "threshold": 1.0, "contact_threshold": 0.5}
DT = 0.002


def _cli(*args, timeout=900):
    return subprocess.run([sys.executable, "-c", CLI, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def cobot(tmp_path_factory):
    urdf, params = model_files("cobot6r")
    out = tmp_path_factory.mktemp("native")
    return {"py": build_fmu("observer", urdf, params, out, "cobot6r"),
            "native": build_native_fmu(urdf, params, out, "cobot6r"),
            "trivial": build_native_fmu(urdf, params, out, "cobot6r", trivial=True),
            "model": load_model(urdf, params), "urdf": urdf, "params": params, "dir": out}


# -- the generated model terms -----------------------------------------------------------------
def _payload_urdf_params(tmp_path):
    """The 6R arm with a payload, rotor inertia and an unaligned joint axis."""
    urdf, params = model_files("cobot6r")
    text = urdf.read_text()
    i = text.index('<axis xyz="0 0 1"/>', text.index('name="j4"'))
    text = text[:i] + '<axis xyz="0.6 0 0.8"/>' + text[i + len('<axis xyz="0 0 1"/>'):]
    u = tmp_path / "tilted.urdf"
    u.write_text(text)
    d = load_params(params).to_dict()
    d["effects"] = [e for e in d["effects"] if e["effect"] != "payload"] + [
        {"effect": "payload", "joint": None, "parameters": {"mass": 2.5, "com": [0.01, -0.02, 0.07]}}]
    p = tmp_path / "payload.json"
    p.write_text(json.dumps(d))
    return u, p


def _link_inertial_params(tmp_path):
    """The 6R arm with a corrected forearm inertial (effect link_inertial) next to its payload."""
    urdf, params = model_files("cobot6r")
    d = load_params(params).to_dict()
    d["effects"].append({"effect": "link_inertial", "joint": "j3", "parameters": {
        "mass": 3.3, "com": [-0.28, 0.0, 0.045], "inertia": [0.0046, 0.0, 0.0015, 0.0906, 0.0, 0.0903]}})
    p = tmp_path / "link_inertial.json"
    p.write_text(json.dumps(d))
    return urdf, p


def _models(tmp_path):
    out = [("cobot6r", *model_files("cobot6r")), ("iiwa14", *model_files("iiwa14")),
           ("tilted_payload", *_payload_urdf_params(tmp_path)),
           ("link_inertial", *_link_inertial_params(tmp_path))]
    ur = Path(__file__).resolve().parents[2] / "shared" / "data" / "ur10e" / "ur10e.urdf"
    if ur.is_file():
        out.append(("ur10e", ur, None))
    return out


def test_generated_terms_equal_pinocchio(tmp_path):
    """G, M, C^T qd to 1e-10 of pinocchio's; the contact Jacobian and F_hat of ForceEstimator."""
    for name, urdf, params in _models(tmp_path):
        m = load_model(urdf, params)
        n = m.n
        lib = ctypes.CDLL(str(compile_dynamics_library(urdf, params, tmp_path / name)))
        dyn = ctypes.c_void_p(ctypes.addressof(ctypes.c_char.in_dll(lib, "COBS_DYN")))
        kin = ctypes.create_string_buffer(8 * 15 * 32)
        pm, pd = m.dynamics.model, m.dynamics.data
        fe = ForceEstimator(m.dynamics.instance(), m.settings.tcp_frame)
        rng = np.random.default_rng(3)
        P = lambda a: a.ctypes.data_as(ctypes.c_void_p)   # noqa: E731
        worst = np.zeros(5)
        for _ in range(300):
            q, qd = rng.uniform(-np.pi, np.pi, n), rng.uniform(-4, 4, n)
            G, M, ctq = np.zeros(n), np.zeros(n * n), np.zeros(n)
            lib.cobs_kinematics(dyn, P(q), kin)
            lib.cobs_terms(dyn, kin, P(qd), P(G), P(M), P(ctq))
            Mp = pin.crba(pm, pd, q)
            Mp = np.triu(Mp) + np.triu(Mp, 1).T
            cp = pin.computeCoriolisMatrix(pm, pd, q, qd).T @ qd
            worst[0] = max(worst[0], np.abs(G - pin.computeGeneralizedGravity(pm, pd, q)).max())
            worst[1] = max(worst[1], np.abs(M.reshape(n, n, order="F") - Mp).max())
            worst[2] = max(worst[2], np.abs(ctq - cp).max())
            link = int(rng.integers(1, n + 1))
            Jv = np.zeros(3 * n)
            lib.cobs_point_jacobian(dyn, kin, ctypes.c_int(link), P(Jv))
            worst[3] = max(worst[3], np.abs(Jv.reshape(3, n) - fe.point_jacobian(q, link)).max())
            tau = rng.normal(size=n) * 10
            F = np.zeros(3)
            lib.cobs_force_estimate(dyn, kin, P(tau), ctypes.c_int(link), P(F))
            Fp = fe.estimate(q, tau, link)
            assert np.isnan(F).all() == np.isnan(Fp).all(), (name, link)
            if not np.isnan(Fp).any():
                worst[4] = max(worst[4], np.abs(F - Fp).max() / max(1.0, np.abs(Fp).max()))
        assert np.all(worst[:4] < 1e-10), (name, worst)
        assert worst[4] < 1e-9, (name, worst)


# -- the FMU as an FMU ----------------------------------------------------------------------------
def test_fmpy_validate_and_the_archive(cobot):
    for key in ("native", "trivial"):
        cp = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(cobot[key])], capture_output=True,
                            text=True)
        assert cp.returncode == 0 and "No problems found" in cp.stdout, (key, cp.stdout, cp.stderr)
    with zipfile.ZipFile(cobot["native"]) as z:
        names = set(z.namelist())
        md = ET.fromstring(z.read("modelDescription.xml"))
        bd = ET.fromstring(z.read("sources/buildDescription.xml"))
    ident = "CollisionObserver_cobot6r_native"
    assert f"binaries/linux64/{ident}.so" in names or sys.platform != "linux"
    listed = [f.get("name") for f in md.find("CoSimulation/SourceFiles")]
    assert listed == [f.get("name") for f in bd.iter("SourceFile")]
    assert all(f"sources/{f}" in names for f in listed)
    assert {"sources/observer_kernel.h", "sources/cobs_native.h", "sources/cobs_model.h",
            "sources/fmi2Functions.h"} <= names
    assert md.find("CoSimulation").get("needsExecutionTool") == "false"
    if sys.platform == "linux":           # only libc and libm at run time
        d = Path(cobot["dir"]) / "unz"
        with zipfile.ZipFile(cobot["native"]) as z:
            z.extract(f"binaries/linux64/{ident}.so", d)
        out = subprocess.run(["objdump", "-p", str(d / f"binaries/linux64/{ident}.so")], capture_output=True,
                             text=True).stdout
        needed = sorted(line.split()[-1] for line in out.splitlines() if "NEEDED" in line)
        assert needed == ["libc.so.6", "libm.so.6"], needed


def _variables(fmu):
    with zipfile.ZipFile(fmu) as z:
        md = ET.fromstring(z.read("modelDescription.xml"))
    out = {}
    for sv in md.find("ModelVariables"):
        typ = sv[0]
        out[sv.get("name")] = (sv.get("causality"), sv.get("variability"), sv.get("initial"), sv.get("description"),
                               typ.tag, typ.get("start"), typ.get("unit"))
    units = {u.get("name") for u in md.find("UnitDefinitions")}
    return out, units


def test_same_variables_as_the_pythonfmu_fmu(cobot):
    a, ua = _variables(cobot["py"])
    b, ub = _variables(cobot["native"])
    assert list(a) == list(b) and a == b and ua == ub


# -- equality with the pythonfmu FMU and the offline API ----------------------------------------------
class Driver:
    """Steps one observer FMU and records every output after each step."""

    def __init__(self, fmu, name, params=None):
        self.I = Instance(fmu, name)
        self.I.init(params or {})
        I = self.I
        self.ivr = I.vrs("q") + I.vrs("qd") + I.vrs("tau")
        self.rvr = I.vrs("r") + I.vrs("tau_f") + I.vrs("F_est")
        arr = lambda b: [I.vars[f"{b}[{i}]"].valueReference for i in range(1, len(I.vrs("q")) + 1)]  # noqa: E731
        self.bvr = (arr("collision") + arr("contact") + I.vrs("collision") + I.vrs("contact")
                    + arr("contact_episode") + I.vrs("contact_episode") + I.vrs("fault"))   # fault last
        self.lvr = I.vrs("contact_link")
        self.rows = []

    def step(self, t, x, h=DT):
        f = self.I.fmu
        f.setReal(self.ivr, list(map(float, x)))
        f.doStep(float(t), h)
        self.rows.append((np.array(f.getReal(self.rvr)), np.array(f.getBoolean(self.bvr)),
                          f.getInteger(self.lvr)[0]))

    def arrays(self, n):
        R = np.array([r[0] for r in self.rows])
        return R[:, :n], R[:, n:2 * n], R[:, 2 * n:], np.array([r[1] for r in self.rows], dtype=bool), \
            np.array([r[2] for r in self.rows])


def assert_same(a: Driver, b: Driver, n: int, tol: float = 1e-9):
    ra, fa, Fa, ba, la = a.arrays(n)
    rb, fb, Fb, bb, lb = b.arrays(n)
    np.testing.assert_allclose(rb, ra, rtol=0, atol=tol)
    np.testing.assert_allclose(fb, fa, rtol=0, atol=tol)
    np.testing.assert_array_equal(np.isnan(Fa), np.isnan(Fb))
    np.testing.assert_allclose(np.nan_to_num(Fb), np.nan_to_num(Fa), rtol=1e-9, atol=1e-8)
    np.testing.assert_array_equal(ba, bb)
    np.testing.assert_array_equal(la, lb)
    return np.abs(rb - ra).max()


@pytest.fixture(scope="module")
def sim1(tmp_path_factory):
    """Paper simulation 1 co-simulated (plant + pythonfmu observer): the observer's inputs."""
    from cobot_observer.cosim.scenarios import run_scenario
    out = tmp_path_factory.mktemp("sim1")
    run_scenario(SIM1, out / "cosim", plot=False)
    data = np.genfromtxt(out / "cosim" / "result.csv", delimiter=",", names=True, deletechars="")
    cols = {k: np.asarray(data[k], dtype=float) for k in data.dtype.names}
    arr = lambda b: np.column_stack([cols[f"{b}[{i}]"] for i in range(1, 7)])  # noqa: E731
    rec = out / "sim1_inputs.csv"
    write_csv(rec, recording_columns(cols["time"], arr("q"), arr("qd"), arr("tau")))
    return cols["time"], arr("q"), arr("qd"), arr("tau"), arr("r"), rec


def _sim1_model():
    urdf, params = model_files("cobot6r")
    d = load_params(params).to_dict()
    d["observer"].update(K_r=25.0, K=0.95, friction_compensation=False, thresholds=1.0, contact_thresholds=0.5)
    return load_model(urdf, params_from_dict(d, "sim1"))


def test_paper_sim1_native_equals_pythonfmu_and_offline(cobot, sim1):
    t, q, qd, tau, r_cosim, _ = sim1
    n = 6
    a, b = Driver(cobot["py"], "py", PARAMS_SIM1), Driver(cobot["native"], "native", PARAMS_SIM1)
    for k in range(len(t)):
        x = np.concatenate([q[k], qd[k], tau[k]])
        a.step(t[k], x, 1e-3)
        b.step(t[k], x, 1e-3)
    d_py = assert_same(a, b, n)
    off = run_offline(_sim1_model(), t, q, qd, tau)
    rb, _, Fb, bb, lb = b.arrays(n)
    d_off = np.abs(rb - off.r).max()
    assert d_off < 1e-9 and np.abs(rb - r_cosim).max() < 1e-9
    np.testing.assert_array_equal(bb[:, :n], off.collision)
    np.testing.assert_array_equal(bb[:, n:2 * n], off.contact)
    np.testing.assert_array_equal(lb, off.contact_link)
    assert off.collision_any.any() and np.abs(off.r).max() > 5.0
    print(f"paper sim 1: native vs pythonfmu max |dr| = {d_py:.2e}, vs offline {d_off:.2e} N·m")


def _robustness_inputs(model, N=1500, seed=4):
    t, q, qd, tau = motion(model, N, seed)
    tau[N // 2:N // 2 + 200, 3] += 25.0           # a contact on joint 4: F_est on a wrist link
    qd[900:1000] = 0.0                             # at rest: the widening, the dwell
    return t, q, qd, tau


def _script(t, q, qd, tau):
    """One sequence of FMI calls with every kind of bad input and time (applied to any Driver)."""
    N = len(t)
    ops = []
    for k in range(N):
        x = np.concatenate([q[k], qd[k], tau[k]])
        tk = t[k]
        if k == 100:
            x[2] = np.nan
        elif k == 101:
            x[13] = np.inf
        elif k == 102:
            x[7] = 1e6                              # absurd velocity
        elif k == 103:
            x[12] = -1e7                            # absurd torque
        ops.append(("step", tk, x))
        if k == 200:
            ops.append(("step", tk, x))             # exact repeat: skipped
            y = x.copy()
            y[12] += 1.0
            ops.append(("step", tk, y))             # repeated time, other inputs: fault
        if k == 300:
            ops.append(("step", t[290], x))         # backwards: fault, restart at the next later sample
            ops.append(("step", t[250], x))
        if k == 500:
            ops.append(("set", "threshold", [2.0] * 6))
            ops.append(("set", "hold_time", 0.2))
            ops.append(("set", "friction_compensation", False))
        if k == 520:
            ops.append(("set", "K_r", [40.0] * 6))   # fixed: refused
        if k == 700:
            ops.append(("set", "friction_compensation", True))
            ops.append(("save", "a"))
        if k == 800:
            ops.append(("restore", "a"))             # roll back 100 samples and redo them
            for j in range(701, 801):
                ops.append(("step", t[j], np.concatenate([q[j], qd[j], tau[j]])))
        if k == 1100:
            ops.append(("serialize", "b"))
    return ops


def run_script(drv: Driver, ops, other: Driver | None = None):
    states, blobs = {}, {}
    f = drv.I.fmu
    for op in ops:
        kind = op[0]
        if kind == "step":
            drv.step(op[1], op[2])
        elif kind == "set":
            name, value = op[1], op[2]
            vr = drv.I.vrs(name)
            vals = value if isinstance(value, list) else [value]
            try:
                (f.setBoolean if isinstance(vals[0], bool) else f.setReal)(vr, vals)
            except FMICallException as exc:       # the native FMU refuses fixed parameters with fmi2Error
                assert exc.status == 3 and name == "K_r"
        elif kind == "save":
            states[op[1]] = f.getFMUstate()
        elif kind == "restore":
            f.setFMUstate(states[op[1]])
        elif kind == "serialize":
            blobs[op[1]] = f.serializeFMUstate(f.getFMUstate())
    return blobs


def test_robustness_sequence_native_equals_pythonfmu(cobot):
    model = cobot["model"]
    t, q, qd, tau = _robustness_inputs(model)
    ops = _script(t, q, qd, tau)
    a, b = Driver(cobot["py"], "py"), Driver(cobot["native"], "native")
    run_script(a, ops)
    blobs = run_script(b, ops)
    d = assert_same(a, b, model.n)
    rb, _, Fb, bb, lb = b.arrays(model.n)
    fault = bb[:, -1]
    assert fault.sum() == 7 and bb[fault, :model.n].all()          # fail-safe on every fault
    assert (lb > 0).any() and np.isfinite(Fb[lb >= 3]).all() and np.abs(Fb[lb >= 3]).max() > 1.0
    assert b.I.fmu.getReal(b.I.vrs("K_r")) == [25.0] * 6              # refused, the value in use
    assert "fixed" in b.I.messages(3)
    # a serialized state continues bit for bit in another instance
    c = Driver(cobot["native"], "other")
    st = c.I.fmu.deSerializeFMUstate(blobs["b"])
    c.I.fmu.setFMUstate(st)
    tail = [op for op in ops if op[0] == "step"][-(len(t) - 1101):]
    for _, tk, x in tail:
        c.step(tk, x)
    n_tail = len(tail)
    np.testing.assert_array_equal(c.arrays(model.n)[0], rb[-n_tail:])
    print(f"robustness sequence: native vs pythonfmu max |dr| = {d:.2e} N·m over {len(b.rows)} steps")


def test_time_faults_native_equals_offline(cobot):
    """Repeated and backwards times without NaN: the offline API handles those too."""
    model = cobot["model"]
    t, q, qd, tau = motion(model, 800, 2)
    t = t.copy()
    t[200] = t[199]                  # repeated time, other inputs: a fault
    t[400:403] = t[390]              # backwards: faults, then a restart at the next later sample
    off = run_offline(model, t, q, qd, tau)
    b = Driver(cobot["native"], "native")
    for k in range(len(t)):
        b.step(t[k], np.concatenate([q[k], qd[k], tau[k]]))
    rb, _, _, bb, _ = b.arrays(model.n)
    assert np.abs(rb - off.r).max() < 1e-9
    np.testing.assert_array_equal(bb[:, -1], off.fault)
    np.testing.assert_array_equal(bb[:, :model.n], off.collision)
    assert off.fault.sum() >= 3


def test_ur10e_push_recording_native_equals_pythonfmu_and_offline(tmp_path):
    urdf = Path(__file__).resolve().parents[2] / "shared" / "data" / "ur10e" / "ur10e.urdf"
    recf = urdf.parent / "recordings" / "20_01_22-push_pose_1.csv"
    if not (urdf.is_file() and recf.is_file()):
        pytest.skip("shared UR10e data not available")
    model = load_model(urdf)
    rec = read_recording(recf, model.n)
    py = build_fmu("observer", urdf, None, tmp_path, "ur10e")
    nat = build_native_fmu(urdf, None, tmp_path, "ur10e")
    a, b = Driver(py, "py"), Driver(nat, "native")
    h = float(np.median(np.diff(rec.time)))
    for k in range(len(rec.time)):
        x = np.concatenate([rec.q[k], rec.qd[k], rec.tau[k]])
        a.step(rec.time[k], x, h)
        b.step(rec.time[k], x, h)
    d = assert_same(a, b, model.n)
    off = run_offline(model, rec.time, rec.q, rec.qd, rec.tau)
    rb, _, _, bb, _ = b.arrays(model.n)
    assert np.abs(rb - off.r).max() < 1e-9 and np.abs(off.r).max() > 10.0
    np.testing.assert_array_equal(bb[:, :model.n], off.collision)
    print(f"UR10e push: native vs pythonfmu max |dr| = {d:.2e}, vs offline {np.abs(rb - off.r).max():.2e} N·m")


@pytest.fixture(scope="module")
def host_recording(cobot, tmp_path_factory):
    """300 samples at 10 ms with a 25 N·m contact on joint 2 (ecos's timed actions grow with the count)."""
    model = cobot["model"]
    rng = np.random.default_rng(8)
    t = np.arange(300) * 0.01
    w = np.linspace(0.5, 1.5, 6)
    q = 0.3 + 0.8 * np.sin(np.outer(t, w))
    qd = 0.8 * w * np.cos(np.outer(t, w))
    tau = np.array([model.dynamics.gravity(x) for x in q]) + rng.normal(size=(300, 6)) * 2.0
    tau[150:200, 1] += 25.0
    path = tmp_path_factory.mktemp("hostrec") / "rec.csv"
    write_csv(path, recording_columns(t, q, qd, tau))
    return path, t, run_offline(model, t, q, qd, tau)


@pytest.mark.parametrize("host", [pytest.param(h, marks=pytest.mark.skipif(not HAVE[h], reason=f"{h} not installed"))
                                  for h in ("ecos", "libcosim")])
def test_native_fmu_in_native_hosts_equals_offline(host, cobot, host_recording, tmp_path):
    """``cobot-observer hosts run`` (ecos needs no Python environment for this FMU)."""
    rec, t, off = host_recording
    cp = _cli("hosts", "run", host, cobot["native"], "--input", rec, "--out", tmp_path / "out")
    assert cp.returncode == 0, cp.stderr
    info = json.loads((tmp_path / "out" / "host.json").read_text())
    assert info["exit_signal"] is None and info["returncode"] == 0
    out = np.genfromtxt(tmp_path / "out" / "result.csv", delimiter=",", names=True, deletechars="")
    cols = {k: np.asarray(out[k], dtype=float) for k in out.dtype.names}
    h = float(t[1] - t[0])
    rows = np.searchsorted(cols["time"], t + h - 1e-9)     # hosts record after the step
    R = np.column_stack([cols[f"r[{i}]"] for i in range(1, 7)])[rows]
    assert np.abs(off.r).max() > 20.0
    np.testing.assert_allclose(R, off.r, rtol=0, atol=TOL[host])
    np.testing.assert_array_equal(cols["collision"][rows] > 0.5, off.collision_any)
    print(f"{host}: native FMU vs offline max |dr| = {np.abs(R - off.r).max():.2e} N·m")
    if host == "ecos":     # and with no Python anywhere in the environment: no preload, no venv on PATH
        from cobot_observer.hosts.ecos import run_ecos
        from cobot_observer.hosts.runs import recording_inputs
        bare = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
        run = run_ecos(cobot["native"], float(len(t) * h), h, tmp_path / "bare",
                       inputs=recording_inputs(read_recording(rec, 6)), env=bare)
        assert run.exit_signal is None and run.returncode == 0
        rows = np.searchsorted(run.time, t + h - 1e-9)
        np.testing.assert_allclose(run.array("r", 6)[rows], off.r, rtol=0, atol=TOL[host])


# -- FMI behaviour ----------------------------------------------------------------------------------
def test_errors_are_fmi2error_and_the_instance_stays_usable(cobot):
    I = Instance(cobot["native"], "e")
    I.fmu.setupExperiment(startTime=0.0)
    I.fmu.enterInitializationMode()
    I.fmu.setReal(I.vrs("K_r"), [-1.0] * 6)
    with pytest.raises(FMICallException) as exc:
        I.fmu.exitInitializationMode()
    assert exc.value.status == 3 and "K_r" in I.messages(3)          # fmi2Error, not fmi2Fatal
    I.fmu.setReal(I.vrs("K_r"), [25.0] * 6)
    I.fmu.exitInitializationMode()
    ivr = I.vrs("q") + I.vrs("qd") + I.vrs("tau")
    I.fmu.setReal(ivr, [0.1] * 18)
    for h in (0.0, -1e-3):
        with pytest.raises(FMICallException) as exc:
            I.fmu.doStep(0.0, h)
        assert exc.value.status == 3
    assert "step size must be > 0" in I.messages(3)
    with pytest.raises(FMICallException) as exc:                         # tunable, invalid: refused
        I.fmu.setReal(I.vrs("hold_time"), [-2.0])
    assert exc.value.status == 3 and "hold_time = -2 is invalid" in I.messages(3)
    assert I.fmu.getReal(I.vrs("hold_time")) == [0.5]                      # the value in use
    I.fmu.doStep(0.0, 1e-3)                                               # usable
    for name in ("filter_tau", "K"):
        with pytest.raises(FMICallException) as exc:
            I.fmu.setReal(I.vrs(name), [0.0] * len(I.vrs(name)))
        assert exc.value.status == 3
    with pytest.raises(FMICallException):
        I.fmu.setBoolean(I.vrs("command_inputs"), [True])
    assert I.fmu.getReal(I.vrs("filter_tau")) == [cobot["model"].settings.filter_tau]    # still in use
    assert I.fmu.getReal(I.vrs("K")) == list(cobot["model"].settings.K)
    assert I.fmu.getBoolean(I.vrs("command_inputs")) == [False]
    I.close()


def test_reset_and_two_instances(cobot):
    model = cobot["model"]
    t, q, qd, tau = motion(model, 600, 1)
    ref = run_offline(model, t, q, qd, tau)
    a, b = Driver(cobot["native"], "a"), Driver(cobot["native"], "b", {"threshold": [1.0] * 6})
    for k in range(len(t)):                   # interleaved, different parameters
        x = np.concatenate([q[k], qd[k], tau[k]])
        a.step(t[k], x)
        b.step(t[k], x)
    ra, rb = a.arrays(6)[0], b.arrays(6)[0]
    assert np.abs(ra - ref.r).max() < 1e-9 and np.abs(rb - ref.r).max() < 1e-9
    assert b.arrays(6)[3][:, :6].sum() > a.arrays(6)[3][:, :6].sum()      # the lower thresholds flag more
    a.I.fmu.reset()
    a.rows.clear()
    a.I.init()
    for k in range(len(t)):
        a.step(t[k], np.concatenate([q[k], qd[k], tau[k]]))
    np.testing.assert_array_equal(a.arrays(6)[0], ra)
    assert a.I.fmu.getReal(a.I.vrs("threshold")) == list(model.settings.thresholds)


def test_sources_compile_with_fmpy(cobot, tmp_path):
    """An importer builds the binary from sources/ (``fmpy compile``: CMake over buildDescription.xml)."""
    src = tmp_path / "src_only.fmu"
    with zipfile.ZipFile(cobot["native"]) as z, zipfile.ZipFile(src, "w") as dst:
        for item in z.namelist():
            if not item.startswith("binaries/"):
                dst.writestr(item, z.read(item))
    if shutil.which("cmake"):
        cp = subprocess.run([sys.executable, "-m", "fmpy", "compile", str(src)], capture_output=True, text=True,
                            timeout=600)
        assert cp.returncode == 0, cp.stdout + cp.stderr
    else:                 # no CMake: compile what <SourceFiles> lists, as an importer without fmpy would
        d = tmp_path / "unzipped"
        with zipfile.ZipFile(src) as z:
            z.extractall(d)
            md = ET.fromstring(z.read("modelDescription.xml"))
        units = [f.get("name") for f in md.find("CoSimulation/SourceFiles")]
        ident = md.find("CoSimulation").get("modelIdentifier")
        lib = d / "binaries" / "linux64" / f"{ident}.so"
        lib.parent.mkdir(parents=True)
        subprocess.run(["cc", "-O2", "-std=c99", "-fPIC", "-shared", "-I", str(d / "sources"), "-o", str(lib),
                        *(str(d / "sources" / u) for u in units), "-lm"], check=True)
        with zipfile.ZipFile(src, "a") as z:
            z.write(lib, f"binaries/linux64/{ident}.so")
    with zipfile.ZipFile(src) as z:
        assert any(n.startswith("binaries/") for n in z.namelist())
    model = cobot["model"]
    t, q, qd, tau = motion(model, 300, 5)
    ref = run_offline(model, t, q, qd, tau)
    d = Driver(src, "compiled_by_fmpy")
    for k in range(len(t)):
        d.step(t[k], np.concatenate([q[k], qd[k], tau[k]]))
    assert np.abs(d.arrays(6)[0] - ref.r).max() < 1e-9


def test_no_exit_aborts_over_30_fmpy_runs(cobot, tmp_path):
    model = cobot["model"]
    t, q, qd, tau = motion(model, 400, 6)
    rec = tmp_path / "rec.csv"
    write_csv(rec, recording_columns(t, q, qd, tau))
    cp = _cli("hosts", "exit-check", cobot["native"], "--host", "fmpy", "--input", rec, "--stop-time", "0.79",
              "--step", str(DT), "--runs", "30", "--no-tunable")
    assert cp.returncode == 0, cp.stderr
    res = json.loads(cp.stdout.strip().splitlines()[-1])
    assert res["runs"] == 30 and res["died"] == 0 and res["malloc"] == "default malloc"


def test_cli_build_native(tmp_path):
    cp = _cli("build", "--native", "--model", "iiwa14", "--out", tmp_path)
    assert cp.returncode == 0, cp.stderr
    assert sorted(p.name for p in tmp_path.glob("*.fmu")) == ["CollisionObserver_iiwa14_native.fmu"]
    bad = tmp_path / "delay.json"
    bad.write_text(json.dumps({"format": "cobot-observer-params", "version": 1, "effects": [
        {"effect": "time_delay", "joint": None, "parameters": {"delay": 0.002}}]}))
    urdf, _ = model_files("cobot6r")
    cp = _cli("build", "--native", "--urdf", urdf, "--params", bad, "--out", tmp_path / "x")
    assert cp.returncode == 2 and "time_delay" in cp.stderr and "Traceback" not in cp.stderr


@pytest.mark.parametrize("effect, parameters", [
    ("load_dependent_friction", {"mu": 0.05}),
    ("friction_drift", {"fc_start": 2.0, "fc_end": 0.5, "time_constant": 30.0})])
def test_native_build_refuses_effects_the_kernel_does_not_evaluate(tmp_path, effect, parameters):
    """The native FMU runs only the compiled kernel: a model with a numpy-only effect is refused,
    with one error line naming the effect, and nothing is written."""
    urdf, params = model_files("cobot6r")
    d = json.loads(Path(params).read_text())
    d["effects"].append({"effect": effect, "joint": "j2", "parameters": parameters})
    p = tmp_path / "p.json"
    p.write_text(json.dumps(d))
    out = tmp_path / "fmus"
    r = _cli("build", "--native", "--urdf", str(urdf), "--params", str(p), "--out", str(out))
    assert r.returncode != 0
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and effect in err[0] and "native" in err[0], r.stderr
    assert not list(out.glob("*.fmu")) if out.exists() else True


REST_BIAS = {"rest_bias_time": 2.0, "rest_bias_limit": 3.0, "threshold": 2.0, "contact_threshold": 1.0}


def _hold_and_touches(model, N=1500, seed=5):
    """A pose held (noise on the measured torque, a static offset the model does not explain) with
    three touches on joint 2 (above its threshold widened at rest, 2 + 2.44 N·m) and a moving stretch
    of joint 1: the rest bias's start, adaptation, freeze and rest onset."""
    rng = np.random.default_rng(seed)
    t = np.arange(N) * DT
    q = np.tile(np.array([0.2, -0.9, 1.1, 0.1, 1.2, 0.3]), (N, 1))
    qd = np.zeros((N, model.n))
    move = (t > 1.6) & (t < 2.0)
    q[:, 0] += np.cumsum(np.where(move, 0.3, 0.0)) * DT
    qd[move, 0] = 0.3
    tau = np.array([model.dynamics.gravity(x) for x in q]) + model.friction_torque(q, qd)
    tau += 0.8 + rng.normal(0, 0.03, tau.shape)
    for a in (0.4, 1.0, 2.4):
        tau[(t >= a) & (t < a + 0.15), 1] += 10.0
    return t, q, qd, tau


def test_rest_bias_native_equals_pythonfmu_numpy_and_offline(cobot):
    """rest_bias_time > 0 (rest_bias.py): the native FMU, the pythonfmu FMU (compiled and numpy step)
    and the offline API agree on r (= r - rest bias), the flags and the rest_bias output over a held
    pose with touches; the robustness sequence (bad inputs, backwards time, rollback, a serialized
    state) with the rest bias on gives the same outputs natively and in the pythonfmu FMU."""
    model = cobot["model"]
    n = model.n
    t, q, qd, tau = _hold_and_touches(model)
    drivers = {"py": Driver(cobot["py"], "py", REST_BIAS),
               "numpy": Driver(cobot["py"], "numpy", {**REST_BIAS, "compiled_kernel": False}),
               "native": Driver(cobot["native"], "native", REST_BIAS)}
    bias = {k: [] for k in drivers}
    for k in range(len(t)):
        x = np.concatenate([q[k], qd[k], tau[k]])
        for name, d in drivers.items():
            d.step(t[k], x)
            bias[name].append(d.I.fmu.getReal(d.I.vrs("rest_bias")))
    assert_same(drivers["py"], drivers["native"], n)
    assert_same(drivers["numpy"], drivers["native"], n)
    for name in ("py", "numpy"):
        np.testing.assert_allclose(np.array(bias["native"]), np.array(bias[name]), rtol=0, atol=1e-9)
    p = load_params(cobot["params"]).to_dict()
    p["observer"].update(rest_bias_time=2.0, rest_bias_limit=3.0, thresholds=2.0, contact_thresholds=1.0)
    off = run_offline(load_model(cobot["urdf"], params_from_dict(p, "test")), t, q, qd, tau)
    rb, _, _, bb, _ = drivers["native"].arrays(n)
    np.testing.assert_allclose(rb, off.r, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.array(bias["native"]), off.bias, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(bb[:, :n], off.collision)
    ep = bb[:, 2 * n + 2:3 * n + 2]
    np.testing.assert_array_equal(ep, off.episode)
    # what it is for: the static offset taken out, each touch its own episode on joint 2
    assert np.abs(off.bias[:, 1]).max() > 0.5 and len(runs_of(ep[:, 1])) == 3, (off.bias[::100, 1], runs_of(ep[:, 1]))
    ops = _script(*_robustness_inputs(model))
    a, b = Driver(cobot["py"], "py2", REST_BIAS), Driver(cobot["native"], "native2", REST_BIAS)
    run_script(a, ops)
    run_script(b, ops)
    d = assert_same(a, b, n)
    print(f"rest bias: native vs pythonfmu max |dr| = {d:.2e} N·m over {len(b.rows)} steps of the robustness "
          f"sequence; vs offline {np.abs(rb - off.r).max():.2e} N·m")


def runs_of(x) -> list:
    d = np.diff(np.concatenate([[0], np.asarray(x, int), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))
