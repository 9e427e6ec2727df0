"""Co-simulation campaigns on a Dask cluster: thresholds, minimum detectable force, delays, ROC.

A campaign spec (``models/scenarios/campaign_*.json``) expands into runs:
random point-to-point trajectories x noise seeds, each once collision-free and
once per contact (link, point) x force direction x force magnitude. Every run is
one ArmPlant co-simulation with two CollisionObserver FMUs on the same plant:
with and without friction compensation. The FMUs are built once (build cache);
workers only receive their paths.

Runs execute on a dask.distributed LocalCluster (processes) or an existing
scheduler. Each finished run is stored as ``runs/<key>.npz``, key = hash of
everything that defines the simulation (plant and observer parameters, step,
stop time, FMU build hashes), so an interrupted or extended campaign only
computes what is missing.

Derived (``derive``), per observer:
- thresholds: ``calibrate.calibrate_residuals`` over the collision-free runs of
  the calibration trajectories (the smallest per-joint thresholds free of false
  alarms there, times the margin, with the standstill widening), as a parameter file;
- every run's peak normalised residual rho = max_t max_j |r_j| / threshold_j(t) in
  its detection window (contact + settle) and in its quiet part: detected at
  threshold scale s iff rho_det > s, false alarm iff rho_quiet > s. The ROC over s
  is exact; the false-alarm rate counts runs of the held-out trajectories only;
- the minimum detectable force per link, the detection-delay distribution, and an
  ROC over one uniform threshold in N m (no widening) for a physical axis.
"""
from __future__ import annotations

from pathlib import Path

from cobot_observer_core import ModelError
from cobot_observer_core.params import Params, load_params, save_params

from ..build import build_fmu
from .campaign_report import plot_delays, plot_force, plot_roc, report_markdown, table_rows, write_table
from .campaign_runs import Execution, execute
from .campaign_spec import BUILD_CACHE, expand, load_campaign, truth_params
from .campaign_stats import derive


def run_campaign(spec_path, out_dir, scheduler: str | None = None, workers: int = 2, progress: bool = True,
                 command: str = "") -> tuple[dict, Execution]:
    from ..outputs import staged_output, write_json
    sp = load_campaign(spec_path)
    out_dir = Path(out_dir)
    if workers < 1:
        raise ModelError(f"--workers must be >= 1, got {workers}")
    plant_params = truth_params(sp, out_dir)
    name = sp["_name"]
    plant_fmu = build_fmu("plant", sp["_urdf"], plant_params, BUILD_CACHE,
                          name if plant_params == sp["_params"] else f"{name}_truth", reuse=True)
    obs_fmu = build_fmu("observer", sp["_urdf"], sp["_params"], BUILD_CACHE, name, reuse=True)
    runs = expand(sp, (plant_fmu.parent.name, obs_fmu.parent.name))
    ex = execute(runs, out_dir / "runs", plant_fmu, obs_fmu, scheduler, workers, progress)
    params_in = load_params(sp["_params"]) if sp["_params"] is not None else Params()
    res = derive(sp, runs, out_dir / "runs", params_in)
    summary = {"spec": str(sp["_path"]), "command": command, "runs_total": res["runs_total"],
               "runs_present": res["runs_present"],
               "execution": {"computed": ex.done, "skipped": ex.skipped, "failed": ex.failed,
                             "wall_s": ex.wall_s, "where": ex.where},
               "fmus": {"plant": str(plant_fmu), "observer": str(obs_fmu), "plant_params": str(plant_params)},
               "observer_type": res["observer_type"],
               "settle_s": sp["_settle"], "calibration": res["calibration"], "summary": res["summary"],
               "min_force": res["min_force"], "roc": res["roc"], "roc_uniform": res["roc_uniform"]}
    with staged_output(out_dir) as stage:
        tables = write_table(stage, table_rows(res))
        save_params(res["params"]["compensated"], stage / "calibrated_params.json")
        save_params(res["params"]["uncompensated"], stage / "calibrated_params_uncompensated.json")
        summary["tables"] = tables
        write_json(stage / "summary.json", summary)
        plot_roc(stage / "roc.png", res["roc"], "threshold scale s (x calibrated per-joint thresholds)",
                 "ROC over the threshold scale; dot: calibrated thresholds (s = 1)", 1.0)
        plot_roc(stage / "roc_uniform.png", res["roc_uniform"], "one threshold for all joints [N·m]",
                 "ROC over a uniform threshold (no standstill widening)", None)
        if any(m["kind"] == "collision" for m in res["meta"]):
            plot_force(stage / "min_force.png", res["min_force"])
            plot_delays(stage / "delays.png", res["summary"])
        (stage / "report.md").write_text(report_markdown(command, sp, res, ex))
    return summary, ex
