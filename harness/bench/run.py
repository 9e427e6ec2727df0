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

import os
import platform
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pinocchio as pin

from .measure import FULL, QUICK, RSS_GROWTH_LIMIT, TRACEMALLOC_GROWTH_LIMIT
from .sections import bench_cosim, bench_fmu_step, bench_memory, bench_native_step, bench_offline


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
    nat = res.get("native_step", {}).get("iiwa14")
    if nat is not None:
        q = nat["ratios"]
        rows.append({"what": "native observer FMU, 7 joints, one full step through fmpy vs trivial native FMU "
                             "(C wrapper floor)",
                     "measured": q["native_over_trivial_native"], "unit": "x", "op": "<=", "target": 1.25,
                     "detail": f"{nat['native']['median_us']:.1f} us vs {nat['trivial_native']['median_us']:.1f} us; "
                               f"in collision {nat['native_collision']['median_us']:.1f} us "
                               f"({q['native_collision_over_trivial_native']:.2f}x); pythonfmu FMU "
                               f"{nat['pythonfmu']['median_us']:.1f} us"})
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
            res["native_step"] = bench_native_step(cfg, log)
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
    if res.get("native_step"):
        L += ["", "### Native observer FMU (`cobot-observer build --native`, docs/native_fmu.md)", "",
              ("| model | native FMU via fmpy | in collision | trivial native FMU | pythonfmu FMU | "
               "native/trivial | in collision/trivial | pythonfmu/native |"), "|---|---|---|---|---|---|---|---|"]
        for name, r in res["native_step"].items():
            q = r["ratios"]
            L.append(f"| {name} ({r['joints']} j) | {r['native']['median_us']:.1f} | "
                     f"{r['native_collision']['median_us']:.1f} | {r['trivial_native']['median_us']:.1f} | "
                     f"{r['pythonfmu']['median_us']:.1f} | {q['native_over_trivial_native']:.2f} | "
                     f"{q['native_collision_over_trivial_native']:.2f} | {q['pythonfmu_over_native']:.2f} |")
        same_n = ", ".join(f"{k} {v['native_vs_pythonfmu_max_abs_diff_r']:.2g} N·m" for k, v in res["native_step"].items())
        L += ["", (f"The trivial native FMU is the same FMI layer compiled with a doStep that does nothing. "
                   f"\"In collision\": a contact torque of 3x the threshold on the last joint but one, so every "
                   f"step flags it and evaluates the force estimate. Native vs pythonfmu FMU: max |dr| = {same_n}.")]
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
