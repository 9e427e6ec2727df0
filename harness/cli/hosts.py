"""``cobot-observer hosts``: run the FMUs and SSPs in FMI importers this project did not write.

    hosts env [--shell sh|powershell|cmd] [--no-shim]   environment a native host needs
    hosts run {ecos,libcosim} SYSTEM --out DIR [...]    one FMU (optionally fed a recording) or an SSP
    hosts compare SCENARIO --out DIR                    our fmpy master vs ecos vs libcosim on the SSP
    hosts exit-check SYSTEM [--runs N] [--no-shim] [--no-tunable]   how often ecos dies at process exit
    hosts exit-check FMU --host fmpy [--input CSV] [--no-tunable]   the same for fmpy simulate
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from ..errors import UserError


def _cmd_env(a) -> int:
    from ..hosts import environment
    changes = environment.env_changes(shim=not a.no_shim)
    shim = environment.pyinit_shim() if not a.no_shim else None
    c = "REM" if a.shell == "cmd" else "#"
    print(f"{c} environment for native FMI hosts (ecos, Simulink, OpenModelica, ...) running "
          "cobot-observer FMUs; see docs/interop.md")
    print(f"{c} python: {sys.executable} ({sys.version.split()[0]})")
    if sys.platform.startswith("linux"):
        print(f"{c} libpython: {environment.libpython_path()}")
        print(f"{c} preload: {'pyinit shim ' + str(shim) + ' (clean exit)' if shim else 'libpython only'}")
        print(f"{c} malloc: {environment.EXIT_SAFE_TUNABLE} (keeps the exit-time writes into freed "
              "memory harmless)")
    for line in environment.shell_lines(changes, a.shell):
        print(line)
    return 0


def _load_input(path: str, fmu: Path):
    from fmpy import read_model_description

    from ..hosts import runs
    from ..recording import read_recording, warn
    md = read_model_description(str(fmu))
    n = sum(1 for v in md.modelVariables if v.causality == "input" and v.name.startswith("q["))
    if n == 0:
        raise UserError(f"{fmu.name} has no q[i] inputs; --input is for the CollisionObserver FMU")
    rec = read_recording(path, n)
    warn(rec.warnings)
    import numpy as np
    dt = np.diff(rec.time)
    if np.ptp(dt) > 1e-6 * dt.mean() + 1e-12:
        raise UserError(f"recording {path}: time steps vary ({dt.min():g}..{dt.max():g} s); the hosts "
                        "use one fixed communication step, resample the recording first")
    return rec, runs.recording_inputs(rec), float(dt.mean())


def _run(a, out_stage: Path):
    from ..hosts import ecos, libcosim
    system = Path(a.system)
    step, stop, inputs = a.step, a.stop_time, None
    if a.input:
        if system.suffix != ".fmu":
            raise UserError("--input needs a single CollisionObserver .fmu, not an SSP")
        rec, inputs, dt = _load_input(a.input, system)
        step = step or dt
        stop = stop or round(len(rec) * step, 12)
        if abs(rec.time[0]) > 1e-12:   # hosts start at t=0: shift the recording's clock
            inputs = (inputs[0] - rec.time[0], inputs[1])
    if step is None or stop is None:
        raise UserError("give --step and --stop-time (or --input RECORDING to take them from it)")
    if a.host == "ecos":
        run = ecos.run_ecos(system, stop, step, out_stage / "ecos", inputs=inputs, shim=not a.no_shim)
    else:
        run = libcosim.run_libcosim(system, stop, step, inputs=inputs)
    return run


def _cmd_run(a) -> int:
    from ..hosts import ecos, environment
    from ..outputs import staged_output, write_json
    from ..recording import write_csv
    with staged_output(a.out) as stage:
        run = _run(a, stage)
        write_csv(stage / "result.csv", run.columns)
        info = {"host": run.host, "system": run.system, "seconds": run.seconds, "rows": len(run.time),
                "last_time": float(run.time[-1]), "returncode": run.returncode,
                "exit_signal": run.exit_signal,
                "command": run.command, "environment": environment.env_changes(shim=not a.no_shim)
                if run.host == "ecos" else {}}
        if run.host == "ecos":
            info["version"] = ecos.ecos_version()
        write_json(stage / "host.json", info)
        _plot_run(stage / "result.png", run)
    print(f"{run.host}: {len(run.time)} rows to t={run.time[-1]:g} s in {run.seconds:.2f} s; "
          f"wrote {a.out}/result.csv, host.json, result.png")
    if run.exit_signal:
        print(f"cobot-observer: warning: {run.host} died with {run.exit_signal} at process exit after "
              "writing complete results (the native-host exit abort, docs/interop.md); use the pyinit shim "
              "(default where a C compiler exists) to avoid it", file=sys.stderr)
    return 0


def _plot_run(path: Path, run) -> None:
    from ..plots import plt
    groups = {}
    for base in ("r", "q", "tau"):
        for pre in ("", "observer.", "plant."):
            if f"{pre}{base}[1]" in run.columns:
                groups[f"{pre}{base}"] = [k for k in run.columns if k.startswith(f"{pre}{base}[")]
                break
    if not groups:
        groups = {"outputs": [k for k in run.columns if k != "time"][:6]}
    fig, axes = plt.subplots(len(groups), 1, figsize=(9, 2.4 * len(groups)), sharex=True, squeeze=False)
    for ax, (label, cols) in zip(axes[:, 0], groups.items()):
        for c in cols:
            ax.plot(run.time, run.columns[c], lw=0.8, label=c)
        ax.set_ylabel(label)
        ax.legend(fontsize=6, ncol=6, loc="upper right")
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"{run.host}: {Path(run.system).name}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _cmd_compare(a) -> int:
    from ..hosts.compare import compare_scenario

    out = compare_scenario(a.scenario, a.out, tuple(a.host or ("ecos", "libcosim")), a.stop_time, a.step,
                           shim=not a.no_shim, overrides=a.set)
    for host, c in out["hosts"].items():
        print(f"[{host}] max|Δq| {c['max_abs_diff_q']:.3g} rad, max|Δtau| {c['max_abs_diff_tau']:.3g} N·m, "
              f"max|Δr| {c['max_abs_diff_r']:.3g} N·m (max|r| {c['max_abs_r']:.3g}), "
              f"collision-flag mismatches {c['collision_flag_mismatches']}, {c['seconds']:.2f} s"
              + (f", died at exit ({c['exit_signal']})" if c["exit_signal"] else ""))
    print(f"wrote {a.out}/comparison.json, comparison.png, fmpy_master.csv and one CSV per host")
    return 0


def _cmd_exit_check(a) -> int:
    import tempfile

    from ..hosts import ecos, environment, runs
    from ..progress import bar
    if a.runs < 1:
        raise UserError("--runs must be >= 1")
    if (a.system is None) == (a.probe is None):
        raise UserError("give a SYSTEM (.fmu/.ssp) or --probe MODULE")
    system = Path(a.system) if a.system else runs.probe_fmu(a.probe)
    if a.host == "fmpy":
        return _exit_check_fmpy(a, system)
    died = []
    with tempfile.TemporaryDirectory(prefix="cobot_exitcheck_") as tmp:
        for k in bar(range(a.runs), total=a.runs, desc="ecos runs", unit="run"):
            run = ecos.run_ecos(system, a.stop_time, a.step, Path(tmp) / str(k), shim=not a.no_shim,
                                 tunable=not a.no_tunable)
            if run.exit_signal or run.returncode != 0:
                died.append(run.exit_signal or str(run.returncode))
    mode = "libpython only (no shim)" if a.no_shim else "pyinit shim" if environment.pyinit_shim() else \
        "libpython only (no C compiler for the shim)"
    malloc = "default malloc" if a.no_tunable else f"GLIBC_TUNABLES={environment.EXIT_SAFE_TUNABLE}"
    print(f"ecos + {system.name}, preload {mode}, {malloc}: {len(died)}/{a.runs} runs died at exit "
          f"after complete results {sorted(set(died)) if died else ''}")
    print(json.dumps({"system": str(system), "runs": a.runs, "died": len(died), "preload": mode,
                      "malloc": malloc}))
    return 0


def _exit_check_fmpy(a, system: Path) -> int:
    """``fmpy simulate`` (a Python host) N times: how often it aborts at exit after a complete result."""
    import tempfile

    from ..hosts.fmpy_cli import simulate_cli
    from ..hosts.environment import EXIT_SAFE_TUNABLE
    from ..progress import bar
    if system.suffix.lower() != ".fmu":
        raise UserError("--host fmpy runs one FMU (.fmu), not an SSP")
    args = ["--stop-time", repr(a.stop_time), "--output-interval", repr(a.step)]
    if a.input:
        args += ["--input-file", str(a.input)]
    died, failed = 0, []
    with tempfile.TemporaryDirectory(prefix="cobot_exitcheck_") as tmp:
        for k in bar(range(a.runs), total=a.runs, desc="fmpy runs", unit="run"):
            run = simulate_cli(system, Path(tmp) / f"{k}.csv", args, exit_safe=not a.no_tunable)
            if run.exit_abort:
                died += 1
            elif run.returncode != 0 or run.columns is None:
                failed.append(run.stderr.strip().splitlines()[-1] if run.stderr.strip() else str(run.returncode))
    if failed:
        raise UserError(f"fmpy simulate failed (not at exit) in {len(failed)} runs: {failed[0]}")
    mode = "default malloc" if a.no_tunable else f"GLIBC_TUNABLES={EXIT_SAFE_TUNABLE}"
    print(f"fmpy simulate {system.name}, {mode}: {died}/{a.runs} runs aborted at exit after complete results")
    print(json.dumps({"system": str(system), "host": "fmpy", "runs": a.runs, "died": died, "malloc": mode}))
    return 0


def register(sub) -> None:
    p = sub.add_parser("hosts", help="run the FMUs/SSP in native FMI hosts (ecos, libcosim); "
                                     "their environment")
    hs = p.add_subparsers(dest="hosts_command", required=True, metavar="ACTION")

    e = hs.add_parser("env", help="print the environment native hosts need (PATH, LD_PRELOAD)")
    e.add_argument("--shell", choices=["sh", "powershell", "cmd"], default="sh",
                   help="syntax of the printed lines (default sh)")
    e.add_argument("--no-shim", action="store_true", help="preload libpython only (no pyinit shim)")
    e.set_defaults(func=_cmd_env)

    r = hs.add_parser("run", help="simulate an FMU or SSP in ecos or libcosim")
    r.add_argument("host", choices=["ecos", "libcosim"], help="the FMI host to run")
    r.add_argument("system", help=".fmu or .ssp (e.g. the system.ssp written by `cobot-observer cosim`)")
    r.add_argument("--out", required=True, help="output folder (result.csv, host.json, result.png)")
    r.add_argument("--stop-time", type=float, help="simulation end [s] (default: the system's)")
    r.add_argument("--step", type=float, help="communication step [s] (libcosim: whole nanoseconds)")
    r.add_argument("--input", help="recording CSV fed to a CollisionObserver FMU's q, qd, tau inputs")
    r.add_argument("--no-shim", action="store_true", help="ecos: preload libpython only")
    r.set_defaults(func=_cmd_run)

    c = hs.add_parser("compare", help="a scenario in our fmpy master, ecos and libcosim: differences")
    c.add_argument("scenario", help="scenario JSON (models/scenarios/)")
    c.add_argument("--out", required=True, help="output folder")
    c.add_argument("--host", action="append", choices=["ecos", "libcosim"], help="default both")
    c.add_argument("--stop-time", type=float, help="override the scenario's stop time [s]")
    c.add_argument("--step", type=float, help="override the communication step [s]")
    c.add_argument("--no-shim", action="store_true", help="ecos: preload libpython only (no pyinit shim)")
    c.add_argument("--set", action="append", metavar="KEY=JSON", help="scenario override, as for cosim")
    c.set_defaults(func=_cmd_compare)

    x = hs.add_parser("exit-check", help="run ecos (or fmpy simulate) N times on an FMU/SSP and count "
                                         "deaths at process exit")
    x.add_argument("system", nargs="?", help=".fmu or .ssp")
    x.add_argument("--probe", metavar="MODULE",
                   help="instead: a minimal FMU that only imports MODULE (e.g. scipy.interpolate)")
    x.add_argument("--runs", type=int, default=20, help="how many runs (default 20)")
    x.add_argument("--stop-time", type=float, default=0.02, help="simulation end of each run [s] (default 0.02)")
    x.add_argument("--step", type=float, default=0.001, help="communication step [s] (default 0.001)")
    x.add_argument("--no-shim", action="store_true", help="ecos: preload libpython only (no pyinit shim)")
    x.add_argument("--host", choices=["ecos", "fmpy"], default="ecos",
                   help="fmpy: `python -m fmpy simulate` (a Python host) instead of ecos")
    x.add_argument("--input", help="fmpy: input CSV for the FMU (e.g. a recording for the observer)")
    x.add_argument("--no-tunable", action="store_true",
                   help="without the glibc malloc tunable that keeps the exit-time writes harmless")
    x.set_defaults(func=_cmd_exit_check)
