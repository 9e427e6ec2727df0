"""The torque noise of the recordings in the analysis band: its level and its autocovariance.

Unmodelled physics is a function of the state (q, qd, qdd); sensor noise is not. Where the motion
revisits a state at another time, the difference of the residual between the two visits holds no
physics, only noise (a difference-based variance estimator in the state space: Rice 1984; the Gamma
test, Stefansson, Koncar & Jones 1997, Evans & Jones 2002). On the nominal model's residual e, per
joint j (:func:`estimate`):

1. **pairs** (:func:`neighbours`, :func:`refine`): for every row i the ``N_NEIGHBOURS`` points nearest
   in the standardised state z = (q, qd, qdd) / std of the moving joints, among the rows at least
   ``min_sep`` seconds away (or in another recording, whose noise is independent), with a preference
   for the nearer in time (``TIME_WEIGHT``: slow changes of the physics differ less over a shorter
   time); each match is moved to the nearest point of its pass (linear between two rows);
2. a friction level drifting in time, c_j(t) sgn(qd_j), is not a function of the state either, but it
   changes sign with the motion, which sensor noise does not: it is fitted to the pairs' differences
   and removed (:func:`friction_level_drift`);
3. **level** (:func:`gamma_test`): gamma_k = 1/2 var(e_i - e_nn_k(i)) against delta_k = mean |dz|^2,
   k = 1..N_NEIGHBOURS, fitted by a line; its intercept (the difference variance of a perfect
   match) is the in-band noise variance. The variance is that of the differences' Gaussian core
   (iterated 3-sigma clipping): pairs across a change of the physics (a payload picked up, a
   collision-like burst) are outliers, not noise;
4. **autocovariance** (:func:`run_acov`): along the matched passes, gamma(k) = 1/2 mean[D(0) D(k)],
   D(k) = e_{i+k} - e_{nn(i)+k} (passes with an outlier anywhere left out), fitted by white noise
   through the analysis filter plus a first-order Gauss-Markov (AR(1)) drift of correlation time
   ``corr_time`` (non-negative weights, :func:`fit_shape`), scaled to the level of step 3.
   ``min_sep`` grows to 4 x the correlation time found (the lag range to 3 x), so that the two
   visits' noise is independent.

The noise is called "not white" (:meth:`NoiseProcess.white`) when its long-run variance is at least
``NOT_WHITE_RATIO`` x that of white noise of the same in-band variance and at least
``NOT_WHITE_SHARE`` of that variance is correlated. Where nothing moves or the recordings do not
revisit their states (median match distance above ``MAX_DISTANCE``), the noise is taken from the
torque content above the cutoff, extrapolated into the band as if it were white (what the tool did
before), and ``method`` says so.

The level is the noise of rule (a)'s practical floor, of the selection's weights and of
``unexplained``'s "above noise"; it includes the noise the model torque takes in from the measured
motion (qdd from a noisy qd), which the torque content above the cutoff does not show (on the
cobot6r plant recordings of the tests, noise on: 1.2-1.6 x that extrapolation on j1-j3). The process
is what the statistics (:mod:`.stats`) test against: a residual that is pure coloured noise is then
noise, not "physics outside the vocabulary".
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.optimize import nnls
from scipy.signal import butter, sosfreqz
from scipy.spatial import cKDTree

#: state neighbours per row of the Gamma test
N_NEIGHBOURS = 5
#: [standardised state units] median match distance above which states count as not revisited
MAX_DISTANCE = 0.5
#: at most this many query rows (evenly spaced) for the pairs, and matched passes for the autocovariance
MAX_QUERIES = 4000
MAX_RUNS = 1500
#: [state units] distance a whole recording's duration adds to a match (prefer matches near in time)
TIME_WEIGHT = 1.0
#: [s] knot spacing of the friction level drift removed before the noise is measured
DRIFT_KNOTS = 15.0
#: [rad/s] zero-velocity band of the sign in that drift (friction.smooth_sign)
DRIFT_BAND = 0.01
#: differences beyond CLIP robust standard deviations are outliers (changes, bursts), not noise;
#: CLIP_VAR: the variance of a standard normal clipped there (the correction)
CLIP = 3.0
CLIP_VAR = 0.9733
#: a matched pass with a difference beyond RUN_CLIP robust standard deviations anywhere is left out
RUN_CLIP = 5.0
#: the noise is "not white" when its long-run variance is at least this x that of white noise
#: of the same in-band variance (tests that assumed white noise would be off by >= sqrt of it)
NOT_WHITE_RATIO = 2.0
#: ... and at least this share of its in-band variance is correlated (the Gauss-Markov part)
NOT_WHITE_SHARE = 0.5


@dataclass
class NoiseProcess:
    """Per joint: in-band noise variance, its white share and the drift's correlation time [s]."""

    variance: np.ndarray
    white_share: np.ndarray
    corr_time: np.ndarray
    white_extrapolation: np.ndarray          # std of the white-noise extrapolation (for comparison)
    cutoff: float
    method: str
    rates: tuple = ()                         # (fs, step) of every segment
    pairs: int = 0
    min_sep: float = 0.0
    median_distance: float = float("nan")
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.variance)

    @property
    def estimated(self) -> bool:
        return self.method.startswith("state")

    def acov(self, j: int, K: int, fs: float, step: int) -> np.ndarray:
        """gamma(k), k = 0..K rows, of joint j's noise on rows ``step`` samples apart at rate fs."""
        key = (j, K, fs, step)
        if key not in self._cache:
            w = _shape_white(K, self.cutoff, fs, step)
            g = _shape_gm(K, float(self.corr_time[j]), self.cutoff, fs, step) if self.white_share[j] < 1 else 0.0
            s = float(self.white_share[j])
            self._cache[key] = self.variance[j] * (s * w + (1 - s) * g)
        return self._cache[key]

    def long_run_ratio(self, j: int) -> float:
        """Long-run variance of joint j's noise / that of white noise of the same in-band variance."""
        if not self.rates:
            return 1.0
        fs, step = self.rates[0]
        K = int(min(200000, max(50, 20 * self.corr_time[j] * fs / step)))
        w = _shape_white(K, self.cutoff, fs, step)
        g = self.acov(j, K, fs, step) / max(self.variance[j], 1e-300)
        return float((2 * g.sum() - g[0]) / (2 * w.sum() - w[0]))

    def flatness(self, j: int) -> float:
        """Spectral flatness (geometric / arithmetic mean) of the noise spectrum over 0..cutoff/2: 1 if white."""
        f = np.linspace(0.0, 0.5 * self.cutoff, 200)[1:]
        s = float(self.white_share[j])
        tau = float(self.corr_time[j])
        S = s / self.cutoff + (1 - s) * 4 * tau / (1 + (2 * np.pi * f * tau) ** 2)   # one-sided PSDs
        return float(np.exp(np.mean(np.log(S))) / np.mean(S))

    def white(self, j: int) -> bool:
        """White in band unless most of the variance is correlated and the long-run variance shows it
        (a small correlated share with a long time is what state-matched differences keep of a slow
        change of the physics more often than a property of the sensor)."""
        key = ("white", j)
        if key not in self._cache:
            self._cache[key] = bool(self.long_run_ratio(j) < NOT_WHITE_RATIO
                                    or self.white_share[j] > 1.0 - NOT_WHITE_SHARE)
        return self._cache[key]

    def summary(self, names: list[str]) -> dict:
        """The ``noise`` block of diagnosis.json."""
        per = {}
        for j, name in enumerate(names):
            per[name] = {"std": float(self.std[j]), "white_extrapolation": float(self.white_extrapolation[j]),
                         "white_share": float(self.white_share[j]), "correlation_time": float(self.corr_time[j]),
                         "long_run_ratio": self.long_run_ratio(j), "spectral_flatness": self.flatness(j),
                         "white": self.white(j)}
        return {"method": self.method, "pairs": self.pairs, "min_separation": self.min_sep,
                "median_match_distance": self.median_distance, "joints": per, "statement": self.statement(names)}

    def statement(self, names: list[str]) -> str:
        """One sentence: is the noise white in the analysis band (with numbers), and how it was measured."""
        colored = [j for j in range(len(names)) if not self.white(j)]
        how = (f"noise from {self.pairs} state-matched pairs of rows at least {self.min_sep:.3g} s apart"
               if self.estimated else self.method)
        if not colored:
            return f"The torque noise is white in the analysis band on every joint ({how})."

        def span(vals, fmt):
            lo, hi = min(vals), max(vals)
            return fmt.format(lo) if fmt.format(lo) == fmt.format(hi) else f"{fmt.format(lo)}-{fmt.format(hi)}"
        return (f"The torque noise is not white in the analysis band on {', '.join(names[j] for j in colored)}: "
                f"{span([self.std[j] for j in colored], '{:.2g}')} N·m in band, "
                f"{span([100 * (1 - self.white_share[j]) for j in colored], '{:.0f}')} % of it correlated over "
                f"{span([self.corr_time[j] for j in colored], '{:.2g}')} s (long-run variance "
                f"{span([self.long_run_ratio(j) for j in colored], '{:.0f}')} x that of white noise of the same "
                f"size, spectral flatness {span([self.flatness(j) for j in colored], '{:.2f}')} where white noise "
                f"gives 1); extrapolated from above the cutoff as if white it would be "
                f"{span([self.white_extrapolation[j] for j in colored], '{:.2g}')} N·m ({how}).")


# ---------------------------------------------------------------------------------------------
def white_extrapolation(ds) -> np.ndarray:
    """In-band noise std per joint [N*m] from the torque content above the cutoff, as if white.

    For white noise of std sigma, tau - F(tau) has variance ~sigma^2 (1 - 2 fc/fs); the noise left
    in the analysis band is ~sigma sqrt(2 fc/fs). The median absolute deviation keeps steps and
    bursts from inflating it. (Coloured noise has little content above the cutoff: this is then far
    too small, e.g. 0.03 N·m for AR(1) noise of 0.5 N·m and 1 s correlation time.)
    """
    vals = []
    for s in ds.segments:
        hp = s.tau_raw - ds.filtered(s, s.tau_raw)
        frac = min(0.9, 2 * ds.cutoff / s.fs)
        sigma = 1.4826 * np.median(np.abs(hp - np.median(hp, axis=0)), axis=0) / np.sqrt(1 - frac)
        vals.append(sigma * np.sqrt(frac))
    return np.max(np.array(vals), axis=0)


def estimate(ds, e0: np.ndarray) -> NoiseProcess:
    """The noise process of the dataset from the nominal residual e0 (N, n) (see the module doc)."""
    white = ds.noise_white
    n = e0.shape[1]
    rates = tuple((s.fs, int(round(np.median(np.diff(s.rows))))) for s in ds.segments)
    fallback = NoiseProcess(white ** 2, np.ones(n), np.zeros(n), white, ds.cutoff,
                            "white-noise extrapolation of the torque content above the cutoff "
                            "(the recordings do not revisit their states)", rates)
    Z = standardized_state(ds)
    if Z.shape[1] == 0 or ds.N < 50:
        fallback.method = ("white-noise extrapolation of the torque content above the cutoff (no joint moves: "
                           "the recordings revisit no state)")
        return fallback
    q = np.unique(np.linspace(0, ds.N - 1, min(ds.N, MAX_QUERIES)).round().astype(int))
    fs, step = rates[0]
    dt = step / fs
    T_max = max(float(np.ptp(s.t[s.rows])) for s in ds.segments)
    K_s, sep = 1.0, 2.0
    out = fallback
    tw = TIME_WEIGHT / max(T_max, 1e-9)
    for _ in range(3):
        idx, dist = neighbours(Z, ds.t, ds.seg_id, q, sep, N_NEIGHBOURS, tw)
        good = np.isfinite(dist[:, 0])
        if good.any():
            b, lm, d = refine(Z, ds, q[good], idx[good])
            idx[good], dist[good] = b, d
            lam = np.zeros(idx.shape)
            lam[good] = lm
        med = float(np.median(dist[good, 0])) if good.any() else math.inf
        if good.sum() < 50 or med > MAX_DISTANCE:
            break                      # not revisited (this far apart): keep what the last pass found
        good &= dist[:, 0] <= 3 * med                   # rows the motion really revisits
        e = friction_level_drift(ds, e0, q[good], idx[good, 0], lam[good, 0])
        var = gamma_test(e, q[good], idx[good], lam[good], dist[good])
        lags = lag_grid(max(5, int(round(K_s / dt))))
        every = max(1, int(good.sum()) // MAX_RUNS)
        runs = run_index(ds, q[good][::every], idx[good, 0][::every], lam[good, 0][::every], lags)
        share, tau = np.ones(n), np.zeros(n)
        for j in range(n):
            g, cnt = run_acov(e[:, j], runs, float(var[j]))
            share[j], tau[j] = fit_shape(g, cnt, lags, ds.cutoff, fs, step)
        out = NoiseProcess(np.maximum(var, 1e-18), share, tau, white, ds.cutoff,
                           "state-matched differences of the nominal residual (Gamma test)", rates,
                           int(good.sum()), sep, med)
        need = max(1.0, 3.0 * float(tau.max()))
        if need <= K_s * 1.05 or K_s >= T_max / 4:
            break
        K_s = min(need, T_max / 4)
        sep = max(2.0 * K_s, 4.0 * float(tau.max()))
    return out


def lag_grid(K: int) -> np.ndarray:
    """Lags 0..K rows: every one up to 20, then ~60 log-spaced (the fitted shapes are smooth)."""
    return np.unique(np.concatenate([np.arange(min(K, 20) + 1), np.geomspace(20, max(K, 20), 60).round()])).astype(int)


def standardized_state(ds) -> np.ndarray:
    """(N, d) the (q, qd, qdd) of the joints that move (as the library counts it: 95th-percentile
    speed above ``library.MOVING``), each divided by its std. A joint held still contributes only its
    sensor noise, and a recording in which nothing moves (a held pose) revisits no state: (N, 0)."""
    from .library import MOVING
    moving = np.percentile(np.abs(ds.qd), 95, axis=0) > MOVING
    Z = np.column_stack([ds.q[:, moving], ds.qd[:, moving], ds.qdd[:, moving]])
    if Z.shape[1] == 0:
        return Z
    s = Z.std(axis=0)
    keep = s > 1e-9 * max(float(s.max()), 1e-300)
    return Z[:, keep] / s[keep]


def neighbours(Z, t, seg, query, min_sep: float, k: int, time_weight: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The k state-nearest rows of each query row among rows >= min_sep away in time (or in
    another segment): (idx (Q, k), state distance (Q, k); inf where there are none).

    ``time_weight`` [state units per s] adds that much distance per second of time between the two
    rows, so that of equally good matches the nearer in time is taken (slow changes of the physics,
    a friction level drifting or a payload picked up, differ less over a shorter time)."""
    Q = len(query)
    idx = np.zeros((Q, k), dtype=int)
    dist = np.full((Q, k), np.inf)
    blk = min_sep / 2.0
    t0 = {s: float(t[seg == s].min()) for s in np.unique(seg)}
    ts = t - np.array([t0[s] for s in seg])
    F = np.column_stack([Z, time_weight * ts])
    key = np.floor(ts[query] / blk).astype(int)
    for s in np.unique(seg[query]):
        for b in np.unique(key[seg[query] == s]):
            m = np.flatnonzero((seg[query] == s) & (key == b))
            lo, hi = t[query[m]].min() - min_sep, t[query[m]].max() + min_sep
            cand = np.flatnonzero((seg != s) | (t < lo) | (t > hi))
            if len(cand) < k:
                continue
            _, i = cKDTree(F[cand]).query(F[query[m]], k=k)
            i = cand[i.reshape(len(m), k)]
            idx[m] = i
            dist[m] = np.linalg.norm(Z[i] - Z[query[m]][:, None, :], axis=2)
    order = np.argsort(dist, axis=1)                   # by state distance (the Gamma test's delta)
    return np.take_along_axis(idx, order, 1), np.take_along_axis(dist, order, 1)


def refine(Z, ds, query: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each match moved to the nearest point of its pass: the segment to the row before or after it
    (contiguous rows of one recording), at fraction lam. Returns (base, lam, distance), the match
    being the point base + lam (0 <= lam < 1) between rows base and base + 1: a linear interpolation
    of the state, and of the residual there, which leaves a mismatch of second order in the step."""
    N = ds.N
    zq = Z[query][:, None, :]
    base, lam = idx.copy(), np.zeros(idx.shape)
    dist = np.linalg.norm(Z[idx] - zq, axis=2)
    for a in (-1, 0):                                   # segments (idx - 1, idx) and (idx, idx + 1)
        b0 = np.clip(idx + a, 0, N - 2)
        ok = (idx + a >= 0) & (idx + a <= N - 2)
        ok &= (ds.seg_id[b0] == ds.seg_id[b0 + 1]) & (ds.grid[b0 + 1] - ds.grid[b0] == 1)
        v = Z[b0 + 1] - Z[b0]
        vv = np.maximum(np.sum(v * v, axis=2), 1e-300)
        f = np.clip(np.sum((zq - Z[b0]) * v, axis=2) / vv, 0.0, 1.0)
        d = np.linalg.norm(Z[b0] + f[..., None] * v - zq, axis=2)
        better = ok & (d < dist)
        base[better], lam[better], dist[better] = b0[better], f[better], d[better]
    up = lam >= 1.0 - 1e-12                             # the end point: that row itself
    base[up], lam[up] = base[up] + 1, 0.0
    return base, lam, dist


def at(x: np.ndarray, base: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """x at the points base + lam (linear between rows base and base + 1; lam = 0: row base)."""
    nxt = np.minimum(base + 1, len(x) - 1)
    if x.ndim == 1:
        return (1.0 - lam) * x[base] + lam * x[nxt]
    return (1.0 - lam)[..., None] * x[base] + lam[..., None] * x[nxt]


def friction_level_drift(ds, e: np.ndarray, query: np.ndarray, base: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """e minus the part of it that is a slowly varying friction level, c_j(t) sgn(qd_j).

    A friction level that drifts (joints warming up) is not a function of the state either, but it
    changes sign with the motion, which sensor noise does not: for state-matched pairs (i, m),
    e_i - e_m = c(t_i) s_i - c(t_m) s_m + noise, s = sgn(qd_j). c_j(t) (piecewise linear, knots
    every :data:`DRIFT_KNOTS` s of each recording) is fitted to the pairs' differences by least
    squares (iterated without the pairs that are outliers of the fit: a payload picked up is not a
    friction level) and removed, so that ``friction_drift`` is judged against the sensor's noise, not
    its own.
    """
    from cobot_observer_core import friction as fr
    H = _time_hats(ds)
    out = e.copy()
    for j in range(e.shape[1]):
        sj = fr.smooth_sign(ds.qd[:, j], DRIFT_BAND)
        X = H[query] * sj[query, None] - at(H * sj[:, None], base, lam)
        D = e[query, j] - at(e[:, j], base, lam)
        if not np.any(X):
            continue
        keep = np.ones(len(D), dtype=bool)
        for _ in range(5):                   # least squares on the pairs that are no outliers of its fit
            beta = np.linalg.lstsq(X[keep], D[keep], rcond=1e-8)[0]
            r = D - X @ beta
            keep = np.abs(r) <= CLIP * math.sqrt(_robust_var(r)[0])
        out[:, j] -= (H @ beta) * sj
    return out


def _time_hats(ds) -> np.ndarray:
    """(N, K) piecewise-linear hat functions of each recording's time, knots every DRIFT_KNOTS s."""
    cols = []
    for i, seg in enumerate(ds.segments):
        m = ds.seg_id == i
        t = ds.t[m]
        knots = np.linspace(t.min(), t.max(), max(2, int(round(np.ptp(t) / DRIFT_KNOTS)) + 1))
        B = np.zeros((ds.N, len(knots)))
        for k in range(len(knots)):
            y = np.zeros(len(knots))
            y[k] = 1.0
            B[m, k] = np.interp(t, knots, y)
        cols.append(B)
    return np.concatenate(cols, axis=1)


def _robust_var(x: np.ndarray) -> np.ndarray:
    """Per column: the variance of the Gaussian core of x (iterated 3-sigma clipping from the MAD,
    corrected for the clipping): pairs that straddle a change of the physics (a payload picked up,
    a collision-like burst) are outliers of the differences and do not count as noise."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    out = np.zeros(x.shape[1])
    for a in range(x.shape[1]):
        v = x[:, a] - np.median(x[:, a])
        s = 1.4826 * float(np.median(np.abs(v)))
        for _ in range(8):
            keep = np.abs(v) <= CLIP * s
            if keep.sum() < 10:
                break
            s_new = float(np.sqrt(np.mean(v[keep] ** 2) / CLIP_VAR))
            if abs(s_new - s) <= 1e-6 * max(s, 1e-300):
                s = s_new
                break
            s = s_new
        out[a] = s * s
    return out


def gamma_test(e: np.ndarray, query: np.ndarray, base: np.ndarray, lam: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Per joint: the intercept of 1/2 var(e_i - e_nn_k) against mean |dz|^2 over k (the noise variance)."""
    k = base.shape[1]
    delta = np.array([np.mean(dist[:, m] ** 2) for m in range(k)])
    gam = np.array([0.5 * _robust_var(e[query] - at(e, base[:, m], lam[:, m])) for m in range(k)])   # (k, n)
    if np.ptp(delta) <= 1e-12 * max(delta.max(), 1e-300):
        return gam.mean(axis=0)
    A = np.column_stack([np.ones(k), delta])
    coef = np.linalg.lstsq(A, gam, rcond=None)[0]
    # a negative slope is no mismatch to correct for; the intercept is then the plain mean
    out = np.where(coef[1] > 0, coef[0], gam.mean(axis=0))
    return np.clip(out, 0.05 * gam.min(axis=0), None)


def run_index(ds, query: np.ndarray, base: np.ndarray, lam: np.ndarray, lags: np.ndarray):
    """Row indices of the matched passes at the given lags (query rows i + k, the partner points
    base + k + lam), and where a pass leaves its segment or skips rows (the split gap, an end):
    (ii, jj, lam, bad), each (Q, len(lags))."""
    N = ds.N
    ii, jj = query[:, None] + lags, base[:, None] + lags
    ic, jc = np.minimum(ii, N - 1), np.minimum(jj, N - 2)
    bad = (ii >= N) | (jj >= N - 1)
    bad |= (ds.seg_id[ic] != ds.seg_id[query][:, None]) | (ds.seg_id[jc + 1] != ds.seg_id[base][:, None])
    bad |= (ds.grid[ic] - ds.grid[query][:, None]) != lags
    bad |= (ds.grid[jc + 1] - ds.grid[base][:, None]) != lags + 1
    return ic, jc, np.broadcast_to(lam[:, None], jc.shape), bad


def run_acov(x: np.ndarray, runs, var: float) -> tuple[np.ndarray, np.ndarray]:
    """gamma(k) = 1/2 mean[D(0) D(k)], D(k) = x[i+k] - x[m+k] along the matched passes (:func:`run_index`),
    over the passes without an outlier of the noise of variance ``var`` (|D(k)| > RUN_CLIP sqrt(2 var)
    anywhere along them: one of the two passes crosses a change of the physics)."""
    ic, jc, lam, bad = runs
    D = x[ic] - at(x, jc, lam)
    out = np.abs(np.where(bad, 0.0, D)) > RUN_CLIP * math.sqrt(2.0 * max(var, 1e-300))
    bad = bad | out.any(axis=1, keepdims=True)       # a pass that crosses a change of the physics
    P = np.where(bad, 0.0, D[:, :1] * D)
    cnt = np.sum(~bad, axis=0)
    return 0.5 * P.sum(axis=0) / np.maximum(cnt, 1), cnt


def fit_shape(g: np.ndarray, cnt: np.ndarray, lags: np.ndarray, cutoff: float, fs: float,
              step: int) -> tuple[float, float]:
    """(white share, drift correlation time [s]) of gamma(k) ~ a white(k) + b gm(k; tau), a, b >= 0
    (least squares over the lags, weighted by sqrt(pairs); tau on a log grid)."""
    K = int(lags[-1])
    if g[0] <= 0:
        return 1.0, 0.0
    y = g / g[0]
    wt = np.sqrt(cnt / max(cnt[0], 1))
    W = _shape_white(K, cutoff, fs, step)[lags]
    dt = step / fs
    best = (float(np.sum((wt * (y - W)) ** 2)), 1.0, 0.0)
    for tau in np.geomspace(2 * dt, 10 * K * dt, 40):
        G = _shape_gm(K, float(tau), cutoff, fs, step)[lags]
        coef, res = nnls(np.column_stack([W, G]) * wt[:, None], y * wt)
        if coef.sum() > 0 and res ** 2 < best[0]:
            best = (res ** 2, float(coef[0] / coef.sum()), float(tau))
    return best[1], best[2]


@lru_cache(maxsize=32)
def _filter_power(nfft: int, cutoff: float, fs: float) -> np.ndarray:
    sos = butter(4, cutoff, fs=fs, output="sos")
    _, h = sosfreqz(sos, worN=np.fft.rfftfreq(nfft, 1.0 / fs), fs=fs)
    return np.abs(h) ** 4                       # zero-phase (forward-backward): |H|^2, power |H|^4


@lru_cache(maxsize=64)
def _shape_white(K: int, cutoff: float, fs: float, step: int) -> np.ndarray:
    """ACF (k = 0..K rows) of white noise after the analysis filter, normalised to 1 at 0."""
    nfft = 1 << int(math.ceil(math.log2(max(8 * (K + 1) * step, 1024))))
    g = np.fft.irfft(_filter_power(nfft, cutoff, fs), nfft)[: (K + 1) * step: step]
    return g / g[0]


@lru_cache(maxsize=512)
def _shape_gm(K: int, tau: float, cutoff: float, fs: float, step: int) -> np.ndarray:
    """ACF (k = 0..K rows) of an AR(1) of correlation time tau [s] after the analysis filter."""
    phi = math.exp(-1.0 / (tau * fs)) if tau > 0 else 0.0
    nfft = 1 << int(math.ceil(math.log2(max(8 * (K + 1) * step, 16 * tau * fs, 1024))))
    f = np.fft.rfftfreq(nfft, 1.0)
    S = (1 - phi ** 2) / np.abs(1 - phi * np.exp(-2j * np.pi * f)) ** 2
    g = np.fft.irfft(S * _filter_power(nfft, cutoff, fs), nfft)[: (K + 1) * step: step]
    return g / g[0]
