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

import copy
import csv
import hashlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from cobot_observer_core import ModelError, load_model
from cobot_observer_core import effects as fx
from cobot_observer_core.params import Params, load_params, save_params

from ..build import REPO, build_fmu, model_files
from .calibrate import Calibration, calibrate_residuals, calibrated_params
from ..cosim.metrics import CONTACT_EPS, regions

FORMAT = "cobot-observer-campaign"
BUILD_CACHE = REPO / "build" / "cache"
OBSERVERS = ("compensated", "uncompensated")
SCALES = np.geomspace(0.05, 20.0, 321)


# -- spec ------------------------------------------------------------------------------------------------
def _deg(v):
    if isinstance(v, dict) and set(v) == {"deg"}:
        d = v["deg"]
        return [math.radians(x) for x in d] if isinstance(d, list) else math.radians(d)
    return v


def _range(v, where: str) -> tuple[float, float]:
    """A number or [lo, hi]."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v), float(v)
    if isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v) and v[0] <= v[1]:
        return float(v[0]), float(v[1])
    raise ModelError(f"{where}: must be a number or [low, high], got {v!r}")


def load_campaign(path: str | Path) -> dict:
    """Read and validate a campaign spec; raise ModelError naming the problem."""
    from cobot_observer_core.params import read_json_file
    path = Path(path)
    sp = read_json_file(path, "campaign spec")
    w = f"campaign spec {path}"
    if not isinstance(sp, dict) or sp.get("format") != FORMAT or sp.get("version") != 1:
        raise ModelError(f"{w}: needs \"format\": \"{FORMAT}\" and \"version\": 1")
    known = {"format", "version", "description", "model", "urdf", "params", "plant_params", "truth", "step",
             "stop_time", "plant", "trajectories", "contacts", "directions", "forces", "force_start",
             "force_duration", "noise_seeds", "observer", "calibration", "settle"}
    unknown = sorted(set(sp) - known)
    if unknown:
        raise ModelError(f"{w}: unknown key(s) {unknown}")
    for key in ("step", "stop_time"):
        if not isinstance(sp.get(key), (int, float)) or not sp[key] > 0:
            raise ModelError(f"{w}: '{key}' must be a number > 0")
    base = path.parent
    sp = copy.deepcopy(sp)
    if "model" in sp:
        urdf, params = model_files(sp["model"])
        sp["_name"] = sp["model"]
    elif "urdf" in sp:
        urdf = (base / sp["urdf"]).resolve()
        params = (base / sp["params"]).resolve() if sp.get("params") else None
        sp["_name"] = urdf.stem
    else:
        raise ModelError(f"{w}: needs 'model' (bundled) or 'urdf'")
    sp["_urdf"], sp["_params"], sp["_path"] = Path(urdf), params, path
    sp["_plant_params"] = (base / sp["plant_params"]).resolve() if sp.get("plant_params") else None
    model = load_model(urdf, params)
    tr = sp.get("trajectories")
    if not isinstance(tr, dict) or tr.get("kind", "p2p") != "p2p":
        raise ModelError(f"{w}: 'trajectories' must be an object with \"kind\": \"p2p\"")
    if not isinstance(tr.get("count"), int) or tr["count"] < 1:
        raise ModelError(f"{w}: trajectories.count must be an integer >= 1")
    tr["_span"] = _deg(tr.get("span", {"deg": 45}))
    tr["_home"] = _deg(tr.get("home", [0.0] * model.n))
    if not isinstance(tr["_home"], list) or len(tr["_home"]) != model.n:
        raise ModelError(f"{w}: trajectories.home must list {model.n} joint angles")
    tr["_duration"] = _range(tr.get("duration", [2.0, 3.0]), f"{w}: trajectories.duration")
    tr["_t_start"] = float(tr.get("t_start", 0.3))
    contacts = sp.get("contacts", [])
    frames = model.dynamics.model
    for i, c in enumerate(contacts):
        if not isinstance(c, dict) or not isinstance(c.get("link"), str) or not frames.existFrame(c["link"]):
            raise ModelError(f"{w}: contacts[{i}] needs a 'link' of the URDF, got {c!r}")
        if not (isinstance(c.get("point", [0, 0, 0]), list) and len(c.get("point", [0, 0, 0])) == 3):
            raise ModelError(f"{w}: contacts[{i}].point must be [x, y, z] in the link frame")
    dirs = []
    raw = sp.get("directions", [])
    if isinstance(raw, dict):              # {"random": k}: k directions uniform on the sphere per case
        k = raw.get("random")
        if set(raw) != {"random"} or not isinstance(k, int) or k < 1:
            raise ModelError(f"{w}: 'directions' must be a list of [x, y, z] "
                             "or {\"random\": k} with k >= 1")
        dirs = [None] * k
    else:
        for i, d in enumerate(raw):
            v = np.asarray(d, dtype=float) if isinstance(d, list) and len(d) == 3 else None
            if v is None or not np.isfinite(v).all() or np.linalg.norm(v) == 0:
                raise ModelError(f"{w}: directions[{i}] must be a non-zero [x, y, z] (world frame)")
            dirs.append((v / np.linalg.norm(v)).tolist())
    sp["_directions"] = dirs
    forces = sp.get("forces", [])
    if not all(isinstance(f, (int, float)) and f > 0 for f in forces):
        raise ModelError(f"{w}: 'forces' must be magnitudes > 0 [N]")
    if contacts and not (dirs and forces):
        raise ModelError(f"{w}: contacts need 'directions' and 'forces'")
    sp["_force_start"] = _range(sp.get("force_start", 1.0), f"{w}: force_start")
    sp["_force_duration"] = float(sp.get("force_duration", 0.3))
    seeds = sp.get("noise_seeds", [0])
    if not seeds or not all(isinstance(s, int) for s in seeds):
        raise ModelError(f"{w}: 'noise_seeds' must be a non-empty list of integers")
    cal = {"margin": 1.2, "rest_weight": 0.5, "holdout": 0.5}
    cal.update(sp.get("calibration", {}))
    if not 0.0 <= cal["holdout"] < 1.0:
        raise ModelError(f"{w}: calibration.holdout must be in [0, 1)")
    sp["_calibration"] = cal
    obs = dict(sp.get("observer", {}))
    obs.pop("friction_compensation", None)
    sp["_observer"] = obs
    sp["_model"] = model
    ftau = float(obs.get("filter_tau", model.settings.filter_tau))
    K_r = np.broadcast_to(np.asarray(obs.get("K_r", model.settings.K_r), dtype=float), (model.n,))
    sp["_filter_tau"] = ftau
    transient = float(np.max(1.0 / K_r + ftau))
    sp["_settle"] = float(sp["settle"]) if sp.get("settle") is not None else 5.0 * transient
    end = sp["_force_start"][1] + sp["_force_duration"] + sp["_settle"]
    if contacts and end > sp["stop_time"]:
        raise ModelError(f"{w}: the latest contact ends + settles at t = {end:g} s, after stop_time "
                         f"{sp['stop_time']:g} s")
    return sp


def truth_params(sp: dict, out_dir: Path) -> Path | None:
    """The plant's parameter file: the spec's, or the model's with friction scaled (``truth``)."""
    if sp["_plant_params"] is not None:
        return sp["_plant_params"]
    truth = sp.get("truth")
    if not truth:
        return sp["_params"]
    scale = float(truth.get("friction_scale", 1.0))
    p: Params = load_params(sp["_params"]) if sp["_params"] is not None else Params()
    for e in p.effects:
        spec = fx.EFFECTS[e.effect]
        if spec.kind != "friction":
            continue
        for k, v in list(e.parameters.items()):
            base = k[:-4] if k.endswith(fx.SUFFIXES) else k
            if base not in spec.nonlinear:
                e.parameters[k] = v * scale
    p.extra["truth"] = {"from": str(sp["_params"]), "friction_scale": scale}
    path = Path(out_dir) / "inputs" / "truth_params.json"
    save_params(p, path)
    return path


# -- runs ------------------------------------------------------------------------------------------
def _rng(*parts: int) -> np.random.Generator:
    return np.random.default_rng([abs(int(x)) for x in parts])


def trajectories(sp: dict) -> list[dict]:
    """Random P2P motions inside the joint limits (reproducible from the spec's seed)."""
    model, tr = sp["_model"], sp["trajectories"]
    lo, hi = model.position_limits.T
    lo = np.where(np.isfinite(lo), lo + 0.1 * (hi - lo), -np.pi)
    hi = np.where(np.isfinite(hi), hi - 0.1 * (hi - lo), np.pi)
    home = np.asarray(tr["_home"], dtype=float)
    span = np.broadcast_to(np.asarray(tr["_span"], dtype=float), (model.n,))
    out = []
    for i in range(tr["count"]):
        g = _rng(tr.get("seed", 0), i)
        q0 = np.clip(home + g.uniform(-span, span), lo, hi)
        q1 = np.clip(q0 + g.uniform(-span, span), lo, hi)
        dur = float(g.uniform(*tr["_duration"]))
        out.append({"q_start": q0.tolist(), "q_end": q1.tolist(), "t_start": tr["_t_start"], "duration": dur})
    return out


def run_key(run: dict) -> str:
    ident = {k: run[k] for k in ("plant", "observers", "step", "stop_time", "fmus", "filter_tau")}
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]


def expand(sp: dict, fmus: tuple[str, str]) -> list[dict]:
    """All runs of the campaign (collision-free ones first per trajectory and seed)."""
    trajs = trajectories(sp)
    n_cal = max(1, round(len(trajs) * (1.0 - sp["_calibration"]["holdout"])))
    obs = {"compensated": {**sp["_observer"], "friction_compensation": True},
           "uncompensated": {**sp["_observer"], "friction_compensation": False}}
    runs = []
    tr_seed = sp["trajectories"].get("seed", 0)
    for ti, tr in enumerate(trajs):
        for ns in sp.get("noise_seeds", [0]):
            base = {**sp.get("plant", {}), "trajectory": 1, **tr, "seed": ns}
            combos = [(None, None, None)] + [(ci, di, f) for ci in range(len(sp.get("contacts", [])))
                                             for di in range(len(sp["_directions"])) for f in sp["forces"]]
            for ci, di, f in combos:
                plant = dict(base)
                meta = {"kind": "free", "link": "", "point": [0.0, 0.0, 0.0], "direction": [0.0, 0.0, 0.0],
                        "force": 0.0, "force_start": 0.0, "force_duration": 0.0}
                if ci is not None:
                    c = sp["contacts"][ci]
                    g = _rng(tr_seed, ti, ns, ci, di, int(f * 1000))
                    fs = float(g.uniform(*sp["_force_start"]))
                    direction = sp["_directions"][di]
                    if direction is None:                      # random: uniform on the unit sphere
                        v = g.standard_normal(3)
                        direction = (v / np.linalg.norm(v)).tolist()
                    meta = {"kind": "collision", "link": c["link"],
                            "point": [float(x) for x in c.get("point", [0, 0, 0])],
                            "direction": direction, "force": float(f), "force_start": fs,
                            "force_duration": sp["_force_duration"]}
                    plant.update({"force_link": meta["link"], "force_point": meta["point"],
                                  "force_direction": meta["direction"], "force_magnitude": meta["force"],
                                  "force_start": fs, "force_duration": meta["force_duration"]})
                run = {**meta, "trajectory": ti, "noise_seed": ns,
                       "split": "calibration" if ti < n_cal else "held-out",
                       "plant": plant, "observers": obs, "step": float(sp["step"]),
                       "stop_time": float(sp["stop_time"]), "fmus": list(fmus),
                       "filter_tau": sp["_filter_tau"]}
                run["key"] = run_key(run)
                runs.append(run)
    return runs


def run_one(run: dict, plant_fmu: str, observer_fmu: str) -> dict:
    """One co-simulation (executes on a worker): residuals of both observers + ground truth."""
    from cobot_observer_core.filters import lowpass_offline

    from ..cosim.master import ObserverSpec, run_cosim
    t0 = time.perf_counter()
    specs = [ObserverSpec(name, Path(observer_fmu), run["observers"][name]) for name in OBSERVERS]
    res = run_cosim(Path(plant_fmu), run["plant"], specs, run["step"], run["stop_time"])
    contact = res.plant["contact_force"] > CONTACT_EPS
    out = {"key": run["key"], "contact": contact,
           "qd_filtered": lowpass_offline(res.time, res.plant["qd"], run["filter_tau"]).astype(np.float32),
           "max_contact_force": float(np.max(res.plant["contact_force"])),
           "max_abs_tau_ext": float(np.max(np.abs(res.plant["tau_ext"]))),
           "faults": int(sum(np.count_nonzero(o["fault"]) for o in res.observers.values())),
           "wall_s": time.perf_counter() - t0}
    for name in OBSERVERS:
        out[f"r_{name}"] = res.observers[name]["r"].astype(np.float32)
    return out


def save_run(path: Path, result: dict, run: dict) -> None:
    """Atomically (temporary file + rename): a run file exists only when complete."""
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    meta = {k: v for k, v in run.items() if k not in ("plant", "observers")}
    meta.update({k: result[k] for k in ("max_contact_force", "max_abs_tau_ext", "faults", "wall_s")})
    np.savez_compressed(tmp, contact=result["contact"], qd_filtered=result["qd_filtered"],
                        **{f"r_{n}": result[f"r_{n}"] for n in OBSERVERS}, meta=json.dumps(meta))
    os.replace(tmp, path)


def load_run(path: Path) -> dict:
    with np.load(path) as z:
        d = {k: z[k] for k in z.files if k != "meta"}
        d["meta"] = json.loads(str(z["meta"]))
    return d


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


# -- derivation ------------------------------------------------------------------------------------
def _first(mask: np.ndarray) -> int | None:
    return int(np.argmax(mask)) if mask.any() else None


def run_statistics(d: dict, cal: dict[str, Calibration], step: float, settle: float) -> dict:
    """Per observer: peak normalised residual in the detection window / quiet part, delay at s = 1.

    At the calibrated thresholds a contact counts as ``detected`` only if the alarm was off at the
    sample before the onset (``rho_pre`` <= 1): an alarm the motion raised earlier is a false alarm,
    not a detection (``alarm_in_window`` is the plain criterion the ROC uses).
    """
    contact = d["contact"].astype(bool)
    t = np.arange(len(contact)) * step
    _, det, quiet = regions(t, contact, settle)
    k0 = _first(contact)
    onset = t[k0] if k0 is not None else None
    qdf = d["qd_filtered"].astype(float)
    out = {}
    for name in OBSERVERS:
        r = np.abs(d[f"r_{name}"].astype(float))
        rho = (r / cal[name].effective(qdf)).max(axis=1)
        rmax = r.max(axis=1)
        pre = float(rho[k0 - 1]) if k0 else 0.0
        pre_u = float(rmax[k0 - 1]) if k0 else 0.0
        hit = _first(det & (rho > 1.0))
        o = {"rho_det": float(rho[det].max()) if det.any() else 0.0,
             "rho_quiet": float(rho[quiet].max()) if quiet.any() else 0.0, "rho_pre": pre,
             "peak_det": float(rmax[det].max()) if det.any() else 0.0,
             "peak_quiet": float(rmax[quiet].max()) if quiet.any() else 0.0, "peak_pre": pre_u}
        o["alarm_in_window"] = o["rho_det"] > 1.0
        o["detected"] = bool(o["alarm_in_window"] and pre <= 1.0)
        o["delay"] = float(t[hit] - onset) if o["detected"] and hit is not None else None
        o["false_alarm"] = o["rho_quiet"] > 1.0
        out[name] = o
    return out


def roc(stats: list[dict], meta: list[dict], key_det: str, key_quiet: str, grid: np.ndarray,
        name: str) -> dict:
    """Detection rate over collision runs (an alarm in the detection window) and false-alarm rate over
    held-out runs (an alarm in the quiet part), per grid value. An alarm already on before a contact
    counts on both axes: as a detection and, through the quiet part, as a false alarm."""
    hits = np.array([s[name][key_det] for s, m in zip(stats, meta) if m["kind"] == "collision"])
    held = [s[name][key_quiet] for s, m in zip(stats, meta) if m["split"] == "held-out"]
    in_sample = not held
    quiet = np.array(held if held else [s[name][key_quiet] for s in stats])
    dr = np.array([(hits > g).mean() if hits.size else np.nan for g in grid])
    far = np.array([(quiet > g).mean() if quiet.size else np.nan for g in grid])
    o = np.lexsort((dr, far))           # along the curve: false-alarm rate, then detection rate, ascending
    auc = (float(np.trapezoid(np.r_[0.0, dr[o], 1.0], np.r_[0.0, far[o], 1.0]))
           if hits.size and quiet.size else None)
    return {"grid": grid.tolist(), "detection_rate": dr.tolist(), "false_alarm_rate": far.tolist(),
            "auc": auc, "collision_runs": int(hits.size), "quiet_runs": int(quiet.size),
            "false_alarms_in_sample": in_sample}


def min_detectable_force(stats: list[dict], meta: list[dict], name: str) -> dict:
    """Per link: detection rate per force at the calibrated thresholds; the smallest force from which
    every run (all points, directions, trajectories, seeds) is detected."""
    out = {}
    links = sorted({m["link"] for m in meta if m["kind"] == "collision"})
    for link in links:
        rows = [(m["force"], s[name]["detected"]) for s, m in zip(stats, meta) if m["link"] == link]
        forces = sorted({f for f, _ in rows})
        rate = {f: float(np.mean([d for ff, d in rows if ff == f])) for f in forces}
        ok = [f for i, f in enumerate(forces) if all(rate[g] == 1.0 for g in forces[i:])]
        out[link] = {"detection_rate": {f"{f:g}": rate[f] for f in forces},
                     "min_force": ok[0] if ok else None, "runs": len(rows)}
    return out


def derive(sp: dict, runs: list[dict], runs_dir: Path, params_in: Params) -> dict:
    """Thresholds, per-run table, ROC, minimum force, delays (plus the parameter files to write)."""
    model = sp["_model"]
    c = sp["_calibration"]
    present = [r for r in runs if (runs_dir / f"{r['key']}.npz").is_file()]
    free_cal = [r for r in present if r["kind"] == "free" and r["split"] == "calibration"]
    if not free_cal:
        raise ModelError("no finished collision-free run of the calibration trajectories: cannot calibrate")
    v_s = model.settings.standstill_velocity
    cal = {}
    for name in OBSERVERS:
        pairs = []
        for r in free_cal:
            d = load_run(runs_dir / f"{r['key']}.npz")
            pairs.append((d[f"r_{name}"].astype(float), d["qd_filtered"].astype(float)))
        cal[name] = calibrate_residuals(pairs, model.joint_names, c["margin"], v_s, c["rest_weight"],
                                        [f"campaign run {r['key']}" for r in free_cal])
    stats, meta = [], []
    for r in present:
        d = load_run(runs_dir / f"{r['key']}.npz")
        stats.append(run_statistics(d, cal, r["step"], sp["_settle"]))
        meta.append({**{k: r[k] for k in ("key", "kind", "split", "trajectory", "noise_seed", "link", "point",
                                          "direction", "force", "force_start", "force_duration")},
                     **{k: d["meta"][k] for k in ("max_contact_force", "max_abs_tau_ext", "faults")}})
    out = {"calibration": {n: cal[n].to_dict() for n in OBSERVERS}, "stats": stats, "meta": meta, "cal": cal}
    peak_all = max(max(s[n]["peak_det"], s[n]["peak_quiet"]) for s in stats for n in OBSERVERS)
    uniform = np.geomspace(0.05, max(1.0, 1.2 * peak_all), 321)
    out["roc"] = {n: roc(stats, meta, "rho_det", "rho_quiet", SCALES, n) for n in OBSERVERS}
    out["roc_uniform"] = {n: roc(stats, meta, "peak_det", "peak_quiet", uniform, n) for n in OBSERVERS}
    out["min_force"] = {n: min_detectable_force(stats, meta, n) for n in OBSERVERS}
    col = [i for i, m in enumerate(meta) if m["kind"] == "collision"]
    summary = {}
    for n in OBSERVERS:
        delays = np.array([stats[i][n]["delay"] for i in col if stats[i][n]["delay"] is not None])
        held = [i for i, m in enumerate(meta) if m["split"] == "held-out"]
        calq = [i for i, m in enumerate(meta) if m["split"] == "calibration" and m["kind"] == "free"]
        # collision runs of one trajectory and seed share the motion before the contact, so their
        # false alarms are not independent; the collision-free held-out runs are
        held_free = [i for i in held if meta[i]["kind"] == "free"]
        summary[n] = {
            "detection_rate": float(np.mean([stats[i][n]["detected"] for i in col])) if col else None,
            "detected": int(sum(stats[i][n]["detected"] for i in col)), "collision_runs": len(col),
            "alarm_already_on_at_contact": int(sum(stats[i][n]["alarm_in_window"]
                                                   and not stats[i][n]["detected"] for i in col)),
            "false_alarm_rate_held_out": (float(np.mean([stats[i][n]["false_alarm"] for i in held]))
                                          if held else None),
            "false_alarms_held_out": int(sum(stats[i][n]["false_alarm"] for i in held)),
            "held_out_runs": len(held),
            "false_alarms_held_out_free": int(sum(stats[i][n]["false_alarm"] for i in held_free)),
            "held_out_free_runs": len(held_free),
            "false_alarms_calibration_free_runs": int(sum(stats[i][n]["false_alarm"] for i in calq)),
            "delay_s": ({"median": float(np.median(delays)), "p95": float(np.percentile(delays, 95)),
                         "min": float(delays.min()), "max": float(delays.max()), "count": int(delays.size)}
                        if delays.size else None),
            "delays": delays.tolist(),
        }
    out["summary"] = summary
    p_comp = calibrated_params(params_in, cal["compensated"])
    p_unc = params_in.copy()
    p_unc.observer["friction_compensation"] = False
    p_unc = calibrated_params(p_unc, cal["uncompensated"])
    for p in (p_comp, p_unc):
        p.extra["calibration"]["sources"] = [(f"campaign {sp['_path'].name}: {len(free_cal)} "
                                             "collision-free runs of the calibration trajectories")]
    out["params"] = {"compensated": p_comp, "uncompensated": p_unc}
    out["runs_present"], out["runs_total"] = len(present), len(runs)
    return out


TABLE_COLUMNS = ("key", "kind", "split", "trajectory", "noise_seed", "link", "point", "direction", "force",
                 "force_start", "force_duration", "max_contact_force", "max_abs_tau_ext", "faults")
STAT_COLUMNS = ("rho_det", "rho_quiet", "rho_pre", "alarm_in_window", "detected", "delay", "false_alarm",
                "peak_det", "peak_quiet", "peak_pre")


def table_rows(res: dict) -> list[dict]:
    rows = []
    for s, m in zip(res["stats"], res["meta"]):
        row = {k: (" ".join(f"{x:g}" for x in m[k]) if isinstance(m[k], list) else m[k])
               for k in TABLE_COLUMNS}
        for n in OBSERVERS:
            for k in STAT_COLUMNS:
                row[f"{n}_{k}"] = s[n][k]
        rows.append(row)
    return rows


def write_table(stage: Path, rows: list[dict]) -> list[str]:
    """results.csv always; results.parquet too when pyarrow is installed."""
    cols = list(rows[0]) if rows else list(TABLE_COLUMNS)
    with open(stage / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    written = ["results.csv"]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return written
    pq.write_table(pa.Table.from_pylist(rows), stage / "results.parquet")
    return written + ["results.parquet"]


# -- plots -----------------------------------------------------------------------------------------
LABELS = {"compensated": "with friction compensation", "uncompensated": "without friction compensation"}


def plot_roc(path: Path, rocs: dict, xlabel: str, title: str, mark: float | None) -> None:
    from ..plots import plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for k, (n, r) in enumerate(rocs.items()):
        g, dr, far = np.array(r["grid"]), np.array(r["detection_rate"]), np.array(r["false_alarm_rate"])
        auc = "" if r["auc"] is None else f", AUC {r['auc']:.3f}"
        o = np.lexsort((dr, far))
        a.plot(np.r_[0.0, far[o], 1.0], np.r_[0.0, dr[o], 1.0], color=f"C{k}", label=f"{LABELS[n]}{auc}")
        b.semilogx(g, dr, color=f"C{k}", label=f"detection rate, {LABELS[n]}")
        b.semilogx(g, far, color=f"C{k}", ls="--", label=f"false-alarm rate, {LABELS[n]}")
        if mark is not None:
            i = int(np.argmin(np.abs(g - mark)))
            a.plot(far[i], dr[i], "o", color=f"C{k}")
    if mark is not None:
        b.axvline(mark, color="0.5", lw=0.7)
    a.set_xlabel("false-alarm rate (held-out runs)")
    a.set_ylabel("detection rate (collision runs)")
    a.set_xlim(-0.02, 1.02)
    a.set_ylim(-0.02, 1.02)
    a.legend(fontsize=7, loc="lower right")
    a.grid(alpha=0.3)
    b.set_xlabel(xlabel)
    b.set_ylabel("rate")
    b.legend(fontsize=6)
    b.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_force(path: Path, mf: dict) -> None:
    from ..plots import plt
    links = sorted(next(iter(mf.values())))
    fig, axes = plt.subplots(1, max(1, len(links)), figsize=(max(5.0, 3.2 * len(links)), 3.4), squeeze=False)
    for ax, link in zip(axes[0], links):
        for k, n in enumerate(OBSERVERS):
            dr = mf[n][link]["detection_rate"]
            f = [float(x) for x in dr]
            ax.plot(f, list(dr.values()), "o-", color=f"C{k}", label=LABELS[n], ms=4)
        ax.set_title(link, fontsize=8)
        ax.set_xlabel("force [N]", fontsize=8)
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("detection rate at calibrated thresholds", fontsize=8)
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_delays(path: Path, summary: dict) -> None:
    from ..plots import plt
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    allv = [v for n in OBSERVERS for v in summary[n]["delays"]]
    bins = np.linspace(0.0, max(allv) if allv else 1.0, 30)
    for k, n in enumerate(OBSERVERS):
        if summary[n]["delays"]:
            ax.hist(np.array(summary[n]["delays"]) * 1e3, bins=bins * 1e3, alpha=0.55, color=f"C{k}",
                    label=f"{LABELS[n]} ({len(summary[n]['delays'])} detected)")
    ax.set_xlabel("detection delay after contact onset [ms]")
    ax.set_ylabel("runs")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- the command -----------------------------------------------------------------------------------
def report_markdown(command: str, sp: dict, res: dict, ex: Execution) -> str:
    model = sp["_model"]
    n_free = sum(m["kind"] == "free" for m in res["meta"])
    n_held = sum(m["split"] == "held-out" for m in res["meta"])
    L = ["# Campaign report", "", f"Command: `{command}`", "",
         f"Spec: `{sp['_path'].name}` — {sp.get('description', '')}", "",
         (f"Runs: {res['runs_present']} of {res['runs_total']} finished ({n_free} collision-free, "
         f"{res['runs_present'] - n_free} with contact; {n_held} on held-out trajectories). This invocation: "
         f"{ex.done} computed, {ex.skipped} already on disk, {len(ex.failed)} failed, on {ex.where} in "
         f"{ex.wall_s:.0f} s."), "",
         (f"Calibration: margin {sp['_calibration']['margin']:g} over the collision-free runs of the "
          f"calibration trajectories; settle after contact {sp['_settle']:.3g} s (excluded from false "
          "alarms)."), "",
         "## Calibrated thresholds [N·m] (moving / at rest)", "",
         "| joint | " + " | ".join(LABELS[n] for n in OBSERVERS) + " |", "|---|---|---|"]
    for j in model.joint_names:
        cells = []
        for n in OBSERVERS:
            pj = res["calibration"][n]["per_joint"][j]
            cells.append(f"{pj['threshold']:.3f} / {pj['threshold_at_rest']:.3f}")
        L.append(f"| {j} | " + " | ".join(cells) + " |")
    L += ["", "## At the calibrated thresholds", "",
          ("| observer | detected | detection rate | false alarms, held-out runs | false alarms, held-out "
           "collision-free runs | false alarms, calibration free runs | delay median / p95 / max [ms] | "
           "ROC AUC (scale) | ROC AUC (uniform N·m) |"),
          "|---|---|---|---|---|---|---|---|---|"]
    for n in OBSERVERS:
        s = res["summary"][n]
        d = s["delay_s"]
        dtxt = ("—" if d is None
                else f"{1e3 * d['median']:.0f} / {1e3 * d['p95']:.0f} / {1e3 * d['max']:.0f}")
        fa = "—" if s["false_alarm_rate_held_out"] is None else \
            f"{s['false_alarms_held_out']} / {s['held_out_runs']}"
        auc, aucu = res["roc"][n]["auc"], res["roc_uniform"][n]["auc"]
        rate = "—" if s["detection_rate"] is None else f"{s['detection_rate']:.3f}"
        fa_free = f"{s['false_alarms_held_out_free']} / {s['held_out_free_runs']}"
        L.append(f"| {LABELS[n]} | {s['detected']} / {s['collision_runs']} "
                 f"(+{s['alarm_already_on_at_contact']} already alarming) | "
                 f"{rate} | {fa} | {fa_free} | "
                 f"{s['false_alarms_calibration_free_runs']} | {dtxt} | "
                 f"{'—' if auc is None else f'{auc:.3f}'} | {'—' if aucu is None else f'{aucu:.3f}'} |")
    L += ["", "## Minimum detectable force per link [N] (every run at that force and above detected)", "",
          "| link | " + " | ".join(LABELS[n] for n in OBSERVERS)
          + " | detection rate per force (with / without) |",
          "|---|---|---|---|"]
    for link in sorted(res["min_force"]["compensated"]):
        a, b = res["min_force"]["compensated"][link], res["min_force"]["uncompensated"][link]
        rates = ", ".join(f"{f} N: {a['detection_rate'][f]:.2f} / {b['detection_rate'][f]:.2f}"
                          for f in a["detection_rate"])
        L.append(f"| {link} | {a['min_force'] if a['min_force'] is not None else '> max tested'} | "
                 f"{b['min_force'] if b['min_force'] is not None else '> max tested'} | {rates} |")
    if ex.failed:
        L += ["", "## Failed runs", ""] + [f"- `{f['key']}`: {f['error']}" for f in ex.failed]
    L += ["", ("Files: `results.csv` (one row per run), `calibrated_params.json` (with friction "
          "compensation), `calibrated_params_uncompensated.json`, `summary.json`, `roc.png` (threshold "
          "scale s x calibrated per-joint thresholds), `roc_uniform.png` (one threshold for all joints, "
          "no standstill widening), `min_force.png`, `delays.png`.")]
    return "\n".join(L) + "\n"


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
