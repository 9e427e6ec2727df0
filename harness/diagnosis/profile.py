"""Profiled trials: a joint's candidate scored with the arm-wide nonlinear terms refitted around it.

Greedy selection fits an arm-wide nonlinear effect (payload, delay) before the joint effects that
share its torque exist: a payload accepted first absorbs a gravity joint's torque offset, and the
offset then looks like a position ripple (the payload's gravity-shaped error) — two wrong findings
and a biased mass. Profiling re-estimates those nonlinear parameters *with* the candidate in the
model (a coordinate refit, like :func:`polish` in the final model), so the candidate is scored as it
would be in the joint model; the best few trials of a step are re-ranked on their profiled scores.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from .fitting import Term, fit_candidate, solve, weighted_sse

#: how many of a step's best-ranked trials are profiled (the rest keep their plain score)
TOP = 6
#: terms with more nonlinear parameters than this (the whole arm's 10 per link) are not refitted around
#: each profiled trial, only after every step (Selector.repolish): one such refit costs a whole step
MAX_PROFILED = 10


def arm_nonlinear(terms: list[Term]) -> list[int]:
    """Indices of terms with only nonlinear parameters that act on several joints (payload, delay, link
    inertials): a fixed torque in a trial, refitted around the best few (their torque is no longer right
    once an effect on a joint they load enters)."""
    return [k for k, t in enumerate(terms)
            if t.cand.nl_names and not t.cand.lin_names and len(t.cand.joints) > 1
            and len(t.cand.nl_names) <= MAX_PROFILED]


def varpro(terms: list[Term], k: int, e, w, rows, J) -> np.ndarray:
    """Term k's nonlinear parameters refined jointly with every linear parameter of the model
    (variable projection: for each trial value the linear ones are solved exactly), from its current value."""
    t = terms[k]
    lb = np.array([b[0] for b in t.cand.nl_bounds]) if t.cand.nl_bounds else -np.inf
    ub = np.array([b[1] for b in t.cand.nl_bounds]) if t.cand.nl_bounds else np.inf
    x0 = np.clip(np.asarray(t.nl, dtype=float), lb, ub)

    def resid(x):
        trial = terms[:k] + [Term(t.cand, x)] + terms[k + 1:]
        f = solve(trial, e, w, rows, J)
        return ((e - f.pred)[rows][:, J] * w[J]).reshape(-1)
    try:
        res = least_squares(resid, x0, bounds=(lb, ub), x_scale=np.maximum(np.abs(x0), 0.05), max_nfev=40,
                            diff_step=1e-4)
        return res.x
    except ValueError:
        return x0


def polish(terms: list[Term], e, w, rows, J, only: list[int] | None = None) -> list[Term]:
    """One coordinate pass: refit each term's nonlinear parameters with all the others in the model.

    (During the selection a nonlinear term was fitted before the later ones existed.)
    Kept only where the fit-data cost does not get worse and the result stays physical.
    ``only``: the indices to refit (default: every term with nonlinear parameters).
    """
    terms = list(terms)
    for k, t in enumerate(terms):
        if not t.cand.nl_names or (only is not None and k not in only):
            continue
        others = terms[:k] + terms[k + 1:]
        base = solve(terms, e, w, rows, J)
        tries = [fit_candidate(t.cand, others, e, w, rows, J)]
        if not t.cand.lin_names and not hasattr(t.cand, "refine"):   # payload, delay: also the joint refine
            # (a link inertial's own refine is already a variable projection of the linear terms)
            nl = varpro(terms, k, e, w, rows, J)
            tries.append(solve(others + [Term(t.cand, nl)], e, w, rows, J))
        best = min((f for f in tries if f.physical()), key=lambda f: weighted_sse(f, e, w, rows), default=None)
        if best is not None and weighted_sse(best, e, w, rows) <= weighted_sse(base, e, w, rows):
            terms[k] = Term(t.cand, best.terms[-1].nl)
    return terms


def profiled_model(selector, model: list[Term], tr, w) -> list[Term] | None:
    """The model with the trial's term, arm-wide nonlinear terms refitted; None if nothing to refit."""
    idx = [k for k in arm_nonlinear(model) if set(model[k].cand.joints.tolist()) & set(tr.cand.joints.tolist())]
    if not idx or len(tr.cand.joints) > 1:
        return None
    J = np.arange(selector.ctx.n)
    return polish(model + [tr.term], selector.e, w, selector.fit_rows, J, only=idx)


def rerank(selector, trials: list, model: list[Term], pred_cur: np.ndarray, w) -> list:
    """The step's trials with the TOP best (by plain gain) replaced by their profiled versions."""
    if not arm_nonlinear(model):
        return trials
    out = list(trials)
    order = sorted(range(len(trials)), key=lambda i: -trials[i].gain)[:TOP]
    for i in order:
        terms = profiled_model(selector, model, trials[i], w)
        if terms is None:
            continue
        J = np.arange(selector.ctx.n)
        fit = solve(terms, selector.e, w, selector.fit_rows, J)      # the candidate's term is last
        new = selector.score(trials[i].cand, fit, pred_cur, w, J)
        new.profiled_nl = [(k, terms[k].nl) for k in arm_nonlinear(model)
                           if set(model[k].cand.joints.tolist()) & set(trials[i].cand.joints.tolist())]
        out[i] = new
    return out


def adopt(model: list[Term], tr) -> None:
    """Accepting a profiled trial: the model's arm-wide terms take its refitted nonlinear parameters
    (in place: the selection's accepted list holds the same terms)."""
    for k, nl in tr.profiled_nl or []:
        model[k].nl = nl
