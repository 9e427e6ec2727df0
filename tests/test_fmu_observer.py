"""CollisionObserver FMU: validation, fmpy simulate in a fresh process, equality with the offline API."""
import csv
import subprocess
import sys

import numpy as np
import pytest

from cobot_observer.build import build_fmu
from cobot_observer.recording import recording_columns, write_csv
from cobot_observer_core import load_model, run_offline


@pytest.fixture(scope="module")
def observer_fmu(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmu")
    from cobot_observer.build import model_files
    urdf, params = model_files("cobot6r")
    return build_fmu("observer", urdf, params, out, "cobot6r"), urdf, params


def test_fmpy_validate_reports_no_problems(observer_fmu):
    fmu = observer_fmu[0]
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(fmu)) == []
    cp = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(fmu)], capture_output=True, text=True)
    assert cp.returncode == 0 and "No problems found" in cp.stdout


def test_model_description_interface(observer_fmu):
    from fmpy import read_model_description
    md = read_model_description(str(observer_fmu[0]))
    v = {x.name: x for x in md.modelVariables}
    n = 6
    names = [x.name for x in md.modelVariables]
    assert names[:3 * n] == [f"{k}[{i}]" for k in ("q", "qd", "tau") for i in range(1, n + 1)]
    vrs = [v[x].valueReference for x in names[:3 * n]]
    assert vrs == list(range(vrs[0], vrs[0] + 3 * n))
    assert v["q[1]"].unit == "rad" and v["qd[1]"].unit == "rad/s" and v["tau[1]"].unit == "N.m"
    assert v["r[1]"].unit == "N.m" and v["r[1]"].causality == "output"
    assert v["collision"].type == "Boolean" and v["collision"].variability == "discrete"
    assert v["collision[3]"].variability == "discrete"
    assert v["threshold[1]"].causality == "parameter" and v["threshold[1]"].variability == "tunable"
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    assert md.coSimulation.canGetAndSetFMUstate


def _read_fmpy_csv(path):
    with open(path) as f:
        rows = list(csv.reader(f))
    head = rows[0]
    data = np.array([[1.0 if x == "True" else 0.0 if x == "False" else float(x) for x in r] for r in rows[1:]])
    return {h: data[:, i] for i, h in enumerate(head)}


def test_fmpy_simulate_equals_offline_api(observer_fmu, tmp_path):
    fmu, urdf, params = observer_fmu
    model = load_model(urdf, params)
    rng = np.random.default_rng(4)
    N, dt = 400, 0.01
    t = np.arange(N) * dt
    w = np.linspace(0.5, 1.5, 6)
    q = 0.8 * np.sin(np.outer(t, w))
    qd = 0.8 * w * np.cos(np.outer(t, w))
    tau = model.dynamics.gravity(q[0]) + rng.normal(size=(N, 6)) * 3.0
    tau[200:260, 1] += 25.0   # a contact-like torque on joint 2
    rec = tmp_path / "rec.csv"
    cols = recording_columns(t, q, qd, tau)
    cols["note"] = np.zeros(N)  # extra columns are ignored
    write_csv(rec, cols)
    out = tmp_path / "out.csv"
    from cobot_observer.hosts.fmpy_cli import simulate_cli
    run = simulate_cli(fmu, out, ["--input-file", str(rec), "--output-interval", str(dt),
                                  "--stop-time", str(t[-1] + dt)])
    assert run.ok, (run.returncode, run.stderr[-500:])    # exit 0, or the documented exit-time abort
    sim = run.columns
    assert sim["time"][-1] == pytest.approx(t[-1] + dt)          # not truncated
    res = run_offline(model, t, q, qd, tau)
    # doStep(t_k, h) processes the sample of t_k; fmpy records it at t_k + h
    R = np.column_stack([sim[f"r[{i}]"] for i in range(1, 7)])[1:]
    assert R.shape == res.r.shape
    np.testing.assert_allclose(R, res.r, rtol=0, atol=1e-9)
    assert np.abs(res.r).max() > 5.0
    col = sim["collision"][1:].astype(bool)
    np.testing.assert_array_equal(col, res.collision_any)
    assert col.any()


def test_two_models_in_one_process_do_not_clash(tmp_path):
    """Observer FMUs of two models (each with its own copy of the core) side by side."""
    from cobot_observer.build import model_files
    from cobot_observer.cosim.fmu_host import FmuInstance
    fmus = {name: build_fmu("observer", *model_files(name), tmp_path, name) for name in ("cobot6r", "iiwa14")}
    inst = {name: FmuInstance(f, name) for name, f in fmus.items()}
    try:
        for name, o in inst.items():
            o.initialize(0.0, 1.0, {})
        for k in range(5):
            for name, o in inst.items():
                n = len(o.array_vrs("q"))
                o.fmu.setReal(o.array_vrs("tau"), [1.0] * n)
                o.fmu.doStep(currentCommunicationPoint=k * 0.01, communicationStepSize=0.01)
        r6 = inst["cobot6r"].fmu.getReal(inst["cobot6r"].array_vrs("r"))
        r7 = inst["iiwa14"].fmu.getReal(inst["iiwa14"].array_vrs("r"))
        assert len(r6) == 6 and len(r7) == 7
        assert max(abs(x) for x in r6) > 0.1 and max(abs(x) for x in r7) > 0.1
    finally:
        for o in inst.values():
            o.close()
    import sys as _sys
    cores = [m for m in _sys.modules if m.startswith("cobot_observer_") and m.endswith("_core")]
    assert len(cores) >= 2          # two distinct private copies were loaded


def test_fmpy_validate_every_bundled_fmu(tmp_path):
    """CI gate: `fmpy validate` exits 0 on every FMU `cobot-observer build` makes."""
    from cobot_observer.build import build
    built = build(out_dir=tmp_path)
    assert len(built) == 4          # observer + plant for cobot6r and iiwa14
    for fmu in built:
        cp = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(fmu)], capture_output=True, text=True)
        assert cp.returncode == 0 and "No problems found" in cp.stdout, (fmu, cp.stdout, cp.stderr)
