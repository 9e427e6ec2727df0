"""Our FMUs and SSP in FMI importers this project did not write: ecos (C++ CLI) and DNV libcosim.

Skips only where a host's Python package is not installed, or for ecos where the system library
libtbb.so.12 is missing (the skip reason gives the install line, apt-get install libtbb12). With the
environment variable CI set (.ci/run sets CI=true and installs libtbb12 itself) a missing libtbb.so.12
fails instead.
Reference: the offline API for the observer alone, our fmpy master (``cobot-observer cosim``)
for the plant and the SSP. Tolerances: libcosim exchanges doubles (1e-9); ecos writes its
CSV with 6 decimals (``std::to_string``), so 1e-6 is its print resolution.
"""
from __future__ import annotations

import ctypes
import importlib.util
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from cobot_observer.build import build_fmu, model_files
from cobot_observer.recording import recording_columns, write_csv
from cobot_observer_core import load_model, run_offline

HAVE = {h: importlib.util.find_spec(m) is not None
        for h, m in (("ecos", "ecospy"), ("libcosim", "libcosimpy"))}
TOL = {"ecos": 1e-6, "libcosim": 1e-9}
HOSTS = [pytest.param(h, marks=pytest.mark.skipif(not HAVE[h], reason=f"{h} host package not installed"))
         for h in ("ecos", "libcosim")]
TBB, TBB_INSTALL = "libtbb.so.12", "apt-get install libtbb12"


def libtbb_present() -> bool:
    try:
        ctypes.CDLL(TBB)
        return True
    except OSError:
        return False


def in_ci(env=os.environ) -> bool:
    return env.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def require_ecos_system_libs(env=os.environ, have_tbb=None) -> None:
    """ecos's binary links libtbb.so.12: without it skip with the install line, under CI fail."""
    if libtbb_present() if have_tbb is None else have_tbb:
        return
    why = f"the ecos host needs Intel TBB ({TBB} not found): {TBB_INSTALL}"
    if in_ci(env):
        pytest.fail(f"{why}; CI is set and .ci/run installs it, so this is a failure, not a skip")
    pytest.skip(why)


@pytest.fixture(autouse=True)
def _ecos_needs_libtbb(request):
    """Every test that runs ecos (host parameter "ecos" or "ecos" in its name) needs libtbb.so.12."""
    params = getattr(getattr(request.node, "callspec", None), "params", {})
    if params.get("host") == "ecos" or "ecos" in request.node.originalname:
        require_ecos_system_libs()


def test_missing_libtbb_skips_with_the_install_line_and_fails_under_ci():
    with pytest.raises(pytest.skip.Exception, match=r"apt-get install libtbb12"):
        require_ecos_system_libs(env={}, have_tbb=False)
    with pytest.raises(pytest.fail.Exception, match=r"apt-get install libtbb12.*CI is set"):
        require_ecos_system_libs(env={"CI": "true"}, have_tbb=False)
    require_ecos_system_libs(env={"CI": "true"}, have_tbb=True)      # present: neither
    assert not in_ci({"CI": ""}) and not in_ci({"CI": "false"}) and in_ci({"CI": "1"})
N, DT = 300, 0.01


# like the console script; `python -m cobot_observer.cli` would define a second UserError class
CLI = "import sys; from cobot_observer.cli import main; sys.exit(main(sys.argv[1:]))"


def _cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-c", CLI, *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def _csv(path: Path) -> dict[str, np.ndarray]:
    data = np.genfromtxt(path, delimiter=",", names=True, deletechars="")
    return {k: np.asarray(data[k], dtype=float) for k in data.dtype.names}


def _arr(cols, base, n=6, pre=""):
    return np.column_stack([cols[f"{pre}{base}[{i + 1}]"] for i in range(n)])


@pytest.fixture(scope="module")
def observer(tmp_path_factory):
    urdf, params = model_files("cobot6r")
    fmu = build_fmu("observer", urdf, params, tmp_path_factory.mktemp("obs"), "cobot6r")
    return fmu, load_model(urdf, params)


@pytest.fixture(scope="module")
def recording(observer, tmp_path_factory):
    """A recording-like input: smooth motion, noisy torque, a 25 N·m contact on joint 2."""
    model = observer[1]
    rng = np.random.default_rng(8)
    t = np.arange(N) * DT
    w = np.linspace(0.5, 1.5, 6)
    q = 0.3 + 0.8 * np.sin(np.outer(t, w))
    qd = 0.8 * w * np.cos(np.outer(t, w))
    tau = np.array([model.dynamics.gravity(x) for x in q]) + rng.normal(size=(N, 6)) * 2.0
    tau[150:200, 1] += 25.0
    path = tmp_path_factory.mktemp("rec") / "rec.csv"
    write_csv(path, recording_columns(t, q, qd, tau))
    return path, run_offline(model, t, q, qd, tau)


SCENARIO = {
    "format": "cobot-observer-scenario", "version": 1, "model": "cobot6r", "step": 0.001, "stop_time": 1.2,
    "plant": {"friction": False, "trajectory": 1, "q_start": {"deg": [0, -20, 40, 0, 30, 0]},
              "q_end": {"deg": [30, -30, 60, 20, -10, 40]}, "t_start": 0.1, "duration": 1.0,
              # contact window edges between communication points: the plant compares them with its
              # own float clock, and hosts' clocks differ in the last bit (docs/interop.md)
              "force_link": "wrist_1_link", "force_direction": [0, 0, 1], "force_magnitude": 30.0,
              "force_start": 0.6005, "force_duration": 0.3},
    "observers": [{"name": "observer", "parameters": {"K_r": 25.0, "K": 0.95, "friction_compensation": False,
                                                      "threshold": 1.0}}],
}


@pytest.fixture(scope="module")
def cosim(tmp_path_factory):
    """``cobot-observer cosim`` on a short contact scenario: result.csv (our master) and system.ssp."""
    d = tmp_path_factory.mktemp("cosim")
    sc = d / "interop.json"
    sc.write_text(json.dumps(SCENARIO))
    cp = _cli("cosim", sc, "--out", d / "out", "--no-plot")
    assert cp.returncode == 0, cp.stderr
    return d / "out", _csv(d / "out" / "result.csv")


def test_env_puts_venv_bin_first_and_preloads_python():
    cp = _cli("hosts", "env")
    assert cp.returncode == 0, cp.stderr
    lines = dict(line.split("=", 1) for line in cp.stdout.splitlines() if line.startswith("export "))
    path = lines["export PATH"].strip("'").split(":")
    assert path[0] == str(Path(sys.prefix) / "bin")
    preload = lines["export LD_PRELOAD"].strip("'")
    assert Path(preload).is_file() and ("libpython" in preload or "libpyinit" in preload)
    assert "glibc.malloc.tcache_count=65535" in lines["export GLIBC_TUNABLES"]
    cp = _cli("hosts", "env", "--no-shim", "--shell", "powershell")
    assert cp.returncode == 0 and "$env:LD_PRELOAD" in cp.stdout and "libpython" in cp.stdout


def test_shell_script_prints_the_same_environment():
    script = Path(__file__).resolve().parents[1] / "scripts" / "native-host-env.sh"
    cp = subprocess.run(["bash", str(script)], capture_output=True, text=True, timeout=300)
    assert cp.returncode == 0, cp.stderr
    assert f"export PATH='{Path(sys.prefix) / 'bin'}:" in cp.stdout and "export LD_PRELOAD=" in cp.stdout


@pytest.mark.parametrize("host", HOSTS)
def test_observer_fmu_on_a_recording_equals_offline_api(host, observer, recording, tmp_path):
    fmu, _ = observer
    rec, res = recording
    cp = _cli("hosts", "run", host, fmu, "--input", rec, "--out", tmp_path / "out")
    assert cp.returncode == 0, cp.stderr
    info = json.loads((tmp_path / "out" / "host.json").read_text())
    assert info["exit_signal"] is None and info["returncode"] == 0
    out = _csv(tmp_path / "out" / "result.csv")
    assert out["time"][-1] == pytest.approx(N * DT, abs=1e-12)     # ran to the stop time, not truncated
    # doStep(t_k) processes sample k; hosts record after the step, at t_k + h
    rows = np.searchsorted(out["time"], np.arange(1, N + 1) * DT - 1e-9)
    R = _arr(out, "r")[rows]
    assert np.abs(res.r).max() > 20.0
    np.testing.assert_allclose(R, res.r, rtol=0, atol=TOL[host])
    np.testing.assert_array_equal(out["collision"][rows] > 0.5, res.collision_any)
    assert res.collision_any.any() and not res.collision_any[:140].any()


@pytest.mark.parametrize("host", HOSTS)
def test_ssp_from_cosim_equals_fmpy_master(host, cosim, tmp_path):
    out_dir, ours = cosim
    cp = _cli("hosts", "run", host, out_dir / "system.ssp", "--stop-time", SCENARIO["stop_time"],
              "--step", SCENARIO["step"], "--out", tmp_path / "run")
    assert cp.returncode == 0, cp.stderr
    assert json.loads((tmp_path / "run" / "host.json").read_text())["exit_signal"] is None
    run = _csv(tmp_path / "run" / "result.csv")
    h, T = SCENARIO["step"], ours["time"]
    assert run["time"][-1] == pytest.approx(SCENARIO["stop_time"], abs=1e-12)
    k = np.searchsorted(run["time"], T - 1e-9)          # plant outputs of t_k: same time
    ok = k < len(run["time"])
    ok &= np.abs(run["time"][np.minimum(k, len(run["time"]) - 1)] - T) < 1e-9
    for base in ("q", "qd", "tau"):
        np.testing.assert_allclose(_arr(run, base, pre="plant.")[k[ok]], _arr(ours, base)[ok],
                                   rtol=0, atol=TOL[host])
    k1 = np.searchsorted(run["time"], T + h - 1e-9)     # observer's residual of sample k: one row later
    ok1 = k1 < len(run["time"])
    r_host, r_ours = _arr(run, "r", pre="observer.")[k1[ok1]], _arr(ours, "r")[ok1]
    assert ok1.sum() == len(T) - 1 and np.abs(r_ours).max() > 10.0
    np.testing.assert_allclose(r_host, r_ours, rtol=0, atol=TOL[host])
    np.testing.assert_array_equal(run["observer.collision"][k1[ok1]] > 0.5, ours["collision"][ok1] > 0.5)
    assert (ours["collision"] > 0.5).any()


@pytest.mark.parametrize("host", HOSTS)
def test_plant_fmu_alone_equals_fmpy_master(host, cosim, tmp_path):
    """The scenario's plant FMU (parameters baked in as start values) run on its own."""
    out_dir, ours = cosim
    with zipfile.ZipFile(out_dir / "system.ssp") as z:
        name = next(n for n in z.namelist() if n.endswith(".fmu") and "plant" in n)
        fmu = tmp_path / Path(name).name
        fmu.write_bytes(z.read(name))
    cp = _cli("hosts", "run", host, fmu, "--stop-time", SCENARIO["stop_time"], "--step", SCENARIO["step"],
              "--out", tmp_path / "run")
    assert cp.returncode == 0, cp.stderr
    run = _csv(tmp_path / "run" / "result.csv")
    T = ours["time"]
    k = np.searchsorted(run["time"], T - 1e-9)
    ok = (k < len(run["time"])) & (np.abs(run["time"][np.minimum(k, len(run["time"]) - 1)] - T) < 1e-9)
    assert ok.sum() >= len(T) - 1
    for base in ("q", "tau", "tau_ext"):
        np.testing.assert_allclose(_arr(run, base)[k[ok]], _arr(ours, base)[ok], rtol=0, atol=TOL[host])
    assert np.abs(_arr(ours, "tau_ext")).max() > 5.0       # the contact is in the compared window


@pytest.mark.skipif(not HAVE["libcosim"], reason="libcosim host package not installed")
def test_libcosim_plant_observer_pair_connected_by_api(cosim, tmp_path):
    from cobot_observer.hosts.libcosim import run_libcosim
    out_dir, ours = cosim
    with zipfile.ZipFile(out_dir / "system.ssp") as z:
        fmus = {}
        for n in z.namelist():
            if n.endswith(".fmu"):
                fmus["plant" if "plant" in n else "observer"] = tmp_path / Path(n).name
                fmus["plant" if "plant" in n else "observer"].write_bytes(z.read(n))
    run = run_libcosim(None, SCENARIO["stop_time"], SCENARIO["step"], pair=(fmus["plant"], fmus["observer"]))
    h, T = SCENARIO["step"], ours["time"]
    k1 = np.searchsorted(run.time, T + h - 1e-9)
    ok = k1 < len(run.time)
    np.testing.assert_allclose(run.array("r", 6, "observer.")[k1[ok]], _arr(ours, "r")[ok], rtol=0, atol=1e-9)


@pytest.mark.skipif(not HAVE["libcosim"], reason="libcosim host package not installed")
def test_libcosim_refuses_steps_that_are_not_whole_nanoseconds(observer, tmp_path):
    cp = _cli("hosts", "run", "libcosim", observer[0], "--step", "3.3333333333e-4", "--stop-time", "0.01",
              "--out", tmp_path / "o")
    assert cp.returncode == 2 and "nanoseconds" in cp.stderr and "Traceback" not in cp.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("host", HOSTS)
def test_bad_systems_give_one_line_errors_and_no_outputs(host, tmp_path, observer):
    bad = tmp_path / "corrupt.fmu"
    bad.write_bytes(b"not a zip")
    nobin = tmp_path / "nobin.fmu"
    with zipfile.ZipFile(observer[0]) as src, zipfile.ZipFile(nobin, "w") as dst:
        for item in src.namelist():
            if not item.startswith("binaries/"):
                dst.writestr(item, src.read(item))
    for system, needle in ((tmp_path / "missing.fmu", "not found"), (bad, "not a zip"), (nobin, "binaries/")):
        cp = _cli("hosts", "run", host, system, "--stop-time", "0.01", "--step", "0.001",
                  "--out", tmp_path / "o")
        assert cp.returncode == 2, (system, cp.stderr)
        assert needle in cp.stderr and "Traceback" not in cp.stderr
        assert not (tmp_path / "o").exists()


@pytest.mark.skipif(not HAVE["ecos"], reason="ecos host package not installed")
def test_ecos_runs_end_cleanly_with_the_pyinit_shim(observer):
    """The exit abort (docs/interop.md): with the shim preloaded no run may die at exit."""
    from cobot_observer.hosts.environment import pyinit_shim
    if pyinit_shim() is None:
        pytest.fail("no C compiler / Python.h to build the pyinit shim (CI has both)")
    cp = _cli("hosts", "exit-check", observer[0], "--runs", "6", "--no-tunable")
    assert cp.returncode == 0, cp.stderr
    res = json.loads(cp.stdout.strip().splitlines()[-1])
    assert res["runs"] == 6 and res["died"] == 0 and res["preload"] == "pyinit shim"
    assert res["malloc"] == "default malloc"


@pytest.mark.skipif(not HAVE["ecos"], reason="ecos host package not installed")
def test_ecos_runs_end_cleanly_with_the_malloc_tunable_alone(observer):
    """Without the shim (7-10/30 die at exit, docs/interop.md) the glibc tunable alone suffices."""
    cp = _cli("hosts", "exit-check", observer[0], "--runs", "8", "--no-shim")
    assert cp.returncode == 0, cp.stderr
    res = json.loads(cp.stdout.strip().splitlines()[-1])
    assert res["runs"] == 8 and res["died"] == 0 and "tcache_count=65535" in res["malloc"]
    assert res["preload"] == "libpython only (no shim)"


def test_fmpy_host_runs_end_cleanly_with_the_malloc_tunable(observer, recording):
    """The Python-host exit abort (docs/interop.md): with the tunable no run may abort at exit."""
    cp = _cli("hosts", "exit-check", observer[0], "--host", "fmpy", "--input", str(recording[0]),
              "--stop-time", "2.99", "--step", "0.01", "--runs", "8")
    assert cp.returncode == 0, cp.stderr
    res = json.loads(cp.stdout.strip().splitlines()[-1])
    assert res["runs"] == 8 and res["died"] == 0 and "tcache_count=65535" in res["malloc"]


def test_exit_safe_env_adds_the_tunable_once_and_keeps_others():
    from cobot_observer.hosts.environment import EXIT_SAFE_TUNABLE, exit_safe_env
    assert exit_safe_env({})["GLIBC_TUNABLES"] == EXIT_SAFE_TUNABLE
    env = exit_safe_env({"GLIBC_TUNABLES": "glibc.malloc.check=0", "X": "1"})
    assert env["GLIBC_TUNABLES"] == f"glibc.malloc.check=0:{EXIT_SAFE_TUNABLE}" and env["X"] == "1"
    mine = {"GLIBC_TUNABLES": "glibc.malloc.tcache_count=7"}
    assert exit_safe_env(mine) == mine                   # a user's own choice wins


@pytest.mark.skipif(not HAVE["ecos"], reason="ecos host package not installed")
def test_native_host_needs_the_venv_bin_first_on_path_pythonpath_is_not_enough(tmp_path):
    """docs/interop.md: pinocchio (cmeel packaging) is reachable only through a .pth file,
    which PYTHONPATH entries do not process; the venv's bin first on PATH does."""
    import os

    require_ecos_system_libs()                  # runs ecos (its name does not say so)
    from cobot_observer.hosts.ecos import run_ecos
    from cobot_observer.hosts.environment import native_env
    from cobot_observer.hosts.runs import HostError, probe_fmu
    fmu = probe_fmu("pinocchio")
    good = native_env()
    bindir = str(Path(sys.prefix) / "bin")
    pyver = f"python{sys.version_info.major}.{sys.version_info.minor}"
    site = Path(sys.prefix) / "lib" / pyver / "site-packages"
    bad = dict(good, PATH=os.pathsep.join(p for p in good["PATH"].split(os.pathsep) if p != bindir),
               PYTHONPATH=str(site))
    bad.pop("VIRTUAL_ENV", None)
    assert run_ecos(fmu, 0.01, 0.001, tmp_path / "good", env=good).returncode == 0
    if sys.prefix == sys.base_prefix:
        pytest.fail("tests must run in a virtual environment (CI creates .venv)")
    with pytest.raises(HostError, match="ecos failed"):
        run_ecos(fmu, 0.01, 0.001, tmp_path / "bad", env=bad)


def test_fmpy_validate_every_built_fmu(observer, cosim, tmp_path):
    """CI runs ``fmpy validate`` (exit 0) on every FMU: observer, plant and the SSP's scenario builds."""
    urdf, params = model_files("cobot6r")
    fmus = [observer[0], build_fmu("plant", urdf, params, tmp_path, "cobot6r")]
    with zipfile.ZipFile(cosim[0] / "system.ssp") as z:
        for n in z.namelist():
            if n.endswith(".fmu"):
                (tmp_path / Path(n).name).write_bytes(z.read(n))
                fmus.append(tmp_path / Path(n).name)
    assert len(fmus) == 4
    for fmu in fmus:
        cp = subprocess.run([sys.executable, "-m", "fmpy", "validate", str(fmu)], capture_output=True,
                            text=True)
        assert cp.returncode == 0 and "No problems found" in cp.stdout, (fmu, cp.stdout, cp.stderr)
