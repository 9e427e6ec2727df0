"""Greedy forward selection of candidate effects under a held-out acceptance rule.

At every step each remaining candidate is fitted *together with* the effects
already accepted (weighted least squares on the fit rows; nonlinear parameters
by a grid and a bounded local refine, variable projection for the linear ones)
and scored on the held-out rows. The one with the largest noise-weighted
held-out gain is accepted by the rule (:data:`RULE`):

(a) practical size: on one of its joints the held-out RMSE drops by at least
    max(min_rel_gain * current RMSE, min_gain, noise_floor * in-band noise level);
(b) significance: the one-sided HAC forecast-encompassing test
    (:func:`.stats.encompassing`) of the held-out residual on the candidate's
    held-out prediction gives p * K < alpha, K = candidates tried in the step
    (Bonferroni). The Diebold-Mariano p value of the same comparison is
    reported too; it is not used because its variance is dominated by how the
    size of a real effect varies along the motion, not by noise;
(c) its parameters are physical (dissipative friction, inertia/mass >= 0, ...);
(d) no joint's held-out RMSE gets worse with it by more than :data:`HARM_FRACTION` of that
    joint's practical floor of (a) (a change too small to count as a gain cannot count as a
    loss either; the report lists every such tolerated worsening with its numbers);
(e) its size is resolved: the 95 % HAC interval of its magnitude parameter
    (:data:`MAGNITUDE`: the fitted change of a linear effect, the largest harmonic
    amplitude of a ripple, the mass of a payload, the delay) excludes zero.
    Parameters that only shape an effect (Stribeck velocity, payload centre of mass)
    are not tested: zero is a legitimate value for them, or none at all.

Candidates failing (d) or (e) are logged in ``steps`` with the reason; the next
best one is considered. The final joint refit (:mod:`.findings`) checks (d) and (e)
again and drops a finding that fails them there.

Ambiguity: another candidate that also passes, whose fitted torque correlates
with the best one's (|corr| >= ambiguity_corr) and over which the best one has
no significant held-out information (encompassing p >= alpha), is
*indistinguishable* on this data. If one has fewer parameters and the other
reproduces it on this data (Coulomb within Stribeck; an offset within a ripple
over a small angle range) the simpler is kept and the other listed as "also
consistent"; otherwise the step is reported as "ambiguous: X or Y", kept as a
nuisance term for the later steps, and not written to the parameter file.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from cobot_observer_core import effects as fx
from scipy.optimize import least_squares, minimize_scalar

from .library import NESTED, Candidate, Context, Payload, point_mass_params
from .signals import Options
from .stats import dm_test, encompassing, sandwich, weighted_corr

RULE = ("greedy forward selection on held-out data: at each step every remaining candidate is fitted (with the "
        "effects accepted so far) on the fit data and scored on the held-out data; the one with the largest "
        "noise-weighted held-out gain is accepted if (a) on one of its joints the held-out RMSE drops by "
        ">= max({rel:.0%} of that joint's current held-out RMSE, {abs:g} N·m, {nf:g} x the joint's in-band noise "
        "level), "
        "(b) the one-sided Harvey-Leybourne-Newbold forecast-encompassing test (held-out residual before "
        "regressed on the candidate's held-out prediction; Newey-West HAC variance, bandwidth >= {hac:g} s "
        "and >= the decorrelation lag; Student-t with T/L-1 dof) gives p x K < {alpha:g}, K = number of "
        "candidates tried in that step (Bonferroni), (c) its parameters are physical, (d) no joint's held-out "
        "RMSE gets worse with it by more than {harm:g} x that joint's practical floor of (a) (the report lists "
        "any smaller worsening it tolerates) and (e) the 95% HAC confidence interval of its magnitude (the fitted change of "
        "a linear effect, a ripple's largest harmonic amplitude, a payload's mass, a delay) excludes zero; "
        "repeat until none passes. The final joint refit of all accepted effects checks (d) and (e) again and "
        "drops an effect that fails them there. Two passing candidates are ambiguous when their held-out torques correlate with |r| >= {corr:g} "
        "and the better one carries no significant held-out information the other lacks (encompassing "
        "p >= {alpha:g}); a candidate with fewer parameters that the other reproduces on this data (e.g. "
        "Coulomb within Stribeck) is preferred instead.")


#: rule (d): a joint's held-out RMSE may rise by at most this fraction of its practical floor
#: max(min_gain, noise_floor * noise): below it the change is not resolved by the data
HARM_FRACTION = 0.1

#: z of the two-sided 95 % interval used by rule (e)
Z95 = 1.96


def magnitudes(cand: Candidate, p: dict, unc: dict) -> list[tuple[str, float, float]]:
    """Rule (e)'s tested quantities of a fitted candidate: (name, size, std).

    size is measured from the candidate's null (what the model has without it): for a
    linear effect the fitted change (the parameters at zero change are its null), for a
    ripple the largest harmonic amplitude of the change, for a payload its mass, for a
    delay the delay. Shape parameters (Stribeck velocity, centre of mass) are not tested.
    """
    spec = fx.EFFECTS[cand.effect]
    if hasattr(cand, "magnitudes"):             # the candidate knows its own null (link_inertial)
        return cand.magnitudes(p, unc)
    if cand.lin_names:
        lin0 = np.zeros(len(cand.lin_names))
        nl_now = _nl_of(cand, p)
        p0 = cand.parameters(lin0, nl_now)
        p1 = cand.parameters(lin0 + 1.0, nl_now)
        keys = [k for k in p0 if not isinstance(p0[k], list) and p1[k] != p0[k]]
        change = {k: float(p[k]) - float(p0[k]) for k in keys}
    else:
        keys = [k for k, v in p.items() if not isinstance(v, list)][:1]
        change = {k: float(p[k]) for k in keys}
    cov = unc.get("_cov")
    amps = spec.diagnosis.amplitudes if spec.diagnosis is not None else ()
    if amps and cov is not None:
        ck, C, _ = cov
        idx = {k: i for i, k in enumerate(ck)}
        out = []
        for name, (a, b) in amps:
            if a in change and b in change and a in idx and b in idx:
                x, y = change[a], change[b]
                A = math.hypot(x, y)
                g = np.zeros(len(ck))
                if A > 0:
                    g[idx[a]], g[idx[b]] = x / A, y / A
                out.append((name, A, float(math.sqrt(max(0.0, g @ C @ g)))))
        return [max(out, key=lambda m: m[1] - Z95 * m[2])] if out else []
    return [(k, change[k], float(unc.get(k, float("nan")))) for k in keys]


def _nl_of(cand: Candidate, p: dict) -> np.ndarray:
    """The nonlinear parameters of a candidate as fitted (those named in its parameter entry)."""
    vals = []
    for name in cand.nl_names:
        if name in p and not isinstance(p[name], list):
            vals.append(float(p[name]))
    return np.array(vals) if len(vals) == len(cand.nl_names) else np.zeros(len(cand.nl_names))


def magnitude_problem(cand: Candidate, p: dict, unc: dict) -> str | None:
    """None when every tested magnitude's 95 % interval excludes zero (rule (e)), else the reason."""
    for name, size, std in magnitudes(cand, p, unc):
        if not math.isfinite(std):
            return f"{name}: no confidence interval (its standard error is not finite)"
        if abs(size) <= Z95 * std:
            return (f"{name}: the 95% interval {size - Z95 * std:.3g} .. {size + Z95 * std:.3g} "
                    f"includes zero (the fitted size is not resolved by the data)")
    return None


def rule_text(opt: Options) -> str:
    return RULE.format(harm=HARM_FRACTION, rel=opt.min_rel_gain, abs=opt.min_gain, hac=opt.hac_min_window, alpha=opt.alpha,
                       corr=opt.ambiguity_corr, nf=opt.noise_floor)


@dataclass
class Term:
    cand: Candidate
    nl: np.ndarray


@dataclass
class Fit:
    terms: list[Term]
    theta: list[np.ndarray]        # linear parameters per term
    pred: np.ndarray               # (N, n) predicted torque change of all terms
    contrib: list[np.ndarray]      # (N, n) per term
    joints: np.ndarray             # joints the fit was made on

    def term_params(self, k: int) -> dict:
        t = self.terms[k]
        return t.cand.parameters(self.theta[k], t.nl)

    def physical(self) -> bool:
        return all(t.cand.physical(self.term_params(k)) for k, t in enumerate(self.terms))


def solve(terms: list[Term], e: np.ndarray, w: np.ndarray, rows: np.ndarray, J: np.ndarray) -> Fit:
    """Weighted least squares of all terms' linear parameters on joints J (nonlinear ones fixed).

    Normal equations of the column-scaled system, solved with a rank-revealing
    lstsq (near-collinear columns get the minimum-norm solution instead of blowing up).
    They are summed joint by joint over the terms that have columns on that joint (a per-joint
    candidate's columns are zero on the other joints), which is the same system without stacking
    every term's (rows x joints) block.
    """
    N, n = e.shape
    designs = [t.cand.design(t.nl) for t in terms]
    p = [C.shape[2] for _, C in designs]
    off = np.concatenate([[0], np.cumsum(p)]).astype(int)
    where = [None if t.cand.joint is None or not hasattr(t.cand, "joints") else set(t.cand.joints.tolist())
             for t in terms]
    active = [[j for j in J.tolist() if where[k] is None or j in where[k]] for k in range(len(terms))]
    base = np.zeros((N, n))
    for b, _ in designs:
        if b is not None:
            base[:, J] += b[:, J]
    theta_all = np.zeros(int(off[-1]))
    if off[-1]:
        P = int(off[-1])
        AtA, Aty = np.zeros((P, P)), np.zeros(P)
        r = e[rows] - base[rows]
        for j in J.tolist():
            idx = [k for k in range(len(terms)) if p[k] and j in active[k]]
            if not idx:
                continue
            sl = np.concatenate([np.arange(off[k], off[k + 1]) for k in idx])
            Aj = np.concatenate([designs[k][1][rows, j, :] for k in idx], axis=1) * w[j]
            AtA[np.ix_(sl, sl)] += Aj.T @ Aj
            Aty[sl] += Aj.T @ (r[:, j] * w[j])
        scale = np.sqrt(np.diag(AtA))
        scale[scale == 0] = 1.0
        theta_all = np.linalg.lstsq(AtA / np.outer(scale, scale), Aty / scale, rcond=1e-10)[0] / scale
    pred = np.zeros((N, n))
    theta, contrib = [], []
    for k, (b, C) in enumerate(designs):
        th = theta_all[off[k]:off[k + 1]]
        c = np.zeros((N, n))
        if b is not None:
            c[:, J] += b[:, J]
        if p[k] and active[k]:
            c[:, active[k]] += C[:, active[k], :] @ th
        pred += c
        theta.append(th)
        contrib.append(c)
    return Fit(terms, theta, pred, contrib, J)


def weighted_sse(fit: Fit, e, w, rows) -> float:
    J = fit.joints
    r = (e - fit.pred)[rows][:, J] * w[J]
    return float(np.sum(r * r))


def fit_candidate(cand: Candidate, accepted: list[Term], e, w, rows, J, pred_cur=None) -> Fit:
    """Fit cand with the accepted terms; its nonlinear parameters by grid + refine.

    A candidate with only nonlinear parameters (payload, delay) is profiled on the
    current residual ``e - pred_cur`` (cheap), then refitted jointly with the
    accepted terms at the optimum.
    """
    if not cand.nl_names:
        return solve(accepted + [Term(cand, np.zeros(0))], e, w, rows, J)
    if not cand.lin_names:
        if pred_cur is None:
            pred_cur = solve(accepted, e, w, rows, J).pred if accepted else np.zeros_like(e)
        r = (e - pred_cur)[rows][:, J]

        def cost_fixed(nl) -> float:
            b, _ = cand.design(np.atleast_1d(nl))
            x = (r - b[rows][:, J]) * w[J]
            return float(np.sum(x * x))
        if isinstance(cand, Payload):
            best = _refine_payload(cand, r, w[J], rows, J)
        elif hasattr(cand, "refine"):             # its own (physical, regularised) fit: link_inertial
            best = cand.refine(r, w[J], rows, J, _projector(accepted, w, rows, J))
        else:
            best = _grid_refine(cand, cost_fixed)
        return solve(accepted + [Term(cand, np.atleast_1d(best))], e, w, rows, J)

    def cost(x: float) -> float:
        return weighted_sse(solve(accepted + [Term(cand, np.array([x]))], e, w, rows, J), e, w, rows)
    return solve(accepted + [Term(cand, np.array([_grid_refine(cand, cost)]))], e, w, rows, J)


def refit_nl(cand: Candidate, others: list[Term], e, w, rows, J) -> np.ndarray:
    """A self-fitting candidate's (link_inertial) nonlinear parameters with ``others`` in the model:
    its fit on the residual of the others, their linear terms projected out (one solve)."""
    pred = solve(others, e, w, rows, J).pred if others else np.zeros_like(e)
    return cand.refine((e - pred)[rows][:, J], w[J], rows, J, _projector(others, w, rows, J))


def _projector(terms: list[Term], w, rows, J):
    """P_perp of the weighted, stacked linear columns of ``terms`` (fit rows, joints J), or None.

    Variable projection (Golub & Pereyra 1973): a nonlinear term fitted on P_perp(residual) with
    P_perp(its columns) is fitted as if the linear terms were refitted with it at every step.
    """
    cols = []
    for t in terms:
        _, C = t.cand.design(t.nl)
        if C.shape[2]:
            cols.append((C[rows][:, J, :] * w[J][None, :, None]).reshape(-1, C.shape[2]))
    if not cols:
        return None
    X = np.concatenate(cols, axis=1)
    X = X / np.maximum(np.linalg.norm(X, axis=0), 1e-300)
    G = np.linalg.pinv(X.T @ X, rcond=1e-10, hermitian=True)     # normal equations: p is small
    return lambda M: M - X @ (G @ (X.T @ M))


def _grid_refine(cand: Candidate, cost) -> float:
    """One nonlinear parameter: grid, then a bounded scalar search between the best grid neighbours."""
    vals = np.array([g[0] for g in cand.nl_grid()])
    costs = np.array([cost(v) for v in vals])
    i = int(np.argmin(costs))
    lo, hi = vals[max(0, i - 1)], vals[min(len(vals) - 1, i + 1)]
    best = float(vals[i])
    if hi > lo:
        log = lo > 0
        f = (lambda u: cost(math.exp(u))) if log else cost
        a, b = (math.log(lo), math.log(hi)) if log else (lo, hi)
        res = minimize_scalar(f, bounds=(a, b), method="bounded", options={"xatol": 1e-4 * abs(b - a) + 1e-12})
        x = math.exp(res.x) if log else float(res.x)
        if res.fun < costs[i]:
            best = x
    return best


def _refine_payload(cand: Payload, r: np.ndarray, w: np.ndarray, rows, J) -> np.ndarray:
    """Start from the linear (m, m c) fit, refine (m, c) with the point mass's full inertia."""
    Y = cand.ctx.payload_Y()[rows][:, J, :]
    pi0 = cand._pi0()
    A = (Y[:, :, :4] * w[None, :, None]).reshape(-1, 4)
    y = ((r + Y @ pi0) * w[None, :]).reshape(-1)
    th = np.linalg.lstsq(A, y, rcond=None)[0]          # (m, m c) total, inertia about the origin neglected
    m0 = float(th[0])
    com = th[1:4] / m0 if m0 > 1e-3 else np.zeros(3)
    x0 = np.concatenate([[max(m0, 1e-2)], np.clip(com, -1.9, 1.9)])
    Yw = Y * w[None, :, None]
    rw = ((r + Y @ pi0) * w[None, :])

    def resid(x):
        return (rw - Yw @ point_mass_params(x[0], x[1:4])).reshape(-1)
    lb = [b[0] for b in cand.nl_bounds]
    ub = [b[1] for b in cand.nl_bounds]
    try:
        res = least_squares(resid, x0, bounds=(lb, ub), x_scale=[max(1.0, abs(x0[0])), 0.1, 0.1, 0.1],
                            max_nfev=100)
        return res.x
    except ValueError:
        return x0


@dataclass
class Trial:
    """One candidate at one step, scored on the held-out rows."""

    cand: Candidate
    fit: Fit
    rmse_before: dict[int, float]
    rmse_after: dict[int, float]
    gain: float                 # noise-weighted held-out MSE reduction (the ranking score)
    loss_diff: np.ndarray       # per held-out row: weighted squared error before - after
    stat: float                 # encompassing test statistic (the acceptance test)
    p: float
    p_dm: float                 # Diebold-Mariano p value of the same comparison (reported)
    floor_ok: bool
    physical: bool

    @property
    def term(self) -> Term:
        return self.fit.terms[-1]

    @property
    def contrib(self) -> np.ndarray:
        return self.fit.contrib[-1]


@dataclass
class Selection:
    steps: list[dict] = field(default_factory=list)           # log of every step
    accepted: list[Term] = field(default_factory=list)        # findings, in order of acceptance
    nuisance: list[Term] = field(default_factory=list)        # ambiguous ones, kept out of the file
    ambiguous: list[dict] = field(default_factory=list)
    alternatives: dict[str, list[str]] = field(default_factory=dict)   # simpler-preferred look-alikes
    weights: np.ndarray | None = None


class Selector:
    def __init__(self, ctx: Context, library: list[Candidate], opt: Options):
        self.ctx, self.lib, self.opt = ctx, library, opt
        ds = ctx.ds
        self.e = ctx.e
        self.fit_rows, self.test_rows = ds.fit_rows, ds.test_rows
        dt = np.median(np.diff(ds.t[ds.seg_id == ds.seg_id[0]]))
        self.min_lag = max(1, round(opt.hac_min_window / dt))
        self.noise = ds.noise
        self.floor = np.maximum(opt.min_gain, opt.noise_floor * self.noise)

    # -- helpers -------------------------------------------------------------------
    def weights(self, pred: np.ndarray) -> np.ndarray:
        r = (self.e - pred)[self.fit_rows]
        s = np.sqrt(np.mean(r * r, axis=0))
        return 1.0 / np.maximum(s, np.maximum(self.noise, 1e-6 * (s.max() + 1e-12)))

    def joints_for(self, cand: Candidate, terms: list[Term]) -> np.ndarray:
        """The LS decouples per joint unless an arm-wide term with linear parameters couples them.

        (Payload and delay have only nonlinear parameters: once accepted they are a
        fixed torque and couple nothing; the final model refines them again.)
        """
        if (cand.joint is None or getattr(cand, "fits_all_joints", False)
                or any(t.cand.joint is None and t.cand.lin_names for t in terms)):
            return np.arange(self.ctx.n)
        return np.array([cand.joint])

    def rmse(self, pred: np.ndarray, j: int, rows=None) -> float:
        rows = self.test_rows if rows is None else rows
        r = (self.e - pred)[rows, j]
        return float(np.sqrt(np.mean(r * r))) if len(r) else float("nan")

    def trial(self, cand: Candidate, model: list[Term], pred_cur: np.ndarray, w: np.ndarray) -> Trial:
        # link inertials already in the model that load this candidate's joints are refitted with it
        # (their torque is no longer fixed once an effect on a joint they load enters; see repolish)
        links = [t for t in model if hasattr(t.cand, "refine") and t.cand is not cand
                 and set(t.cand.joints.tolist()) & set(cand.joints.tolist())]
        J = np.arange(self.ctx.n) if links else self.joints_for(cand, model)
        terms = [t for t in model if t.cand.joint is None or t.cand.joint in J]
        if len(J) < self.ctx.n:                 # fixed arm-wide torques enter as a known base
            terms = [t for t in terms if t.cand.joint is not None or not t.cand.lin_names]
        fit = fit_candidate(cand, terms, self.e, w, self.fit_rows, J, pred_cur)
        if links:
            order = list(fit.terms)             # the model's terms, then the candidate's
            for t in links:
                k = order.index(t)
                order[k] = Term(t.cand, refit_nl(t.cand, order[:k] + order[k + 1:], self.e, w, self.fit_rows, J))
            fit = solve(order, self.e, w, self.fit_rows, J)
        new = pred_cur.copy()
        new[:, J] = fit.pred[:, J]
        te = self.test_rows
        r0 = (self.e - pred_cur)[te][:, J]
        r1 = (self.e - new)[te][:, J]
        d = np.sum((r0 * r0 - r1 * r1) * w[J] ** 2, axis=1)
        _, p_dm, _ = dm_test(d, self.min_lag)
        _, stat, p, _ = encompassing(r0, r1, w[J], self.min_lag)
        before = {int(j): self.rmse(pred_cur, j) for j in range(self.ctx.n)}
        after = {int(j): self.rmse(new, j) for j in range(self.ctx.n)}
        own = cand.joints
        floor_ok = any(before[j] - after[j] >= max(self.opt.min_rel_gain * before[j], self.floor[j])
                       for j in own)
        fit.pred = new
        tr = Trial(cand, fit, before, after, float(d.mean()), d, stat, p, p_dm, floor_ok, fit.physical())
        tr.r0, tr.r1, tr.J = r0, r1, J
        return tr

    def reweigh(self, tr: Trial, w: np.ndarray) -> Trial:
        """A cached single-joint trial under new weights (its fit and tests do not depend on them)."""
        tr.loss_diff = np.sum((tr.r0 ** 2 - tr.r1 ** 2) * w[tr.J] ** 2, axis=1)
        tr.gain = float(tr.loss_diff.mean())
        return tr

    def refit(self, model: list[Term], w: np.ndarray) -> Fit:
        return solve(model, self.e, w, self.fit_rows, np.arange(self.ctx.n))

    # -- the loop --------------------------------------------------------------------
    def harm_tolerance(self, j: int) -> float:
        """Rule (d): how much a joint's held-out RMSE may rise [N·m] (not resolved below this)."""
        return HARM_FRACTION * float(self.floor[j])

    def worse_joints(self, tr: "Trial") -> list[int]:
        """Joints whose held-out RMSE the candidate makes worse beyond the tolerance (rule (d))."""
        return [j for j in range(self.ctx.n)
                if tr.rmse_after[j] > tr.rmse_before[j] + self.harm_tolerance(j)]

    def interval_problem(self, tr: "Trial", w: np.ndarray) -> str | None:
        """Rule (e) on the trial's fit: None when its magnitude is resolved, else why not."""
        unc = uncertainty(tr.fit, self.e, w, self.fit_rows, self.min_lag)[-1]
        k = len(tr.fit.terms) - 1
        return magnitude_problem(tr.cand, tr.fit.term_params(k), unc)

    def run(self, progress=None, label: str = "diagnose") -> Selection:
        opt = self.opt
        sel = Selection()
        model: list[Term] = []          # accepted + nuisance
        pred = np.zeros_like(self.e)
        w = self.weights(pred)
        remaining = list(self.lib)
        cache: dict[str, Trial] = {}
        for step in range(opt.max_findings):
            self.w = w
            trials = []
            if progress is not None:
                progress.reset(total=len(remaining))
                progress.set_description(f"{label}, step {step + 1}", refresh=False)
            for cand in remaining:
                old = cache.get(cand.key)
                if old is not None and len(old.J) == 1:
                    trials.append(self.reweigh(old, w))
                else:
                    trials.append(self.trial(cand, model, pred, w))
                    cache[cand.key] = trials[-1]
                if progress is not None:
                    progress.update()
            K = max(1, len(trials))
            ok = [t for t in trials if t.physical and t.floor_ok and t.p * K < opt.alpha]
            rejected = []
            for t in sorted(ok, key=lambda t: -t.gain):     # rules (d) and (e), best first
                worse = self.worse_joints(t)
                why = ("makes the held-out RMSE worse: " + ", ".join(
                    f"{self.ctx.names[j]} {t.rmse_before[j]:.4g} → {t.rmse_after[j]:.4g} N·m" for j in worse)
                       if worse else self.interval_problem(t, w))
                if why is None:
                    break
                rejected.append({"candidate": t.cand.key, "reason": why})
            skip = {r["candidate"] for r in rejected}
            ok = [t for t in ok if t.cand.key not in skip]
            log = {"step": step + 1, "tried": K, "rejected": rejected,
                   "best": sorted(({"candidate": t.cand.key, "gain": t.gain, "p": t.p, "p_dm": t.p_dm,
                                    "floor_ok": t.floor_ok, "physical": t.physical} for t in trials),
                                  key=lambda x: -x["gain"])[:5]}
            sel.steps.append(log)
            if not ok:
                break
            best0 = max(ok, key=lambda t: t.gain)
            best, alts = self.indistinguishable(best0, ok)
            if best is not best0 and not alts and (self.worse_joints(best) or self.interval_problem(best, w)):
                best = best0          # the simpler look-alike fails (d)/(e): keep the checked one
            if alts:
                sel.ambiguous.append(self.ambiguity_entry(best, alts))
                sel.nuisance.append(best.term)
                log["ambiguous"] = [best.cand.key] + [a.cand.key for a in alts]
                drop = {best.cand.key} | {a.cand.key for a in alts}
            else:
                sel.accepted.append(best.term)
                sel.alternatives[best.cand.key] = list(getattr(best, "also", []))
                log["accepted"] = best.cand.key
                drop = {best.cand.key}
            model.append(best.term)
            remaining = [c for c in remaining if c.key not in drop]
            touched = set(best.cand.joints.tolist())     # every joint whose prediction it changed
            cache = {k: v for k, v in cache.items() if not (set(v.J.tolist()) & touched)}
            pred = best.fit.pred
            w = self.weights(pred)
            self.repolish(model, w)
            pred = self.refit(model, w).pred
            if not remaining:
                break
        sel.weights = w
        return sel

    def repolish(self, model: list[Term], w: np.ndarray) -> None:
        """Refit the terms with their own nonlinear fit (link inertials) with everything accepted since.

        Such a term is a fixed torque once accepted; what it absorbed before a later effect (the friction
        of a joint it loads) existed would stay in it. In place: ``sel.accepted`` holds the same terms.
        """
        J = np.arange(self.ctx.n)
        for t in model:
            if hasattr(t.cand, "refine"):
                t.nl = refit_nl(t.cand, [o for o in model if o is not t], self.e, w, self.fit_rows, J)

    def indistinguishable(self, best: Trial, ok: list[Trial]) -> tuple[Trial, list[Trial]]:
        """Candidates the held-out data cannot tell from the best one (see module doc).

        Parsimony first: a candidate with fewer parameters that the richer one can
        reproduce on this data (a limiting case, or inside its column span) is preferred.
        """
        alts = []
        te = self.test_rows
        for t in ok:
            if t is best:
                continue
            if not set(best.cand.joints.tolist()) & set(t.cand.joints.tolist()):   # act on other joints
                continue
            c = abs(weighted_corr(best.contrib[te], t.contrib[te]))
            if c < self.opt.ambiguity_corr:
                continue
            p = self.better_p(best, t)
            if p >= self.opt.alpha:
                t.corr, t.p_vs_best = c, p
                alts.append(t)
        for t in alts:
            if self.contains(best, t):           # t is simpler and explains it as well: take t
                rest = [x for x in ok if x is not t]
                best2, alts2 = self.indistinguishable(t, rest)
                if best2 is t:
                    t.also = sorted(set(getattr(t, "also", [])) | {best.cand.key})
                return best2, alts2
        simpler = [t for t in alts if self.contains(t, best)]
        best.also = sorted(set(getattr(best, "also", [])) | {t.cand.key for t in simpler})
        return best, [t for t in alts if t not in simpler]

    def better_p(self, best: Trial, other: Trial) -> float:
        """p value of 'best carries held-out information that other lacks' (encompassing test)."""
        te = self.test_rows
        J = np.union1d(best.cand.joints, other.cand.joints)
        e_o = (self.e - other.fit.pred)[te][:, J]
        e_b = (self.e - best.fit.pred)[te][:, J]
        return encompassing(e_o, e_b, self.w[J], self.min_lag)[2]

    def contains(self, rich: Trial, simple: Trial) -> bool:
        """Is ``simple`` (fewer parameters) a special case of ``rich`` on this data?"""
        if (simple.cand.effect, rich.cand.effect) in NESTED:
            return True
        if simple.cand.n_params >= rich.cand.n_params:
            return False
        te = self.test_rows
        J = simple.cand.joints
        y = simple.contrib[te][:, J].reshape(-1)
        base, C = rich.cand.design(rich.term.nl)
        cols = [C[te][:, J, i].reshape(-1) for i in range(C.shape[2])]
        if base is not None:
            cols.append(base[te][:, J].reshape(-1))
        if not cols or not np.any(y):
            return False
        A = np.column_stack(cols)
        res = y - A @ np.linalg.lstsq(A, y, rcond=None)[0]
        return float(res @ res) <= 0.01 * float(y @ y)

    def ambiguity_entry(self, best: Trial, alts: list[Trial]) -> dict:
        from .report import separating_motion
        names = self.ctx.names
        items = []
        for t in [best] + alts:
            own = t.cand.joints
            items.append({"effect": t.cand.effect, "joint": t.cand.joint_name,
                          "parameters": t.fit.term_params(len(t.fit.terms) - 1),
                          "rmse_after": {names[j]: t.rmse_after[j] for j in own}})
        own = best.cand.joints
        return {"effects": [i["effect"] for i in items], "joint": best.cand.joint_name,
                "text": "ambiguous: " + " or ".join(_what(t.cand) for t in [best] + alts),
                "candidates": items,
                "rmse_before": {names[j]: best.rmse_before[j] for j in own},
                "correlation": [getattr(a, "corr", None) for a in alts],
                "p_best_better": [getattr(a, "p_vs_best", None) for a in alts],
                "separating_motion": separating_motion(best.cand, [a.cand for a in alts])}


def _what(cand: Candidate) -> str:
    """'position_ripple on elbow_joint', 'forearm_link (elbow_joint)' for a link inertial."""
    if hasattr(cand, "label"):
        return cand.label()
    return cand.effect + (f" on {cand.joint_name}" if cand.joint_name else "")


# ---------------------------------------------------------------------------
# the final model: joint refit, uncertainty, leave-one-out contributions
# ---------------------------------------------------------------------------
def _flat(p: dict) -> tuple[list[str], np.ndarray]:
    keys, vals = [], []
    for k, v in p.items():
        if isinstance(v, list):
            for i, x in enumerate(v):
                keys.append(f"{k}[{i}]")
                vals.append(x)
        else:
            keys.append(k)
            vals.append(v)
    return keys, np.array(vals, dtype=float)


def _term_pred(cand: Candidate, nl: np.ndarray, theta: np.ndarray) -> np.ndarray:
    b, C = cand.design(nl)
    return (0.0 if b is None else b) + (C @ theta if C.shape[2] else 0.0)


def uncertainty(fit: Fit, e, w, rows, min_lag: int) -> list[dict]:
    """Per term: {parameter: std} from the HAC sandwich over all parameters (delta method)."""
    N, n = e.shape
    cols, index = [], []
    for k, t in enumerate(fit.terms):
        _, C = t.cand.design(t.nl)
        for i in range(C.shape[2]):
            cols.append(C[:, :, i])
            index.append((k, "lin", i))
        for i in range(len(t.nl)):
            h = 1e-4 * max(abs(t.nl[i]), 1e-2)
            hi, lo = t.nl.copy(), t.nl.copy()
            hi[i] += h
            lo[i] = max(lo[i] - h, t.cand.nl_bounds[i][0]) if t.cand.nl_bounds else lo[i] - h
            if hi[i] == lo[i]:
                cols.append(np.zeros((N, n)))
            else:
                cols.append((_term_pred(t.cand, hi, fit.theta[k]) - _term_pred(t.cand, lo, fit.theta[k]))
                            / (hi[i] - lo[i]))
            index.append((k, "nl", i))
    out: list[dict] = [{} for _ in fit.terms]
    if not cols:
        return out
    Jm = np.stack(cols, axis=2)[rows]
    r = (e - fit.pred)[rows]
    cov = sandwich(Jm, r, w, min_lag)
    for k, t in enumerate(fit.terms):
        idx = [m for m, (kk, _, _) in enumerate(index) if kk == k]
        lin_idx = [m for m in idx if index[m][1] == "lin"]
        nl_idx = [m for m in idx if index[m][1] == "nl"]
        x0 = np.concatenate([fit.theta[k], t.nl])
        keys, v0 = _flat(t.cand.parameters(fit.theta[k], t.nl))
        D = np.zeros((len(v0), len(x0)))
        for i in range(len(x0)):
            h = 1e-6 * max(abs(x0[i]), 1e-3)
            x = x0.copy()
            x[i] += h
            lin, nl = x[:len(fit.theta[k])], x[len(fit.theta[k]):]
            D[:, i] = (_flat(t.cand.parameters(lin, nl))[1] - v0) / h
        sub = cov[np.ix_(lin_idx + nl_idx, lin_idx + nl_idx)]
        var = np.einsum("ij,jk,ik->i", D, sub, D)
        out[k] = {key: float(math.sqrt(max(v, 0.0))) for key, v in zip(keys, var)}
        out[k]["_cov"] = (keys, D @ sub @ D.T, v0)
    return out
