"""``cobot-observer bench``: the observer's speed and memory, measured as ratios in one run.

Sections (all on this machine, in one process, median of repeats after a warm-up):

1. ``fmu_step``: one full communication step of the CollisionObserver FMU through
   fmpy (setReal 3n inputs, doStep, getReal 2n, getBoolean 2n + 3) for the 6R and
   the 7-DOF model (its compiled step, and with ``compiled_kernel = false`` its numpy
   step), against the same code called directly (``kernel.CompiledStep.step`` and
   ``MomentumObserver.step``), a trivial pythonfmu FMU with the same interface
   (the wrapper's floor, ``bench/trivial_fmus/TrivialSlave.py``) and pinocchio's own calls
   per sample (crba + computeCoriolisMatrix + computeGeneralizedGravity: the
   algorithmic floor). The variants run interleaved, round by round; a ratio is the
   median of the per-round ratios, so slow drift of a shared machine cancels.
2. ``offline``: ``run_offline`` over a long synthetic 7-joint recording [samples/s]
   against pinocchio's per-sample cost on the same samples.
3. ``cosim``: the paper scenarios through ``run_cosim`` in simulated s per wall s,
   and the plant alone (to split plant and observer cost).
4. ``memory``: RSS over many observer FMU steps (and tracemalloc over a part):
   it must not grow.

Plus cProfile profiles of an FMU step and of the offline path (what dominates).
The inputs are physically consistent (tau = inverse dynamics + friction of a
periodic multi-sine motion), so every code path of a real run is exercised.
"""
from __future__ import annotations

import cProfile
import gc
import math
import os
import platform
import pstats
import re
import shutil
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from cobot_observer_core import ArmModel, ModelError, kernel, load_model
from cobot_observer_core.observer import MomentumObserver, run_offline

from ..build import REPO, build_fmu, compile_kernel, model_files
from ..cosim.fmu_host import FmuError, FmuInstance

TRIVIAL_SLAVE = Path(__file__).resolve().parent / "trivial_fmus" / "TrivialSlave.py"
TRIVIAL_BULK_SLAVE = TRIVIAL_SLAVE.with_name("TrivialBulkSlave.py")
SCENARIOS = REPO / "models" / "scenarios"
BUILD_CACHE = REPO / "build" / "cache"
MODELS = ("cobot6r", "iiwa14")
RATE = 1000.0  # Hz, the controller rate the targets are about


@dataclass(frozen=True)
class BenchConfig:
    fmu_steps: int          # steps per timed round
    fmu_rounds: int
    fmu_warmup: int
    offline_samples: int
    offline_rounds: int
    floor_samples: int      # samples for pinocchio's per-sample cost in the offline section
    cosim_stop: float | None  # None: each scenario's own stop time
    cosim_rounds: int
    memory_steps: int
    tracemalloc_steps: int
    profile_steps: int


QUICK = BenchConfig(fmu_steps=400, fmu_rounds=3, fmu_warmup=200, offline_samples=20_000,
                    offline_rounds=2, floor_samples=5_000, cosim_stop=0.5, cosim_rounds=1,
                    memory_steps=20_000, tracemalloc_steps=2_000, profile_steps=1_000)
FULL = BenchConfig(fmu_steps=2_000, fmu_rounds=7, fmu_warmup=1_000, offline_samples=1_000_000,
                   offline_rounds=3, floor_samples=100_000, cosim_stop=None, cosim_rounds=3,
                   memory_steps=1_000_000, tracemalloc_steps=50_000, profile_steps=5_000)

RSS_GROWTH_LIMIT = 2 * 1024 ** 2        # bytes after warm-up, over all memory steps
TRACEMALLOC_GROWTH_LIMIT = 64 * 1024    # bytes of Python allocations still alive


# -- inputs --------------------------------------------------------------------------------
def synthetic_motion(model: ArmModel, n_samples: int, rate: float = RATE, seed: int = 0):
    """t, q, qd, tau of a 10 s periodic multi-sine motion (tiled), tau = M qdd + C qd + G + tau_f."""
    rng = np.random.default_rng(seed)
    n = model.n
    per = round(10.0 * rate)
    m = min(n_samples, per)
    tc = np.arange(m) / rate
    q0 = rng.uniform(-0.5, 0.5, n)
    q = np.tile(q0, (m, 1))
    qd = np.zeros((m, n))
    qdd = np.zeros((m, n))
    for harmonic, amp in ((1, 0.4), (3, 0.2)):      # 0.1 Hz and 0.3 Hz, |qd| < 0.7 rad/s
        w = 2 * math.pi * 0.1 * harmonic
        phase = rng.uniform(0, 2 * math.pi, n)
        arg = w * tc[:, None] + phase
        q += amp * np.sin(arg)
        qd += amp * w * np.cos(arg)
        qdd -= amp * w * w * np.sin(arg)
    dyn = model.dynamics
    tau = np.array([dyn.inverse_dynamics(q[k], qd[k], qdd[k]) for k in range(m)])
    tau += model.friction_torque(q, qd)
    tau = model.torque_scale * tau + model.torque_offset
    reps = -(-n_samples // m)
    q, qd, tau = (np.tile(x, (reps, 1))[:n_samples] for x in (q, qd, tau))
    return np.arange(n_samples) / rate, q, qd, tau


# -- timing helpers --------------------------------------------------------------------------
def _us(seconds_per_step: list[float]) -> dict:
    x = np.asarray(seconds_per_step) * 1e6
    return {"median_us": float(np.median(x)), "min_us": float(x.min()), "max_us": float(x.max()),
            "rounds": len(x)}


def interleaved(blocks: dict[str, Callable[[int], None]], steps: dict[str, int], rounds: int,
                warmup: dict[str, int]) -> dict[str, list[float]]:
    """Seconds per step of each block, one timing per round, the blocks alternating."""
    for name, block in blocks.items():
        block(warmup[name])
    out: dict[str, list[float]] = {name: [] for name in blocks}
    for _ in range(rounds):
        for name, block in blocks.items():
            gc.collect()
            t0 = time.perf_counter()
            block(steps[name])
            out[name].append((time.perf_counter() - t0) / steps[name])
    return out


def ratio(times: dict[str, list[float]], a: str, b: str) -> float:
    """Median over rounds of time(a)/time(b) measured in the same round."""
    return float(np.median(np.asarray(times[a]) / np.asarray(times[b])))


class FmuStepper:
    """One observer-interface FMU through fmpy's standard API: setReal, doStep, getReal, getBoolean.

    (run_cosim itself uses preallocated buffers, fmu_host.ValueBlock; this keeps the comparison with
    the trivial FMU on the API every fmpy user calls.)
    """

    def __init__(self, path: Path, name: str, rows: list[list[float]], h: float = 1.0 / RATE,
                 parameters: dict | None = None):
        self.inst = FmuInstance(path, name)
        self.inst.initialize(0.0, 1e7, parameters or {})
        said = [m[-1] for m in self.inst.log if str(m[-1]).startswith("observer step:")]
        self.observer_step = said[-1] if said else None   # which step the observer FMU runs
        i = self.inst
        self.vin = i.array_vrs("q") + i.array_vrs("qd") + i.array_vrs("tau")
        self.vr = i.array_vrs("r") + i.array_vrs("tau_f")
        self.vb = (i.array_vrs("collision") + i.array_vrs("contact")
                   + [i.vr("collision"), i.vr("contact"), i.vr("fault")])
        self.rows = rows
        self.h = h
        self.k = 0          # time only moves forward, across warm-up and rounds

    def __call__(self, steps: int) -> None:
        fmu, vin, vr, vb, rows, h = self.inst.fmu, self.vin, self.vr, self.vb, self.rows, self.h
        m = len(rows)
        try:
            for k in range(self.k, self.k + steps):
                fmu.setReal(vin, rows[k % m])
                fmu.doStep(k * h, h)
                fmu.getReal(vr)
                fmu.getBoolean(vb)
        except Exception as exc:  # noqa: BLE001 - any failure inside the FMU: name it, with its log
            msgs = "; ".join(str(x[-1]) for x in self.inst.log[-3:])
            raise FmuError(f"{Path(self.inst.path).name} failed at step {k}: {exc} {msgs}") from None
        self.k += steps

    def outputs(self) -> list[float]:
        return self.inst.fmu.getReal(self.vr)

    def close(self) -> None:
        self.inst.close()


def direct_stepper(model: ArmModel, q, qd, tau, h: float = 1.0 / RATE):
    obs = MomentumObserver(model)
    state = {"k": 0}
    m = len(q)

    def block(steps: int) -> None:
        step = obs.step
        k0 = state["k"]
        for k in range(k0, k0 + steps):
            i = k % m
            step(k * h, q[i], qd[i], tau[i])
        state["k"] = k0 + steps
    block.observer = obs
    return block


def compiled_stepper(lib, model: ArmModel, q, qd, tau, h: float = 1.0 / RATE):
    """The FMU's compiled step called directly: copy the sample in, ``CompiledStep.step``."""
    cs = kernel.CompiledStep(lib, MomentumObserver(model))
    rows = np.hstack([q, qd, tau])
    state = {"k": 0}
    m = len(rows)

    def block(steps: int) -> None:
        step, inputs = cs.step, cs.io.inputs
        k0 = state["k"]
        for k in range(k0, k0 + steps):
            inputs[:] = rows[k % m]
            step(k * h)
        state["k"] = k0 + steps
    block.step = cs
    return block


def pinocchio_floor(model: ArmModel, q, qd):
    """pinocchio's own per-sample calls for M, C (-> C^T qd) and G, on cached model/data."""
    pm, pd = model.dynamics.model, model.dynamics.data
    crba, cor, grav = pin.crba, pin.computeCoriolisMatrix, pin.computeGeneralizedGravity
    state = {"k": 0}
    m = len(q)

    def block(steps: int) -> None:
        k0 = state["k"]
        for k in range(k0, k0 + steps):
            i = k % m
            crba(pm, pd, q[i])
            cor(pm, pd, q[i], qd[i])
            grav(pm, pd, q[i])
        state["k"] = k0 + steps
    return block


def build_trivial_fmu(n: int, out_dir: Path, bulk: bool = False) -> Path:
    """The no-op slave for n joints, built with pythonfmu: default per-variable getters/setters (the
    target's floor), or with ``bulk`` one call per get/set (fmpy + C wrapper only, informational)."""
    from pythonfmu.builder import FmuBuilder
    slave = TRIVIAL_BULK_SLAVE if bulk else TRIVIAL_SLAVE
    if not slave.is_file():
        raise ModelError(f"the benchmark's trivial slave {slave} is missing from this installation")
    src = Path(out_dir) / f"src_{slave.stem}_{n}"
    src.mkdir(parents=True, exist_ok=True)
    script = src / slave.name
    shutil.copy2(slave, script)
    (src / "n_joints.txt").write_text(f"{n}\n")
    dest = Path(out_dir) / f"{slave.stem}_{n}.fmu"
    try:
        FmuBuilder.build_FMU(script, dest=dest, project_files=[src / "n_joints.txt"])
    finally:
        sys.modules.pop(script.stem, None)
        if str(src) in sys.path:
            sys.path.remove(str(src))
    return dest


# -- profiles ----------------------------------------------------------------------------------
_CORE = re.compile(r"/cobot_(observer|observer_\w+|plant_\w+)_core/")


def _group(filename: str, func: str) -> str:
    if filename == "~":            # a C function called from Python
        if "pinocchio" in func:
            return "pinocchio (C++)"
        if "numpy" in func or "ufunc" in func or func.startswith("<method '") and "ndarray" in func:
            return "numpy (C)"
        return "builtins"
    f = filename.replace("\\", "/")
    if _CORE.search(f):          # the installed core, or an FMU's private copy of it
        return "core: " + f.rsplit("/", 1)[-1]
    for key, label in (("/fmpy/", "fmpy (+ ctypes, pythonfmu C wrapper)"), ("/pythonfmu/", "pythonfmu"),
                       ("/numpy/", "numpy (Python)"), ("/scipy/", "scipy"), ("/pinocchio/", "pinocchio")):
        if key in f:
            return label
    if "/harness/" in f or "/cobot_observer/" in f:
        return "harness: " + f.rsplit("/", 1)[-1]
    return "other Python"


def profile(block: Callable[[int], None], steps: int, top: int = 15) -> dict:
    """cProfile ``block(steps)``: share of time per module group and the top functions (own time)."""
    pr = cProfile.Profile()
    pr.enable()
    block(steps)
    pr.disable()
    st = pstats.Stats(pr)
    total = sum(v[2] for v in st.stats.values()) or 1e-12
    groups: dict[str, float] = {}
    funcs = []
    for (filename, line, func), (cc, nc, tt, ct, callers) in st.stats.items():
        g = _group(filename, func)
        groups[g] = groups.get(g, 0.0) + tt
        short = filename.replace("\\", "/").rsplit("/", 1)[-1]
        funcs.append({"function": f"{short}:{line}({func})" if filename != "~" else func,
                      "calls_per_step": nc / steps, "own_us_per_step": tt / steps * 1e6,
                      "cum_us_per_step": ct / steps * 1e6, "share": tt / total})
    funcs.sort(key=lambda x: -x["own_us_per_step"])
    return {"steps": steps, "profiled_us_per_step": total / steps * 1e6,
            "note": "cProfile adds overhead per Python call; read shares, not absolute times",
            "by_group": [{"group": g, "share": s / total, "own_us_per_step": s / steps * 1e6}
                         for g, s in sorted(groups.items(), key=lambda x: -x[1])],
            "top_functions": funcs[:top]}


# -- sections ------------------------------------------------------------------------------------
def bench_fmu_step(cfg: BenchConfig, tmp: Path, log) -> tuple[dict, dict]:
    out, profiles = {}, {}
    lib = kernel.load_library(compile_kernel(tmp / "kernel"))
    for name in MODELS:
        urdf, params = model_files(name)
        model = load_model(urdf, params)
        n = model.n
        fmu = build_fmu("observer", urdf, params, BUILD_CACHE, name, reuse=True)
        trivial = build_trivial_fmu(n, tmp)
        trivial_bulk = build_trivial_fmu(n, tmp, bulk=True)
        _, q, qd, tau = synthetic_motion(model, int(10 * RATE))
        rows = np.hstack([q, qd, tau]).tolist()
        # like with like: the FMU and the direct call give the same residual on the same samples
        check = FmuStepper(fmu, f"check_{name}", rows)
        check(300)
        direct = direct_stepper(model, q, qd, tau)
        direct(300)
        compiled = compiled_stepper(lib, model, q, qd, tau)
        compiled(300)
        diff = float(np.max(np.abs(np.asarray(check.outputs()[:n]) - direct.observer.r)))
        diff_compiled = float(np.max(np.abs(compiled.step.io.r - direct.observer.r)))
        check.close()
        obs_fmu = FmuStepper(fmu, f"bench_{name}", rows)
        obs_fmu_np = FmuStepper(fmu, f"bench_numpy_{name}", rows, parameters={"compiled_kernel": False})
        triv = FmuStepper(trivial, f"trivial_{name}", rows)
        triv_bulk = FmuStepper(trivial_bulk, f"trivial_bulk_{name}", rows)
        blocks = {"fmu": obs_fmu, "fmu_numpy": obs_fmu_np,
                  "direct_compiled": compiled_stepper(lib, model, q, qd, tau),
                  "direct": direct_stepper(model, q, qd, tau), "trivial_fmu": triv,
                  "trivial_bulk_fmu": triv_bulk, "pinocchio": pinocchio_floor(model, q, qd)}
        steps = {k: cfg.fmu_steps for k in blocks}
        steps["pinocchio"] = cfg.fmu_steps * 5          # cheap: more steps for a stable number
        times = interleaved(blocks, steps, cfg.fmu_rounds, {k: cfg.fmu_warmup for k in blocks})
        out[name] = {
            "joints": n,
            "interface": {"real_inputs": 3 * n, "real_outputs": 2 * n, "boolean_outputs": 2 * n + 3},
            "observer_step": obs_fmu.observer_step, "observer_step_numpy": obs_fmu_np.observer_step,
            "fmu_vs_direct_max_abs_diff_r": diff,
            "compiled_vs_numpy_max_abs_diff_r": diff_compiled,
            **{k: _us(v) for k, v in times.items()},
            "ratios": {"fmu_over_trivial_fmu": ratio(times, "fmu", "trivial_fmu"),
                       "fmu_numpy_over_trivial_fmu": ratio(times, "fmu_numpy", "trivial_fmu"),
                       "fmu_over_trivial_bulk_fmu": ratio(times, "fmu", "trivial_bulk_fmu"),
                       "fmu_minus_direct_us": float(np.median(np.subtract(times["fmu"],
                                                                          times["direct_compiled"])) * 1e6),
                       "fmu_over_direct": ratio(times, "fmu", "direct_compiled"),
                       "direct_over_pinocchio": ratio(times, "direct_compiled", "pinocchio"),
                       "direct_numpy_over_pinocchio": ratio(times, "direct", "pinocchio"),
                       "fmu_over_pinocchio": ratio(times, "fmu", "pinocchio")},
        }
        if n == 7:
            profiles["fmu_step_7dof"] = profile(obs_fmu, cfg.profile_steps)
            profiles["direct_step_7dof"] = profile(blocks["direct"], cfg.profile_steps)
        obs_fmu.close()
        obs_fmu_np.close()
        triv.close()
        triv_bulk.close()
        r = out[name]
        log(f"fmu step {name}: {r['fmu']['median_us']:.1f} us ({r['observer_step']}; numpy step "
            f"{r['fmu_numpy']['median_us']:.1f} us), trivial {r['trivial_fmu']['median_us']:.1f} us "
            f"(bulk {r['trivial_bulk_fmu']['median_us']:.1f}), direct compiled "
            f"{r['direct_compiled']['median_us']:.1f} us, numpy {r['direct']['median_us']:.1f} us, "
            f"pinocchio {r['pinocchio']['median_us']:.2f} us")
    return out, profiles


def bench_offline(cfg: BenchConfig, log) -> tuple[dict, dict]:
    urdf, params = model_files("iiwa14")
    model = load_model(urdf, params)
    N = cfg.offline_samples
    t, q, qd, tau = synthetic_motion(model, N)
    run_offline(model, t[:2000], q[:2000], qd[:2000], tau[:2000])   # warm-up
    M = min(cfg.floor_samples, N)
    floor = pinocchio_floor(model, q[:M], qd[:M])
    floor(min(M, 2000))
    off_s, floor_s, max_r = [], [], 0.0
    for _ in range(cfg.offline_rounds):
        gc.collect()
        t0 = time.perf_counter()
        res = run_offline(model, t, q, qd, tau)
        off_s.append((time.perf_counter() - t0) / N)
        max_r = float(np.max(np.abs(res.r)))
        del res
        gc.collect()
        t0 = time.perf_counter()
        floor(M)
        floor_s.append((time.perf_counter() - t0) / M)
    per = np.asarray(off_s)
    out = {"model": "iiwa14", "joints": model.n, "samples": N, "sample_rate_hz": RATE,
           "run_offline": _us(off_s), "pinocchio": _us(floor_s), "pinocchio_samples": M,
           "samples_per_s": float(1.0 / np.median(per)),
           "ratio_over_pinocchio": float(np.median(per / np.asarray(floor_s))),
           "max_abs_r_consistent_data": max_r}
    P = min(N, 20 * cfg.profile_steps)

    def offline_block(_steps: int) -> None:
        run_offline(model, t[:P], q[:P], qd[:P], tau[:P])
    prof = profile(offline_block, P)
    log(f"offline: {out['samples_per_s']:.3g} samples/s, {out['run_offline']['median_us']:.2f} us/sample, "
        f"pinocchio {out['pinocchio']['median_us']:.2f} us/sample")
    return out, {"offline_7dof": prof}


def bench_cosim(cfg: BenchConfig, log) -> dict:
    from ..cosim.master import ObserverSpec, run_cosim
    from ..cosim.scenarios import load_scenario, scenario_fmus

    cases = {"paper_sim1": ("paper_sim1.json", True), "paper_sim2_iiwa": ("paper_sim2_iiwa.json", True),
             "paper_sim1_plant_only": ("paper_sim1.json", False)}
    prepared = {}
    for name, (file, with_obs) in cases.items():
        sc = load_scenario(SCENARIOS / file)
        plant, obs = scenario_fmus(sc, BUILD_CACHE)
        specs = [ObserverSpec(o["name"], obs, o["parameters"]) for o in sc["observers"]] if with_obs else []
        stop = cfg.cosim_stop or float(sc["stop_time"])
        prepared[name] = (plant, sc, specs, stop)
    walls: dict[str, list[float]] = {k: [] for k in prepared}
    for _ in range(cfg.cosim_rounds):
        for name, (plant, sc, specs, stop) in prepared.items():
            gc.collect()
            t0 = time.perf_counter()
            run_cosim(plant, sc["plant"], specs, sc["step"], stop)
            walls[name].append(time.perf_counter() - t0)
    out = {}
    for name, (plant, sc, specs, stop) in prepared.items():
        w = np.asarray(walls[name])
        steps = round(stop / sc["step"]) + 1
        out[name] = {"model": sc["_name"], "observers": len(specs), "step_s": sc["step"], "simulated_s": stop,
                     "steps": steps, "wall_s_median": float(np.median(w)), "wall_s_all": w.tolist(),
                     "realtime_factor": float(stop / np.median(w)),
                     "us_per_step": float(np.median(w) / steps * 1e6)}
        log(f"cosim {name}: {out[name]['realtime_factor']:.2f} x real time")
    a, b = out["paper_sim1"], out["paper_sim1_plant_only"]
    out["paper_sim1_split_us_per_step"] = {"plant_and_master": b["us_per_step"],
                                           "observer": a["us_per_step"] - b["us_per_step"]}
    return out


def _rss() -> int:
    try:
        import psutil
        return int(psutil.Process().memory_info().rss)
    except ImportError:  # Linux fallback
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def bench_memory(cfg: BenchConfig, bar_factory, log) -> dict:
    urdf, params = model_files("iiwa14")
    model = load_model(urdf, params)
    fmu = build_fmu("observer", urdf, params, BUILD_CACHE, "iiwa14", reuse=True)
    _, q, qd, tau = synthetic_motion(model, int(10 * RATE))
    stepper = FmuStepper(fmu, "memory", np.hstack([q, qd, tau]).tolist())
    N = cfg.memory_steps
    chunk = max(1, N // 100)
    warm = N // 10
    samples = [(0, _rss())]
    chunk_us: list[float] = []       # wall time per step of each chunk: must not grow either
    bar = bar_factory(total=N, desc="memory", unit="step")
    done = 0
    try:
        while done < N:
            k = min(chunk, N - done)
            t0 = time.perf_counter()
            stepper(k)
            chunk_us.append((time.perf_counter() - t0) / k * 1e6)
            done += k
            samples.append((done, _rss()))
            bar.update(k)
    finally:
        bar.close()
    gc.collect()
    tracemalloc.start()
    stepper(min(1000, cfg.tracemalloc_steps))
    gc.collect()
    tm0 = tracemalloc.get_traced_memory()[0]
    stepper(cfg.tracemalloc_steps)
    gc.collect()
    tm1, tm_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    stepper.close()
    steps, rss = np.array(samples, dtype=float).T
    after = steps >= warm
    base = float(rss[after][0])
    growth = float(rss[-1] - base)
    slope = float(np.polyfit(steps[after], rss[after], 1)[0]) if after.sum() > 2 else 0.0
    tm_growth = float(tm1 - tm0)
    out = {"path": "iiwa14 observer FMU through fmpy", "steps": N, "warmup_steps": warm,
           "rss_samples": [[int(s), int(r)] for s, r in samples],
           "rss_start_bytes": int(rss[0]), "rss_after_warmup_bytes": int(base), "rss_end_bytes": int(rss[-1]),
           "rss_growth_after_warmup_bytes": growth,
           "rss_max_minus_min_after_warmup_bytes": float(rss[after].max() - rss[after].min()),
           "rss_slope_bytes_per_step": slope,
           "tracemalloc_steps": cfg.tracemalloc_steps, "tracemalloc_growth_bytes": tm_growth,
           "tracemalloc_peak_bytes": int(tm_peak),
           "limits": {"rss_growth_bytes": RSS_GROWTH_LIMIT,
                      "tracemalloc_growth_bytes": TRACEMALLOC_GROWTH_LIMIT}}
    n10 = max(1, len(chunk_us) // 10)
    first, last = float(np.median(chunk_us[n10:2 * n10])), float(np.median(chunk_us[-n10:]))
    out["step_time_us_first_decile"] = first      # after the warm-up decile
    out["step_time_us_last_decile"] = last
    out["step_time_ratio_last_over_first"] = last / first
    out["grows"] = bool(growth > RSS_GROWTH_LIMIT or tm_growth > TRACEMALLOC_GROWTH_LIMIT)
    log(f"memory: RSS growth after warm-up {growth / 1024:.0f} KiB over {N} steps, "
        f"tracemalloc growth {tm_growth / 1024:.1f} KiB over {cfg.tracemalloc_steps} steps; "
        f"step time {first:.1f} us (2nd decile) -> {last:.1f} us (last decile)")
    return out


# -- targets -------------------------------------------------------------------------------------
def targets(res: dict) -> list[dict]:
    f7, off, cs, mem = res["fmu_step"]["iiwa14"], res["offline"], res["cosim"]["paper_sim1"], res["memory"]
    rows = [
        {"what": "observer FMU, 7 joints, one full step through fmpy vs trivial pythonfmu FMU "
                 "(wrapper floor)",
         "measured": f7["ratios"]["fmu_over_trivial_fmu"], "unit": "x", "op": "<=", "target": 1.25,
         "detail": f"{f7['fmu']['median_us']:.1f} us vs {f7['trivial_fmu']['median_us']:.1f} us "
                   f"({f7['observer_step']})"},
        {"what": "offline observer, 7 joints, per sample vs pinocchio M, C, G per sample",
         "measured": off["ratio_over_pinocchio"], "unit": "x", "op": "<=", "target": 1.5,
         "detail": f"{off['run_offline']['median_us']:.2f} us vs {off['pinocchio']['median_us']:.2f} us"},
        {"what": "offline observer, 7 joints, throughput",
         "measured": off["samples_per_s"], "unit": "samples/s", "op": ">=", "target": 1e5,
         "detail": f"{off['samples']} samples"},
        {"what": "co-simulation, 6R plant + observer, 1 ms step (paper_sim1)",
         "measured": cs["realtime_factor"], "unit": "x real time", "op": ">=", "target": 10.0,
         "detail": f"{cs['simulated_s']} s simulated in {cs['wall_s_median']:.2f} s"},
        {"what": f"memory over {mem['steps']} observer FMU steps (must not grow)",
         "measured": mem["rss_growth_after_warmup_bytes"] / 1024, "unit": "KiB RSS growth", "op": "<=",
         "target": RSS_GROWTH_LIMIT / 1024,
         "detail": f"tracemalloc growth {mem['tracemalloc_growth_bytes'] / 1024:.1f} KiB "
                   f"(limit {TRACEMALLOC_GROWTH_LIMIT / 1024:.0f}) over {mem['tracemalloc_steps']} steps"},
        {"what": f"step time over {mem['steps']} observer FMU steps (must not grow)",
         "measured": mem["step_time_ratio_last_over_first"], "unit": "x (last decile / 2nd decile)",
         "op": "<=", "target": 1.2,
         "detail": f"{mem['step_time_us_first_decile']:.1f} us -> {mem['step_time_us_last_decile']:.1f} us"},
    ]
    for r in rows:
        ok = r["measured"] <= r["target"] if r["op"] == "<=" else r["measured"] >= r["target"]
        if r["what"].startswith("memory"):
            ok = not mem["grows"]
        if r["what"].startswith("observer FMU") and not str(f7["observer_step"]).startswith(
                "observer step: compiled"):
            ok = False          # the shipped configuration is the compiled step; anything else is a miss
        r["pass"] = bool(ok)
    return rows


def machine_info() -> dict:
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import fmpy
    import pythonfmu
    return {"cpu": cpu, "cpus": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "numpy": np.__version__, "pinocchio": pin.__version__,
            "fmpy": fmpy.__version__, "pythonfmu": pythonfmu.__version__,
            "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def run_bench(quick: bool = False, log=print, bar_factory=None) -> dict:
    """All sections; returns the bench.json content."""
    from ..progress import bar as default_bar
    bar_factory = bar_factory or default_bar
    cfg = QUICK if quick else FULL
    res: dict = {"format": "cobot-observer-bench", "version": 1, "quick": quick, "config": asdict(cfg),
                 "machine": machine_info(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    t_start = time.perf_counter()
    stages = bar_factory(total=4, desc="bench", unit="section")
    try:
        with tempfile.TemporaryDirectory(prefix="cobot_bench_") as tmp:
            stages.set_description("bench: FMU step")
            res["fmu_step"], prof = bench_fmu_step(cfg, Path(tmp), log)
            stages.update(1)
        stages.set_description("bench: offline")
        res["offline"], prof2 = bench_offline(cfg, log)
        stages.update(1)
        stages.set_description("bench: co-simulation")
        res["cosim"] = bench_cosim(cfg, log)
        stages.update(1)
        stages.set_description("bench: memory")
        res["memory"] = bench_memory(cfg, bar_factory, log)
        stages.update(1)
    finally:
        stages.close()
    res["profile"] = {**prof, **prof2}
    res["targets"] = targets(res)
    res["machine"]["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    res["wall_s"] = time.perf_counter() - t_start
    return res


# -- report ----------------------------------------------------------------------------------------
def _fmt(x: float) -> str:
    return f"{x:.3g}" if abs(x) < 1e4 else f"{x:.3e}"


def markdown(res: dict, command: str) -> str:
    m = res["machine"]
    quick = " (quick)" if res["quick"] else ""
    L = [f"# cobot-observer bench{quick}", "", f"Command: `{command}`  ",
         (f"Machine: {m['cpu']}, {m['cpus']} CPUs, Python {m['python']}, numpy {m['numpy']}, "
         f"pinocchio {m['pinocchio']}, fmpy {m['fmpy']}, pythonfmu {m['pythonfmu']}  "),
         (f"Load average at start/end: {m['loadavg_start']} / {m['loadavg_end']}; "
         f"started {res['started']}, {res['wall_s']:.0f} s wall"), "",
         "## Targets (ratios measured in this run)", ""]
    if res["quick"]:
        L += [("**Quick run**: few rounds and short co-simulations (start-up — FMU extraction and "
               "instantiation, tens of ms — is not amortised, so the co-simulation ratio reads low). "
               "The targets are judged on the full run (`cobot-observer bench --out DIR`)."), ""]
    L += ["| what | measured | target | | detail |", "|---|---|---|---|---|"]
    for t in res["targets"]:
        verdict = "PASS" if t["pass"] else "FAIL"
        L.append(f"| {t['what']} | {_fmt(t['measured'])} {t['unit']} | {t['op']} {_fmt(t['target'])} | "
                 f"**{verdict}** | {t['detail']} |")
    L += ["", "## 1. Observer step (1 kHz inputs, median of rounds, µs per step)", "",
          ("| model | FMU via fmpy | FMU, numpy step | direct `CompiledStep.step` | direct "
           "`MomentumObserver.step` | trivial pythonfmu FMU | trivial, bulk get/set | pinocchio M,C,G | "
           "FMU/trivial | FMU numpy/trivial | FMU/direct | direct/pinocchio |"),
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in res["fmu_step"].items():
        q = r["ratios"]
        L.append(f"| {name} ({r['joints']} j) | {r['fmu']['median_us']:.1f} | "
                 f"{r['fmu_numpy']['median_us']:.1f} | {r['direct_compiled']['median_us']:.1f} | "
                 f"{r['direct']['median_us']:.1f} | {r['trivial_fmu']['median_us']:.1f} | "
                 f"{r['trivial_bulk_fmu']['median_us']:.1f} | "
                 f"{r['pinocchio']['median_us']:.2f} | {q['fmu_over_trivial_fmu']:.2f} | "
                 f"{q['fmu_numpy_over_trivial_fmu']:.2f} | "
                 f"{q['fmu_over_direct']:.2f} | {q['direct_over_pinocchio']:.2f} |")
    same = ", ".join(f"{k} {v['fmu_vs_direct_max_abs_diff_r']:.2g} N·m" for k, v in res["fmu_step"].items())
    same_c = ", ".join(f"{k} {v['compiled_vs_numpy_max_abs_diff_r']:.2g} N·m"
                       for k, v in res["fmu_step"].items())
    o = res["offline"]
    wrap = ", ".join(f"{k} {v['ratios']['fmu_minus_direct_us']:.1f} µs" for k, v in res["fmu_step"].items())
    step_used = "; ".join(f"{k}: {v['observer_step']}" for k, v in res["fmu_step"].items())
    L += ["", (f"The observer FMU's log: {step_used}. It computes the residual of the numpy reference: "
               f"max |r_FMU - r_MomentumObserver| = {same}; the compiled step called directly vs the numpy "
               f"step: {same_c}. FMU minus its step called directly (the wrapper's share, median over "
               f"rounds): {wrap}. The trivial FMU uses pythonfmu's default per-variable getters/setters "
               "(the target's floor); the bulk variant overrides them with one fancy-indexing call per "
               "get/set, leaving fmpy + the pythonfmu C wrapper. The observer FMU's get/set are bulk, with "
               "its index arrays cached per request and the inputs written through one slice."),
          "",
          "## 2. Offline observer", "",
          (f"`run_offline`, {o['model']} ({o['joints']} joints), {o['samples']} samples at "
          f"{o['sample_rate_hz']:g} Hz: **{o['samples_per_s']:.3g} samples/s** "
          f"({o['run_offline']['median_us']:.2f} µs/sample); pinocchio M, C, G per sample "
          f"{o['pinocchio']['median_us']:.2f} µs ({o['pinocchio_samples']} samples); ratio "
          f"{o['ratio_over_pinocchio']:.2f}. Max |r| on the consistent synthetic data: "
          f"{o['max_abs_r_consistent_data']:.2g} N·m."), "",
          "## 3. Co-simulation (run_cosim, fmpy master)", "",
          "| case | model | observers | step | simulated s | wall s (median) | × real time | µs/step |",
          "|---|---|---|---|---|---|---|---|"]
    for name, c in res["cosim"].items():
        if "realtime_factor" in c:
            L.append(f"| {name} | {c['model']} | {c['observers']} | {c['step_s']:g} | {c['simulated_s']:g} | "
                     f"{c['wall_s_median']:.2f} | {c['realtime_factor']:.2f} | {c['us_per_step']:.0f} |")
    s = res["cosim"]["paper_sim1_split_us_per_step"]
    mm = res["memory"]
    MiB = 2.0 ** 20
    L += ["", (f"paper_sim1 per step: plant + master {s['plant_and_master']:.0f} µs, observer FMU "
          f"{s['observer']:.0f} µs."), "", "## 4. Memory", "",
          (f"{mm['path']}, {mm['steps']} steps: RSS {mm['rss_start_bytes'] / MiB:.1f} MiB at start, "
          f"{mm['rss_after_warmup_bytes'] / MiB:.1f} MiB after {mm['warmup_steps']} warm-up steps, "
          f"{mm['rss_end_bytes'] / MiB:.1f} MiB at the end (growth "
          f"{mm['rss_growth_after_warmup_bytes'] / 1024:.0f} KiB, slope "
          f"{mm['rss_slope_bytes_per_step']:.3g} B/step); tracemalloc over {mm['tracemalloc_steps']} more "
          f"steps: {mm['tracemalloc_growth_bytes'] / 1024:.1f} KiB still allocated. "
          f"{'Grows.' if mm['grows'] else 'Does not grow.'}"), "",
          "## Profiles (cProfile; shares of own time)"]
    for name, p in res["profile"].items():
        unit = "sample" if "offline" in name else "step"
        L += ["", (f"### {name} ({p['steps']} {unit}s, {p['profiled_us_per_step']:.1f} µs per {unit} "
              "under the profiler)"), "", "| group | share |", "|---|---|"]
        L += [f"| {g['group']} | {100 * g['share']:.0f} % |" for g in p["by_group"] if g["share"] >= 0.01]
        L += ["", "| function (own time) | calls/step | share |", "|---|---|---|"]
        L += [f"| `{f['function']}` | {f['calls_per_step']:.2g} | {100 * f['share']:.0f} % |"
              for f in p["top_functions"][:10]]
    return "\n".join(L) + "\n"
