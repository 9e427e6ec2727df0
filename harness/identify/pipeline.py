"""``identify``: per-joint friction from free-motion recordings (the paper's eq. 17 and Table 1).

Pipeline (details in docs/identification.md):

1. read and validate the recordings; low-pass and remove the rigid-body model
   (:mod:`.data`: tau_f = tau - M qdd - C qd - G, or the observer residual);
2. per joint, keep moving samples away from reversals, filter start-up and
   acceleration/jerk outliers; check that the joint moved, in both directions,
   in enough sweeps;
3. per joint and direction fit eq. 17 and the Coulomb-viscous baseline
   (:mod:`.fit`), drop robust (MAD) outliers, flag isolated residual
   bursts (contact in the recording), exclude them and refit;
4. write ``friction.json`` (a complete parameter file: the input one with the
   identified joints' friction replaced), ``table.csv`` (Table 1 layout),
   ``summary.json`` and the plots (Fig. 4/5 style).

Bad input never yields a silent fit: a joint that does not move, moves in one
direction only or has too few samples is *not identified* (a warning, its
friction in ``friction.json`` stays as in the input parameter file); too few
sweeps, velocity and angle confounded along the motion, a narrow angle range,
a Stribeck velocity at the edge of its range and residual bursts (contact, or
inertia errors at acceleration jumps) give warnings in ``summary.json`` and on
stderr. If no joint can be identified it is an error.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from cobot_observer_core import ModelError, load_model
from cobot_observer_core.params import Params, load_params, save_params

from . import fit
from .data import METHODS, JointSamples, Settings, joint_samples, signals
from .report import report_md, write_table
from ..outputs import staged_output, write_json
from ..progress import bar
from ..recording import read_recording, refuse_implausible, warn

MODELS = ("stribeck_fourier", "coulomb_viscous")
FRICTION_EFFECTS = ("coulomb_friction", "viscous_friction", "stribeck_friction", "position_ripple",
                    "load_dependent_friction", "friction_drift",
                    "stribeck_fourier")
BURST_K = 6.0            # residual burst: |e| > BURST_K * MAD-sigma ...
BURST_FLOOR = 0.1        # ... and > BURST_FLOOR * RMS(friction) of the joint
JERK_JUMP = 3.0          # a burst with |jerk| > JERK_JUMP * P95(|jerk|) sits on an acceleration jump
CONFOUNDING = 0.99       # warn when velocity and angle columns correlate this much (see fit.py)


class IdentifyError(ModelError):
    """Nothing could be identified (one line, the reason per joint)."""


@dataclass
class JointResult:
    joint: str
    identified: bool = False
    pos: fit.BranchFit | None = None
    neg: fit.BranchFit | None = None
    warnings: list[str] = field(default_factory=list)
    bursts: list[dict] = field(default_factory=list)
    samples: dict = field(default_factory=dict)
    rows: dict = field(default_factory=dict)      # per direction: t, q, qd, y, rec of the branch rows

    def branches(self):
        return [b for b in (self.pos, self.neg) if b is not None]


def _split(js: JointSamples, sign: float) -> JointSamples:
    """The samples of one direction (kept samples are away from reversals: sign of qd is clear)."""
    return js.restrict([sign * p.sig.qd[p.idx, p.j] > 0 for p in js.parts])


def _reference(b: fit.BranchFit, parts, ref) -> None:
    """RMSE of a reference model on the branch's samples, through the same filter as the data."""
    pred = [p.columns(ref.friction_torque(p.sig.q_raw, p.sig.qd_raw)[:, p.j:p.j + 1])[:, 0]
            for p in parts if len(p.idx)]
    y = np.concatenate([p.sig.y[p.idx, p.j] for p in parts if len(p.idx)])
    b.pred_ref = np.concatenate(pred)
    b.rmse_ref = fit.rms((b.pred_ref - y)[b.keep])


def _fit_joint(js: JointSamples, s: Settings, ref=None) -> JointResult:
    res = JointResult(js.joint, samples={"moving": js.moving, "dropped": dict(js.dropped),
                                         "sweeps": dict(js.sweeps), "max_speed": js.max_speed})
    if js.max_speed < s.min_velocity or js.moving < s.min_samples:
        res.warnings.append(f"never moves (max |qd| = {js.max_speed:.3g} rad/s, {js.moving} samples "
                            f"above {s.min_velocity:g} rad/s): not identified")
        return res
    branch = {d: _split(js, sign) for d, sign in (("pos", 1.0), ("neg", -1.0))}
    for d, sym in (("pos", "+"), ("neg", "-")):
        count = sum(len(p.idx) for p in branch[d].parts)
        if count < s.min_samples:
            res.warnings.append(f"only {count} usable samples in the {sym} direction (needs "
                                f"{s.min_samples}; it moves the other way only, or too briefly): "
                                "not identified")
            return res
    for d, sym in (("pos", "+"), ("neg", "-")):
        if js.sweeps[d] < s.min_sweeps:
            res.warnings.append(f"too few velocity reversals: {js.sweeps[d]} sweep(s) in the {sym} "
                                f"direction (fewer than {s.min_sweeps}); angle and velocity dependence "
                                "are hard to tell apart, the coefficients are unreliable")
    for d in ("pos", "neg"):
        b = fit.fit_branch(d, branch[d].parts, mad_k=s.mad_k, v_lo=s.min_velocity)
        if ref is not None:
            _reference(b, branch[d].parts, ref)
        setattr(res, d, b)
        bj = branch[d]
        res.rows[d] = {k: bj.gather(k) for k in ("t", "q", "qd", "y")}
        res.rows[d]["rec"] = bj.recording_index()
    res.identified = True
    for b in res.branches():
        res.warnings += branch_warnings(b)
    return res


def branch_warnings(b: fit.BranchFit) -> list[str]:
    """What the data do not determine on one branch (identifiability, not data errors)."""
    sym = "+" if b.direction == "pos" else "-"
    out = []
    if b.confounding >= CONFOUNDING:
        out.append(f"{sym} direction: velocity and angle dependence are confounded in this data "
                   f"(canonical correlation {b.confounding:.4f} >= {CONFOUNDING}; qd is almost a function "
                   "of q along the recorded motion, e.g. one sinusoid or one ramp acceleration): the split "
                   "between a, c, d and e..h is arbitrary and the fit holds along this motion only. Record "
                   "sweeps at two or more speeds/accelerations, or add excitation runs")
    span = b.angle_range[1] - b.angle_range[0]
    if span < np.pi:
        out.append(f"{sym} direction covers only {span:.2f} rad of angle (< pi): e..h are correlated "
                   "with b and with each other; the angle part is unreliable outside "
                   f"[{b.angle_range[0]:.2f}, {b.angle_range[1]:.2f}] rad")
    if b.d_at_bound:
        vs = 1.0 / np.sqrt(b.coef["d"])
        what = ("above the fastest data: the exp term acts as a velocity curvature, only b + c and "
                "c*d are determined" if b.d_at_bound == "low" else
                "below the slowest data: c is not determined (exp(-d qd^2) ~ 0 on all samples)")
        out.append(f"{sym} direction: the Stribeck velocity 1/sqrt(d) = {vs:.3g} rad/s ended on the edge "
                   f"of its search range, {what}")
    return out


def _bursts(t, rec, big, gap: float, paths) -> list[dict]:
    """Runs of large residual (samples closer than ``gap`` s joined): recording, start, end."""
    out = []
    for r in np.unique(rec[big]):
        tt = np.sort(t[big & (rec == r)])
        start = prev = tt[0]
        for x in list(tt[1:]) + [None]:
            if x is not None and x - prev <= gap:
                prev = x
                continue
            out.append({"recording": paths[r], "index": int(r), "start": float(start), "end": float(prev)})
            if x is not None:
                start = prev = x
    return out


def _jerk_level(js: JointSamples, s: Settings) -> float:
    """95th percentile of |jerk| over the joint's moving samples (all recordings)."""
    vals = [np.abs(p.sig.jerk[np.abs(p.sig.qd[:, p.j]) >= s.min_velocity, p.j]) for p in js.parts]
    vals = np.concatenate(vals) if vals else np.zeros(0)
    return float(np.percentile(vals, 95)) if vals.size else 0.0


def identify_joint(js: JointSamples, s: Settings, paths: list[str], ref=None) -> JointResult:
    """Fit one joint; detect residual bursts (contact), exclude them and refit."""
    res = _fit_joint(js, s, ref)
    if not res.identified:
        return res
    rec_of_part = [p.sig.index for p in js.parts]
    t = np.concatenate([res.rows[d]["t"] for d in ("pos", "neg")])
    rec = np.concatenate([np.asarray(rec_of_part)[res.rows[d]["rec"]] for d in ("pos", "neg")])
    y = np.concatenate([res.rows[d]["y"] for d in ("pos", "neg")])
    e = np.concatenate([b.pred - res.rows[b.direction]["y"] for b in (res.pos, res.neg)])
    sigma = fit.MAD_SIGMA * np.median(np.abs(e - np.median(e)))
    big = (np.abs(e) > BURST_K * sigma) & (np.abs(e) > BURST_FLOOR * fit.rms(y))
    if not big.any():
        return res
    bursts = _bursts(t, rec, big, s.window, paths)
    for b in bursts:
        m = big & (rec == b["index"]) & (t >= b["start"]) & (t <= b["end"])
        b["peak"] = float(np.max(np.abs(e[m])))
        b["samples"] = int(m.sum())
    jerk_p95 = _jerk_level(js, s)
    for b in bursts:
        sig = js.parts[b["index"]].sig
        w = (sig.t >= b["start"] - s.filter_tau) & (sig.t <= b["end"] + s.filter_tau)
        b["jerk_ratio"] = float(np.max(np.abs(sig.jerk[w, js.index])) / jerk_p95) if jerk_p95 > 0 else 0.0
        b["at_acceleration_jump"] = b["jerk_ratio"] > JERK_JUMP
    peak = float(np.max(np.abs(e[big])))
    frac = float(big.mean())
    masks = []
    for p, r in zip(js.parts, rec_of_part):   # exclude each burst with a margin of one window
        tp = p.sig.t[p.idx]
        m = np.ones(len(tp), dtype=bool)
        for b in bursts:
            if b["index"] == r:
                m &= ~((tp >= b["start"] - s.window) & (tp <= b["end"] + s.window))
        masks.append(m)
    excluded = int(sum((~m).sum() for m in masks))
    refit = _fit_joint(js.restrict(masks), s, ref)
    if not refit.identified:
        res.warnings.append(f"{len(bursts)} residual burst(s) up to {peak:.3g} N·m: without them "
                            "too little data is left to refit; the fit includes them and is unreliable")
        res.bursts = bursts
        return res
    where = "; ".join(f"{Path(b['recording']).name} t={b['start']:.2f}-{b['end']:.2f} s" for b in bursts[:5])
    more = f" (+{len(bursts) - 5} more)" if len(bursts) > 5 else ""
    jumps = sum(b["at_acceleration_jump"] for b in bursts)
    if frac >= 0.05:
        kind = "the model does not explain this much of the data (contact, payload, wrong URDF?)"
    elif jumps == len(bursts):
        kind = ("all at acceleration jumps (|jerk| > "
                f"{JERK_JUMP:g}x its 95th percentile): an inertia error of the model (rotor inertia?) "
                "rather than contact?")
    else:
        kind = ("contact in the recording?" + (f" ({jumps} of them at acceleration jumps: inertia "
                                               "error?)" if jumps else ""))
    refit.warnings.append(f"{len(bursts)} residual burst(s) up to {peak:.3g} N·m "
                          f"({peak / max(sigma, 1e-12):.0f}x the robust residual scale; {100 * frac:.1f}% "
                          f"of the samples) at {where}{more}: {kind} These {excluded} samples were "
                          "excluded and the joint refitted")
    refit.bursts = bursts
    refit.samples["burst_excluded"] = excluded
    return refit


# ---------------------------------------------------------------------------
# outputs
# ---------------------------------------------------------------------------
def friction_params(base: Params, joint_names: list[str], results: list[JointResult], active: str,
                    urdf_friction: dict[str, tuple[float, float]], provenance: dict) -> Params:
    """The input parameter file with each identified joint's friction replaced by ``active``."""
    p = base.copy()
    p.joints = list(joint_names)
    done = {r.joint for r in results if r.identified}
    p.effects = [e for e in p.effects if not (e.effect in FRICTION_EFFECTS and e.joint in done)]
    for r in results:
        if not r.identified:
            continue
        if active == "stribeck_fourier":
            vals = {f"{k}_{b.direction}": b.coef[k] for b in r.branches() for k in fit.COEFS}
            p.set_effect("stribeck_fourier", r.joint, vals)
            fc, fv = urdf_friction.get(r.joint, (0.0, 0.0))
            # the URDF's <dynamics> would add to eq. 17: override them with zeros
            if fc:
                p.set_effect("coulomb_friction", r.joint, {"fc": 0.0})
            if fv:
                p.set_effect("viscous_friction", r.joint, {"fv": 0.0})
        else:
            p.set_effect("coulomb_friction", r.joint, {"fc_pos": r.pos.fc, "fc_neg": r.neg.fc})
            p.set_effect("viscous_friction", r.joint, {"fv_pos": r.pos.fv, "fv_neg": r.neg.fv})
    p.extra["identification"] = provenance
    return p


def summary_dict(results: list[JointResult], settings: Settings, active: str, recordings: list[str],
                 urdf: str, params: str | None, global_warnings: list[str]) -> dict:
    rmse = {"stribeck_fourier": {}, "coulomb_viscous": {}}
    if any(b.rmse_ref is not None for r in results for b in r.branches()):
        rmse["reference"] = {}
    joints = {}
    for r in results:
        j = {"identified": r.identified, "warnings": list(r.warnings), "samples": r.samples,
             "bursts": r.bursts}
        if r.identified:
            rmse["stribeck_fourier"][r.joint] = {b.direction: b.rmse for b in r.branches()}
            rmse["coulomb_viscous"][r.joint] = {b.direction: b.rmse_cv for b in r.branches()}
            if "reference" in rmse:
                rmse["reference"][r.joint] = {b.direction: b.rmse_ref for b in r.branches()}
            for b in r.branches():
                j[b.direction] = {
                    "stribeck_fourier": b.coef, "stderr": b.stderr,
                    "coulomb_viscous": {"fc": b.fc, "fv": b.fv},
                    "rmse": {"stribeck_fourier": b.rmse, "coulomb_viscous": b.rmse_cv,
                             **({} if b.rmse_ref is None else {"reference": b.rmse_ref})},
                    "rmse_reduction": 1.0 - b.rmse / b.rmse_cv if b.rmse_cv > 0 else None,
                    "samples": b.samples, "mad_outliers": b.outliers,
                    "confounding": b.confounding, "d_at_bound": b.d_at_bound,
                    "velocity_range": b.velocity_range, "angle_range": b.angle_range}
        joints[r.joint] = j
    return {
        "rmse": rmse,
        "units": {"rmse": "N.m", "a": "N.m.s/rad", "b,c,e,f,g,h,fc": "N.m", "d": "s2/rad2",
                  "fv": "N.m.s/rad"},
        "active_model": active,
        "identified": [r.joint for r in results if r.identified],
        "not_identified": [r.joint for r in results if not r.identified],
        "joints": joints,
        "warnings": {r.joint: r.warnings for r in results if r.warnings},
        "global_warnings": global_warnings,
        "settings": {"filter_tau": settings.filter_tau, "filter": "eq. 19 first order, forward-backward"
                     if settings.method == "model" else "eq. 19 first order, causal (observer)",
                     "method": settings.method, "min_velocity": settings.min_velocity,
                     "reversal_window": settings.window, "accel_factor": settings.accel_factor,
                     "jerk_factor": settings.jerk_factor, "mad_k": settings.mad_k,
                     "min_samples": settings.min_samples, "min_sweeps": settings.min_sweeps},
        "recordings": recordings, "urdf": urdf, "params": params,
    }


def identify(urdf, params, recordings, out_dir, *, settings: Settings | None = None,
             active: str = "stribeck_fourier", plot: bool = True, progress: bool = True,
             quiet: bool = False, reference=None, command: str | None = None, validate=(),
             force: bool = False) -> dict:
    """Identify the friction of every joint that moves; write the outputs; return the summary.

    ``validate``: held-out recordings on which the observer residual is compared
    without compensation, with the identified friction and (if given) with the
    ``reference`` parameter file.
    """
    s = settings or Settings()
    if s.method not in METHODS:
        raise ModelError(f"unknown method {s.method!r} (known: {', '.join(METHODS)})")
    if active not in MODELS:
        raise ModelError(f"unknown friction model {active!r} (known: {', '.join(MODELS)})")
    if not s.filter_tau >= 0:
        raise ModelError(f"--filter-tau must be >= 0, got {s.filter_tau}")
    if not recordings:
        raise ModelError("no recordings given")
    base = load_params(params) if params is not None else Params()
    model = load_model(urdf, base)
    model.require_observer_expressible("identify")
    recs = [read_recording(p, model.n) for p in recordings]
    held_out = [read_recording(p, model.n) for p in validate]
    gw = [w for r in recs + held_out for w in r.warnings]
    refuse_implausible(recs + held_out, force, "identify")    # one error line, before any warning
    if not quiet:
        warn(gw)
    paths = [str(p) for p in recordings]
    it = bar(recs, total=len(recs), desc="filter + model torque", unit="rec") if progress else recs
    sigs = [signals(model, rec, s) for rec in it]
    for i, sig in enumerate(sigs):
        sig.index = i
    ref = load_model(urdf, reference) if reference is not None else None
    results = []
    names = model.joint_names
    it = bar(range(model.n), total=model.n, desc="fit", unit="joint") if progress else range(model.n)
    for j in it:
        results.append(identify_joint(joint_samples(sigs, j, names[j], s), s, paths, ref))
    if not any(r.identified for r in results):
        why = "; ".join(f"{r.joint}: {r.warnings[-1]}" for r in results)
        raise IdentifyError(f"no joint could be identified ({why})")
    if not quiet:
        for r in results:
            for w in r.warnings:
                print(f"cobot-observer: warning: {r.joint}: {w}", file=sys.stderr)
    from cobot_observer_core.dynamics import read_urdf_joints
    uj = read_urdf_joints(urdf)
    urdf_friction = {n: (uj[n].friction, uj[n].damping) for n in names if n in uj}
    provenance = {"tool": "cobot-observer identify", "active_model": active,
                  "method": s.method, "filter_tau": s.filter_tau,
                  "recordings": [Path(p).name for p in paths],
                  "identified": [r.joint for r in results if r.identified],
                  "note": "friction of joints not identified is as in the input parameter file"}
    out_params = friction_params(base, names, results, active, urdf_friction, provenance)
    load_model(urdf, out_params)     # the written file must load (FMUs, observe, plant)
    summary = summary_dict(results, s, active, paths, str(urdf), None if params is None else str(params), gw)
    summary["reference"] = None if reference is None else str(reference)
    summary["command"] = command
    val = validation(urdf, base, out_params, None if reference is None else load_params(reference), held_out)
    summary["validation"] = {Path(k).name: {v: {m: dict(zip(names, map(float, x[m]))) for m in ("rms", "peak")}
                                            for v, x in d.items()} for k, d in val.items()}
    with staged_output(out_dir) as stage:
        save_params(out_params, stage / "friction.json")
        write_table(stage / "table.csv", results)
        write_json(stage / "summary.json", summary)
        (stage / "report.md").write_text(report_md(summary, results))
        if plot:
            from .plots import plot_joint, plot_overview
            for r in results:
                if r.identified:
                    plot_joint(stage / f"friction_{r.joint}.png", r, active)
            plot_overview(stage / "friction_velocity.png", results)
            from ..plots import plot_signals
            for rec in held_out:
                d = val[rec.path]
                plot_signals(stage / f"validation_{Path(rec.path).stem}.png", rec.time,
                             {k: v["r"] for k, v in d.items()}, names,
                             f"held-out {Path(rec.path).name}: observer residual r by friction model "
                             f"(RMS: " + ", ".join(f"{k} {np.sqrt(np.mean(v['r'] ** 2)):.3g}" for k, v in d.items())
                             + " N·m over all joints)")
    return summary


def validation(urdf, base: Params, identified: Params, reference: Params | None, recs) -> dict:
    """Observer residual on held-out recordings: none / identified / reference compensation."""
    from cobot_observer_core import run_offline
    variants = {"no compensation": (base, False), "identified": (identified, True)}
    if reference is not None:
        variants["reference"] = (reference, True)
    out = {}
    for rec in recs:
        out[rec.path] = {}
        for name, (p, comp) in variants.items():
            p = p.copy()
            p.observer["friction_compensation"] = comp
            r = run_offline(load_model(urdf, p), rec.time, rec.q, rec.qd, rec.tau).r
            out[rec.path][name] = {"r": r, "rms": np.sqrt(np.mean(r ** 2, axis=0)),
                                   "peak": np.max(np.abs(r), axis=0)}
    return out


__all__ = ["MODELS", "IdentifyError", "JointResult", "Settings", "identify"]
