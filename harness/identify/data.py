"""Friction samples from recordings: low-pass, remove the rigid-body model, select samples.

The friction torque of every sample is taken, by default (``method="model"``),
as tau minus the model torque M(q) qdd + C(q, qd) qd + G(q) (rotor inertia
included), low-passed with the paper's first-order filter Q (eq. 19) run
forward and then backward over the real time stamps (zero phase: no lag
between motion and torque). Filtering is linear, so

    Q[tau - M qdd - C qd - G] = Q[tau + C^T qd - G] - d/dt Q[M qd]

(M_dot = C + C^T, eq. 6): the model terms are evaluated on the raw samples
and filtered, and the only derivative is that of the low-passed momentum;
no raw acceleration is differentiated from noisy velocities. Filtering after
the nonlinear model (not before it, as an observer must) keeps the data
exactly Q[tau_f]; the fit then compares it with the friction model passed
through the same filter (:class:`Signals.filt`), so the low-pass adds no
bias however fast the joint moves.

``method="residual"`` instead uses the momentum observer without friction
compensation and K = 1 (:func:`run_offline`): r = -Q_obs[...] ~ -tau_f with
the causal prefilter and the observer's own lag 1/K_r; the model columns are
passed through the same two causal filters.

Per joint, a sample is kept when the joint moves (|qd| >= min_velocity), is
at least ``reversal_window`` seconds away from a reversal or a stop (the
filter smears the friction jump there, and real joints show presliding),
outside the filter's start-up at both ends, and its acceleration and jerk are
not outliers (rules in :func:`select`).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from cobot_observer_core import ArmModel, load_model, run_offline
from cobot_observer_core.filters import foh_coefficients
from cobot_observer_core.offline import corrected_signals
from cobot_observer_core.friction import branch_weights
from cobot_observer_core.payload_change import terms_batch

from ..recording import Recording

METHODS = ("model", "residual")


@dataclass
class Settings:
    filter_tau: float = 0.05          # [s] eq. 19
    method: str = "model"
    min_velocity: float = 0.02        # [rad/s] slower samples are dropped
    reversal_window: float | None = None   # [s] default 4 * filter_tau
    accel_factor: float = 5.0         # |qdd| > factor * median|qdd| is an outlier
    jerk_factor: float = 5.0          # |jerk| > factor * (median|jerk| + median|qdd|/tau)
    mad_k: float = 5.0                # robust outliers of the eq. 17 residual
    min_samples: int = 30             # per branch
    min_sweeps: int = 2               # per direction (fewer: a warning)

    @property
    def window(self) -> float:
        return 4.0 * self.filter_tau if self.reversal_window is None else self.reversal_window


def lowpass(t: np.ndarray, u: np.ndarray, tau: float, max_decay: float = 300.0) -> np.ndarray:
    """``filters.lowpass_offline`` (first-order hold, any step), vectorised for varying steps.

    Same recursion y_k = e_k y_{k-1} + b_k, solved in closed form per chunk:
    y_k = P_k (y_0 + sum_i b_i / P_i) with P_k = prod e_i, chunks short enough
    (total decay <= max_decay) that 1/P_k stays finite. Agrees with
    lowpass_offline to rounding (tests/test_identify.py).
    """
    u = np.asarray(u, dtype=float)
    if tau == 0.0 or len(t) < 2:
        return u.copy()
    U = u[:, None] if u.ndim == 1 else u
    h = np.diff(t)
    e, g = foh_coefficients(h, 1.0 / tau)
    b = (1.0 - e)[:, None] * U[:-1] + g[:, None] * (U[1:] - U[:-1])
    cum = np.cumsum(np.minimum(h / tau, 600.0))
    y = np.empty_like(U)
    y[0] = U[0]
    prev, start, m = U[0], 0, len(h)
    while start < m:
        base = cum[start - 1] if start else 0.0
        end = min(max(int(np.searchsorted(cum, base + max_decay, side="right")), start + 1), m)
        inv = np.exp(cum[start:end] - base)[:, None]
        yc = (prev + np.cumsum(b[start:end] * inv, axis=0)) / inv
        y[start + 1:end + 1] = yc
        prev, start = yc[-1], end
    return y[:, 0] if u.ndim == 1 else y


def zero_phase_lowpass(t: np.ndarray, u: np.ndarray, tau: float) -> np.ndarray:
    """The eq. 19 filter forward, then backward in time (both on the real time stamps)."""
    if tau <= 0:
        return np.array(u, dtype=float, copy=True)
    fwd = lowpass(t, u, tau)
    return lowpass(t[-1] - t[::-1], fwd[::-1], tau)[::-1].copy()


@dataclass
class Signals:
    """One recording, prepared: (N, n) arrays on the recording's time axis."""

    path: str
    t: np.ndarray
    q_raw: np.ndarray
    qd_raw: np.ndarray
    w: np.ndarray                  # (2, N, n) weights of the + and - branch (friction.branch_weights)
    q: np.ndarray                  # filtered (selection, plots)
    qd: np.ndarray
    qdd: np.ndarray
    jerk: np.ndarray
    y: np.ndarray                  # filtered friction torque per joint
    edge: np.ndarray               # (N,) bool: inside the filter's start-up at either end
    filt: Callable[[np.ndarray, int], np.ndarray]   # the filter the data went through, for joint j
    index: int = 0                 # position in the list of recordings


def _corrected(model: ArmModel, rec: Recording):
    """Measurement effects of the parameter file as the observer's step 1 (offline.corrected_signals:
    offset/scale, signed delay, encoder offset and compliance); a torque_lag undone by the lead
    tau + T dtau/dt (the derivative's noise is removed by the zero-phase filter that follows)."""
    q, qd, tau = corrected_signals(model, rec.time, rec.q, rec.qd, rec.tau)
    if np.any(model.sensing.lag):
        tau = tau + model.sensing.lag * np.gradient(tau, rec.time, axis=0)
    return q, qd, tau


def momentum_terms(model: ArmModel, q, qd, t_rel=None) -> tuple[np.ndarray, np.ndarray]:
    """p = M(q) qd and C^T(q, qd) qd - G(q) per sample (the observer's terms, eq. 10); with a
    payload_change the changed model from its time on (``t_rel`` [s] since the recording's start), the
    momentum kept continuous across it (payload_change.terms_batch)."""
    t_rel = np.zeros(len(q)) if t_rel is None else t_rel
    return terms_batch(model.dynamics, model.dynamics_after, model.change_time(), t_rel,
                       np.asarray(q, dtype=float), np.asarray(qd, dtype=float))


def signals(model: ArmModel, rec: Recording, s: Settings) -> Signals:
    """Filter a recording and estimate the friction torque of every joint and sample."""
    t = rec.time
    q, qd, tau = _corrected(model, rec)
    n, tl = model.n, s.filter_tau
    if s.method == "model":
        p, b = momentum_terms(model, q, qd, t - t[0])
        f = zero_phase_lowpass(t, np.hstack([q, qd, tau + b, p]), tl)
        qf, qdf = f[:, :n], f[:, n:2 * n]
        y = f[:, 2 * n:3 * n] - np.gradient(f[:, 3 * n:], t, axis=0)
        settle = 4.0 * tl

        def filt(u, j, _t=t):
            return zero_phase_lowpass(_t, u, tl)
    elif s.method == "residual":
        pm = model.params.copy()
        pm.observer.update({"friction_compensation": False, "K": 1.0, "filter_tau": tl})
        obs_model = load_model(model.urdf_path, pm)
        y = -run_offline(obs_model, t, rec.q, rec.qd, rec.tau).r
        K_r = obs_model.settings.K_r

        def filt(u, j, _t=t):
            return lowpass(_t, lowpass(_t, u, tl), 1.0 / K_r[j])
        qf = np.column_stack([filt(q[:, j], j) for j in range(n)])
        qdf = np.column_stack([filt(qd[:, j], j) for j in range(n)])
        settle = 4.0 * tl + 4.0 / float(np.min(K_r))
    else:
        raise ValueError(f"unknown method {s.method!r} (known: {METHODS})")
    qddf = np.gradient(qdf, t, axis=0)
    jerk = np.gradient(zero_phase_lowpass(t, qddf, tl), t, axis=0)
    edge = (t < t[0] + settle) | (t > t[-1] - settle)
    w = np.stack(branch_weights(qd, model.settings.zero_velocity_band))   # (2, N, n): w_pos, w_neg
    return Signals(rec.path, t, q, qd, w, qf, qdf, qddf, jerk, y, edge, filt)


@dataclass
class Part:
    """One recording's kept samples of one joint (indices into that recording)."""

    sig: Signals
    j: int
    idx: np.ndarray

    def columns(self, cols: np.ndarray) -> np.ndarray:
        """Filter model columns evaluated on the raw samples; rows at the kept samples."""
        return self.sig.filt(cols, self.j)[self.idx]


@dataclass
class JointSamples:
    """Kept samples of one joint from all recordings, with drop counts per reason."""

    joint: str
    index: int
    parts: list[Part] = field(default_factory=list)
    dropped: dict[str, int] = field(default_factory=dict)
    sweeps: dict[str, int] = field(default_factory=lambda: {"pos": 0, "neg": 0})
    max_speed: float = 0.0
    moving: int = 0

    def gather(self, name: str) -> np.ndarray:
        """Concatenate a Signals field of this joint at the kept samples (t, q, qd, y)."""
        out = []
        for p in self.parts:
            x = getattr(p.sig, name)
            out.append(x[p.idx] if x.ndim == 1 else x[p.idx, p.j])
        return np.concatenate(out) if out else np.zeros(0)

    def recording_index(self) -> np.ndarray:
        return np.concatenate([np.full(len(p.idx), i) for i, p in enumerate(self.parts)]) \
            if self.parts else np.zeros(0, dtype=int)

    def restrict(self, masks: list[np.ndarray]) -> JointSamples:
        """A copy keeping, per part, only the samples where masks[i] is True."""
        out = JointSamples(self.joint, self.index, [], dict(self.dropped), dict(self.sweeps),
                           self.max_speed, self.moving)
        out.parts = [Part(p.sig, p.j, p.idx[m]) for p, m in zip(self.parts, masks)]
        return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index pairs of the True runs of a boolean array."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _near(t: np.ndarray, events: np.ndarray, window: float) -> np.ndarray:
    """True for samples within ``window`` seconds of any event time."""
    if len(events) == 0:
        return np.zeros(len(t), dtype=bool)
    ev = np.sort(events)
    i = np.searchsorted(ev, t)
    left = np.abs(t - ev[np.clip(i - 1, 0, len(ev) - 1)])
    right = np.abs(ev[np.clip(i, 0, len(ev) - 1)] - t)
    return np.minimum(left, right) <= window


def select(sig: Signals, j: int, s: Settings, scale: dict[str, float]) -> tuple[np.ndarray, dict]:
    """Mask of the samples of joint j to fit, and how many each rule dropped.

    Rules, in order (a sample is counted under the first rule that drops it):
    slow: |qd| < min_velocity; reversal: within ``window`` s of a slow sample
    or a sign change (stops, starts and reversals); edge: filter start-up;
    accel: |qdd| > accel_factor * median |qdd| of the joint's moving samples
    (over all recordings, ``scale``); jerk: |jerk| > jerk_factor *
    (median |jerk| + median |qdd| / filter_tau). Acceleration and jerk
    outliers are widened by ``window`` on both sides (the filter spreads them).
    """
    t, v = sig.t, sig.qd[:, j]
    slow = np.abs(v) < s.min_velocity
    sgn = np.sign(v)
    flips = np.flatnonzero(sgn[1:] * sgn[:-1] < 0)
    events = np.concatenate([t[slow], 0.5 * (t[flips] + t[flips + 1])])
    reversal = _near(t, events, s.window) & ~slow
    a_bad = np.abs(sig.qdd[:, j]) > s.accel_factor * scale["qdd"]
    j_bad = np.abs(sig.jerk[:, j]) > s.jerk_factor * (scale["jerk"] + scale["qdd"] / max(s.filter_tau, 1e-3))
    accel = _near(t, t[a_bad], s.window)
    jerk = _near(t, t[j_bad], s.window)
    keep = np.ones(len(t), dtype=bool)
    counts = {}
    for name, m in (("slow", slow), ("reversal", reversal), ("edge", sig.edge), ("accel", accel),
                    ("jerk", jerk)):
        counts[name] = int((keep & m).sum())
        keep &= ~m
    return keep, counts


def motion_scale(sigs: list[Signals], j: int, s: Settings) -> dict[str, float]:
    """Median |qdd| and |jerk| of joint j over its moving samples (all recordings)."""
    a, jk = [], []
    for sig in sigs:
        mv = np.abs(sig.qd[:, j]) >= s.min_velocity
        a.append(np.abs(sig.qdd[mv, j]))
        jk.append(np.abs(sig.jerk[mv, j]))
    a, jk = np.concatenate(a), np.concatenate(jk)
    return {"qdd": float(np.median(a)) if a.size else 0.0,
            "jerk": float(np.median(jk)) if jk.size else 0.0}


def joint_samples(sigs: list[Signals], j: int, name: str, s: Settings) -> JointSamples:
    """Pool the kept samples of joint j over all recordings."""
    js = JointSamples(name, j)
    scale = motion_scale(sigs, j, s)
    totals: dict[str, int] = {}
    for sig in sigs:
        v = sig.qd[:, j]
        js.max_speed = max(js.max_speed, float(np.max(np.abs(v))))
        js.moving += int((np.abs(v) >= s.min_velocity).sum())
        keep, counts = select(sig, j, s, scale)
        for k, c in counts.items():
            totals[k] = totals.get(k, 0) + c
        for d, sign in (("pos", 1.0), ("neg", -1.0)):   # a sweep: one run of motion in d
            js.sweeps[d] += sum(1 for a, b in _runs(sign * v >= s.min_velocity)
                                if keep[a:b].sum() >= 5)
        js.parts.append(Part(sig, j, np.flatnonzero(keep)))
    js.dropped = totals
    return js
