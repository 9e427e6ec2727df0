"""Executing a campaign's runs on Dask (LocalCluster or a scheduler): one co-simulation per run,
stored as ``runs/<key>.npz`` so that a campaign resumes where it stopped."""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from cobot_observer_core import ModelError

from ..cosim.metrics import CONTACT_EPS
from .campaign_spec import OBSERVERS


def run_one(run: dict, plant_fmu: str, observer_fmu: str) -> dict:
    """One co-simulation (executes on a worker): residuals of both observers + ground truth."""
    from cobot_observer_core.filters import lowpass_offline

    from ..cosim import ObserverSpec, run_cosim
    t0 = time.perf_counter()
    specs = [ObserverSpec(name, Path(observer_fmu), run["observers"][name]) for name in OBSERVERS]
    res = run_cosim(Path(plant_fmu), run["plant"], specs, run["step"], run["stop_time"])
    contact = res.plant["contact_force"] > CONTACT_EPS
    out = {"key": run["key"], "contact": contact,
           "q_filtered": lowpass_offline(res.time, res.plant["q"], run["filter_tau"]),
           "qd_filtered": lowpass_offline(res.time, res.plant["qd"], run["filter_tau"]).astype(np.float32),
           "max_contact_force": float(np.max(res.plant["contact_force"])),
           "max_abs_tau_ext": float(np.max(np.abs(res.plant["tau_ext"]))),
           "faults": int(sum(np.count_nonzero(o["fault"]) for o in res.observers.values())),
           "wall_s": time.perf_counter() - t0}
    for name in OBSERVERS:
        out[f"r_{name}"] = res.observers[name]["r"].astype(np.float32)
    if any(run["observers"][name].get("command_inputs") for name in OBSERVERS):
        # the observers read the command: the statistics need it to know where they widen
        out.update(q=res.plant["q"], q_d=res.plant["q_d"], qd_d=res.plant["qd_d"])
    return out


def save_run(path: Path, result: dict, run: dict) -> None:
    """Atomically (temporary file + rename): a run file exists only when complete."""
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    meta = {k: v for k, v in run.items() if k not in ("plant", "observers")}
    meta.update({k: result[k] for k in ("max_contact_force", "max_abs_tau_ext", "faults", "wall_s")})
    np.savez_compressed(tmp, contact=result["contact"], qd_filtered=result["qd_filtered"],
                        q_filtered=result["q_filtered"],
                        **{k: result[k] for k in ("q", "q_d", "qd_d") if k in result},
                        **{f"r_{n}": result[f"r_{n}"] for n in OBSERVERS}, meta=json.dumps(meta))
    os.replace(tmp, path)


def load_run(path: Path, model=None, step: float | None = None) -> dict:
    """A run file; with ``model``: plus ``rest_weight`` (N, n), where the observer widens at rest
    (flags.py: the standstill weight where the joint rests by its rules; by the command when the run
    recorded one, i.e. its observers had command inputs)."""
    with np.load(path) as z:
        d = {k: z[k] for k in z.files if k != "meta"}
        d["meta"] = json.loads(str(z["meta"]))
    if model is not None:
        command = (d["q_d"], d["qd_d"]) if "q_d" in d else None
        d["rest_weight"] = rest_weight(model, np.arange(len(d["contact"])) * step, d["q_filtered"],
                                       d["qd_filtered"].astype(float), d.get("q"), command)
    return d


def rest_weight(model, t, qf, qdf, q=None, command=None) -> np.ndarray:
    """The observer's standstill weight over a run (flags.py), with or without its command."""
    from cobot_observer_core import MomentumObserver
    from cobot_observer_core.flags import rest_ok_offline, standstill_weight
    fs = MomentumObserver(model).flag_settings()
    w = standstill_weight(qdf, fs.standstill_velocity)
    return np.where(rest_ok_offline(fs, t, qf, qdf, q, command), w, 0.0)


# -- execution -------------------------------------------------------------------------------------
@dataclass
class Execution:
    total: int
    skipped: int
    done: int
    failed: list[dict]
    wall_s: float
    where: str


def make_client(scheduler: str | None, workers: int):
    """A client to an existing scheduler, or a LocalCluster of ``workers`` processes."""
    import logging

    from dask.distributed import Client, LocalCluster
    if scheduler:
        try:
            return Client(scheduler, timeout="5s"), None
        except (OSError, TimeoutError) as exc:
            raise ModelError(f"cannot connect to the Dask scheduler {scheduler} ({exc})") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def execute(runs: list[dict], runs_dir: Path, plant_fmu: Path, observer_fmu: Path,
            scheduler: str | None = None, workers: int = 2, progress: bool = True) -> Execution:
    """Run what is not on disk yet; store each result as it arrives."""
    from dask.distributed import as_completed

    from ..progress import bar
    runs_dir.mkdir(parents=True, exist_ok=True)
    todo = [r for r in runs if not (runs_dir / f"{r['key']}.npz").is_file()]
    t0 = time.perf_counter()
    failed: list[dict] = []
    where = scheduler or f"LocalCluster({workers} processes)"
    if not todo:
        return Execution(len(runs), len(runs), 0, failed, 0.0, where)
    client, cluster = make_client(scheduler, workers)
    try:
        by_key = {r["key"]: r for r in todo}
        futures = [client.submit(run_one, r, str(plant_fmu), str(observer_fmu), key=f"cosim-{r['key']}",
                                 pure=False) for r in todo]
        b = bar(total=len(todo), desc=f"campaign ({len(runs) - len(todo)} done before)", unit="run") \
            if progress else None
        for fut in as_completed(futures):
            key = fut.key.split("-", 1)[1]
            try:
                save_run(runs_dir / f"{key}.npz", fut.result(), by_key[key])
            except Exception as exc:  # noqa: BLE001 - one failed simulation must not lose the others
                first = (str(exc).splitlines() or [""])[0][:300]
                failed.append({"key": key, "error": f"{type(exc).__name__}: {first}"})
            if b is not None:
                b.update(1)
            fut.release()
        if b is not None:
            b.close()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return Execution(len(runs), len(runs) - len(todo), len(todo) - len(failed), failed,
                     time.perf_counter() - t0, where)
