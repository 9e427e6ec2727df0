"""What the diagnosed model still misses: ``diagnosis.json`` -> ``unexplained``.

Per joint, on the held-out rows, the residual r = e - (fitted effects) is

* sized: ``rmse`` [N·m] and ``fraction`` = rmse_after² / rmse_before² (the share of the
  nominal residual power the diagnosis left unexplained, clipped to 0..1);
* compared with the noise floor the tool estimates (``Dataset.noise``, the in-band torque
  noise from state-matched differences, :mod:`.noise`: what the residual does that is not a
  function of the state; a drifting, coloured sensor noise counts in full, not only its content
  above the cutoff): ``above_noise`` when rmse >= :data:`ABOVE_NOISE` x that noise, i.e. the
  residual power is at least 9 x the noise power; ``noise_white`` says whether that noise is white
  in band (the summary says so, with numbers, when it is not);
* located (``where``: the state regions and time windows of :func:`.locate.regions` /
  :func:`.locate.windows` on the held-out residual);
* described (``structure``): the patterns the tool can state, each with its measure and a
  significance test, found stepwise (:func:`describe`: the strongest passing pattern is listed and
  subtracted, the rest tested again). A pattern is listed only if its HAC test
  (:func:`.stats.ols_wald`: quadratic-spectral kernel on prewhitened scores with a fixed-b F
  reference, and the noise process's chi2; both must reject) gives p x K < :data:`ALPHA` (Bonferroni within its family: K = every period x joint angle scanned
  for ``periodic``, the number of other patterns for the rest), and it removes at least
  :data:`MIN_SHARE` of the residual power still left and :data:`MIN_TOTAL_SHARE` of the whole
  (for ``at_reversals``: R² of the regression of r² >= MIN_SHARE):

  - ``periodic``: r = a sin(m q_k) + b cos(m q_k) + c, scanned over m = 1..:data:`MAX_PERIODS`
    periods per turn of every joint k that moves over >= :data:`MIN_RANGE` (a harmonic-regression
    periodogram; the columns pass the same parallel filter as the torque); the peak m per
    joint angle is tested (Wald test of (a, b) = 0). Its ``caveats``: a peak at the top of the
    scanned range (:func:`periodic_caveats`: the period may lie beyond it), and a pattern in another
    joint's angle while the held-out motion is periodic (:func:`motion_is_periodic`: every angle
    then repeats with the excitation, so the pattern can be an artefact of it).
  - ``grows_with`` |tau|, |qd| or |qdd| of that joint: r = a x + b |x| sgn(qd) + c |x| + d
    (gain-like, friction-like and even growth; Wald test of (a, b, c) = 0; tau is the diagnosed
    model's torque, never the measured one); measure: RMS of r where |x| is in its top fifth / RMS
    where it is in its lower half, which must be >= :data:`MIN_GROWTH`. Variables whose growth the
    data cannot tell from the listed one's are named with it (``not_told_apart``, :func:`told_apart`).
  - ``trend``: r = c1 t + an intercept per recording (t test of c1); measure: the change of the
    residual's mean over the held-out time [N·m].
  - ``offset``: the residual's mean, with a time slope per recording in the regression.
  - ``at_reversals``: r² = c0 + c1 [|qd| < 10 % of its 95th percentile], one-sided (c1 > 0);
    measure: lift = (share of residual energy there) / (share of time there).
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from scipy import stats

from .locate import regions, windows
from .stats import Hac, ols_wald

#: "well above the noise floor": held-out RMSE >= this x the in-band noise (power >= 9 x)
ABOVE_NOISE = 3.0
#: periods per joint turn scanned by the periodogram
MAX_PERIODS = 100
#: a pattern must account for at least this share of the residual power to be listed
MIN_SHARE = 0.05
#: ... and at least this share of the joint's whole held-out residual power
MIN_TOTAL_SHARE = 0.01
#: "growing with |x|" also needs the residual's RMS in the top fifth of |x| >= this x its RMS in the lower half
MIN_GROWTH = 1.2
#: significance level of the structure tests (Bonferroni over the patterns tried per joint)
ALPHA = 0.01
#: a joint whose held-out angle range is below this [rad] is not scanned as a periodic variable
MIN_RANGE = 0.2
#: the held-out motion is "periodic" when the angles' autocorrelation, after falling below a half,
#: returns to this at a lag of at most half the held-out part of every recording (it repeats twice)
PERIODIC_MOTION = 0.9


def motion_is_periodic(ds, rows: np.ndarray, moving: list[int]) -> bool:
    """Whether the held-out joint angles repeat in time: per recording, the normalised
    autocorrelation of the moving angles (centred, summed over joints, by FFT) first falls below
    0.5 (a slow drift never does) and then returns to :data:`PERIODIC_MOTION` within half of its
    held-out rows."""
    if not moving:
        return False
    found = []
    for i in range(len(ds.segments)):
        idx = np.flatnonzero(rows & (ds.seg_id == i))
        if len(idx) < 40:
            continue
        x = ds.q[idx][:, moving]
        x = x - x.mean(axis=0)
        n = len(x)
        f = np.fft.rfft(x, n=2 * n, axis=0)
        ac = np.fft.irfft(np.abs(f) ** 2, axis=0)[:n].sum(axis=1)
        if ac[0] <= 0:
            continue
        lag = np.arange(n)
        ac = ac / ac[0] * n / np.maximum(n - lag, 1)          # unbiased: per overlapping sample
        half = ac[:n // 2 + 1]
        low = np.flatnonzero(half < 0.5)
        found.append(bool(len(low) and np.max(half[low[0]:]) >= PERIODIC_MOTION))
    return bool(found) and all(found)


def periodic_caveats(c: dict, joint: str, periodic_motion: bool) -> list[str]:
    """What a reader must know before taking a periodic pattern of ``joint``'s residual as physics."""
    out = []
    if c["periods_per_turn"] >= c["tried"] - 1:
        out.append(f"at the edge of the search range (1..{c['tried']} periods per turn): the true period "
                   "may lie beyond it")
    if periodic_motion and c["joint_angle"] != joint:
        out.append(f"the excitation is periodic, so {c['joint_angle']}'s angle repeats in step with "
                   f"{joint}'s motion: a pattern in it can be an artefact of the excitation (a motion of "
                   f"{c['joint_angle']} alone would separate them)")
    return out


def _hac_wald(X: np.ndarray, y: np.ndarray, test: list[int], hac: Hac) -> tuple[np.ndarray, float, float]:
    """OLS y = X b with a HAC covariance; Wald test of b[test] = 0 (:func:`.stats.ols_wald`: kernel
    HAC with a fixed-b F reference and, with a noise model, the noise process's chi2; the larger p).

    Returns (b, R² of the fit, p value).
    """
    return ols_wald(X, y, test, hac)


def _one_sided(X: np.ndarray, y: np.ndarray, hac: Hac) -> tuple[np.ndarray, float, float]:
    """OLS y = X b; one-sided HAC t test of b[1] > 0. Returns (b, R², p)."""
    b, r2, p2 = _hac_wald(X, y, [1], hac)
    # the F(1, df) p value is two-sided; halve it in the direction of the alternative
    return b, r2, (p2 / 2 if b[1] > 0 else 1.0 - p2 / 2)


def harmonic_columns(ds, k: int, max_periods: int = MAX_PERIODS) -> np.ndarray:
    """Parallel-filtered sin(m q_k), cos(m q_k), m = 1..max_periods: (N, 2 * max_periods)."""
    m = np.arange(1, max_periods + 1)

    def fun(s):
        a = s.q[:, k][:, None] * m[None, :]
        return np.concatenate([np.sin(a), np.cos(a)], axis=1)
    return ds.columns(fun)


def periodic_patterns(names: list[str], y: np.ndarray, rows: np.ndarray, hac: Hac, cols: dict) -> list[dict]:
    """Per moving joint angle k: the periods per turn m whose harmonic pair explains most of the
    residual y (the periodogram peak, by R² of r = a sin + b cos + c), with its HAC Wald test."""
    out = []
    y = y[rows]
    yc = y - y.mean()
    den = float(yc @ yc)
    if den <= 0:
        return out
    for k, H in cols.items():
        M = H.shape[1] // 2
        Hc = H[rows] - H[rows].mean(axis=0)
        S, C = Hc[:, :M], Hc[:, M:]
        # R² of each centred two-column regression, all m at once (2x2 normal equations)
        ss, cc, sc = np.sum(S * S, 0), np.sum(C * C, 0), np.sum(S * C, 0)
        sy, cy = S.T @ yc, C.T @ yc
        det = np.maximum(ss * cc - sc * sc, 1e-300)
        a = (cc * sy - sc * cy) / det
        b = (ss * cy - sc * sy) / det
        r2 = (a * sy + b * cy) / den
        i = int(np.argmax(r2))
        X = np.column_stack([H[rows, i], H[rows, M + i], np.ones(len(y))])
        coef, share, p = _hac_wald(X, y, [0, 1], hac)
        out.append({"pattern": "periodic", "variable": f"q[{names[k]}]", "joint_angle": names[k],
                    "periods_per_turn": i + 1, "share": share, "p": p,
                    "measure": {"periods_per_turn": i + 1, "amplitude": math.hypot(coef[0], coef[1])},
                    "tried": M, "fitted": X[:, :2] @ coef[:2]})
    return out


def independent_columns(A: np.ndarray, rtol: float = 1e-6) -> np.ndarray:
    """An orthogonal basis (N, r) of the span of A's columns, r its numerical rank.

    The growth columns can be (nearly) collinear: a joint whose torque keeps one sign has
    tau = ±|tau|, and one whose speed follows its torque has |tau| sgn(qd) ~ tau. A Wald test on
    collinear columns inverts a singular covariance, and its p value is then whatever the
    machine's LAPACK makes of round-off. Tested on the span instead, it has r degrees of freedom.
    """
    U, S, _ = np.linalg.svd(A, full_matrices=False)
    r = int(np.sum(S > rtol * S[0])) if len(S) and S[0] > 0 else 0
    return U[:, :r] * S[:r]


def envelope_patterns(ds, r: np.ndarray, rows: np.ndarray, j: int, hac: Hac, tau: np.ndarray) -> list[dict]:
    """Growth with |tau_j|, |qd_j|, |qdd_j|; concentration at j's velocity reversals (r: (N,)).

    Growth: r = a x + b |x| sgn(qd_j) + c |x| + d (x = tau_j, qd_j or qdd_j: a gain-like, a
    friction-like and an even growth), HAC Wald test of (a, b, c) = 0.
    """
    y = r[rows]
    z = y * y
    out = []
    one = np.ones(len(y))
    sgn = np.sign(ds.qd[rows, j])
    for name, x in (("|tau|", tau[rows, j]), ("|qd|", ds.qd[rows, j]), ("|qdd|", ds.qdd[rows, j])):
        ax = np.abs(x)
        if np.ptp(ax) <= 0:
            continue
        cols = [x, ax] if name == "|qd|" else [x, ax * sgn, ax]      # |qd| sgn(qd) = qd
        B = independent_columns(np.column_stack([(c - c.mean()) / np.ptp(ax) for c in cols]))
        X = np.column_stack([B, one])                   # centred: the fit is zero-mean
        k = B.shape[1]
        coef, _, p = _hac_wald(X, y, list(range(k)), hac)
        hi, lo = ax >= np.percentile(ax, 80), ax <= np.percentile(ax, 50)
        ratio = math.sqrt(np.mean(z[hi]) / max(np.mean(z[lo]), 1e-30)) if hi.any() and lo.any() else float("nan")
        out.append({"pattern": "grows_with", "variable": name, "p": p, "_X": X,
                    "measure": {"rms_ratio_top_fifth_to_lower_half": ratio}, "fitted": X[:, :k] @ coef[:k]})
    qd = np.abs(ds.qd[rows, j])
    v95 = float(np.percentile(qd, 95))
    if v95 > 1e-3:
        rev = qd < 0.1 * v95
        tf = float(rev.mean())
        if 0.02 <= tf <= 0.98:
            b, r2, p = _one_sided(np.column_stack([one, rev.astype(float)]), z, replace(hac, squared=True))
            lift = float(z[rev].sum() / max(z.sum(), 1e-30)) / tf
            out.append({"pattern": "at_reversals", "variable": "|qd|", "share": r2, "p": p,
                        "measure": {"lift": lift, "time_fraction": tf}})
    return out


def trend_pattern(ds, r: np.ndarray, rows: np.ndarray, j: int, hac: Hac) -> dict | None:
    """A drift of the residual's mean over time (one slope, an intercept per recording; r: (N,))."""
    sl = ds.segment_slices(rows)
    if not sl:
        return None
    N = sum(len(idx) for _, idx in sl)
    X = np.zeros((N, 1 + len(sl)))
    y = np.zeros(N)
    span, k = 0.0, 0
    for m, (_, idx) in enumerate(sl):
        t = ds.t[idx] - ds.t[idx].mean()
        X[k:k + len(idx), 0] = t
        X[k:k + len(idx), 1 + m] = 1.0
        y[k:k + len(idx)] = r[idx]
        span = max(span, float(np.ptp(ds.t[idx])))
        k += len(idx)
    b, r2, p = _hac_wald(X, y, [0], hac)
    # R² of the slope alone: the intercepts are not a pattern
    yc = np.concatenate([y[X[:, 1 + m] > 0] - y[X[:, 1 + m] > 0].mean() for m in range(len(sl))])
    share = 1.0 - float(np.sum((yc - b[0] * np.concatenate(
        [X[X[:, 1 + m] > 0, 0] for m in range(len(sl))])) ** 2)) / max(float(yc @ yc), 1e-30)
    return {"pattern": "trend", "variable": "t", "share": max(0.0, share), "p": p,
            "measure": {"change_over_held_out_time": float(b[0] * span), "slope": float(b[0])},
            "fitted": b[0] * X[:, 0], "order": np.concatenate([idx for _, idx in sl])}


#: at most this many patterns per joint
MAX_PATTERNS = 4


def offset_pattern(ds, y: np.ndarray, rows: np.ndarray, hac: Hac) -> dict:
    """A non-zero mean of the residual: HAC t test of the mean, with a time slope per recording in
    the regression (so that a drift does not make the test's variance)."""
    idx = np.flatnonzero(rows)
    X = [np.ones(len(idx))]
    for _, sidx in ds.segment_slices(rows):
        col = np.zeros(len(idx))
        m = np.isin(idx, sidx)
        col[m] = ds.t[idx[m]] - ds.t[idx[m]].mean()
        X.append(col)
    c, _, p = _hac_wald(np.column_stack(X), y[idx], [0], hac)
    return {"pattern": "offset", "variable": "1", "p": p, "measure": {"mean": float(c[0])},
            "fitted": np.full(len(idx), float(c[0])), "order": idx}


def describe(ds, names: list[str], r: np.ndarray, rows: np.ndarray, j: int, hac: Hac, tau: np.ndarray,
             cols: dict, periodic_motion: bool = False) -> list[dict]:
    """The significant patterns of joint j's residual, strongest first.

    Stepwise: the strongest passing pattern is listed and (periodic, trend, offset: the ones with
    a torque to subtract) removed from the residual before the others are tested again, so that
    a pattern is listed only if it is significant beyond the ones before it (a strong ripple
    otherwise makes unrelated harmonics correlate by chance). A subtractive pattern must remove
    at least :data:`MIN_SHARE` of the power still left (``share_of_remaining``); ``share`` is
    relative to the joint's whole held-out residual power. For the envelope patterns both are
    the R² of the regression of r² (the share of the variance of the residual power explained).
    """
    y = r[:, j].copy()
    test_idx = np.flatnonzero(rows)
    hac = hac.on(rows, [j])
    p0 = float(np.mean(y[rows] ** 2)) or 1e-30
    out, used, K = [], set(), None
    for _ in range(MAX_PATTERNS):
        cand = periodic_patterns(names, y, rows, hac, cols) + envelope_patterns(ds, y, rows, j, hac, tau)
        tr = trend_pattern(ds, y, rows, j, hac)
        if tr is not None:
            cand.append(tr)
        cand.append(offset_pattern(ds, y, rows, hac))
        if K is None:                 # Bonferroni per family: periodic (every period x angle), the others
            K = {"periodic": sum(c.get("tried", 1) for c in cand if c["pattern"] == "periodic"),
                 "other": sum(1 for c in cand if c["pattern"] != "periodic")}
        p_cur = float(np.mean(y[rows] ** 2)) or 1e-30
        ok = []
        for c in cand:
            if "fitted" in c:                                  # power removed by subtracting it
                z = y.copy()
                z[c.get("order", test_idx)] -= c["fitted"]
                c["share_of_remaining"] = 1.0 - float(np.mean(z[rows] ** 2)) / p_cur
                c["share"] = c["share_of_remaining"] * p_cur / p0
            else:
                c["share_of_remaining"] = c["share"]
            c["p_bonferroni"] = min(1.0, c["p"] * K["periodic" if c["pattern"] == "periodic" else "other"])
            if c["pattern"] == "grows_with" and not c["measure"]["rms_ratio_top_fifth_to_lower_half"] >= MIN_GROWTH:
                continue              # a dependence on x whose size does not grow with |x| is not "growing"
            if ((c["pattern"], c["variable"]) not in used and c["p_bonferroni"] < ALPHA
                    and c["share_of_remaining"] >= MIN_SHARE and c["share"] >= MIN_TOTAL_SHARE):
                ok.append(c)
        if not ok:
            break
        best = max(ok, key=lambda c: c["share_of_remaining"])
        used.add((best["pattern"], best["variable"]))
        if best["pattern"] == "grows_with":
            best["not_told_apart"] = told_apart(best, [c for c in ok if c is not best and c["pattern"] == "grows_with"],
                                                y, rows, hac)
        if best["pattern"] == "periodic":
            best["caveats"] = periodic_caveats(best, names[j], periodic_motion)
        fitted = best.pop("fitted", None)
        if fitted is not None:
            y[best.get("order", test_idx)] -= fitted
        for key in ("tried", "order", "_X"):
            best.pop(key, None)
        best["text"] = pattern_text(best)
        out.append(best)
    return out


def told_apart(best: dict, others: list[dict], y: np.ndarray, rows: np.ndarray, hac: Hac) -> list[str]:
    """The variables of other passing ``grows_with`` patterns that the data cannot tell from ``best``'s.

    Growth with |tau| and with |qd| look alike where the torque follows the speed; which fits a
    little better then depends on the noise. ``best`` is told apart from another pattern only if
    it still explains something significant once the other one's fit is subtracted (a HAC Wald
    test of best's columns on what the other leaves, p < :data:`ALPHA`); otherwise both are named.
    """
    out = []
    X_best = best["_X"]
    for c in others:
        left = y[rows] - c["fitted"]
        _, _, p = _hac_wald(X_best, left, list(range(X_best.shape[1] - 1)), hac)
        if not p < ALPHA:
            out.append(c["variable"])
    return out


def short_text(c: dict) -> str:
    """The pattern in a few words (for the summary sentence)."""
    if c["pattern"] == "periodic":
        short = [("at the edge of the search range" if x.startswith("at the edge") else
                  "possibly an artefact of the periodic excitation") for x in c.get("caveats", [])]
        return (f"periodic in {c['joint_angle']} angle with {c['periods_per_turn']} periods per turn"
                + "".join(f" ({x})" for x in short))
    if c["pattern"] == "offset":
        return f"offset by {c['measure']['mean']:+.2g} N·m on average"
    if c["pattern"] == "grows_with":
        return f"growing with {_growth_variables(c)}"
    if c["pattern"] == "trend":
        return "trending in time"
    return "concentrated at velocity reversals"


def summary(result: dict) -> str:
    """The report's summary sentence: what was found and, per joint above noise, what is left.

    It never says the model is as good as it can be while a joint's held-out residual is above
    the noise (``unexplained[j].above_noise``).
    """
    un = result["unexplained"]
    nf = len(result["findings"])
    found = (f"{nf} effect(s) accepted" if nf else "No effect of the vocabulary passed the acceptance rule")
    above = [j for j in result["joints"] if un[j]["above_noise"]]
    noise = result.get("noise", {})
    colored = ("" if all(x.get("white", True) for x in noise.get("joints", {}).values())
               else " " + noise.get("statement", ""))
    if not above:
        return (f"{found}; every joint's held-out residual is at the noise level (below {ABOVE_NOISE:g} x its "
                "in-band torque noise): nothing is left to explain" + (" after them." if nf else ".") + colored)
    parts = []
    for j in sorted(above, key=lambda j: -un[j]["rmse"]):
        u = un[j]
        what = ", ".join(short_text(c) for c in u["structure"][:2]) or "no pattern the tool can state"
        amb = [a["text"] for a in result.get("ambiguous", []) if a.get("joint") in (j, None)]
        if amb:
            what += f" ({'; '.join(amb)})"
        parts.append(f"{j}: {u['fraction']:.0%} of the residual power unexplained, {u['rmse']:.2g} N·m held-out "
                     f"RMSE ({u['ratio_to_noise']:.0f} x the noise), {what}")
    return (f"{found}, but {len(above)} joint(s) stay well above the noise (held-out RMSE >= {ABOVE_NOISE:g} x "
            "in-band noise), with physics outside the vocabulary or not resolved on this data: "
            + "; ".join(parts) + "." + colored)


def _growth_variables(c: dict) -> str:
    return " or ".join([c["variable"]] + list(c.get("not_told_apart", [])))


def pattern_text(c: dict) -> str:
    m = c["measure"]
    if c["pattern"] == "periodic":
        return (f"periodic in {c['joint_angle']} angle with {c['periods_per_turn']} periods per turn "
                f"({m['amplitude']:.2g} N·m, {c['share']:.0%} of the residual power)"
                + "".join(f"; {x}" for x in c.get("caveats", [])))
    if c["pattern"] == "grows_with":
        alike = (f"; {' or '.join(c['not_told_apart'])} fits as well: not told apart on this data"
                 if c.get("not_told_apart") else "")
        return (f"growing with {_growth_variables(c)} (RMS {m['rms_ratio_top_fifth_to_lower_half']:.2g}x larger in "
                f"the top fifth of {c['variable']} than in its lower half{alike})")
    if c["pattern"] == "trend":
        return f"trending in time ({m['change_over_held_out_time']:+.2g} N·m over the held-out time)"
    if c["pattern"] == "offset":
        return f"offset: its mean is {m['mean']:+.2g} N·m ({c['share']:.0%} of the residual power)"
    return (f"concentrated at velocity reversals ({m['lift']:.2g}x the residual energy per unit time "
            f"there, {m['time_fraction']:.0%} of the time)")


def unexplained(ds, names: list[str], e: np.ndarray, pred: np.ndarray, hac: Hac, G: np.ndarray,
                rmse_before: dict[str, float], tau_model: np.ndarray) -> dict:
    """The ``unexplained`` block of diagnosis.json (see the module doc).

    ``tau_model`` (N, n): the diagnosed model's torque, the variable of "growing with |tau|". Not the
    measured torque: that holds the residual itself (and its noise), so a regression of the residual
    on it would find the residual in its own regressor.
    """
    rows = ds.test_rows
    r = e - pred
    moving = [k for k in range(len(names)) if np.ptp(ds.q[rows, k]) >= MIN_RANGE]
    cols = {k: harmonic_columns(ds, k) for k in moving}
    periodic_motion = motion_is_periodic(ds, rows, moving)
    out = {}
    for j, name in enumerate(names):
        x = r[rows, j]
        rmse = float(np.sqrt(np.mean(x * x)))
        before = rmse_before[name]
        noise = float(ds.noise[j])
        above = bool(rmse >= ABOVE_NOISE * noise)
        reg = regions(ds, G, r, rows, j)
        out[name] = {
            "rmse": rmse,
            "fraction": float(min(1.0, rmse ** 2 / before ** 2)) if before > 0 else 0.0,
            "above_noise": above,
            "noise": noise,
            "ratio_to_noise": rmse / noise if noise > 0 else None,
            # is that noise white in band? (noise.py; a coloured one makes a residual look structured)
            "noise_white": bool(ds.noise_process.white(j)) if ds.noise_process is not None else None,
            "where": {"regions": [g for g in reg if g["lift"] >= 1.5][:3] if above else [],
                      "windows": windows(ds, r, rows, j) if above else []},
            "structure": describe(ds, names, r, rows, j, hac, tau_model, cols, periodic_motion),
        }
    return out


def rule_text() -> str:
    return (f"a joint is above noise when its held-out RMSE after diagnosis is >= {ABOVE_NOISE:g} x its in-band "
            f"torque noise; a residual pattern (periodic in a joint angle, 1..{MAX_PERIODS} periods per turn; "
            f"growing with |tau|, |qd| or |qdd| (RMS >= {MIN_GROWTH:g} x larger in the top fifth); a trend in "
            "time; an offset; concentrated at velocity reversals) is "
            "listed when its HAC test (quadratic-spectral kernel, Andrews' plug-in bandwidth >= 1 s on prewhitened "
            "scores, fixed-b F reference, and the estimated noise process's chi2: both must reject) gives p x K < "
            f"{ALPHA:g} (Bonferroni within its family) and, found stepwise, it removes >= {MIN_SHARE:.0%} of the "
            f"residual power still left and >= {MIN_TOTAL_SHARE:.0%} of the whole")
