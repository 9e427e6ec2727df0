"""Statistics that respect autocorrelated residuals, and that coloured noise cannot fool.

Torque residuals are strongly autocorrelated (low-passed; unmodelled physics changes slowly; the
sensor noise itself may drift), so i.i.d. formulas call almost anything significant. Every test
here divides its statistic by a long-run (HAC) standard error obtained in two ways and rejects only
when both say so (an intersection test: its size is at most the smaller of the two sizes):

1. **Kernel HAC of the scores** (what the rows at hand say, structure and noise alike):

   a. the scores are summed over blocks of :attr:`Hac.block` rows, the analysis band's Nyquist
      interval 1 / (2 cutoff): the rows are oversampled, and an AR(1) fitted to oversampled scores
      has rho ~ 1 whatever their memory;
   b. VAR(1) prewhitening (Andrews & Monahan 1992, eq. 2.3): v_t = A v_{t-1} + u_t by OLS, the
      singular values of A capped at 0.97 (their section 3 adjustment);
   c. Andrews' (1991) AR(1) plug-in bandwidth of the quadratic-spectral (QS) kernel on u (eq. 6.4):
      S_T = 1.3221 (alpha(2) T)^(1/5), alpha(2) = sum_a 4 rho_a^2 s_a^4 / (1 - rho_a)^8 /
      sum_a s_a^4 / (1 - rho_a)^4 (rho_a, s_a^2: AR(1) of u's column a), and at least
      :attr:`Hac.min_bandwidth` blocks;
   d. recolouring: Omega = (I - A)^-1 [sum_k k_QS(k / S_T) Gamma_u(k)] (I - A)^-T (AM eq. 2.5);
   e. fixed-b reference distribution (Kiefer & Vogelsang 2005): with b = S_T / T fixed, a t statistic
      converges to W(1) / sqrt(Q_b), Q_b a quadratic functional of a Brownian bridge, not to N(0, 1).
      Q_b is matched in mean and variance by E Q_b chi2_nu / nu (Satterthwaite 1946; cf. Sun 2014's
      F approximation), so t sqrt(E Q_b) ~ t_nu with nu = 2 (E Q_b)^2 / Var Q_b, and a Wald statistic
      W E Q_b (nu - p + 1) / (nu p) ~ F(p, nu - p + 1). E Q_b and Var Q_b are those of the demeaned
      QS kernel on a grid (:func:`fixed_b`). Exact to ~2 % at the 5 % and 1 % levels for b <= 0.2,
      conservative beyond (tests/test_diagnose_colored_noise.py).

2. **The noise process** (:mod:`.noise`, estimated on the whole recording from state-matched
   differences), on the joints whose noise is not white: the variance the statistic would have if
   the residual were that noise, x' Gamma x with Gamma its autocovariance (joints independent);
   normal / chi2 reference. This is what keeps a drift of the sensor with a correlation time of
   seconds, which a few seconds of held-out rows cannot tell from structure, from being taken for an
   effect. (White noise is left to the kernel part, which resolves it.)

Used by rule (b) (:func:`encompassing`), rule (d') and the logged DM p values (:func:`dm_test`: kernel
part only; a more liberal "worse" test only makes acceptance harder), the sandwich uncertainty of rule
(e) (:func:`sandwich`) and the Wald tests of ``unexplained`` (:func:`ols_wald`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from scipy import stats

#: Andrews & Monahan's cap of the prewhitening VAR(1)'s singular values
PW_CAP = 0.97
#: grid points of the fixed-b functional's moments
FIXED_B_GRID = 4000


@dataclass(frozen=True)
class Hac:
    """How a call's scores are made long-run: block length, bandwidth floor, noise process, rows."""

    block: int = 1                       # rows summed per score block
    min_bandwidth: float = 0.0           # [blocks] smallest QS bandwidth
    noise: object | None = None          # noise.NoiseProcess (None: kernel HAC only)
    grid: np.ndarray | None = None       # (N,) sample index of every dataset row (step units)
    seg: np.ndarray | None = None        # (N,) its segment
    rates: tuple = ()                    # per segment (fs, step)
    rows: np.ndarray | None = None       # the dataset rows a call's arrays hold (bool (N,))
    joints: np.ndarray | None = None     # the joints of their columns
    squared: bool = False                # the tested series is the squared residual (cov 2 gamma^2, Gaussian)

    def on(self, rows, joints) -> "Hac":
        """The same settings for arrays that hold ``rows`` (bool mask) and ``joints`` (indices)."""
        return replace(self, rows=np.asarray(rows, dtype=bool), joints=np.atleast_1d(np.asarray(joints, dtype=int)))

    @property
    def with_noise(self) -> bool:
        return self.noise is not None and getattr(self.noise, "estimated", False) and self.rows is not None


def hac_for(ds, min_window: float) -> Hac:
    """The settings of a dataset: blocks of 1 / (2 cutoff), bandwidth >= min_window [s], its noise."""
    steps = [(s.fs, int(round(np.median(np.diff(s.rows)))) if len(s.rows) > 1 else 1) for s in ds.segments]
    dt = steps[0][1] / steps[0][0]
    block = max(1, int(round(1.0 / (2.0 * ds.cutoff * dt))))
    return Hac(block=block, min_bandwidth=min_window / (block * dt), noise=getattr(ds, "noise_process", None),
               grid=ds.grid, seg=ds.seg_id, rates=tuple(steps))


# ---------------------------------------------------------------------------------------------
# 1. kernel HAC
# ---------------------------------------------------------------------------------------------
def qs_kernel(x: np.ndarray) -> np.ndarray:
    """Quadratic-spectral kernel (Andrews 1991, eq. 2.7)."""
    x = np.asarray(x, dtype=float)
    out = np.ones_like(x)
    nz = x != 0
    z = 6.0 * np.pi * x[nz] / 5.0
    out[nz] = 25.0 / (12.0 * np.pi ** 2 * x[nz] ** 2) * (np.sin(z) / z - np.cos(z))
    return out


@dataclass
class LongRun:
    omega: np.ndarray        # (p, p) long-run covariance of the sum of the scores
    b: float                 # bandwidth / sample size (fixed-b)
    E: float                 # E Q_b
    nu: float                # Satterthwaite degrees of freedom

    def t_sf(self, stat: float) -> float:
        """P(T > stat) under the fixed-b reference."""
        return float(stats.t.sf(stat * math.sqrt(self.E), self.nu))

    def f_sf(self, W: float, p: int) -> float:
        d2 = max(self.nu - p + 1, 0.5)
        return float(stats.f.sf(W * self.E * d2 / (self.nu * p), p, d2))

    def t_crit(self, level: float = 0.975) -> float:
        return float(stats.t.ppf(level, self.nu) / math.sqrt(self.E))


def block_sums(s: np.ndarray, m: int) -> np.ndarray:
    """Sums of s (T, p) over consecutive blocks of m rows (the remainder joins the last block)."""
    if m <= 1 or len(s) < 2 * m:
        return s
    n = len(s) // m
    out = s[:n * m].reshape(n, m, -1).sum(axis=1)
    out[-1] += s[n * m:].sum(axis=0)
    return out


def kernel_lrv(u: np.ndarray, S: float) -> np.ndarray:
    """sum_k k_QS(k / S) Gamma_u(k) (Gamma_u(k) = sum_t u_{t+k} u_t', both signs of k) of demeaned u (T, p)."""
    u = np.asarray(u, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    G = _autocov(u)
    k = qs_kernel(np.arange(len(u)) / S)
    return G[0] + np.einsum("k,kab->ab", k[1:], G[1:] + np.transpose(G[1:], (0, 2, 1)))


def _autocov(u: np.ndarray) -> np.ndarray:
    """G[k] = sum_t u[t+k] u[t]' (k = 0..T-1) of demeaned u (T, p), by FFT."""
    T = len(u)
    nfft = 1 << int(math.ceil(math.log2(2 * T)))
    F = np.fft.rfft(u, nfft, axis=0)
    return np.fft.irfft(F[:, :, None] * np.conj(F[:, None, :]), nfft, axis=0)[:T]


def _ar1_alpha2(u: np.ndarray) -> float:
    num = den = 0.0
    for a in range(u.shape[1]):
        x = u[:, a]
        xx = float(x[:-1] @ x[:-1])
        if xx <= 0:
            continue
        rho = min(max(float(x[1:] @ x[:-1]) / xx, -PW_CAP), PW_CAP)
        s2 = float(np.mean((x[1:] - rho * x[:-1]) ** 2))
        num += 4.0 * rho ** 2 * s2 ** 2 / (1.0 - rho) ** 8
        den += s2 ** 2 / (1.0 - rho) ** 4
    return num / den if den > 0 else 0.0


def long_run(s: np.ndarray, hac: Hac) -> LongRun:
    """Long-run covariance of sum_t s_t (s: (T,) or (T, p) scores), steps 1a-1e of the module doc."""
    s = np.asarray(s, dtype=float)
    if s.ndim == 1:
        s = s[:, None]
    v = block_sums(s - s.mean(axis=0), hac.block)
    v = v - v.mean(axis=0)
    T, p = v.shape
    if T < 8:                                           # too short to whiten: one block, b = 1
        return LongRun(v.T @ v, 1.0, *fixed_b(1.0))
    A = np.linalg.lstsq(v[:-1], v[1:], rcond=None)[0].T
    U, sv, Vt = np.linalg.svd(A)
    if sv.max() > PW_CAP:
        A = U @ np.diag(np.minimum(sv, PW_CAP)) @ Vt
    u = v[1:] - v[:-1] @ A.T
    S = max(1.3221 * (_ar1_alpha2(u) * (T - 1)) ** 0.2, hac.min_bandwidth, 1e-6)
    Binv = np.linalg.inv(np.eye(p) - A)
    omega = Binv @ kernel_lrv(u, S) @ Binv.T * (T / (T - 1))
    b = min(1.0, S / T)
    return LongRun(omega, b, *fixed_b(b))


def _fixed_b_moments(b: float, n: int = FIXED_B_GRID) -> tuple[float, float]:
    """E Q_b and Satterthwaite's nu of the demeaned QS kernel K_ij = k((i - j) / (n b)) on an n-point
    grid of [0, 1], in O(n) (K is Toeplitz): with S = 1'K1, F = ||K||^2, R = ||K1||^2,
    E = 1 - S / n^2 and ||C K C||^2 = F - 2 R / n + S^2 / n^2 (C = I - 11'/n, the demeaning)."""
    k = qs_kernel(np.arange(n) / (n * b))
    w = n - np.arange(n)
    S = float(n * k[0] + 2.0 * np.sum(w[1:] * k[1:]))
    F = float(n * k[0] ** 2 + 2.0 * np.sum(w[1:] * k[1:] ** 2))
    c = np.cumsum(k)
    rows = c + c[::-1] - k[0]                  # row i: sum_j k(|i - j|) = c[i] + c[n-1-i] - k[0]
    R = float(rows @ rows)
    E = 1.0 - S / n ** 2
    V = 2.0 * (F - 2.0 * R / n + S * S / n ** 2) / n ** 2
    return E, 2.0 * E * E / V


def fixed_b(b: float) -> tuple[float, float]:
    """(E Q_b, nu) of the QS kernel's fixed-b variance functional (b below 0.005, where nu > 200 and
    the reference is normal to within 0.5 %, counts as 0.005)."""
    return _fixed_b_moments(min(max(float(b), 0.005), 1.0))


# ---------------------------------------------------------------------------------------------
# 2. the noise process
# ---------------------------------------------------------------------------------------------
def noise_quad(X: np.ndarray, hac: Hac, weights: np.ndarray | None = None) -> np.ndarray | None:
    """sum_j w_j^2 X_j' Gamma_j X_j for X (T, m, p) on ``hac.rows`` x ``hac.joints`` (None: no noise model).

    Gamma_j: joint j's noise autocovariance between the rows (zero across segments). Only joints whose
    noise is not white (``NoiseProcess.white``) count: white noise decorrelates within a fraction of a
    second, which the kernel HAC of the rows at hand resolves (tests/test_diagnose_colored_noise.py);
    a noise correlated over seconds is what a few seconds of rows cannot tell from structure.
    """
    if not hac.with_noise or all(hac.noise.white(int(j)) for j in hac.joints):
        return None
    X = np.asarray(X, dtype=float)
    if X.ndim == 2:
        X = X[:, None, :]
    T, m, p = X.shape
    idx = np.flatnonzero(hac.rows)
    if len(idx) != T or len(hac.joints) != m:
        raise ValueError(f"noise_quad: arrays of {T} rows x {m} joints for {len(idx)} rows x {len(hac.joints)} joints")
    out = np.zeros((p, p))
    seg, grid = hac.seg[idx], hac.grid[idx]
    for sgm in np.unique(seg):
        sel = seg == sgm
        pos = grid[sel] - grid[sel].min()
        span = int(pos.max()) + 1
        fs, step = hac.rates[int(sgm)]
        nfft = 1 << int(math.ceil(math.log2(2 * span)))
        for a, j in enumerate(hac.joints):
            if hac.noise.white(int(j)):
                continue                      # white noise: the kernel HAC of the rows sees it (see below)
            Xa = X[sel, a, :]
            cols = np.flatnonzero(np.any(Xa != 0, axis=0))
            if not len(cols):
                continue
            g = hac.noise.acov(int(j), span - 1, fs, step)
            if hac.squared:
                g = 2.0 * g * g
            kern = np.zeros(nfft)
            kern[:span] = g
            kern[nfft - span + 1:] = g[1:][::-1]
            emb = np.zeros((nfft, len(cols)))
            emb[pos] = Xa[:, cols]
            GX = np.fft.irfft(np.fft.rfft(emb, axis=0) * np.fft.rfft(kern)[:, None], nfft, axis=0)[pos]
            wj = 1.0 if weights is None else float(weights[a]) ** 2
            out[np.ix_(cols, cols)] += wj * (Xa[:, cols].T @ GX)
    return 0.5 * (out + out.T)


# ---------------------------------------------------------------------------------------------
# tests
# ---------------------------------------------------------------------------------------------
def dm_test(d: np.ndarray, hac: Hac) -> tuple[float, float, float]:
    """One-sided Diebold-Mariano test of mean(d) > 0 (d = loss before - loss after), kernel HAC,
    fixed-b reference. Returns (statistic, p value, b)."""
    d = np.asarray(d, dtype=float)
    T = len(d)
    if T < 10:
        return 0.0, 1.0, 1.0
    lr = long_run(d, hac)
    var = float(lr.omega[0, 0]) / T ** 2                  # variance of mean(d)
    mean = float(d.mean())
    if var <= 0:
        return (math.inf, 0.0, lr.b) if mean > 0 else (0.0, 1.0, lr.b)
    stat = mean / math.sqrt(var)
    return stat, lr.t_sf(stat), lr.b


def encompassing(e_from: np.ndarray, e_to: np.ndarray, w: np.ndarray, hac: Hac) -> tuple[float, float, float, float]:
    """Harvey-Leybourne-Newbold (1998) forecast-encompassing test, one-sided, HAC.

    Does the prediction with errors ``e_to`` carry information that the one with errors ``e_from``
    lacks? Regress e_from = lam (e_from - e_to) + eps (stacked over joints, weights w); H0 lam = 0,
    H1 lam > 0. Kernel part: the sandwich of the scores s_t = sum_j x_tj eps_tj, x = (e_from - e_to) w,
    so its variance comes from what is left *after* the better prediction (not from the size of
    the effect); noise part: var(lam) = sum_j w_j^2 x_j' Gamma_j x_j / (x'x)^2 (``hac.on(rows,
    joints)`` tells which rows and joints the arrays hold). p = the larger of the two p values.
    Returns (lam, statistic of the kernel part, p, b).
    """
    x = (e_from - e_to) * w
    y = e_from * w
    T = len(x)
    B = float(np.sum(x * x))
    if T < 10 or B <= 0:
        return 0.0, 0.0, 1.0, 1.0
    lam = float(np.sum(x * y)) / B
    s = np.sum(x * (y - lam * x), axis=1)
    lr = long_run(s, hac)
    var = float(lr.omega[0, 0]) / B ** 2
    if var <= 0:
        return lam, (math.inf if lam > 0 else 0.0), (0.0 if lam > 0 else 1.0), lr.b
    stat = lam / math.sqrt(var)
    p = lr.t_sf(stat)
    q = noise_quad(x[:, :, None] if x.ndim == 2 else x[:, None, None], hac, w)
    if q is not None and q[0, 0] > 0:
        p = max(p, float(stats.norm.sf(lam / math.sqrt(q[0, 0] / B ** 2))))
    return lam, stat, p, lr.b


def sandwich(J: np.ndarray, r: np.ndarray, w: np.ndarray, hac: Hac,
             prior: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """HAC covariance of weighted least squares estimates, with the noise part, and the critical value
    of its two-sided 95 % interval.

    J (T, m, p): d(prediction)/d(parameters) per row and joint; r (T, m): residuals at the estimate;
    w (m,): per-joint weights. Scores s_t = sum_j w_j^2 J_tj r_tj, B = sum_t,j w_j^2 J_tj J_tj^T;
    kernel part C_k = B^-1 Omega B^-1; noise part C_n = B^-1 (sum_j w_j^4 J_j' Gamma_j J_j) B^-1.
    Returns (C_k + [C_n - C_k]_+, c): the positive part makes g'Cg >= max(g'C_k g, g'C_n g) in every
    direction g; c is the fixed-b 97.5 % point of the kernel part (>= 1.96, the noise part's), so
    that estimate +- c sqrt(g'Cg) holds both 95 % intervals.

    ``prior`` (p, p): the precision of a Gaussian prior of a MAP estimate, taken as a pseudo-observation
    (B + prior, Omega + prior, and the noise part's meat + prior), so that a direction the data do not
    determine keeps the prior's variance instead of the zero variance of an estimate that sits at the
    prior's mean whatever the data.
    """
    w2 = (w ** 2)[None, :, None]
    B = np.einsum("tjp,tjq->pq", J * w2, J)
    s = np.einsum("tjp,tj->tp", J * w2, r)
    lr = long_run(s, hac)
    omega = lr.omega
    if prior is not None:
        B, omega = B + prior, omega + prior
    Binv = np.linalg.pinv(B)
    C = Binv @ omega @ Binv
    q = noise_quad(J, hac, w ** 2)
    if q is not None:
        if prior is not None:
            q = q + prior
        D = Binv @ q @ Binv - C
        ev, V = np.linalg.eigh(0.5 * (D + D.T))
        C = C + (V * np.maximum(ev, 0.0)) @ V.T
    return C, max(1.96, lr.t_crit(0.975))


def ols_wald(X: np.ndarray, y: np.ndarray, test: list[int], hac: Hac) -> tuple[np.ndarray, float, float]:
    """OLS y = X b of one joint's residual on the rows of ``hac`` (its ``joints`` = that joint);
    Wald test of b[test] = 0: kernel HAC with the fixed-b F reference, and (with a noise model)
    chi2 with the noise's covariance; p = the larger. Returns (b, R² of the fit, p)."""
    b, *_ = np.linalg.lstsq(X, y, rcond=None)
    res = y - X @ b
    yc = y - y.mean()
    den = float(yc @ yc)
    r2 = 1.0 - float(res @ res) / den if den > 0 else 0.0
    Binv = np.linalg.pinv(X.T @ X)
    bt = b[test]
    lr = long_run(X * res[:, None], hac)
    V = (Binv @ lr.omega @ Binv)[np.ix_(test, test)]
    try:
        W = float(bt @ np.linalg.solve(V, bt))
    except np.linalg.LinAlgError:
        return b, r2, 1.0
    p = lr.f_sf(W, len(test))
    q = noise_quad(X, hac)
    if q is not None:
        Vn = (Binv @ q @ Binv)[np.ix_(test, test)]
        try:
            Wn = float(bt @ np.linalg.solve(Vn, bt))
            p = max(p, float(stats.chi2.sf(Wn, len(test))))
        except np.linalg.LinAlgError:
            pass
    return b, r2, p


def weighted_corr(a: np.ndarray, b: np.ndarray) -> float:
    """Correlation of two stacked (T, m) signals (uncentred: both are torque changes about 0)."""
    na, nb = float(np.sum(a * a)), float(np.sum(b * b))
    if na <= 0 or nb <= 0:
        return 0.0
    return float(np.sum(a * b) / math.sqrt(na * nb))


# ---------------------------------------------------------------------------------------------
# Bartlett (Newey-West) long-run covariance: the change-point scan's (change.py, calibrated with it)
# ---------------------------------------------------------------------------------------------
def bandwidth(x: np.ndarray, min_lag: int) -> int:
    """Bartlett bandwidth: max(min_lag, the lag where the autocorrelation first drops below 0.1), at most
    a quarter of the data (change.py's sup-LM scan)."""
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
