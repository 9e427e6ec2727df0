"""ecos (the C++ command-line host of the ``ecospy`` wheel): run an FMU or SSP, read its CSV."""
from __future__ import annotations

import contextlib
import csv
import os
import shutil
import subprocess
import time
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .environment import native_env
from .runs import CACHE, HostError, HostRun, _check_system, _check_times, _signal_name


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
