"""Statistics that respect autocorrelated residuals.

Torque residuals of a robot are strongly autocorrelated (low-passed, and what is
left of unmodelled physics changes slowly), so ordinary i.i.d. formulas would
call almost anything significant. Everything here uses Newey-West (Bartlett
kernel) heteroscedasticity-and-autocorrelation-consistent (HAC) variances with a
bandwidth of at least ``min_lag`` samples (about a second of data) and at
least the series' own decorrelation lag.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import stats


def bandwidth(x: np.ndarray, min_lag: int) -> int:
    """Bartlett bandwidth: max(min_lag, the lag where the autocorrelation first drops below 0.1).

    (Andrews' AR(1) plug-in is not used: for smooth, oversampled signals the lag-1
    correlation is ~1 whatever the real memory, which would make every test powerless.)
    At most a quarter of the data.
    """
    x = np.asarray(x, dtype=float)
    T = len(x)
    if x.ndim > 1:
        x = x.sum(axis=1)
    xc = x - x.mean()
    den = float(xc @ xc)
    L = min_lag
    if den > 0 and T > 8:
        nfft = 1 << int(np.ceil(np.log2(2 * T)))
        f = np.fft.rfft(xc, nfft)
        acf = np.fft.irfft(f * np.conj(f), nfft)[:T] / den
        below = np.flatnonzero(acf < 0.1)
        if len(below):
            L = max(L, int(below[0]))
    return int(max(1, min(L, T // 4)))


def long_run_cov(s: np.ndarray, L: int) -> np.ndarray:
    """Newey-West long-run covariance of the rows of s (T, p), Bartlett weights, lag L."""
    s = np.asarray(s, dtype=float)
    if s.ndim == 1:
        s = s[:, None]
    s = s - s.mean(axis=0)
    S = s.T @ s
    for k in range(1, L + 1):
        G = s[k:].T @ s[:-k]
        S += (1 - k / (L + 1)) * (G + G.T)
    return S


def dm_test(d: np.ndarray, min_lag: int) -> tuple[float, float, int]:
    """One-sided Diebold-Mariano test of mean(d) > 0 (d = loss before - loss after).

    HAC variance as above, Harvey-Leybourne-Newbold small-sample factor, and a
    Student-t reference with T/L - 1 degrees of freedom (about one per
    independent block, which keeps the test honest when the bandwidth is long).
    Returns (statistic, p value, bandwidth).
    """
    d = np.asarray(d, dtype=float)
    T = len(d)
    if T < 10:
        return 0.0, 1.0, 0
    L = bandwidth(d, min_lag)
    lrv = float(long_run_cov(d, L)[0, 0]) / T          # long-run variance of d_t
    mean = float(d.mean())
    if lrv <= 0:
        return (math.inf, 0.0, L) if mean > 0 else (0.0, 1.0, L)
    hln = math.sqrt(max(1e-12, (T + 1 - 2 * L + L * (L + 1) / T) / T))
    stat = mean / math.sqrt(lrv / T) * hln
    df = max(1, T // max(L, 1) - 1)
    return stat, float(stats.t.sf(stat, df)), L


def sandwich(J: np.ndarray, r: np.ndarray, w: np.ndarray, min_lag: int, prior: np.ndarray | None = None) -> np.ndarray:
    """HAC covariance of weighted least squares estimates.

    J (T, m, p): d(prediction)/d(parameters) per row and joint; r (T, m):
    residuals at the estimate; w (m,): per-joint weights. Scores per row
    s_t = sum_j w_j^2 J_tj r_tj; cov = B^-1 S B^-1 with B = sum_t,j w_j^2 J_tj J_tj^T
    (+ ``prior`` (p, p), the precision of a Gaussian prior of a MAP estimate, taken as a pseudo-observation:
    B + prior and S + prior, so that a direction the data do not determine keeps the prior's variance instead
    of the zero variance of an estimate that sits at the prior's mean whatever the data).
    """
    w2 = (w ** 2)[None, :, None]
    B = np.einsum("tjp,tjq->pq", J * w2, J)
    if prior is not None:
        B = B + prior
    s = np.einsum("tjp,tj->tp", J * w2, r)
    L = bandwidth(s, min_lag)
    S = long_run_cov(s, L)
    if prior is not None:
        S = S + prior
    Binv = np.linalg.pinv(B)
    return Binv @ S @ Binv


def weighted_corr(a: np.ndarray, b: np.ndarray) -> float:
    """Correlation of two stacked (T, m) signals (uncentred: both are torque changes about 0)."""
    na, nb = float(np.sum(a * a)), float(np.sum(b * b))
    if na <= 0 or nb <= 0:
        return 0.0
    return float(np.sum(a * b) / math.sqrt(na * nb))


def encompassing(e_from: np.ndarray, e_to: np.ndarray, w: np.ndarray, min_lag: int) -> tuple[float, float, float, int]:
    """Harvey-Leybourne-Newbold (1998) forecast-encompassing test, HAC version, one-sided.

    Does the prediction with errors ``e_to`` carry information that the one with
    errors ``e_from`` lacks? Regress e_from = lam (e_from - e_to) + eps (stacked
    over joints, weights w); H0 lam = 0, H1 lam > 0. The variance of lam is the
    Newey-West sandwich of the scores s_t = sum_j w_j^2 x_tj eps_tj, x = e_from - e_to,
    so it comes from what is left *after* the better prediction (not from the
    size of the effect), and respects its autocorrelation. Student-t with T/L - 1
    degrees of freedom as in :func:`dm_test`. Returns (lam, statistic, p, bandwidth).
    """
    x = (e_from - e_to) * w
    y = e_from * w
    T = len(x)
    B = float(np.sum(x * x))
    if T < 10 or B <= 0:
        return 0.0, 0.0, 1.0, 0
    lam = float(np.sum(x * y)) / B
    s = np.sum(x * (y - lam * x), axis=1)
    L = bandwidth(s, min_lag)
    var = float(long_run_cov(s, L)[0, 0]) / B ** 2
    if var <= 0:
        return lam, (math.inf if lam > 0 else 0.0), (0.0 if lam > 0 else 1.0), L
    stat = lam / math.sqrt(var)
    df = max(1, T // max(L, 1) - 1)
    return lam, stat, float(stats.t.sf(stat, df)), L
