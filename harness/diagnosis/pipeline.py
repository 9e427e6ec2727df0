"""Sim-to-real mismatch diagnosis: locate it, name the missing physics, model it, show the fit improve.

    cobot-observer diagnose --urdf U [--params P] RECORDING... [--validate RECORDING...] --out DIR

The nominal model (URDF incl. ``<dynamics>`` + parameter file) predicts the
measured torque; the residual e = tau_meas - tau_model is explained by a
library of named physical effects (:mod:`.diagnosis.library`), selected
greedily under a held-out acceptance rule (:mod:`.diagnosis.selection`).
Outputs in DIR: ``diagnosis.json`` (fixed keys), ``params.json`` (input
parameters + accepted effects, loadable by every tool), ``report.md`` + PNGs.
See docs/diagnosis.md.
"""
from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
from cobot_observer_core import effects as fx
from cobot_observer_core import load_model
from cobot_observer_core.params import save_params

from .findings import Final, final_model
from .change import change_point, onset_is_no_event, split_at, summary_line
from .library import VOCABULARY, Context, build_library
from .locate import bursts, locate
from .measurement_frame import in_load_frame, in_measurement_frame
from .selection import Selection, Selector, rule_text, solve
from .signals import Options, make_dataset
from .stats import Hac, hac_for
from .unexplained import rule_text as unexplained_rule, summary, unexplained
from ..outputs import staged_output, write_json
from ..progress import bar
from ..recording import read_recording, refuse_implausible, warn


def analyse(ctx: Context, opt: Options, show_progress: bool = True,
            chronological: bool = True) -> tuple[Selection, Final, list[dict]]:
    """Selection (with collision-like bursts excluded), then the payload-change scan of what it leaves
    (``ctx.change_point``, change.py). A change located where the chronological split's fit rows see too
    little of the time after it (late in a recording) moves the split (``ctx.split_notes``) and the whole
    analysis is redone on it, bursts included (the step of an unexplained change looks like a burst)."""
    valid = ctx.ds.valid.copy()
    sel, final, events = _select(ctx, opt, show_progress)
    ctx.change_point, ctx.split_notes = None, []
    if chronological and "payload_change" in (opt.effects or VOCABULARY):
        ctx.change_point = change_point(ctx, final, Selector(ctx, [], opt), opt)
        if ctx.change_point is not None and ctx.change_point["significant"]:
            now = ctx.ds.valid.copy()
            ctx.ds.valid[:] = valid
            ctx.split_notes = split_at(ctx.ds, ctx.change_point["time"], opt)
            if ctx.split_notes:
                sel, final, events = _select(ctx, opt, show_progress, first=3)
            else:
                ctx.ds.valid[:] = now
    return sel, final, events


def _select(ctx: Context, opt: Options, show_progress: bool, first: int = 1) -> tuple[Selection, Final, list[dict]]:
    """Selection, then collision-like bursts in the explained residual; if any, exclude and redo."""
    lib = build_library(ctx, opt.effects, opt.max_delay)
    events: list[dict] = []
    sel = None
    for attempt in range(2):
        selector = Selector(ctx, lib, opt)
        label = f"diagnose pass {first + attempt}"
        with bar(total=len(lib), desc=f"{label}, step 1", unit="fit", disable=not show_progress) as pb:
            # the second pass (bursts excluded) starts from the first pass's model
            start = [t.cand for t in sel.accepted] if sel is not None else []
            sel = selector.run(progress=pb if show_progress else None, label=label, start=start)
        final = final_model(sel, selector)
        # bursts are looked for in what the selected model leaves unexplained
        full = solve(sel.accepted, ctx.e, final.weights, selector.fit_rows, np.arange(ctx.n))
        found, exclude = bursts(ctx.ds, ctx.e - full.pred, opt, selector.floor, friction_level(ctx, full))
        found, exclude = onset_is_no_event(ctx.ds, found, exclude, sel.accepted)
        new = exclude & ctx.ds.valid
        if attempt == 0 and new.any():
            events = found
            ctx.ds.valid &= ~exclude
            continue
        break
    # an accepted delay/lag acts on every torque the model predicts: refit the rest in its frame
    sel, final = in_measurement_frame(ctx, sel, final, selector, opt)
    # a load-dependent friction sees the transmitted torque of the model it is written into
    sel, final = in_load_frame(ctx, sel, final, selector, opt)
    return sel, final, events


def friction_level(ctx: Context, fit) -> np.ndarray:
    """Per joint: 99th percentile of |nominal + fitted friction torque| (what stiction can reach)."""
    ds = ctx.ds
    tau_f = ctx.model.friction_torque(ds.q, ds.qd)
    for t, c in zip(fit.terms, fit.contrib):
        if fx.EFFECTS[t.cand.effect].kind == "friction":
            tau_f = tau_f + c
    return np.percentile(np.abs(tau_f[ds.valid]), 99, axis=0)


def selector_lag(ds, opt: Options) -> Hac:
    """The HAC settings of the selection (stats.Hac: blocks, bandwidth floor, noise process)."""
    return hac_for(ds, opt.hac_min_window)


def model_rmse(urdf, params, ds, rows, transmitted: str = "model") -> np.ndarray:
    """Held-out RMSE per joint of a model (URDF + parameter file) on the same filtered data
    (``transmitted="measured"``: its load-dependent friction on the measured torque, as the observer)."""
    ctx = Context(ds, load_model(urdf, params), transmitted)
    r = ctx.e[rows]
    return np.sqrt(np.mean(r * r, axis=0))


def new_params_have_load_friction(params) -> bool:
    return any(e.get("effect") == "load_dependent_friction" for e in params.to_dict().get("effects", []))


def observer_law_check(urdf, params_file, ds, rows, after: np.ndarray, names: list[str]) -> dict:
    """The written parameter file with its load-dependent friction evaluated as the observer does
    (on the measured torque) against the fit (on the modelled torque), held-out RMSE per joint.

    The two laws differ by mu (|tau_meas| - |tau_model|) sgn(qd), and ||a| - |b|| <= |a - b|: the
    observer's residual differs from the fit's by at most mu x the fit's residual, so the tolerance
    on joint j is mu_j x its held-out RMSE (0 where it has no load-dependent friction) + 1e-9 N·m.
    """
    obs = model_rmse(urdf, params_file, ds, rows, transmitted="measured")
    mu = np.zeros(len(names))
    model = load_model(urdf, params_file)
    for j, terms in enumerate(model.signal_friction):
        mu[j] = sum(float(v["mu"]) for spec, v in terms if spec.name == "load_dependent_friction")
    dev = np.abs(obs - after)
    bound = mu * after + 1e-9
    return {"rmse_after_measured_torque": dict(zip(names, obs.tolist())),
            "max_abs_difference": float(dev.max()), "tolerance": dict(zip(names, bound.tolist())),
            "within_tolerance": bool(np.all(dev <= bound))}


def diagnose(urdf: str | Path, params: str | Path | None, recordings: list[str | Path], out: str | Path,
             validate: list[str | Path] = (), compare: str | Path | None = None, opt: Options | None = None,
             plot: bool = True, command: str | None = None, show_progress: bool = True,
             force: bool = False) -> dict:
    """Run the whole diagnosis and write DIR/diagnosis.json, params.json, report.md (+ PNGs)."""
    from .report import explained_shares, write_report

    opt = opt or Options()
    model = load_model(urdf, params)
    model.require_observer_expressible("diagnose")
    recs = [read_recording(p, model.n) for p in recordings]
    vrecs = [read_recording(p, model.n) for p in validate]
    refuse_implausible(recs + vrecs, force, "diagnose")       # one error line, before any warning
    for r in recs + vrecs:
        warn(r.warnings)
    data_warnings = [w for r in recs + vrecs for w in r.warnings]
    ds = make_dataset(recs, vrecs, model.n, opt)
    ctx = Context(ds, model)
    sel, final, events = analyse(ctx, opt, show_progress, chronological=not vrecs)
    names = model.joint_names
    test = ds.test_rows

    new_params = model.params.copy()
    if new_params.joints is None:
        new_params.joints = list(names)
    for f in final.findings:
        for joint, values in f.get("entries") or [(f["joint"], f["parameters"])]:
            new_params.set_effect(f["effect"], joint, values)
    notes = new_params.extra.setdefault("notes", [])
    if isinstance(notes, list):
        notes.append("effects added by cobot-observer diagnose: "
                     + ", ".join(f["key"] for f in final.findings) if final.findings
                     else "cobot-observer diagnose found nothing to add")

    loc_before = locate(ds, ctx.G, ctx.e, names)
    loc_after = locate(ds, ctx.G, ctx.e - final.fit.pred, names)
    result = {
        "joints": names,
        "rmse_before": final.rmse_before,
        "rmse_after": final.rmse_after,
        "findings": final.findings,
        "dropped": final.dropped,
        # the equivalence classes of the written findings (each says which member was written)
        "ambiguous": [c for c in sel.ambiguous if c["written_as"] in {f["key"] for f in final.findings}],
        "removed": sel.removed,
        "params_file": "params.json",
        "urdf": str(urdf), "out": str(out),
        "rule": rule_text(opt),
        "options": asdict(opt),
        "data": {"fit": [str(p) for p in recordings], "validate": [str(p) for p in validate],
                 "split": "separate recordings" if vrecs else
                 f"chronological: first {1 - opt.holdout:.0%} of each recording fit, last {opt.holdout:.0%} held out"
                 + ("; " + "; ".join(ctx.split_notes) if ctx.split_notes else ""),
                 "rows_fit": int(ds.fit_rows.sum()), "rows_held_out": int(test.sum()),
                 "rows_excluded": int((~ds.valid).sum()),
                 "sample_rates_hz": [s.fs for s in ds.segments],
                 "analysis_rate_hz": float(1.0 / np.median(np.diff(ds.t[ds.seg_id == 0]))),
                 "notes": [n for s in ds.segments for n in s.notes]},
        "data_warnings": data_warnings,
        "noise_in_band": dict(zip(names, ds.noise.tolist())),
        "noise": ds.noise_process.summary(names),          # level, whiteness, how measured (noise.py)
        "torque_rms_held_out": dict(zip(names, np.sqrt(np.mean(ds.tau[test] ** 2, axis=0)).tolist())),
        "locate": loc_before,
        "locate_after": {j: {k: v for k, v in d.items() if k in ("residual_rms", "relative")}
                         for j, d in loc_after.items()},
        "collision_like_events": [dict(ev, joints=[names[j] for j in ev["joints"]],
                                       peak={names[j]: v for j, v in ev["peak"].items()}) for ev in events],
        "steps": sel.steps,
        # the payload-change scan of what the first pass left (change.py); a located change split the recordings
        "change_point": ctx.change_point,
        # what the diagnosed model still misses on the held-out data (see unexplained.py)
        "unexplained": unexplained(ds, names, ctx.e, final.fit.pred, selector_lag(ds, opt), ctx.G,
                                   final.rmse_before, ctx.tau_model + final.fit.pred),
        "unexplained_rule": unexplained_rule(),
    }
    result["summary"] = summary_line(result) + summary(result)
    if command:
        result["command"] = command
    from .report import next_step_commands
    result["next_steps"] = next_step_commands(result)
    with staged_output(out) as stage:
        save_params(new_params, stage / "params.json")
        # the written file, reloaded through load_model, must reproduce the fitted residual
        check = model_rmse(urdf, stage / "params.json", ds, test)
        after = np.array([final.rmse_after[j] for j in names])
        result["check_params_file"] = {
            "rmse_after_from_params_file": dict(zip(names, check.tolist())),
            "max_abs_difference": float(np.max(np.abs(check - after)))}
        if new_params_have_load_friction(new_params):
            result["check_params_file"]["observer_law"] = observer_law_check(urdf, stage / "params.json", ds, test,
                                                                             after, names)
        if compare is not None:
            cmp = model_rmse(urdf, compare, ds, test)
            result["compare"] = {"params_file": str(compare), "rmse": dict(zip(names, cmp.tolist()))}
        result["explained_shares"] = explained_shares(result)     # per joint: together vs the findings' sum
        write_report(stage, result, ctx, final, sel, plot=plot)
        write_json(stage / "diagnosis.json", result)
    return result
