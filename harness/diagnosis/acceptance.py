"""Acceptance rules that keep the selection honest when the truth is outside the vocabulary.

(c') **dissipative friction**: friction turns mechanical power into heat. A friction finding
     on joint j is accepted only if the joint's *total* friction torque with it (the nominal
     model's + every accepted friction effect on j + the candidate) dissipates power on the
     data: P = mean(tau_f qd) > 0 and the dissipated share of its power D = P / mean(|tau_f qd|)
     >= :data:`MIN_DISSIPATION` (any friction that opposes the motion, Coulomb, viscous, Stribeck,
     has D = 1; a position ripple alone is conservative: its power changes sign and integrates to
     the change of a potential, D ~ 0; Coulomb plus a ripple five times larger still has D ~ 0.3).
     A torque pattern that does no work is not friction: it stays in the residual and is
     described under ``unexplained``.
(d') **no joint significantly worse**: besides rule (d)'s practical tolerance, a candidate is
     rejected when the one-sided HAC Diebold-Mariano test says it makes any joint's held-out
     squared error larger (p < alpha; arm-wide effects such as a payload are checked on every
     joint).
(f)  **stability**: the held-out rows are cut into :data:`N_BLOCKS` contiguous blocks; the
     candidate must lower the noise-weighted held-out loss of its joints in every block, and
     no other passing candidate on the same joint(s) may beat it in a majority of blocks
     (otherwise which one wins depends on the noise and the step is left unexplained).
"""
from __future__ import annotations

import numpy as np
from cobot_observer_core import effects as fx

from .stats import Hac, dm_test

#: rule (c'): smallest normalised dissipation of a joint's total friction torque
MIN_DISSIPATION = 0.2
#: rule (f): contiguous blocks of the held-out data
N_BLOCKS = 3


def dissipation(ctx, fit, j: int) -> tuple[float, float]:
    """(P [W], D) of joint j's total friction torque (nominal + fitted friction terms on j)."""
    ds = ctx.ds
    rows = ds.valid
    tau_f = ctx.model.friction_torque(ds.q, ds.qd)[:, j].copy()
    for t, c in zip(fit.terms, fit.contrib):
        if c is not None and fx.EFFECTS[t.cand.effect].kind == "friction" and t.cand.joint == j:
            tau_f += c[:, j]
    tf, qd = tau_f[rows], ds.qd[rows, j]
    P = float(np.mean(tf * qd))
    den = float(np.mean(np.abs(tf * qd)))
    return P, (P / den if den > 0 else 0.0)


def dissipation_problem(ctx, fit, cand) -> str | None:
    """Rule (c'): None if the candidate is not friction or its joint's friction dissipates."""
    if fx.EFFECTS[cand.effect].kind != "friction" or cand.joint is None:
        return None
    P, D = dissipation(ctx, fit, cand.joint)
    if P > 0 and D >= MIN_DISSIPATION:
        return None
    return (f"not dissipative: with it the total friction torque on {cand.joint_name} dissipates "
            f"mean(tau_f·qd) = {P:.3g} W, {D:.0%} of mean|tau_f·qd| < {MIN_DISSIPATION:.0%} (a torque that does no "
            "work is not friction; left unexplained)")


def harm_p(e, pred_before, pred_after, rows, j: int, hac: Hac) -> float:
    """One-sided HAC DM p value of 'joint j's held-out squared error is larger after'."""
    r0 = (e - pred_before)[rows, j]
    r1 = (e - pred_after)[rows, j]
    d = r1 * r1 - r0 * r0
    if not np.any(d):
        return 1.0
    return dm_test(d, hac)[1]


def harm_problem(selector, pred_before, pred_after, alpha: float, joints=None) -> str | None:
    """Rule (d'): the joints (default: all) the change makes significantly worse (None if none)."""
    e, rows, names = selector.e, selector.test_rows, selector.ctx.names
    bad = []
    for j in (range(selector.ctx.n) if joints is None else joints):
        b, a = selector.rmse(pred_before, j), selector.rmse(pred_after, j)
        if a <= b * (1 + 1e-9):
            continue
        p = harm_p(e, pred_before, pred_after, rows, j, selector.hac)
        if p < alpha:
            bad.append(f"{names[j]} {b:.4g} → {a:.4g} N·m (DM p = {p:.2g})")
    return ("significantly worsens the held-out fit of " + ", ".join(bad)) if bad else None


def blocks(n_rows: int) -> list[np.ndarray]:
    return [b for b in np.array_split(np.arange(n_rows), N_BLOCKS) if len(b)]


def block_gains(tr) -> np.ndarray:
    """Mean noise-weighted held-out loss reduction of a trial in each block."""
    return np.array([float(np.mean(tr.loss_diff[b])) for b in blocks(len(tr.loss_diff))])


def stability_problem(tr, rivals: list, admissible=None) -> str | None:
    """Rule (f): the trial improves every block and no rival on its joints beats it in most blocks.

    ``admissible(rival)``: whether a rival that beats it could itself enter (rule (e): its size resolved); one
    that could not is no rival (an unresolved effect must not keep a resolved one out)."""
    g = block_gains(tr)
    if np.any(g <= 0):
        k = int(np.argmin(g))
        return (f"not stable: it does not improve held-out block {k + 1} of {len(g)} "
                f"(weighted loss change {-g[k]:+.3g})")
    own = set(tr.cand.joints.tolist())
    for o in rivals:
        if o is tr or not (own & set(o.cand.joints.tolist())) or len(o.loss_diff) != len(tr.loss_diff):
            continue
        # rivals are scored on the same rows; compare what each leaves on the union of joints
        wins = int(np.sum(block_gains(o) > g))
        if wins > len(g) // 2 and (admissible is None or admissible(o)):
            return (f"not stable: {o.cand.key} explains more in {wins} of {len(g)} held-out blocks "
                    "(which one wins depends on the data)")
    return None
