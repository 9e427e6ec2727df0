"""When in a recording the payload changed: a change-point scan of the residual on the payload regressor.

Model (a structural change in a linear regression; Andrews 1993, Bai 1997): on the analysis rows,

    r_t = A_t theta_before + e_t   (t < tau),      r_t = A_t theta_after + e_t   (t >= tau),

t the time since the recording's start (a change at tau applies to every recording at its own tau),
A_t (joints x 4) the parallel-filtered last-link regressor columns of (m, m c) (a point mass; its own
rotational inertia, m (|c|^2 - c c^T), is left out of the scan and fitted later), rows and residual
weighted per joint as the selection weighs them. Both sides are fitted freely ("the payload before
and after"), so a constant payload error is not a change.

* **Location**: tau_hat = argmin S(tau), S the weighted SSR with theta_before and theta_after fitted
  on their sides (the least-squares break date, Bai 1997), over every gap between analysis rows that
  leaves at least :data:`TRIM` of the rows and :data:`MIN_SIDE` seconds on each side; cumulative sums
  make it one pass.
* **Significance**: the sup-LM statistic (Andrews 1993; the score-CUSUM of Zeileis & Hornik 2007)
  sup_k S_k' Omega^+ S_k / (l_k (1 - l_k)), S_k the cumulative scores of the no-change fit (one theta),
  Omega their HAC long-run covariance (Newey-West, Bartlett kernel, the selection's bandwidth L:
  :func:`.stats.bandwidth`), l_k = tr(Q^-1 Q_k) / 4 the information fraction, referred to the
  supremum of ||B(l)||^2 / (l (1 - l)), B a 4-dimensional Brownian bridge, over the same trimmed range
  of l (simulated with a fixed seed, :data:`N_SIM` paths). This treats the scores as stationary, as
  they are for a repeated excitation. Its size on AR(1) noise (40 s at 100 Hz, 100 seeds, nominal 5 %):
  1 %, 1 %, 8 % for correlation times 0.02, 0.1, 0.3 s; it over-rejects at 1 s (20 %) and 3 s (28 %),
  where the Bartlett bandwidth is too short for the memory of the scores (tests/test_diagnose_payload_change.py
  asserts the first two regimes).
* **Interval**: Hansen's (2000) likelihood-ratio inversion, {tau : (S(tau) - S(tau_hat)) / sigma^2 <=
  eta^2 c}, c = -2 ln(1 - sqrt(0.95)) = 7.35, eta^2 = the long-run over the short-run variance of the
  scores along the change (autocorrelated residuals widen it); its hull, never narrower than the gap
  between the two rows the change falls between.

Used twice: by the ``payload_change`` candidate on its fit rows (:mod:`.library_change`), and after the
first selection pass on every row of what that pass leaves unexplained (:func:`change_point`), to split
the recordings where the change is late (:func:`split_at`): the chronological split holds out the
recording's end, so a change in or near it could not be fitted; the split moves to the last part of
the time after the change, so that the change is fitted on both sides and every held-out row is after
it (as for an early change: held-out rows before the change would only hold zeros of the candidate).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .stats import bandwidth, long_run_cov

#: trimming: each side of a change keeps at least this fraction of the rows ...
TRIM = 0.05
#: ... and this many seconds
MIN_SIDE = 1.0
#: paths simulated for the sup-LM's null distribution (fixed seed)
N_SIM = 4000
#: Hansen (2000): c(0.95) = -2 ln(1 - sqrt(0.95))
C95 = -2.0 * math.log(1.0 - math.sqrt(0.95))
#: the fit rows must see at least this much time after a change [s] (else the split moves: split_at) ...
MIN_FIT_AFTER = 5.0
#: ... if the recording goes on for at least this long after it [s]
MIN_PIECE = 6.0


@dataclass
class Scan:
    """A located change on K rows: k rows (in time order) before it."""

    k: int
    time: float                     # (t_{k-1} + t_k) / 2 [s since the recording's start]
    interval: tuple[float, float]   # Hansen's 95 % interval (hull) [s]
    resolution: float               # t_k - t_{k-1} [s]
    stat: float                     # sup-LM
    p: float                        # its p value against the no-change null
    theta_before: np.ndarray        # (m, m cx, m cy, m cz) before and after [kg, kg m]
    theta_after: np.ndarray
    eta2: float                     # long-run / short-run variance of the scores along the change
    rows_before: int
    rows_after: int

    @property
    def mass_change(self) -> float:
        return float(self.theta_after[0] - self.theta_before[0])

    def as_dict(self) -> dict:
        return {"time": float(self.time), "ci95": [float(x) for x in self.interval], "resolution": self.resolution,
                "sup_lm": self.stat, "p": self.p, "mass_before": float(self.theta_before[0]),
                "mass_after": float(self.theta_after[0]), "mass_change": self.mass_change,
                "eta2": self.eta2, "rows_before": self.rows_before, "rows_after": self.rows_after}


def _pinv_quad(Q: np.ndarray, b: np.ndarray) -> np.ndarray:
    """b' Q^-1 b for stacked (K, p, p), (K, p); a relative ridge of 1e-10 keeps near-singular sides finite."""
    p = Q.shape[-1]
    ridge = 1e-10 * np.trace(Q, axis1=-2, axis2=-1) / p + 1e-300
    x = np.linalg.solve(Q + ridge[..., None, None] * np.eye(p), b[..., None])[..., 0]
    return np.einsum("kp,kp->k", b, x)


@lru_cache(maxsize=4)
def _null_paths(p: int, n_grid: int = 1000) -> np.ndarray:
    """||B(l)||^2 / (l (1 - l)) on l = 1/n_grid .. 1 - 1/n_grid for N_SIM p-dim Brownian bridges B
    (fixed seed), (N_SIM, n_grid - 1) float32: the sup-LM's null distribution for any trimmed range."""
    rng = np.random.default_rng(20240522)
    grid = np.arange(1, n_grid) / n_grid
    out = np.empty((N_SIM, n_grid - 1), dtype=np.float32)
    for a in range(0, N_SIM, 500):
        W = np.cumsum(rng.standard_normal((min(500, N_SIM - a), n_grid, p)), axis=1) / math.sqrt(n_grid)
        B = W[:, :-1] - grid[None, :, None] * W[:, -1:, :]
        out[a:a + len(W)] = np.sum(B * B, axis=2) / (grid * (1 - grid))[None, :]
    return out


def null_sups(lo: float, hi: float, p: int) -> np.ndarray:
    """N_SIM draws of sup_{lo <= l <= hi} ||B(l)||^2 / (l (1 - l)) (the sup-LM's null, Andrews 1993)."""
    paths = _null_paths(p)
    grid = np.arange(1, paths.shape[1] + 1) / (paths.shape[1] + 1)
    use = (grid >= lo) & (grid <= hi)
    if not use.any():
        use[np.argmin(np.abs(grid - 0.5 * (lo + hi)))] = True
    return paths[:, use].max(axis=1)


def scan(t: np.ndarray, seg: np.ndarray, A: np.ndarray, r: np.ndarray, w: np.ndarray, min_lag: int,
         allowed: tuple[float, float] | None = None, test: bool = True) -> Scan | None:
    """Locate and test a change in the regression of r (K, m) on A (K, m, 4), rows weighted w (m,).

    ``t`` (K,) time since each row's recording start, ``seg`` (K,) its recording; ``allowed``: the
    range of change times considered (default: all, trimmed); ``test`` False: no significance (stat
    and p NaN, the candidate's own fit needs only the location and interval). None when no gap qualifies.
    """
    order = np.argsort(t, kind="stable")
    t, seg = t[order], seg[order]
    X = A[order] * w[None, :, None]
    y = r[order] * w[None, :]
    K, _, p = X.shape
    if K < 20:
        return None
    scale = np.sqrt(np.einsum("kmp,kmp->p", X, X))
    scale[scale == 0] = 1.0
    X = X / scale
    Qc = np.zeros((K + 1, p, p))
    Qc[1:] = np.cumsum(np.einsum("kmp,kmq->kpq", X, X), axis=0)
    bc = np.zeros((K + 1, p))
    bc[1:] = np.cumsum(np.einsum("kmp,km->kp", X, y), axis=0)
    Q, b = Qc[-1], bc[-1]
    S_tot = float(np.sum(y * y))
    # candidate splits k (rows < k before): between distinct times, trimmed
    k_all = np.arange(1, K)
    span = t[-1] - t[0]
    ok = (t[k_all] > t[k_all - 1]) & (k_all >= TRIM * K) & (K - k_all >= TRIM * K)
    ok &= (t[k_all - 1] - t[0] >= min(MIN_SIDE, span / 4)) & (t[-1] - t[k_all] >= min(MIN_SIDE, span / 4))
    if allowed is not None:
        mid = 0.5 * (t[k_all] + t[k_all - 1])
        ok &= (mid >= allowed[0]) & (mid <= allowed[1])
    ks = k_all[ok]
    if not len(ks):
        return None
    gain = _pinv_quad(Qc[ks], bc[ks]) + _pinv_quad(Q[None] - Qc[ks], b[None] - bc[ks])
    S = S_tot - gain
    i = int(np.argmin(S))
    k = int(ks[i])
    Qinv = np.linalg.pinv(Q, rcond=1e-8, hermitian=True)
    th_b = np.linalg.pinv(Qc[k], rcond=1e-8, hermitian=True) @ bc[k]
    th_a = np.linalg.pinv(Q - Qc[k], rcond=1e-8, hermitian=True) @ (b - bc[k])
    stat, pval = (_sup_lm(X, y, Qc, Qinv, b, seg, ks, min_lag) if test else (float("nan"), float("nan")))
    # -- interval: Hansen's LR inversion, eta^2 for autocorrelated scores ---------------------------
    u1 = y - np.where((np.arange(K) < k)[:, None], np.einsum("kmp,p->km", X, th_b),
                      np.einsum("kmp,p->km", X, th_a))
    sigma2 = float(np.sum(u1 * u1)) / u1.size
    xd = np.einsum("kmp,p->km", X, th_a - th_b)
    z = np.sum(xd * u1, axis=1)
    d = float(np.mean(np.sum(xd * xd, axis=1)))
    Lz = bandwidth(z, min_lag)
    zc = z - z.mean()
    lrv = float(zc @ zc) + 2.0 * sum((1 - l / (Lz + 1)) * float(zc[l:] @ zc[:-l]) for l in range(1, Lz + 1))
    eta2 = max(1.0, lrv / K / (d * sigma2)) if d > 0 and sigma2 > 0 else 1.0
    inside = ks[(S - S[i]) / max(sigma2, 1e-300) <= eta2 * C95]
    lo, hi = float(t[inside.min() - 1]), float(t[inside.max()])
    th_b, th_a = th_b / scale, th_a / scale
    return Scan(k=k, time=0.5 * (t[k - 1] + t[k]), interval=(lo, hi), resolution=float(t[k] - t[k - 1]),
                stat=stat, p=pval, theta_before=th_b, theta_after=th_a, eta2=float(eta2),
                rows_before=k, rows_after=K - k)


def _sup_lm(X, y, Qc, Qinv, b, seg, ks, min_lag: int) -> tuple[float, float]:
    """(sup-LM, p): the no-change fit's cumulative scores S_k standardised by their HAC long-run
    covariance Omega (Newey-West, Bartlett, :func:`.stats.bandwidth`; summed over recordings),
    LM_k = S_k' Omega^-1 S_k / (l_k (1 - l_k)) (the score-CUSUM of Zeileis & Hornik 2007, Andrews' sup-LM
    under stationary scores), l_k = tr(Q^-1 Q_k) / p the information fraction, over the splits with
    TRIM <= l_k <= 1 - TRIM, against the simulated Brownian-bridge null on the same range of l.
    (The exact finite-sample variance of S_k, or a variance fraction from cumulative HAC sums, is a
    difference of nearly equal HAC estimates near the ends and blows up there.)"""
    p = X.shape[2]
    lam = np.einsum("pq,kqp->k", Qinv, Qc[ks]) / p
    inside = (lam >= TRIM) & (lam <= 1 - TRIM)
    if not inside.any():
        return float("nan"), 1.0
    ks, lam = ks[inside], lam[inside]
    u0 = y - np.einsum("kmp,p->km", X, Qinv @ b)
    s = np.einsum("kmp,km->kp", X, u0)
    L = bandwidth(s, min_lag)
    Om = sum(long_run_cov(s[seg == g], L) for g in np.unique(seg))
    Sc = np.concatenate([np.zeros((1, p)), np.cumsum(s, axis=0)])[ks]
    lm = np.einsum("kp,pq,kq->k", Sc, np.linalg.pinv(Om, rcond=1e-8, hermitian=True), Sc) / (lam * (1 - lam))
    stat = float(np.max(lm))
    sups = null_sups(float(lam.min()), float(lam.max()), p)
    return stat, float((np.sum(sups >= stat) + 1) / (len(sups) + 1))


def change_torque(A: np.ndarray, sc: Scan) -> np.ndarray:
    """(m,) RMS per joint [N·m] of the located change's torque A (theta_after - theta_before)."""
    x = np.einsum("kmp,p->km", A, sc.theta_after - sc.theta_before)
    return np.sqrt(np.mean(x * x, axis=0))


def split_at(ds, tau: float, opt) -> list[str]:
    """Move the chronological split of every recording whose fit rows see too little of the time after
    the change at ``tau`` (less than :data:`MIN_FIT_AFTER` s: the change is late, in or near the held-out
    end): its held-out rows become the last ``holdout`` of the piece after the change, everything before
    them is fitted (gap/2 left out on both sides of the new split point). The change is then fitted on
    both sides and every held-out row is after it, as for a change early enough to be inside the fit
    part. Returns a note per recording re-split (empty: none needed, or the piece after the change is
    shorter than MIN_PIECE)."""
    notes = []
    for i, seg in enumerate(ds.segments):
        idx = np.flatnonzero(ds.seg_id == i)
        t = ds.t[idx]
        fit_after = t[~ds.test[idx] & ds.valid[idx] & (t >= tau)]
        if len(fit_after) and np.ptp(fit_after) >= MIN_FIT_AFTER:
            continue                              # the chronological split already fits it
        T1 = float(t.max())
        if T1 - tau < MIN_PIECE:
            continue
        split = tau + (1.0 - opt.holdout) * (T1 - tau)
        test = t > split
        ds.test[idx] = test
        ds.valid[idx[np.abs(t - split) < opt.gap / 2]] = False
        seg.role = test
        notes.append(f"{seg.name}: the located change at t = {tau:.4g} s is late: held out the last "
                     f"{opt.holdout:.0%} of the time after it (from {split:.4g} s), fitted everything before")
    return notes


def change_point(ctx, final, selector, opt) -> dict | None:
    """The change-point scan on every valid row (fit and held out) of what the selection's final model
    leaves unexplained, a payload_change finding left out. ``significant``: sup-LM p < alpha and the
    change's torque reaches the practical floor of rule (a) on some joint. None: nothing to scan."""
    from .fitting import solve
    ds = ctx.ds
    terms = [t for t in final.fit.terms if t.cand.effect != "payload_change"]
    J = np.arange(ctx.n)
    pred = solve(terms, ctx.e, final.weights, selector.fit_rows, J).pred if terms else np.zeros_like(ctx.e)
    rows = ds.valid
    A = ctx.payload_Y()[rows][:, :, :4]
    sc = scan(ds.t[rows], ds.seg_id[rows], A, (ctx.e - pred)[rows], final.weights, selector.min_lag)
    if sc is None:
        return None
    size = change_torque(A, sc)
    practical = bool(np.any(size >= selector.floor))
    out = sc.as_dict()
    out.update({"torque_rms": dict(zip(ctx.names, size.tolist())), "practical": practical,
                "significant": bool(sc.p < opt.alpha and practical), "alpha": opt.alpha,
                "method": "least-squares break date of the last-link (m, m c) regression, sup-LM test (HAC) "
                          "against a simulated Brownian-bridge null, Hansen (2000) LR interval",
                "rows": "every valid row (fit and held out) of the first pass's residual"})
    return out


def onset_is_no_event(ds, events: list[dict], exclude: np.ndarray, terms) -> tuple[list[dict], np.ndarray]:
    """Collision-like bursts at an accepted payload change's time are its onset, not a contact: the
    zero-phase state filter smears the jump of the acceleration there over a few rows (a short
    residual burst), and excluding them would leave the fit rows a hole the change could be anywhere
    in. They are dropped from (events, exclude) (the exclusion is rebuilt from the other events)."""
    times = [float(t.nl[4]) for t in terms if t.cand.effect == "payload_change"]
    keep = [ev for ev in events if not any(ev["t_start"] - 0.25 <= tc <= ev["t_end"] + 0.25 for tc in times)]
    if len(keep) == len(events):
        return events, exclude
    out = np.zeros_like(exclude)
    names = [s.name for s in ds.segments]
    for ev in keep:
        m = (ds.seg_id == names.index(ev["recording"])) & (ds.t >= ev["t_start"] - 0.25) & (ds.t <= ev["t_end"] + 0.25)
        out |= m
    return keep, out


def summary_line(result: dict) -> str:
    """'1.2 kg picked up at t = 12.4 s (± 0.01 s)' for the summary, or "" without a payload_change finding."""
    for f in result.get("findings", []):
        if f["effect"] == "payload_change":
            p, d = f["parameters"], f.get("derived", {})
            lo, hi = d.get("time_ci95", (p["time"], p["time"]))
            half = max(p["time"] - lo, hi - p["time"])
            how = "picked up" if p["mass"] > 0 else "put down"
            return (f"A change during the recording: {abs(p['mass']):.3g} kg {how} at t = {p['time']:.5g} s "
                    f"(± {half:.2g} s) since the recording's start. ")
    return ""
