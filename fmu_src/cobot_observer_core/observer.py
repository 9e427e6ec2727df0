"""Generalised-momentum collision observer with friction compensation.

Sign convention (De Luca's, and that of the plant's ground truth tau_ext = J^T F
with F the contact force acting *on* the robot):

    M(q) qdd + C(q, qd) qd + G(q) + tau_f = tau + tau_ext

The paper writes eq. 1 with tau_d - tau_c, so its tau_c is -tau_ext here; its
observer (eq. 8-10, 20) is the same with p - p_hat in place of p_hat - p:

    r'(t) = K_r ( p(t) - int_0^t [ tau - tau_f_hat + C^T(q, qd) qd - G(q) + r' ] ),   r = K r'

so that dr'/dt = K_r (tau_ext_hat - r') and r / tau_ext = K K_r / (s + K_r) (eq. 13),
where tau_ext_hat = tau_ext + (tau_f_hat - tau_f) is what the model does not
explain: the contact torque once friction is compensated. No joint
acceleration is used.

Discretisation: with beta = tau - tau_f_hat + C^T qd - G, the update between
samples k-1 and k (h = t_k - t_{k-1}, any h > 0) is exact when beta and p are
linear between samples (first-order hold):

    a = K_r h,  e = exp(-a),  g = 1 - (1 - e)/a
    r'_k = e r'_{k-1} + (1 - e)((p_k - p_{k-1})/h - beta_{k-1}) - g (beta_k - beta_{k-1})

Signal chain per sample (the same functions serve the FMU and the offline path):
  1. measurement correction: tau <- (tau - offset)/scale; q, qd delayed by time_delay
  2. friction estimate tau_f_hat on raw (default) or prefiltered q, qd
  3. prefilter Q(s) = 1/(tau s + 1) on q, qd and tau - tau_f_hat (eq. 19)
  4. p and C^T qd - G from the model on the filtered q, qd
  5. the update above; r = K r'; flags |r_i| > threshold_i + standstill widening

Standstill: at rest the real friction can sit anywhere within about +-f_s
(stiction) while the model predicts the blend of its two branches, so the
residual of a resting joint may legitimately reach f_s. The thresholds are
widened there by ``standstill_margin`` (default: the model's static friction
level, half its jump across qd = 0), weighted 1 at |qd| = 0 and fading linearly
to 0 at ``standstill_velocity``: a moving arm keeps its tight thresholds, a
resting one is neither alarming on stiction nor blind (the widening is bounded
by the friction model, not by the data).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
# Imported eagerly on purpose: a Python host (fmpy simulate) aborted at process exit in 19 of 40
# runs when the FMU did not load scipy.signal, 1 of 30 when it did. The cause is pythonfmu's
# exit-time use-after-free; the import only moves the heap layout (docs/interop.md, "Exit aborts").
from scipy.signal import lfilter

from .contact import ForceEstimator, contact_link_index
from .errors import InputError
from .filters import (DelayLine, LowPass, delay_offline, foh_coefficients, lowpass_offline, same_step,
                      uniform_steps)
from .model import ArmModel


@dataclass
class ObserverResult:
    """Offline result over a recording: arrays of shape (N, n) / (N,)."""

    time: np.ndarray
    r: np.ndarray
    collision: np.ndarray          # (N, n) bool
    collision_any: np.ndarray      # (N,) bool
    contact: np.ndarray            # (N, n) bool
    tau_f: np.ndarray              # friction estimate used
    qd_filtered: np.ndarray        # prefiltered velocity (drives the standstill widening)
    threshold: np.ndarray          # effective collision threshold per sample (N, n)
    contact_link: np.ndarray       # (N,) 1-based most distal joint in contact, 0 = none
    force: np.ndarray | None       # (N, 3) F_hat at the TCP frame [N], None if disabled


def standstill_weight(qd, standstill_velocity: float) -> np.ndarray:
    """Weight of the standstill widening: 1 at rest, 0 above standstill_velocity, linear between.

    The one implementation (streaming, offline and ``calibrate`` use it); a few in-place numpy
    calls because it runs every observer step.
    """
    if standstill_velocity <= 0:
        return np.zeros(np.shape(qd))
    w = np.abs(qd)
    w *= -1.0 / standstill_velocity
    w += 1.0
    return np.maximum(w, 0.0, out=w)


class MomentumObserver:
    """Streaming observer: one call of :meth:`step` per sample."""

    def __init__(self, model: ArmModel):
        self.model = model
        self.n = model.n
        s = model.settings
        self.K_r = s.K_r.copy()
        self.K = s.K.copy()
        self.thresholds = s.thresholds.copy()
        self.contact_thresholds = s.contact_thresholds.copy()
        self.standstill_velocity = s.standstill_velocity
        self.standstill_margin = s.standstill_margin
        self.force_estimator = (ForceEstimator(model.dynamics, s.tcp_frame) if s.force_estimate else None)
        self._measurement = model.has_measurement_effects()
        self.compensate = s.friction_compensation
        self.friction_on_raw = s.friction_velocity == "raw"
        self.filter = LowPass(s.filter_tau, 3 * self.n)
        self._delay = DelayLine(np.tile(model.time_delay, 2)) if np.any(model.time_delay) else None
        self._u = np.zeros(3 * self.n)
        self.reset()

    def set_filter_tau(self, tau: float) -> None:
        self.filter = LowPass(tau, 3 * self.n)

    def reset(self) -> None:
        n = self.n
        self.filter.reset()
        if self._delay is not None:
            self._delay.reset()
        self.t_prev = None
        self.p_prev = np.zeros(n)
        self.beta_prev = np.zeros(n)
        self.r_prime = np.zeros(n)
        self.r = np.zeros(n)
        self.tau_f = np.zeros(n)
        self.collision = np.zeros(n, dtype=bool)
        self.contact = np.zeros(n, dtype=bool)
        self.qd_filtered = np.zeros(n)
        self.q_filtered = np.zeros(n)
        self.contact_link = 0
        self.force = np.zeros(3)
        self._h = None
        self._e = self._g = None

    # -- stage functions, shared with the offline path --------------------------
    def _friction(self, q, qd):
        if not self.compensate:
            return np.zeros(np.shape(q))
        return self.model.friction_torque(q, qd)

    def _correct_torque(self, tau):
        m = self.model
        return (tau - m.torque_offset) / m.torque_scale

    # -- streaming ---------------------------------------------------------------
    def step(self, t: float, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Process the sample taken at time ``t``; returns r (n,)."""
        n = self.n
        if self.t_prev is not None and not t > self.t_prev:
            raise InputError(f"time must increase: got t={t} after t={self.t_prev}")
        tau_c = self._correct_torque(tau) if self._measurement else tau
        if self._delay is not None:
            qqd = self._delay(t, np.concatenate([q, qd]))  # align motion with lagging torque
            q, qd = qqd[:n], qqd[n:]
        h = 0.0 if self.t_prev is None else t - self.t_prev
        u = self._u
        u[:n], u[n:2 * n] = q, qd
        if self.friction_on_raw:
            self.tau_f = self._friction(q, qd)
            u[2 * n:] = tau_c - self.tau_f
            y = self.filter(u, h)
            qf, qdf, net = y[:n], y[n:2 * n], y[2 * n:]
        else:
            u[2 * n:] = tau_c
            y = self.filter(u, h)
            qf, qdf = y[:n], y[n:2 * n]
            self.tau_f = self._friction(qf, qdf)
            net = y[2 * n:] - self.tau_f
        p, b = self.model.dynamics.observer_terms(qf, qdf)
        beta = net + b
        if self.t_prev is not None:
            if not same_step(h, self._h):  # r'_k = e r'_{k-1} + A (p_k - p_{k-1}) + B beta_{k-1} - g beta_k
                self._h = h
                e, g = foh_coefficients(h, self.K_r)
                self._e, self._g = e, g
                self._A, self._B = (1.0 - e) / h, g - (1.0 - e)
            rp = self._e * self.r_prime
            rp += self._A * (p - self.p_prev)
            rp += self._B * self.beta_prev
            rp -= self._g * beta
            self.r_prime = rp
        self.t_prev = t
        self.p_prev = p
        self.beta_prev = beta
        self.r = self.K * self.r_prime
        self.q_filtered = qf.copy()
        self._flags(qdf)
        if self.force_estimator is not None:
            # F_hat is evaluated while a contact is flagged, 0 otherwise (it only means
            # something then, and it keeps the contact-free step cheap)
            self.force = (self.force_estimator.estimate(qf, self.r) if self.contact_link
                          else np.zeros(3))
        return self.r

    @property
    def standstill_margin(self) -> np.ndarray:
        return self._standstill_margin

    @standstill_margin.setter
    def standstill_margin(self, value) -> None:
        self._standstill_margin = np.asarray(value, dtype=float).copy()
        self._widen = bool(self.standstill_velocity > 0 and np.any(self._standstill_margin))

    def standstill_weight(self, qd):
        """1 at rest, 0 above standstill_velocity, linear in between (threshold widening)."""
        return standstill_weight(qd, self.standstill_velocity)

    def _flags(self, qdf) -> None:
        a = np.abs(self.r)
        self.qd_filtered = qdf.copy()
        if self._widen:
            widen = standstill_weight(qdf, self.standstill_velocity)
            widen *= self._standstill_margin
            self.collision = a > self.thresholds + widen
            self.contact = a > self.contact_thresholds + widen
        else:
            self.collision = a > self.thresholds
            self.contact = a > self.contact_thresholds
        self.contact_link = contact_link_index(self.contact)

    # -- state for FMU get/set state ------------------------------------------------
    def get_state(self) -> dict:
        return {"t_prev": self.t_prev, "p_prev": self.p_prev.tolist(),
                "beta_prev": self.beta_prev.tolist(), "r_prime": self.r_prime.tolist(),
                "tau_f": self.tau_f.tolist(), "filter": self.filter.get_state(),
                "delay": None if self._delay is None else self._delay.get_state(),
                "K_r": self.K_r.tolist(), "K": self.K.tolist(),
                "thresholds": self.thresholds.tolist(),
                "contact_thresholds": self.contact_thresholds.tolist(),
                "standstill_margin": self.standstill_margin.tolist(),
                "qd_filtered": self.qd_filtered.tolist(), "q_filtered": self.q_filtered.tolist(),
                "force": self.force.tolist(),
                "compensate": self.compensate, "filter_tau": self.filter.tau, "h": self._h}

    def set_state(self, s: dict) -> None:
        self.K_r = np.array(s["K_r"]); self.K = np.array(s["K"])
        self.thresholds = np.array(s["thresholds"])
        self.contact_thresholds = np.array(s["contact_thresholds"])
        self.compensate = bool(s["compensate"])
        if s["filter_tau"] != self.filter.tau:
            self.set_filter_tau(s["filter_tau"])
        self.filter.set_state(s["filter"])
        if self._delay is not None and s["delay"] is not None:
            self._delay.set_state(s["delay"])
        self.t_prev = s["t_prev"]
        self.p_prev = np.array(s["p_prev"]); self.beta_prev = np.array(s["beta_prev"])
        self.r_prime = np.array(s["r_prime"]); self.tau_f = np.array(s["tau_f"])
        self.r = self.K * self.r_prime
        self._h = None
        if s.get("h") is not None:      # the exact coefficients in use when the state was taken
            h = s["h"]
            e, g = foh_coefficients(h, self.K_r)
            self._h, self._e, self._g = h, e, g
            self._A, self._B = (1.0 - e) / h, g - (1.0 - e)
        self.standstill_margin = np.array(s["standstill_margin"])
        self.q_filtered = np.array(s["q_filtered"])
        self.force = np.array(s["force"])
        self._flags(np.array(s["qd_filtered"]))


def check_inputs(t, q, qd, tau, n: int) -> None:
    """Shape, finiteness and strictly increasing time of an offline recording."""
    t = np.asarray(t)
    if t.ndim != 1 or len(t) < 2:
        raise InputError("a recording needs at least 2 samples")
    for name, x in (("q", q), ("qd", qd), ("tau", tau)):
        x = np.asarray(x)
        if x.shape != (len(t), n):
            raise InputError(f"{name} has shape {x.shape}, expected ({len(t)}, {n}) for {n} joints")
        bad = ~np.isfinite(x)
        if bad.any():
            k, j = np.argwhere(bad)[0]
            raise InputError(f"{name}[{j + 1}] is not finite at row {k + 1} (t={t[k]})")
    if not np.all(np.isfinite(t)):
        raise InputError("time has non-finite values")
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0)) + 1
        raise InputError(f"time must increase strictly: row {k + 1} has t={t[k]} after t={t[k - 1]}")


def run_offline(model: ArmModel, t, q, qd, tau, *, filter_tau: float | None = None) -> ObserverResult:
    """The observer over a whole recording; equals :meth:`MomentumObserver.step` per sample.

    Vectorised: friction, measurement correction and the prefilter act on whole
    columns; only the pinocchio calls run per sample.
    """
    obs = MomentumObserver(model)
    if filter_tau is not None:
        obs.set_filter_tau(filter_tau)
    t = np.asarray(t, dtype=float)
    q, qd, tau = (np.asarray(x, dtype=float) for x in (q, qd, tau))
    n = model.n
    check_inputs(t, q, qd, tau, n)
    tau_c = obs._correct_torque(tau)
    if np.any(model.time_delay):
        q, qd = delay_offline(t, q, model.time_delay), delay_offline(t, qd, model.time_delay)
    ftau = obs.filter.tau
    if obs.friction_on_raw:
        tau_f = obs._friction(q, qd)
        y = lowpass_offline(t, np.hstack([q, qd, tau_c - tau_f]), ftau)
        qf, qdf, net = y[:, :n], y[:, n:2 * n], y[:, 2 * n:]
    else:
        y = lowpass_offline(t, np.hstack([q, qd, tau_c]), ftau)
        qf, qdf = y[:, :n], y[:, n:2 * n]
        tau_f = obs._friction(qf, qdf)
        net = y[:, 2 * n:] - tau_f
    N = len(t)
    p, beta = model.dynamics.observer_terms_batch(qf, qdf)
    beta += net
    h = np.diff(t)
    drive = np.zeros((N, n))
    r_prime = np.zeros((N, n))
    uniform = uniform_steps(h)
    if uniform:
        e, g = foh_coefficients(float(h[0]), obs.K_r)
        drive[1:] = ((1.0 - e) * (np.diff(p, axis=0) / h[0] - beta[:-1])
                     - g * np.diff(beta, axis=0))
        for j in range(n):
            r_prime[:, j] = lfilter([1.0], [1.0, -e[j]], drive[:, j])
    else:
        for k in range(1, N):
            e, g = foh_coefficients(h[k - 1], obs.K_r)
            r_prime[k] = (e * r_prime[k - 1] + (1.0 - e) * ((p[k] - p[k - 1]) / h[k - 1] - beta[k - 1])
                          - g * (beta[k] - beta[k - 1]))
    r = r_prime * obs.K
    a = np.abs(r)
    widen = obs.standstill_margin * obs.standstill_weight(qdf)
    col = a > obs.thresholds + widen
    con = a > obs.contact_thresholds + widen
    force = None
    link = contact_link_index(con)
    if obs.force_estimator is not None:
        force = np.zeros((N, 3))
        for k in np.flatnonzero(link):
            force[k] = obs.force_estimator.estimate(qf[k], r[k])
    return ObserverResult(t, r, col, col.any(axis=1), con, tau_f, qdf.copy(), obs.thresholds + widen,
                          link, force)
