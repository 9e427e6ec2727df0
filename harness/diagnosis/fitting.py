"""Weighted least squares of candidate effects: linear parameters solved, nonlinear ones by
grid + bounded refine (variable projection), the payload by nonlinear least squares."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares, minimize_scalar

from .library import Candidate, Payload, point_mass_params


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
    """
    N, n = e.shape
    bases, cols = [], []
    base = np.zeros((N, len(J)))
    for t in terms:
        b, C = t.cand.design(t.nl)
        b = None if b is None else b[:, J]
        bases.append(b)
        cols.append(C[:, J, :])
        if b is not None:
            base += b
    p = [C.shape[2] for C in cols]
    theta_all = np.zeros(sum(p))
    if sum(p):
        A = np.concatenate(cols, axis=2)[rows] * w[J][None, :, None]
        A = A.reshape(-1, A.shape[2])
        y = ((e[rows][:, J] - base[rows]) * w[J][None, :]).reshape(-1)
        scale = np.sqrt(np.einsum("ij,ij->j", A, A))
        scale[scale == 0] = 1.0
        A /= scale
        theta_all = np.linalg.lstsq(A.T @ A, A.T @ y, rcond=1e-10)[0] / scale
    pred = np.zeros((N, n))
    theta, contrib, k = [], [], 0
    for b, C, m in zip(bases, cols, p):
        th = theta_all[k:k + m]
        k += m
        c = np.zeros((N, n))
        if b is not None:
            c[:, J] += b
        if m:
            c[:, J] += C @ th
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
        else:
            best = _grid_refine(cand, cost_fixed)
        return solve(accepted + [Term(cand, np.atleast_1d(best))], e, w, rows, J)

    def cost(x: float) -> float:
        return weighted_sse(solve(accepted + [Term(cand, np.array([x]))], e, w, rows, J), e, w, rows)
    return solve(accepted + [Term(cand, np.array([_grid_refine(cand, cost)]))], e, w, rows, J)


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
