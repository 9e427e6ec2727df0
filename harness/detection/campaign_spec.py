"""Campaign specs (``models/scenarios/campaign_*.json``): loading, the plant's truth, trajectories and
the expansion into runs, each with its key."""
from __future__ import annotations

import copy
import hashlib
import json
import math
from pathlib import Path

import numpy as np
from cobot_observer_core import ModelError, load_model
from cobot_observer_core import effects as fx
from cobot_observer_core.params import Params, load_params, save_params

from ..build import REPO, model_files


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
    # observer.type as in a parameter file ("momentum" / "kalman") -> the FMU's observer_type; the
    # kalman_* settings keep their names (they are FMU parameters too); absent: the params file's type
    typ = obs.pop("type", None)
    if typ is not None:
        from cobot_observer_core.params import OBSERVER_TYPES
        if typ not in OBSERVER_TYPES:
            raise ModelError(f"{w}: observer.type {typ!r} is unknown (allowed: {', '.join(OBSERVER_TYPES)})")
        obs["observer_type"] = OBSERVER_TYPES.index(typ)
    sp["_observer_type"] = typ if typ is not None else model.settings.type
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
    """The plant's parameter file: the spec's, or ``truth``: {"params": a parameter file of its own
    (relative to the spec; e.g. a stick-slip law the observer does not have), default the model's;
    "friction_scale": every linear friction coefficient of it scaled (default 1)}."""
    if sp["_plant_params"] is not None:
        return sp["_plant_params"]
    truth = sp.get("truth")
    if not truth:
        return sp["_params"]
    unknown = sorted(set(truth) - {"params", "friction_scale"})
    if unknown:
        raise ModelError(f"campaign spec {sp['_path']}: truth: unknown key(s) {unknown}")
    scale = float(truth.get("friction_scale", 1.0))
    source = (Path(sp["_path"]).parent / truth["params"]).resolve() if truth.get("params") else sp["_params"]
    p: Params = load_params(source) if source is not None else Params()
    for e in p.effects:
        spec = fx.EFFECTS[e.effect]
        if spec.kind != "friction":
            continue
        for k, v in list(e.parameters.items()):
            base = k[:-4] if k.endswith(fx.SUFFIXES) else k
            if base not in spec.nonlinear:
                e.parameters[k] = v * scale
    p.extra["truth"] = {"from": str(source), "friction_scale": scale}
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
