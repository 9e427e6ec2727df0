"""From the selected effects to findings: final joint refit, uncertainty,
leave-one-out held-out RMSE per finding, where it acts, one sentence each."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from cobot_observer_core import effects as fx

from .acceptance import dissipation, dissipation_problem, harm_p
from .library import Context
from .locate import regions, windows
from .report import sentence
from .profile import polish
from .selection import Fit, Selection, Selector, Term, magnitude_problem, solve, uncertainty


@dataclass
class Final:
    fit: Fit
    weights: np.ndarray
    findings: list[dict]
    rmse_before: dict[str, float]
    rmse_after: dict[str, float]
    dropped: list[dict]            # accepted in the selection, removed by the final refit's check


def final_model(sel: Selection, selector: Selector) -> Final:
    ctx, e = selector.ctx, selector.e
    names, n = ctx.names, ctx.n
    fit_rows = selector.fit_rows
    J = np.arange(n)
    terms = list(sel.accepted)
    dropped: list[dict] = []
    while True:
        w = selector.weights(np.zeros_like(e))
        for _ in range(2):                       # feasible weighted LS: weights from the fitted residual
            fit = solve(terms, e, w, fit_rows, J)
            w = selector.weights(fit.pred)
        terms = polish(terms, e, w, fit_rows, J)
        fit = solve(terms, e, w, fit_rows, J)
        unc = uncertainty(fit, e, w, fit_rows, selector.hac) if terms else []
        bad = final_check(selector, terms, fit, unc, w)
        if bad is None:
            break
        k, why = bad                              # rules (d), (e) in the final model: drop, refit
        t = terms.pop(k)
        dropped.append({"key": t.cand.key, "effect": t.cand.effect, "joint": t.cand.joint_name, "reason": why})
    before = {names[j]: selector.rmse(np.zeros_like(e), j) for j in range(n)}
    after = {names[j]: selector.rmse(fit.pred, j) for j in range(n)}
    findings = []
    for k, t in enumerate(terms):
        others = solve(terms[:k] + terms[k + 1:], e, w, fit_rows, J) if len(terms) > 1 else None
        pred_wo = np.zeros_like(e) if others is None else others.pred
        f = _finding(ctx, selector, t, k, fit, unc[k], pred_wo, before)
        f["also_consistent_with"] = sel.alternatives.get(t.cand.key, [])
        if t.cand.key in sel.classes:                 # its equivalence class on this data
            f["equivalent"] = sel.class_of(t.cand.key)
        if f.get("equivalent") or f["also_consistent_with"]:
            f["explanation"] = sentence(f)       # the class in its words (Diagnosis.equivalence, report._member)
        f["worse_within_tolerance"] = [
            {"joint": names[j], "without": selector.rmse(pred_wo, j), "with": selector.rmse(fit.pred, j),
             "tolerance": selector.harm_tolerance(j),
             "p_worse": harm_p(e, pred_wo, fit.pred, selector.test_rows, j, selector.hac)}
            # rises below 1e-9 relative are floating-point round-off of the joint refit, not changes
            for j in range(n) if selector.rmse(fit.pred, j) > selector.rmse(pred_wo, j) * (1 + 1e-9)]
        findings.append(f)
    findings.sort(key=lambda f: -f["torque_explained"])      # largest first: what the sentence states
    return Final(fit, w, findings, before, after, dropped)


def final_check(selector: Selector, terms: list[Term], fit: Fit, unc: list[dict], w) -> tuple[int, str] | None:
    """Rules (c), (c'), (d) and (e) of the selection on the final joint refit: the failing term
    that explains least (its index and why), or None when every term passes."""
    e, n = selector.e, selector.ctx.n
    J = np.arange(n)
    fails = []
    for k, t in enumerate(terms):
        pred_wo = (solve(terms[:k] + terms[k + 1:], e, w, selector.fit_rows, J).pred if len(terms) > 1
                   else np.zeros_like(e))
        wo = [selector.rmse(pred_wo, j) for j in range(n)]
        wi = [selector.rmse(fit.pred, j) for j in range(n)]
        worse = selector.harm(pred_wo, fit.pred)             # rule (d): beyond the floor and significant
        physical = t.cand.physical(fit.term_params(k))
        why = (f"in the final refit it makes the held-out RMSE worse: {', '.join(worse)}" if worse
               else "in the final refit its parameters are not physical: " + ", ".join(
                   f"{a} = {b}" for a, b in fit.term_params(k).items()) if not physical
               else dissipation_problem(selector.ctx, fit, t.cand)
               or magnitude_problem(t.cand, fit.term_params(k), unc[k]))
        if why is not None:
            fails.append((sum(a * a - b * b for a, b in zip(wo, wi)), k, why))
    if not fails:
        return None
    _, k, why = min(fails)
    return k, why


def _finding(ctx: Context, sel: Selector, t: Term, k: int, fit: Fit, unc: dict, pred_wo, nominal) -> dict:
    names = ctx.names
    cand = t.cand
    p = fit.term_params(k)
    own = cand.joints
    rb = {names[j]: sel.rmse(pred_wo, j) for j in own}
    ra = {names[j]: sel.rmse(fit.pred, j) for j in own}
    explained = math.sqrt(max(0.0, sum(rb[x] ** 2 - ra[x] ** 2 for x in rb)))
    contrib = fit.contrib[k]
    rows = ctx.ds.valid
    main = int(own[np.argmax([np.mean(contrib[rows, j] ** 2) for j in own])])
    share = ((rb[names[main]] ** 2 - ra[names[main]] ** 2) / nominal[names[main]] ** 2
             if nominal[names[main]] > 0 else None)
    cov = unc.pop("_cov", None)
    z = unc.pop("_crit", 1.96)                        # fixed-b critical value of the 95 % interval
    uncertainty = {key: {"std": s, "ci95": [_v(p, key) - z * s, _v(p, key) + z * s]}
                   for key, s in unc.items()}
    if hasattr(cand, "interval_of"):     # a parameter the sandwich cannot bound (payload_change's time)
        uncertainty.update(cand.interval_of(p))
    derived = _derived(cand, p, cov)
    label = cand.variable()[0]
    f = {"effect": cand.effect, "joint": cand.joint_name, "parameters": p, "uncertainty": uncertainty,
         # one number for an effect on one joint; per joint for one that loads several (arm, link inertial)
         "rmse_before": rb[names[main]] if len(own) == 1 else rb,
         "rmse_after": ra[names[main]] if len(own) == 1 else ra,
         "where": {"joint": names[main], "variable": label,
                   "regions": regions(ctx.ds, ctx.G, contrib, rows, main)[:3],
                   "windows": windows(ctx.ds, contrib, rows, main)},
         "explanation": "", "torque_explained": explained,
         "explained_fraction": share, "derived": derived, "previous": cand.existing() or None,
         "key": cand.key}
    if hasattr(cand, "entries"):                    # one finding, several parameter-file entries (whole arm)
        f["entries"] = cand.entries(p)
    if fx.EFFECTS[cand.effect].kind == "friction" and cand.joint is not None:
        P, D = dissipation(ctx, fit, cand.joint)      # rule (c'): the joint's total friction, with it
        f["dissipation"] = {"joint": cand.joint_name, "mean_power": P, "dissipated_share": D}
    f["explanation"] = sentence(f)
    return f


def _v(p: dict, key: str) -> float:
    if "[" in key:
        base, i = key[:-1].split("[")
        return float(p[base][int(i)])
    return float(p[key])


def _derived(cand, p: dict, cov) -> dict:
    """Amplitudes of a ripple (with delta-method std) and changes w.r.t. the nominal model."""
    out = {}
    old = cand.existing()
    spec = fx.EFFECTS[cand.effect]
    for key in spec.diagnosis.changes:
        if key in p:
            out[f"change_{key}"] = p[key] - float(old[key] if key in old else spec.default[key])
    if hasattr(cand, "derived"):                 # e.g. a link inertial: its link, COM shift
        out.update(cand.derived(p, cov))
    if spec.diagnosis.amplitudes and cov is not None:
        keys, C, _ = cov
        idx = {k: i for i, k in enumerate(keys)}
        for name, (a, b) in spec.diagnosis.amplitudes:
            if a in idx and b in idx:
                x, y = p[a], p[b]
                A = math.hypot(x, y)
                g = np.zeros(len(keys))
                if A > 0:
                    g[idx[a]], g[idx[b]] = x / A, y / A
                out[name] = A
                out[name + "_std"] = float(math.sqrt(max(0.0, g @ C @ g)))
    return out
