"""Greedy forward selection of candidate effects under a held-out acceptance rule.

At every step each remaining candidate is fitted *together with* the effects
already accepted (weighted least squares on the fit rows; nonlinear parameters
by a grid and a bounded local refine, variable projection for the linear ones)
and scored on the held-out rows. The one with the largest noise-weighted
held-out gain is accepted by the rule (:data:`RULE`):

(a) practical size: on one of its joints the held-out RMSE drops by at least
    min_rel_gain * current RMSE, and the torque it explains there, sqrt(RMSE_before^2 -
    RMSE_after^2), is at least max(min_gain, noise_floor * in-band noise level) (the size of
    what it explains: an RMSE drop shrinks with whatever else the joint still misses);
(b) significance: the one-sided HAC forecast-encompassing test
    (:func:`.stats.encompassing`) of the held-out residual on the candidate's
    held-out prediction gives p * K < alpha, K = candidates tried in the step
    (Bonferroni). The Diebold-Mariano p value of the same comparison is
    reported too; it is not used because its variance is dominated by how the
    size of a real effect varies along the motion, not by noise;
(c) its parameters are physical (inertia/mass >= 0, ...) and, for friction, its joint's total
    friction torque dissipates (:mod:`.acceptance`, rule (c'));
(d) no joint's held-out RMSE gets worse with it by more than :data:`HARM_FRACTION` of that
    joint's practical floor of (a) (a change too small to count as a gain cannot count as a
    loss either; the report lists every such tolerated worsening with its numbers);
(e) its size is resolved: the 95 % HAC interval of its magnitude parameter
    (:data:`MAGNITUDE`: the fitted change of a linear effect, the largest harmonic
    amplitude of a ripple, the mass of a payload, the delay) excludes zero.
    Parameters that only shape an effect (Stribeck velocity, payload centre of mass)
    are not tested: zero is a legitimate value for them, or none at all.

(d') nor significantly worse by a HAC Diebold-Mariano test, (f) it is stable over contiguous
    held-out blocks (:mod:`.acceptance`).

Candidates failing (c'), (d), (d'), (e) or (f) are logged in ``steps`` with the reason; the next
best one is considered. The final joint refit (:mod:`.findings`) checks (c'), (d), (d') and (e)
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

from .acceptance import MIN_DISSIPATION, N_BLOCKS, dissipation_problem, harm_problem, stability_problem
from .profile import TOP, adopt, rerank
from .fitting import Fit, Term, fit_candidate, refit_nl, solve, weighted_sse  # noqa: F401  (re-exported)
from .library import NESTED, Candidate, Context
from .signals import Options
from .stats import dm_test, encompassing, hac_for, weighted_corr
from .uncertainty import Z95, magnitude_problem, magnitudes, uncertainty  # noqa: F401  (re-exported)
RULE = ("greedy forward selection on held-out data: at each step every remaining candidate is fitted (with the "
        "effects accepted so far) on the fit data and scored on the held-out data; the one with the largest "
        "noise-weighted held-out gain is accepted if (a) on one of its joints the held-out RMSE drops by "
        ">= {rel:.0%} of itself and the torque it explains there, sqrt(RMSE_before² - RMSE_after²), is "
        ">= max({abs:g} N·m, {nf:g} x the joint's in-band noise level), "
        "(b) the one-sided Harvey-Leybourne-Newbold forecast-encompassing test (held-out residual before "
        "regressed on the candidate's held-out prediction; HAC variance with the quadratic-spectral kernel, "
        "Andrews' AR(1) plug-in bandwidth (>= {hac:g} s) on VAR(1)-prewhitened scores and a fixed-b reference, "
        "and the variance the estimated noise process gives it: both must reject) gives p x K < {alpha:g}, K = number of "
        "candidates tried in that step (Bonferroni), (c) its parameters are physical and, for friction, the joint's "
        "total friction torque with it dissipates (mean(tau_f·qd) > 0 and >= {diss:.0%} of mean|tau_f·qd|), "
        "(d) no joint's held-out "
        "RMSE gets worse with it by more than {harm:g} x that joint's practical floor of (a) (the report lists "
        "any smaller worsening it tolerates) nor significantly (one-sided HAC Diebold-Mariano p < {alpha:g}, every "
        "joint for an arm-wide effect), (f) it is stable: it lowers the held-out loss in each of {blocks} contiguous "
        "held-out blocks and no other passing, dissipative candidate on the same joints that is a different "
        "explanation (|r| < {corr:g}) explains more in most blocks, and (e) the 95% HAC confidence interval of its magnitude (the fitted change of "
        "a linear effect, a ripple's largest harmonic amplitude, a payload's mass, a delay) excludes zero; "
        "repeat until none passes. The final joint refit of all accepted effects checks (c), (d) and (e) again and "
        "drops an effect that fails them there. Two passing candidates are ambiguous when their held-out torques correlate with |r| >= {corr:g} "
        "and the better one carries no significant held-out information the other lacks (encompassing "
        "p >= {alpha:g}); a candidate with fewer parameters that the other reproduces on this data (e.g. "
        "Coulomb within Stribeck) is preferred instead. Once an arm-wide effect with nonlinear parameters "
        "(payload, delay) is in the model, the best {top} joint candidates of each step are scored with those "
        "parameters refitted around them (variable projection) and (d) is applied to the candidate's own joint; "
        "what the refit does to the other joints is checked by the final refit.")


#: rule (d): a joint's held-out RMSE may rise by at most this fraction of its practical floor
#: max(min_gain, noise_floor * noise): below it the change is not resolved by the data
HARM_FRACTION = 0.1

def rule_text(opt: Options) -> str:
    return RULE.format(top=TOP, diss=MIN_DISSIPATION, blocks=N_BLOCKS, harm=HARM_FRACTION, rel=opt.min_rel_gain,
                       abs=opt.min_gain, hac=opt.hac_min_window, alpha=opt.alpha,
                       corr=opt.ambiguity_corr, nf=opt.noise_floor)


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
    # a profiled trial (profile.py): the arm-wide terms' refitted nonlinear parameters (index, nl)
    profiled_nl: list | None = None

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
        self.hac = hac_for(ds, opt.hac_min_window)       # HAC settings and the noise process (stats.py)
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
        return self.score(cand, fit, pred_cur, w, J)

    def score(self, cand: Candidate, fit: Fit, pred_cur: np.ndarray, w: np.ndarray, J: np.ndarray) -> "Trial":
        """A fit of the candidate (with the model, on joints J) scored on the held-out rows."""
        new = pred_cur.copy()
        new[:, J] = fit.pred[:, J]
        te = self.test_rows
        r0 = (self.e - pred_cur)[te][:, J]
        r1 = (self.e - new)[te][:, J]
        d = np.sum((r0 * r0 - r1 * r1) * w[J] ** 2, axis=1)
        _, p_dm, _ = dm_test(d, self.hac)
        _, stat, p, _ = encompassing(r0, r1, w[J], self.hac.on(te, J))
        before = {int(j): self.rmse(pred_cur, j) for j in range(self.ctx.n)}
        after = {int(j): self.rmse(new, j) for j in range(self.ctx.n)}
        own = cand.joints
        floor_ok = any(self.practical(before[j], after[j], j) for j in own)
        fit.pred = new
        tr = Trial(cand, fit, before, after, float(d.mean()), d, stat, p, p_dm, floor_ok, fit.physical())
        tr.r0, tr.r1, tr.J = r0, r1, J
        tr.pred_before = pred_cur          # what the trial is compared with (rule (d'))
        return tr

    def reweigh(self, tr: Trial, w: np.ndarray) -> Trial:
        """A cached single-joint trial under new weights (its fit and tests do not depend on them)."""
        tr.loss_diff = np.sum((tr.r0 ** 2 - tr.r1 ** 2) * w[tr.J] ** 2, axis=1)
        tr.gain = float(tr.loss_diff.mean())
        return tr

    def refit(self, model: list[Term], w: np.ndarray) -> Fit:
        return solve(model, self.e, w, self.fit_rows, np.arange(self.ctx.n))

    # -- the loop --------------------------------------------------------------------
    def practical(self, before: float, after: float, j: int) -> bool:
        """Rule (a) on joint j: its held-out RMSE falls by at least min_rel_gain of itself, and the torque
        the candidate explains there, sqrt(before^2 - after^2) (RMS, N·m), is at least the practical floor
        max(min_gain, noise_floor x in-band noise). (The floor is compared with the size of what it
        explains, not with the RMSE drop: a drop shrinks with whatever else the joint still misses.)"""
        gained = before * before - after * after
        return (gained > 0 and before - after >= self.opt.min_rel_gain * before
                and math.sqrt(gained) >= self.floor[j])

    def harm_tolerance(self, j: int) -> float:
        """Rule (d): how much a joint's held-out RMSE may rise [N·m] (not resolved below this)."""
        return HARM_FRACTION * float(self.floor[j])

    def worse_joints(self, tr: "Trial") -> list[int]:
        """Joints whose held-out RMSE the candidate makes worse beyond the tolerance (rule (d)).

        A profiled trial (:mod:`.profile`) also moves the arm-wide terms it was refitted with; what
        that does to the other joints is the re-estimate of a term already accepted, judged with
        every term in place by the final refit's check, so here only the candidate's joints count."""
        return [int(j) for j in self.harm_joints(tr)
                if tr.rmse_after[j] > tr.rmse_before[j] + self.harm_tolerance(j)]

    def harm_joints(self, tr: "Trial"):
        """The joints rules (d) and (d') judge a trial on (all, or a profiled trial's own)."""
        return tr.cand.joints if tr.profiled_nl is not None else range(self.ctx.n)

    def interval_problem(self, tr: "Trial", w: np.ndarray) -> str | None:
        """Rule (e) on the trial's fit: None when its magnitude is resolved, else why not."""
        unc = uncertainty(tr.fit, self.e, w, self.fit_rows, self.hac)[-1]
        k = len(tr.fit.terms) - 1
        return magnitude_problem(tr.cand, tr.fit.term_params(k), unc)

    def problem(self, t: "Trial", ok: list["Trial"], pred: np.ndarray, w: np.ndarray) -> str | None:
        """Why a passing trial may not be accepted (rules (c'), (d), (d'), (f), (e)), or None."""
        worse = self.worse_joints(t)
        if worse:
            return "makes the held-out RMSE worse: " + ", ".join(
                f"{self.ctx.names[j]} {t.rmse_before[j]:.4g} → {t.rmse_after[j]:.4g} N·m" for j in worse)
        rivals = [o for o in ok if self.rival(t, o) and dissipation_problem(self.ctx, o.fit, o.cand) is None]
        return (dissipation_problem(self.ctx, t.fit, t.cand)
                or harm_problem(self, t.pred_before, t.fit.pred, self.opt.alpha, self.harm_joints(t))
                or stability_problem(t, rivals) or self.interval_problem(t, w))

    def rival(self, t: "Trial", o: "Trial") -> bool:
        """Another passing candidate on the same joints that is a different explanation (|corr| below the
        ambiguity threshold: look-alikes are the ambiguity rule's business). Non-dissipative friction is no
        rival (it cannot be accepted)."""
        if o is t or list(o.J) != list(t.J):
            return False
        te = self.test_rows
        return abs(weighted_corr(t.contrib[te], o.contrib[te])) < self.opt.ambiguity_corr

    def run(self, progress=None, label: str = "diagnose") -> Selection:
        opt, n = self.opt, self.ctx.n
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
            trials = rerank(self, trials, model, pred, w)
            K = max(1, len(trials))
            ok = [t for t in trials if t.physical and t.floor_ok and t.p * K < opt.alpha]
            rejected = []
            for t in sorted(ok, key=lambda t: -t.gain):     # rules (c'), (d), (d'), (e), (f), best first
                why = self.problem(t, ok, pred, w)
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
            if best is not best0 and not alts and self.problem(best, ok, pred, w):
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
            adopt(model, best)
            model.append(best.term)
            remaining = [c for c in remaining if c.key not in drop]
            # every joint whose prediction it changed (a profiled trial moved the arm-wide terms too)
            touched = set(range(n)) if best.profiled_nl is not None else set(best.cand.joints.tolist())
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
        return encompassing(e_o, e_b, self.w[J], self.hac.on(te, J))[2]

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
