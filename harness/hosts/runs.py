"""Run this project's FMUs and SSPs in FMI importers it did not write.

Two native hosts install from PyPI:

- ``ecos`` (C++ command-line tool shipped in the ``ecospy`` wheel; needs Debian's
  ``libtbb12``). It is a separate process that loads the FMUs' shared
  libraries, so it needs the environment :func:`native_env` builds.
- DNV's libcosim (``libcosimpy``, C++ behind ctypes). It runs inside a Python
  process, so the FMUs' embedded Python is that process's interpreter and no
  extra environment is needed. Its times are integer nanoseconds.

What a native (non-Python) host needs for a pythonfmu FMU (docs/interop.md):

1. libpython loaded: the FMU's binary does not link it (``LD_PRELOAD`` on Linux);
2. this environment's ``bin`` first on ``PATH``: the embedded interpreter finds
   its prefix through the ``python3`` it finds on ``PATH`` and so reads the
   venv's ``pyvenv.cfg`` and site-packages (with their ``.pth`` files, which
   pinocchio's cmeel packaging needs; ``PYTHONPATH`` skips ``.pth`` files);
3. optionally the *pyinit shim* (:func:`pyinit_shim`): a tiny preload library
   that initialises Python before the FMU does. pythonfmu then never calls
   ``Py_Finalize`` from the FMU library's destructor at process exit, which is
   what makes native hosts crash at exit once scipy.interpolate/stats are loaded.
"""
from __future__ import annotations

import contextlib
import csv
import os
import shutil
import signal
import subprocess
import sys
import sysconfig
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ..build import REPO
from ..errors import UserError

HOSTS = ("ecos", "libcosim")
CACHE = REPO / "build" / "hosts"

SHIM_SOURCE = r"""
/* cobot-observer pyinit shim: initialise Python before any pythonfmu FMU loads.
 * pythonfmu then sees Py_IsInitialized() and never runs Py_Finalize from its
 * library destructor at process exit (where it crashes once extension modules
 * with C++ statics, e.g. scipy.interpolate, are loaded). */
#include <Python.h>
__attribute__((constructor)) static void cobot_observer_pyinit(void) {
    if (!Py_IsInitialized()) {
        Py_InitializeEx(0);      /* 0: leave the host's signal handlers alone */
        PyEval_SaveThread();     /* release the GIL; FMU calls take it with PyGILState_Ensure */
    }
}
"""


class HostError(UserError):
    """A host is missing, misconfigured or failed (one line, CLI exit 2)."""


# -- the environment native hosts need ----------------------------------------------------

def env_bin_dir() -> Path:
    """The folder holding this environment's ``python`` (venv ``bin``; ``Scripts`` on Windows)."""
    return Path(sys.executable).resolve().parent if os.name == "nt" else Path(sys.prefix) / "bin"


def libpython_path() -> Path:
    """The shared libpython of the running interpreter (what a native host must preload)."""
    if os.name == "nt":
        dll = Path(sys.base_prefix) / f"python{sys.version_info.major}{sys.version_info.minor}.dll"
        return dll
    cfg = sysconfig.get_config_var
    names = [cfg("INSTSONAME"), cfg("LDLIBRARY"),
             f"libpython{sys.version_info.major}.{sys.version_info.minor}.so.1.0"]
    dirs = [cfg("LIBDIR"), str(Path(cfg("LIBDIR") or "") / (cfg("MULTIARCH") or "")),
            str(Path(sys.base_prefix) / "lib")]
    for d in dirs:
        for n in names:
            if d and n and n.endswith((".so", ".so.1.0", ".dylib")) and (Path(d) / n).is_file():
                return Path(d) / n
    raise HostError(f"no shared libpython found for {sys.executable} (looked for {names} in {dirs}); "
                    "native hosts need a Python built with --enable-shared "
                    f"(Debian: apt-get install libpython{sys.version_info.major}.{sys.version_info.minor})")


def pyinit_shim(cache: Path = CACHE, compiler: str | None = None) -> Path | None:
    """Build (once) the pyinit shim for this interpreter; None where no C compiler or Python.h."""
    if os.name == "nt":
        return None
    cc = compiler or os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    include = Path(sysconfig.get_paths()["include"])
    if not cc or not (include / "Python.h").is_file():
        return None
    import hashlib
    lib = libpython_path()
    key = hashlib.sha256(f"{lib}\n{cc}\n{SHIM_SOURCE}".encode()).hexdigest()[:10]
    out = Path(cache) / f"pyinit-{sys.implementation.cache_tag}-{key}" / "libpyinit.so"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    src = out.with_suffix(".c")
    src.write_text(SHIM_SOURCE)
    tmp = out.with_name(f".libpyinit.{os.getpid()}.so")
    cp = subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", str(tmp), str(src), f"-I{include}",
                         str(lib), f"-Wl,-rpath,{lib.parent}"], capture_output=True, text=True)
    if cp.returncode != 0:
        tmp.unlink(missing_ok=True)
        return None
    tmp.replace(out)
    return out


#: glibc malloc tunable that makes the exit-time writes into freed memory (pythonfmu's
#: finalizePythonInterpreter, scipy._uarray's teardown; docs/interop.md) land in tcache chunks,
#: where they are harmless. 65535: glibc's maximum tcache count.
EXIT_SAFE_TUNABLE = "glibc.malloc.tcache_count=65535"


def exit_safe_env(base: dict | None = None) -> dict[str, str]:
    """``base`` (default os.environ) with :data:`EXIT_SAFE_TUNABLE` added to GLIBC_TUNABLES on
    Linux (a tcache_count the user set stays)."""
    env = dict(os.environ if base is None else base)
    if not sys.platform.startswith("linux"):
        return env
    tunables = env.get("GLIBC_TUNABLES", "")
    if "glibc.malloc.tcache_count" not in tunables:
        env["GLIBC_TUNABLES"] = f"{tunables}:{EXIT_SAFE_TUNABLE}" if tunables else EXIT_SAFE_TUNABLE
    return env


def native_env(base: dict | None = None, shim: bool = True, tunable: bool = True) -> dict[str, str]:
    """``base`` (default os.environ) plus what a native host needs to run this project's FMUs."""
    env = dict(os.environ if base is None else base)
    if tunable:
        env = exit_safe_env(env)
    first = [str(env_bin_dir())]
    if os.name == "nt":   # the FMU's DLL imports python3.dll: the base installation must be on PATH too
        first.append(str(Path(sys.base_prefix)))
    path = [p for p in env.get("PATH", "").split(os.pathsep) if p and p not in first]
    env["PATH"] = os.pathsep.join(first + path)
    env.pop("PYTHONHOME", None)          # would override the prefix found through PATH
    if sys.platform.startswith("linux"):
        pre = pyinit_shim() if shim else None
        preload = [str(pre or libpython_path())]
        rest = [p for p in env.get("LD_PRELOAD", "").split() if p not in preload]
        env["LD_PRELOAD"] = " ".join(preload + rest)
    elif sys.platform == "darwin":
        env["DYLD_INSERT_LIBRARIES"] = str(libpython_path())
    return env


def env_changes(shim: bool = True, tunable: bool = True) -> dict[str, str]:
    """The variables a native host needs (PATH; on Linux LD_PRELOAD and GLIBC_TUNABLES), as
    :func:`native_env` sets them."""
    env = native_env(shim=shim, tunable=tunable)
    keys = ["PATH", "LD_PRELOAD", "DYLD_INSERT_LIBRARIES", "GLIBC_TUNABLES"]
    return {k: env[k] for k in keys if k in env}


def shell_lines(changes: dict[str, str], shell: str = "sh") -> list[str]:
    """The changes as shell statements (sh: export, powershell: $env:, cmd: set)."""
    def q(v: str) -> str:
        return "'" + v.replace("'", "'\"'\"'") + "'"
    if shell == "powershell":
        return [f'$env:{k} = "{v}"' for k, v in changes.items()]
    if shell == "cmd":
        return [f"set {k}={v}" for k, v in changes.items()]
    return [f"export {k}={q(v)}" for k, v in changes.items()]


# -- results --------------------------------------------------------------------------------

@dataclass
class HostRun:
    host: str
    system: str
    returncode: int
    seconds: float
    columns: dict[str, np.ndarray]            # "time" + "var" (FMU) or "instance.var" (SSP/pair)
    command: list[str] = field(default_factory=list)
    stderr: str = ""
    exit_signal: str | None = None            # e.g. "SIGSEGV": the host died (at exit, or earlier)

    @property
    def time(self) -> np.ndarray:
        return self.columns["time"]

    def array(self, base: str, n: int, prefix: str = "") -> np.ndarray:
        return np.column_stack([self.columns[f"{prefix}{base}[{i + 1}]"] for i in range(n)])


def _signal_name(rc: int) -> str | None:
    if rc < 0:
        try:
            return signal.Signals(-rc).name
        except ValueError:
            return f"signal {-rc}"
    if rc > 128 and rc - 128 in {s.value for s in signal.Signals}:
        return signal.Signals(rc - 128).name
    return None


def _model_variables(fmu: Path) -> list:
    from fmpy import read_model_description
    return read_model_description(str(fmu)).modelVariables


def platform_folder() -> str:
    return {"win32": "win64", "darwin": "darwin64"}.get(sys.platform, "linux64")


def _check_fmu_zip(z: zipfile.ZipFile, where: str) -> None:
    """A native host segfaults on an FMU without a binary for this platform: say so first."""
    import re
    names = z.namelist()
    md = z.read("modelDescription.xml").decode(errors="replace") if "modelDescription.xml" in names else ""
    m = re.search(r'<CoSimulation[^>]*modelIdentifier="([^"]+)"', md)
    if not m:
        raise HostError(f"{where}: no co-simulation modelDescription.xml (not an FMI 2 co-simulation FMU)")
    ext = {"win64": ".dll", "darwin64": ".dylib"}.get(platform_folder(), ".so")
    lib = f"binaries/{platform_folder()}/{m.group(1)}{ext}"
    if lib not in z.namelist():
        raise HostError(f"{where}: has no {lib}; the FMU is incomplete, rebuild it")


def _check_system(path: Path) -> str:
    """'fmu' or 'ssp' after checking the archive (and every FMU inside an SSP)."""
    import io
    path = Path(path)
    if not path.is_file():
        raise HostError(f"{path}: not found")
    if path.suffix not in (".fmu", ".ssp"):
        raise HostError(f"{path}: expected an .fmu or .ssp file")
    if not zipfile.is_zipfile(path):
        raise HostError(f"{path}: not a zip archive (corrupt FMU/SSP)")
    with zipfile.ZipFile(path) as z:
        if path.suffix == ".fmu":
            _check_fmu_zip(z, str(path))
        else:
            if "SystemStructure.ssd" not in z.namelist():
                raise HostError(f"{path}: no SystemStructure.ssd (not an SSP)")
            for name in z.namelist():
                if name.endswith(".fmu"):
                    with zipfile.ZipFile(io.BytesIO(z.read(name))) as inner:
                        _check_fmu_zip(inner, f"{path}!{name}")
    return path.suffix[1:]


def _check_times(stop_time: float, step: float) -> int:
    if not (np.isfinite(step) and step > 0):
        raise HostError(f"communication step must be > 0, got {step}")
    if not (np.isfinite(stop_time) and stop_time >= step):
        raise HostError(f"stop time must be >= the step ({step}), got {stop_time}")
    n = int(round(stop_time / step))
    if abs(n * step - stop_time) > 1e-9 * max(1.0, stop_time):
        raise HostError(f"stop time {stop_time} is not a whole number of steps of {step}")
    return n


def recording_inputs(recording, names=("q", "qd", "tau")) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(time, {"q[1]": column, ...}) of a :class:`Recording` for an observer FMU's inputs."""
    cols = {}
    for base in names:
        x = getattr(recording, base)
        for i in range(x.shape[1]):
            cols[f"{base}[{i + 1}]"] = x[:, i]
    return recording.time, cols


# -- ecos -----------------------------------------------------------------------------------

def ecos_executable(cache: Path = CACHE) -> Path:
    """The ``ecos`` binary of the installed ``ecospy`` wheel (made executable if the wheel was not)."""
    import importlib.util
    spec = importlib.util.find_spec("ecospy")
    if spec is None or not spec.submodule_search_locations:
        raise HostError("ecos is not installed: pip install ecospy (and apt-get install libtbb12)")
    pkg = Path(next(iter(spec.submodule_search_locations)))
    exe = pkg / "binaries" / ("ecos.exe" if os.name == "nt" else "ecos")
    if not exe.is_file():
        raise HostError(f"the ecospy package has no ecos binary at {exe}")
    if os.access(exe, os.X_OK):
        return exe
    # the wheel installs its binaries without the executable bit: use a private copy
    copy = Path(cache) / f"ecos-{exe.stat().st_size}-{int(exe.stat().st_mtime)}" / exe.name
    if not copy.is_file():
        copy.parent.mkdir(parents=True, exist_ok=True)
        tmp = copy.with_name(f".{exe.name}.{os.getpid()}")
        shutil.copy2(exe, tmp)
        tmp.chmod(0o755)
        tmp.replace(copy)
    return copy


def ecos_version(exe: Path | None = None) -> str:
    exe = exe or ecos_executable()
    cp = subprocess.run([str(exe), "--version"], capture_output=True, text=True)
    if cp.returncode != 0:
        if "libtbb" in cp.stderr:
            raise HostError("ecos needs Intel TBB: apt-get install libtbb12")
        raise HostError(f"{exe} --version failed: {cp.stderr.strip() or cp.returncode}")
    return cp.stdout.strip()


def ecos_scenario_xml(path: Path, instance: str, t: np.ndarray, inputs: dict[str, np.ndarray],
                      step: float) -> Path:
    """An ecos ScenarioConfig setting ``instance::name`` to each input sample at its time.

    ecos invokes the timed actions due at t before it steps from t, so
    ``doStep(t_k)`` processes sample k (as in the fmpy master).
    """
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<ecos:Scenario xmlns:ecos="http://github.com/Ecos-platform/libecos/resources/schema/ScenarioConfig">']
    eps = 0.25 * step
    for k in range(len(t)):
        lines.append(f'  <ecos:action t="{t[k]:.12g}" eps="{eps:.6g}">')
        for name, col in inputs.items():
            lines.append(f'    <ecos:variable id={quoteattr(f"{instance}::{name}")}>'
                         f'<ecos:real value="{col[k]:.17g}"/></ecos:variable>')
        lines.append("  </ecos:action>")
    lines.append("</ecos:Scenario>")
    path.write_text("\n".join(lines) + "\n")
    return path


def _ecos_csv_config(path: Path, components: dict[str, list[str]]) -> Path:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<ecos:CsvConfig xmlns:ecos="http://github.com/Ecos-platform/libecos/resources/schema/CsvConfig.xsd">',
             "  <ecos:components>"]
    for comp, names in components.items():
        lines.append(f"    <ecos:component name={quoteattr(comp)}>")
        lines += [f"      <ecos:variable name={quoteattr(n)}/>" for n in names]
        lines.append("    </ecos:component>")
    lines += ["  </ecos:components>", "</ecos:CsvConfig>"]
    path.write_text("\n".join(lines) + "\n")
    return path


def read_ecos_csv(path: Path, step: float, single_instance: str | None = None) -> dict[str, np.ndarray]:
    """ecos' CSV (``iterations, time, inst::var[REAL]...``) as columns named like fmpy's.

    ecos prints reals with 6 decimals (std::to_string) and time with 6 significant
    digits, so time is rebuilt from the iteration count.
    """
    with open(path, newline="") as f:
        rows = list(csv.reader(f, skipinitialspace=True))
    if len(rows) < 2:
        raise HostError(f"ecos wrote no results to {path}")
    header = rows[0]
    out: dict[str, np.ndarray] = {}
    body = rows[1:]
    it = np.array([float(r[0]) for r in body])
    out["time"] = it * step
    for j, h in enumerate(header[2:], start=2):
        inst, _, rest = h.partition("::")
        name, _, kind = rest.rpartition("[")
        if kind.rstrip("]") == "STR":
            continue
        key = name if single_instance is not None and inst == single_instance else f"{inst}.{name}"
        out[key] = np.array([float(r[j]) for r in body])
    return out


def run_ecos(system: str | Path, stop_time: float, step: float, work_dir: str | Path,
             inputs: tuple[np.ndarray, dict[str, np.ndarray]] | None = None,
             log_variables: dict[str, list[str]] | None = None, shim: bool = True,
             timeout: float = 900.0, env: dict[str, str] | None = None, tunable: bool = True) -> HostRun:
    """Simulate an FMU or SSP with the ecos CLI in ``work_dir``; exactly stop_time/step steps.

    ``inputs`` (FMU only): (t, {input: column}); ``doStep(t_k)`` sees sample k.
    Rows are ecos' CSV rows: t=0 after initialisation, then after every step.
    ``exit_signal`` is set when ecos died; a run whose results are complete but
    that died at exit is returned (that is the documented exit abort), one with
    missing rows raises.
    """
    system = Path(system).resolve()
    kind = _check_system(system)
    n_steps = _check_times(stop_time, step)
    exe = ecos_executable()
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    # ecos 0.7 runs int((stopTime - startTime) / stepSize) steps: truncation, so --stopTime 0.5
    # --stepSize 0.001 gives 499 steps. Half a step more gives exactly n_steps.
    cmd = [str(exe), "simulate", "--path", str(system), "--stopTime", repr((n_steps + 0.5) * step),
           "--stepSize", repr(float(step)), "-l", "warn"]
    instance = "instance" if kind == "fmu" else None
    if inputs is not None:
        if kind != "fmu":
            raise HostError("inputs from a recording need a single FMU, not an SSP")
        t, cols = inputs
        cmd += ["--scenarioConfig", str(ecos_scenario_xml(work / "scenario.xml", "instance", t, cols, step))]
    if log_variables:
        comps = {("instance" if kind == "fmu" else k): v for k, v in log_variables.items()}
        cmd += ["--csvConfig", str(_ecos_csv_config(work / "csv_config.xml", comps))]
    env = native_env(shim=shim, tunable=tunable) if env is None else env
    csv_path = work / f"{system.stem}.csv"
    csv_path.unlink(missing_ok=True)
    t0 = time.perf_counter()
    try:
        cp = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=timeout,
                            stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise HostError(f"ecos did not finish within {timeout:.0f} s") from None
    seconds = time.perf_counter() - t0
    with open(csv_path, "rb") if csv_path.is_file() else contextlib.nullcontext(()) as f:
        complete = sum(1 for _ in f) >= 2        # a header, and at least the row of t = 0
    if not complete:
        msg = (cp.stderr or cp.stdout).strip().splitlines()[-3:]
        sig = _signal_name(cp.returncode)
        raise HostError(f"ecos failed (exit {cp.returncode}{', ' + sig if sig else ''}) and wrote no "
                        "results: " + (" | ".join(msg) or "no message (the FMU's Python may lack its "
                                       "packages: see `cobot-observer hosts env`)"))
    cols = read_ecos_csv(csv_path, step, instance)
    if len(cols["time"]) != n_steps + 1:
        raise HostError(f"ecos stopped early: {len(cols['time']) - 1} of {n_steps} steps "
                        f"(exit {cp.returncode}): " + " | ".join(cp.stderr.strip().splitlines()[-3:]))
    return HostRun("ecos", str(system), cp.returncode, seconds, cols, cmd, cp.stderr,
                   _signal_name(cp.returncode))


def probe_fmu(module: str, cache: Path = CACHE) -> Path:
    """A minimal pythonfmu FMU that imports ``module`` (to see what a host's embedded Python
    can import, and whether the module makes the host die at exit)."""
    import re
    import tempfile
    if not re.fullmatch(r"[A-Za-z_][\w.]*", module):
        raise HostError(f"not a module name: {module!r}")
    name = "Probe_" + re.sub(r"\W", "_", module)
    out = Path(cache) / "probes" / f"{name}.fmu"
    if out.is_file():
        return out
    from pythonfmu.builder import FmuBuilder
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="cobot_probe_") as tmp:
        script = Path(tmp) / f"{name}.py"
        script.write_text(PROBE_SOURCE.format(module=module, name=name))
        FmuBuilder.build_FMU(script, dest=tmp)
        Path(tmp, f"{name}.fmu").replace(out)
    return out


PROBE_SOURCE = """from pythonfmu import Fmi2Causality, Fmi2Slave, Real
import {module}  # noqa: F401


class {name}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y = current_time
        return True
"""


# -- libcosim -------------------------------------------------------------------------------

def _libcosim():
    try:
        import libcosimpy  # noqa: F401
    except ImportError:
        raise HostError("libcosim is not installed: pip install libcosimpy") from None
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    log_output_level(CosimLogLevel.ERROR)
    return CosimExecution, CosimLocalSlave, CosimManipulator, CosimObserver, CosimVariableType


def nanoseconds(x: float, what: str = "step") -> int:
    """libcosim's time unit; refuses a value that is not a whole number of ns."""
    ns = int(round(x * 1e9))
    if ns <= 0 or abs(ns - x * 1e9) > 1e-3:
        raise HostError(f"libcosim needs the {what} as a whole, positive number of nanoseconds; got {x} s")
    return ns


def run_libcosim(system: str | Path, stop_time: float, step: float,
                 inputs: tuple[np.ndarray, dict[str, np.ndarray]] | None = None,
                 parameters: dict[str, dict] | None = None,
                 pair: tuple[str | Path, str | Path] | None = None) -> HostRun:
    """Simulate an FMU, an SSP, or (``pair``=(plant, observer)) a plant + observer system with libcosim.

    Runs in this process. Values are read after every step (time k*h);
    ``inputs`` (FMU only) are set through an override manipulator before the step
    that should see them, so ``doStep(t_k)`` processes sample k. ``parameters``:
    {instance: {name: value}} as initial values (FMU and pair).
    """
    Exe, Slave, Manip, Obs, VT = _libcosim()
    h = nanoseconds(step)
    n_steps = _check_times(stop_time, step)
    nanoseconds(stop_time, "stop time")
    system = Path(system).resolve() if system else None
    t0 = time.perf_counter()
    slaves: dict[str, int] = {}
    if pair is not None:
        ex = Exe.from_step_size(h)
        for inst, fmu in zip(("plant", "observer"), pair):
            _check_system(Path(fmu))
            idx = ex.add_local_slave(Slave(fmu_path=str(Path(fmu).resolve()), instance_name=inst))
            if idx < 0:
                raise HostError(f"libcosim could not load {fmu}")
            slaves[inst] = idx
        kind = "pair"
    else:
        kind = _check_system(system)
        if kind == "ssp":
            try:
                ex = Exe.from_ssp_file(str(system), step_size=h)
            except AssertionError as exc:
                raise HostError(f"libcosim could not load {system}: {exc}") from None
            for info in ex.slave_infos():
                slaves[info.name.decode()] = info.index
        else:
            ex = Exe.from_step_size(h)
            idx = ex.add_local_slave(Slave(fmu_path=str(system), instance_name="instance"))
            if idx < 0:
                raise HostError(f"libcosim could not load {system}")
            slaves["instance"] = idx
    variables = {inst: {v.name.decode(): v for v in ex.slave_variables(i)} for inst, i in slaves.items()}
    if pair is not None:
        pv, ov = variables["plant"], variables["observer"]
        n = sum(1 for k in pv if k.startswith("q[") and pv[k].causality == 2)
        for base in ("q", "qd", "tau"):
            for i in range(1, n + 1):
                rc = ex.connect_real_variables(slaves["plant"], pv[f"{base}[{i}]"].reference,
                                               slaves["observer"], ov[f"{base}[{i}]"].reference)
                if rc != 0:       # the C status (0 = success), unlike the other wrappers' bools
                    raise HostError(f"libcosim could not connect plant.{base}[{i}] -> observer.{base}[{i}]")
    for inst, params in (parameters or {}).items():
        if inst not in slaves:
            raise HostError(f"no instance '{inst}' (have {sorted(slaves)})")
        _initial_values(ex, slaves[inst], variables[inst], params, VT)
    observer = Obs.create_last_value()
    ex.add_observer(observer)
    manip = None
    if inputs is not None:
        if kind != "fmu":
            raise HostError("inputs from a recording need a single FMU")
        manip = Manip.create_override()
        ex.add_manipulator(manip)
        t_in, cols = inputs
        in_vrs = [variables["instance"][k].reference for k in cols]
        in_data = np.column_stack(list(cols.values()))
    logged = {}
    for inst, vs in variables.items():
        reals = [v for v in vs.values() if v.causality == 2 and v.type == VT.REAL.value]
        bools = [v for v in vs.values() if v.causality == 2 and v.type == VT.BOOLEAN.value]
        logged[inst] = (reals, bools)
    rows: list[list[float]] = []
    for k in range(n_steps):
        if manip is not None:
            j = min(int(np.searchsorted(t_in, k * step - 0.25 * step)), len(t_in) - 1)
            manip.slave_real_values(slaves["instance"], in_vrs, in_data[j].tolist())
        if not ex.step(1):
            from libcosimpy._internal import get_last_error_message
            raise HostError(f"libcosim step {k} (t={k * step:g} s) failed: {get_last_error_message()}")
        row = [(k + 1) * step]
        for inst, (reals, bools) in logged.items():
            if reals:
                row += observer.last_real_values(slaves[inst], [v.reference for v in reals])
            if bools:
                values = observer.last_boolean_values(slaves[inst], [v.reference for v in bools])
                row += [float(b) for b in values]
        rows.append(row)
    status_time = ex.status().current_time
    seconds = time.perf_counter() - t0
    if status_time != n_steps * h:
        raise HostError(f"libcosim stopped at {status_time} ns, expected {n_steps * h} ns")
    data = np.array(rows)
    cols_out: dict[str, np.ndarray] = {"time": data[:, 0]}
    c = 1
    for inst, (reals, bools) in logged.items():
        for v in reals + bools:
            name = v.name.decode()
            cols_out[name if kind == "fmu" else f"{inst}.{name}"] = data[:, c]
            c += 1
    del observer, manip, ex
    return HostRun("libcosim", str(system or pair), 0, seconds, cols_out)


def _initial_values(ex, idx: int, variables: dict, params: dict, VT) -> None:
    for key, value in params.items():
        count = sum(1 for k in variables if k.startswith(key + "["))
        items = ([(f"{key}[{i + 1}]", x) for i, x in enumerate(value)] if isinstance(value, list)
                 else [(f"{key}[{i + 1}]", value) for i in range(count)]
                 if key not in variables and f"{key}[1]" in variables else [(key, value)])
        for name, x in items:
            v = variables.get(name)
            if v is None:
                raise HostError(f"no variable '{name}'")
            if v.type == VT.REAL.value:
                ok = ex.real_initial_value(idx, v.reference, float(x))
            elif v.type == VT.BOOLEAN.value:
                ok = ex.boolean_initial_value(idx, v.reference, bool(x))
            elif v.type == VT.INTEGER.value:
                ok = ex.integer_initial_value(idx, v.reference, int(x))
            else:
                ok = ex.string_initial_value(idx, v.reference, str(x))
            if not ok:
                raise HostError(f"libcosim refused the initial value {name} = {x!r}")


# -- the same run in a fresh process (what tests and `hosts run` use) ------------------------

def run_host_subprocess(host: str, system: str | Path, stop_time: float, step: float, out_dir: str | Path,
                        recording: str | Path | None = None, shim: bool = True,
                        timeout: float = 900.0) -> subprocess.CompletedProcess:
    """``cobot-observer hosts run HOST SYSTEM`` in a new Python process (isolates host crashes)."""
    # not `-m cobot_observer.cli`: that would make a second UserError class that cli.main does not catch
    main = "import sys; from cobot_observer.cli import main; sys.exit(main(sys.argv[1:]))"
    cmd = [sys.executable, "-c", main, "hosts", "run", host, str(system),
           "--stop-time", repr(float(stop_time)), "--step", repr(float(step)), "--out", str(out_dir)]
    if recording is not None:
        cmd += ["--input", str(recording)]
    if not shim:
        cmd.append("--no-shim")
    # a Python host (libcosim runs in this process): the same exit-time writes, the same tunable
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL,
                          env=exit_safe_env())


__all__ = ["HOSTS", "HostError", "HostRun", "env_bin_dir", "libpython_path", "pyinit_shim", "native_env",
           "exit_safe_env", "EXIT_SAFE_TUNABLE",
           "env_changes", "shell_lines", "ecos_executable", "ecos_version", "run_ecos", "read_ecos_csv",
           "run_libcosim", "nanoseconds", "recording_inputs", "run_host_subprocess", "SHIM_SOURCE",
           "probe_fmu"]
