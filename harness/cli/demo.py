"""``cobot-observer demo --out DIR``: the main job on the bundled default, end to end.

1. build the CollisionObserver and ArmPlant FMUs of the bundled cobot6r model into build/;
2. co-simulate the paper's simulation 1 (DART plant + observer FMU, fmpy master);
3. write the plant's measured signals as a recording CSV and run the observer FMU on it
   with ``fmpy simulate`` (a host this project did not write), and with the offline API;
4. check that the three residuals agree and plot them.
"""
from __future__ import annotations

import csv
import sys
from pathlib import Path


def _cmd(a) -> int:
    import numpy as np
    from cobot_observer_core import load_model, run_offline

    from ..build import REPO, build, model_files
    from ..detection.observe import observe
    from ..outputs import staged_output, write_json
    from ..plots import plot_agreement
    from ..progress import progress_print
    from ..recording import recording_columns, write_csv
    from ..cosim.scenarios import load_scenario, observer_params, run_scenario
    from cobot_observer_core.params import save_params

    built = build(model="cobot6r", out_dir=a.build, progress=progress_print("built"))
    scenario = REPO / "models" / "scenarios" / "paper_sim1.json"
    out = Path(a.out)
    with staged_output(out) as stage:
        s = run_scenario(scenario, stage / "cosim", progress=True)
        # the plant's measured signals as a recording
        rows = list(csv.reader(open(stage / "cosim" / "result.csv")))
        head, data = rows[0], np.array(rows[1:], dtype=float)
        col = {h: i for i, h in enumerate(head)}
        n = 6
        pick = lambda b: data[:, [col[f"{b}[{i}]"] for i in range(1, n + 1)]]  # noqa: E731
        t, q, qd, tau = data[:, 0], pick("q"), pick("qd"), pick("tau")
        rec = stage / "recording.csv"
        write_csv(rec, recording_columns(t, q, qd, tau))
        # fmpy simulate, in a fresh process, on the observer FMU
        obs_fmu = next(p for p in built if p.name.startswith("CollisionObserver"))
        fm_out = stage / "fmpy_simulate.csv"
        dt = float(t[1] - t[0])
        starts = []       # the scenario's observer parameters as fmpy start values
        for k, v in load_scenario(scenario)["observers"][0]["parameters"].items():
            names = [k] if k in ("filter_tau", "friction_compensation") else [f"{k}[{i}]" for i in range(1, n + 1)]
            starts += [x for nm in names for x in (nm, str(v).lower())]
        from ..hosts.fmpy_cli import simulate_cli
        fm_args = ["--input-file", str(rec), "--output-interval", repr(dt),
                   "--stop-time", repr(float(t[-1] + dt)), "--start-values", *starts]
        run = simulate_cli(obs_fmu, fm_out, fm_args)
        # the same command on the files as they end up in --out (for a user to rerun it)
        fm_command = fmpy_command(obs_fmu, [str(out / Path(x).relative_to(stage)) if x.startswith(str(stage))
                                            else x for x in fm_args], out / "fmpy_simulate.csv")
        if not run.ok:
            raise RuntimeError(f"fmpy simulate failed (exit {run.returncode}): {run.stderr.strip()[-500:]}")
        if run.exit_abort:
            print("note: fmpy simulate aborted at process exit after writing its result "
                  "(known host exit defect, docs/interop.md)", file=sys.stderr)
        r_fmpy = np.column_stack([run.columns[f"r[{i}]"] for i in range(1, n + 1)])[1:]  # row k+1: sample k
        urdf, _ = model_files("cobot6r")
        params = stage / "observer_params.json"     # the scenario's observer as a parameter file
        save_params(observer_params(load_scenario(scenario)), params)
        model = load_model(urdf, params)
        res = run_offline(model, t, q, qd, tau)
        r_cosim = pick("r")
        summary = observe(urdf, params, rec, stage / "observe")
        agree = {"offline_vs_fmpy_simulate_max_abs": float(np.abs(res.r - r_fmpy).max()),
                 "offline_vs_cosim_max_abs": float(np.abs(res.r - r_cosim).max())}
        plot_agreement(stage / "residual_three_ways.png", t,
                       {"co-simulation (observer FMU)": r_cosim, "fmpy simulate (observer FMU)": r_fmpy,
                        "offline API": res.r}, ("tau_ext (truth)", pick("tau_ext")),
                       model.joint_names, "demo: paper simulation 1, the residual three ways")
        write_json(stage / "demo.json", {"fmus": [str(p) for p in built], "cosim": {
            k: s[k] for k in ("detected", "detection_delay", "false_alarms")}, "agreement": agree, "fmpy_simulate_command": fm_command,
            "observe_events": summary["events"]})
    print(f"fmpy simulate, as run (rerun it to reproduce {out}/fmpy_simulate.csv):\n  {fm_command}")
    print(f"co-simulation: detected={s['detected']} delay={s['detection_delay']:.3f} s "
          f"false_alarms={s['false_alarms']}")
    print(f"observer FMU under fmpy simulate vs offline API: max |dr| = "
          f"{agree['offline_vs_fmpy_simulate_max_abs']:.2e} N·m; vs co-simulation "
          f"{agree['offline_vs_cosim_max_abs']:.2e} N·m")
    print(f"plots: {out}/residual_three_ways.png, {out}/cosim/residual_observer.png, {out}/observe/residual.png")
    return 0


def fmpy_command(fmu, args: list[str], output: Path) -> str:
    """The shell line of an ``fmpy simulate`` run (with the exit-time malloc tunable it ran with,
    docs/interop.md): fmpy is the venv's console script next to this Python, by name when the shell's
    PATH finds it (an activated venv), else by its path."""
    import shlex

    from ..hosts.environment import EXIT_SAFE_TUNABLE
    from ..invocation import venv_tool
    return " ".join([f"GLIBC_TUNABLES={EXIT_SAFE_TUNABLE}", venv_tool("fmpy"), "simulate",
                     shlex.quote(str(fmu)),
                     *map(shlex.quote, args), "--output-file", shlex.quote(str(output))])


def register(sub) -> None:
    p = sub.add_parser("demo", help="build the FMUs and run the observer on the bundled default (main job)")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--build", default="build", help="where the FMUs go (default build/)")
    p.set_defaults(func=_cmd)
