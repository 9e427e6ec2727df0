"""The final model in the frame of its arm-wide measurement effects (time_delay, torque_lag).

A delay or lag of the torque signal acts on *every* torque the model predicts: the sensor shows
s0 M_d[tau_phys + sum_k C_k theta_k], M_d the delay (or lag). The selection fits the delay as a change of the
nominal torque only, s0 (M_d - M_0) tau_phys, while the other candidates' columns stay at the nominal
M_0: a Coulomb friction accepted with an 8 ms delay is then fitted (and written) 8 ms out of step, the
written parameter file no longer reproduces the fit (by 0.023 N·m in that case) and the friction joint keeps
part of its residual. Here the accepted arm-wide measurement terms are made part of the nominal model
(a second :class:`.library.Context` whose columns all carry M_d) and the other accepted terms are refitted
there by the same final refit; the measurement terms keep their fitted values and findings. The written file
is then exactly the model that was fitted.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from cobot_observer_core import effects as fx
from cobot_observer_core import load_model

from .findings import Final, final_model
from .report import sentence
from .fitting import Fit, Term
from .library import Context, build_library
from .selection import Selection, Selector
from .signals import Options

#: the effect whose regressor is the model's own transmitted torque (refitted in the written model's frame)
LOAD = "load_dependent_friction"
#: Diagnosis groups whose candidate transforms every model torque column (an arm-wide measurement effect)
ARM_MEASUREMENT = ("delay", "lag")


def _measurement(term: Term) -> bool:
    spec = fx.EFFECTS[term.cand.effect]
    return term.cand.joint is None and spec.diagnosis is not None and spec.diagnosis.group in ARM_MEASUREMENT


def in_measurement_frame(ctx: Context, sel: Selection, final: Final, selector: Selector,
                         opt: Options) -> tuple[Selection, Final]:
    """(sel, final) with the other accepted terms refitted under the accepted delay/lag (unchanged without one).

    The returned Final's prediction is relative to ``ctx.e`` (the nominal model's residual), as before: the
    measurement terms' change of the nominal torque plus the other terms refitted in their frame."""
    meas = [t for t in final.fit.terms if _measurement(t)]
    if not meas:
        return sel, final
    return refit_around(ctx, sel, final, selector, opt, meas)


def in_load_frame(ctx: Context, sel: Selection, final: Final, selector: Selector,
                  opt: Options) -> tuple[Selection, Final]:
    """(sel, final) with an accepted load-dependent friction refitted on the transmitted torque of the model
    it is written into (unchanged without one).

    Its regressor is the modelled transmitted torque (the law solved for it): during the selection that of the
    nominal model, in the written file that of the model with every other finding. Refitted with the others
    fixed in the nominal model, the file reproduces the fit exactly (a UR10e shoulder was 0.15 N·m off)."""
    load = [t for t in final.fit.terms if t.cand.effect == LOAD]
    if not load:
        return sel, final
    return refit_around(ctx, sel, final, selector, opt, [t for t in final.fit.terms if t.cand.effect != LOAD])


def refit_around(ctx: Context, sel: Selection, final: Final, selector: Selector, opt: Options,
                 fixed: list[Term]) -> tuple[Selection, Final]:
    """The final model with the ``fixed`` terms made part of the nominal model (as their findings write them)
    and the other accepted terms refitted there by the same final refit; the fixed terms keep their fitted
    values and findings. The written file is then exactly the model that was fitted."""
    terms = final.fit.terms
    keys = {t.cand.key for t in fixed}
    params = ctx.model.params.copy()
    if params.joints is None:
        params.joints = list(ctx.names)
    for f in final.findings:
        if f["key"] in keys:
            for joint, values in f.get("entries") or [(f["joint"], f["parameters"])]:
                params.set_effect(f["effect"], joint, values)
    ctx2 = Context(ctx.ds, load_model(ctx.model.urdf_path, params))
    others = [t for t in sel.accepted if t.cand.key not in keys]
    lib2 = {c.key: c for c in build_library(ctx2, tuple(sorted({t.cand.effect for t in others})), opt.max_delay)}
    keep = [t for t in others if t.cand.key in lib2]
    sel2 = replace(sel, accepted=[Term(lib2[t.cand.key], np.array(t.nl, dtype=float)) for t in keep])
    selector2 = Selector(ctx2, list(lib2.values()), opt)
    final2 = final_model(sel2, selector2)
    shift = ctx.e - ctx2.e                     # the fixed terms' change of the nominal torque
    pred = shift + final2.fit.pred
    fixed = [t for t in terms if t.cand.key in keys]
    old = {t.cand.key: (k, t) for k, t in enumerate(terms)}
    contrib = [final.fit.contrib[old[t.cand.key][0]] for t in fixed] + list(final2.fit.contrib)
    theta = [final.fit.theta[old[t.cand.key][0]] for t in fixed] + list(final2.fit.theta)
    fit = Fit(fixed + list(final2.fit.terms), theta, pred, contrib, final2.fit.joints)
    names = ctx.names
    for f in final2.findings:          # shares of the nominal model's residual, not of the frame's
        j = f["where"]["joint"]
        rb, ra = (f["rmse_before"], f["rmse_after"]) if not isinstance(f["rmse_before"], dict) else (
            f["rmse_before"][j], f["rmse_after"][j])
        nominal = final.rmse_before[j]
        f["explained_fraction"] = (rb ** 2 - ra ** 2) / nominal ** 2 if nominal > 0 else None
        f["explanation"] = sentence(f)
    findings = [f for f in final.findings if f["key"] in keys] + final2.findings
    findings.sort(key=lambda f: -f["torque_explained"])
    after = {names[j]: selector.rmse(pred, j) for j in range(ctx.n)}
    merged = Final(fit, final2.weights, findings, final.rmse_before, after, final.dropped + final2.dropped)
    sel_out = replace(sel, accepted=fixed + list(final2.fit.terms))
    return sel_out, merged
