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

Observer types (``observer.type``): "momentum" is the update above; "kalman" replaces it by the
Kalman momentum observer of observer_kalman.py (same inputs p, beta; r' is its disturbance estimate).

Signal chain per sample (the same functions serve the FMU and the offline path):
  1. measurement correction: tau <- (tau - offset)/scale; q, qd delayed by time_delay (a negative
     time_delay delays tau instead: the measured motion lags); then the encoders' errors
     (sensing.py): q <- q - joint_offset - tau/stiffness, qd <- qd - (dtau/dt)/stiffness
     (joint_compliance; dtau/dt the backward difference of the corrected torque)
  2. friction estimate tau_f_hat on raw (default) or prefiltered q, qd (the effects of the joint
     torque and of time, signal_friction.py, on the corrected tau of step 1, raw or prefiltered
     alike, and on t - the first sample's time)
  3. prefilter Q(s) = 1/(tau s + 1) on q, qd and tau - tau_f_hat (eq. 19); a torque_lag T is undone
     by a lead inside it, Q (T s + 1) tau = y + T (u - y)/tau_f on the torque's own channel (exact:
     sensing.lead; the raw friction of the joint torque still sees the lagged torque)
  4. p and C^T qd - G from the model on the filtered q, qd
  5. the update above; r = K r'; flags |r_i| > threshold_i + standstill widening

Flags (flags.py): |r_i| above threshold_i, widened at rest by the static friction
the model can explain (only for a joint really at rest: commanded there, or resting
for ``standstill_dwell`` without being pushed), latched while |r_i| stays above the
un-widened contact threshold and for ``hold_time`` after; every collision flag and
``fault`` are asserted for a sample whose time does not advance or is not finite (a repeat
of the last sample with the same inputs is only skipped), and for stale inputs: q, qd, tau
bit-identical for ``stale_input_time`` s or longer while time advances (a frozen sensor or
master). After time went backwards the observer restarts at the next sample that is later
than the faulty one; flags latched then stay raised until acknowledged. Contact episodes
(flags.py) are the non-latching companion of the collision flags.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
# Imported eagerly on purpose: a Python host (fmpy simulate) aborted at process exit in 19 of 40
# runs when the FMU did not load scipy.signal, 1 of 30 when it did. The cause is pythonfmu's
# exit-time use-after-free; the import only moves the heap layout (docs/interop.md, "Exit aborts").
from scipy.signal import lfilter  # noqa: F401  (and the offline path, offline.py, uses it)

from .contact import ForceEstimator, contact_link_index
from .flags import TIME_EPS, FlagSettings, FlagState, standstill_weight
from .filters import DelayLine, LowPass, foh_coefficients, lowpass_offline, same_step
from .model import ArmModel
from .observer_kalman import KalmanState, kalman_step
from .payload_change import momentum_shift, terms_batch
from .rest_bias import RestBias
from .sensing import lead


#: payload_change: a prefiltered step this close to 1 counts as 1 (the model after the change alone)
PHI_ONE = 1.0 - 1e-12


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
    force: np.ndarray | None       # (N, 3) F_hat [N] (NaN where undefined), None if disabled
    fault: np.ndarray | None = None   # (N,) bool: sample rejected (time not advancing, stale inputs)
    widening: np.ndarray | None = None  # (N, n) standstill widening applied [N*m]
    rest_weight: np.ndarray | None = None  # (N, n) widening weight 0..1 where at rest (flags.py)
    episode: np.ndarray | None = None      # (N, n) bool: contact episodes (not latching, flags.py)
    bias: np.ndarray | None = None         # (N, n) rest bias taken out of r [N*m] (rest_bias.py), None = off
    bias_state: RestBias | None = None     # the rest bias state after the last sample (kept across a restart)
    hold: np.ndarray | None = None         # (N, n) bool, with the rest bias: where the joint holds a pose

    @property
    def episode_any(self) -> np.ndarray | None:
        return None if self.episode is None else self.episode.any(axis=1)


def stale_reason(t: float, changed_at: float, stale_time: float) -> str:
    """The fault message for stale inputs (the numpy and the compiled step share it)."""
    return (f"stale inputs: q, qd, tau unchanged since t={changed_at:.6g} s ({t - changed_at:.3g} s >= "
            f"stale_input_time {stale_time:g} s; a frozen sensor or master?)")


class MomentumObserver:
    """Streaming observer: one call of :meth:`step` per sample.

    It owns its pinocchio data and friction work buffers (``self.dynamics``,
    ``self.friction``): two observers of one :class:`ArmModel` may step in two threads.
    """

    def __init__(self, model: ArmModel):
        self.model = model
        self.n = model.n
        s = model.settings
        self.dynamics = model.dynamics.instance()
        # payload_change (payload_change.py): the model after the change, from change_time on
        self.change_time = model.change_time()
        self.dynamics_after = None if model.dynamics_after is None else model.dynamics_after.instance()
        self.friction = model.compiled().for_instance()
        self.band = s.zero_velocity_band
        self.K_r = s.K_r.copy()
        self.K = s.K.copy()
        # observer.type: "momentum" (the update below, eq. 13/20) or "kalman" (observer_kalman.py);
        # both use the same prefilter, model terms and flags
        self.type = s.type
        self.kalman_torque_noise = s.kalman_torque_noise.copy()
        self.kalman_momentum_noise = s.kalman_momentum_noise.copy()
        self.kalman_disturbance_intensity = s.kalman_disturbance_intensity.copy()
        self.thresholds = s.thresholds.copy()
        self.contact_thresholds = s.contact_thresholds.copy()
        self.standstill_velocity = s.standstill_velocity
        self.position_tolerance = s.standstill_position_tolerance
        self.command_tolerance = s.standstill_command_tolerance
        self.dwell = s.standstill_dwell
        self.hold_time = s.hold_time
        self.release_time = s.contact_release_time
        self.stale_time = s.stale_input_time
        self.rest_bias_time = s.rest_bias_time          # rest_bias.py; 0 = off
        self.rest_bias_limit = s.rest_bias_limit.copy()
        self.static_level = model.static_friction_level()
        self.standstill_margin = s.standstill_margin
        self.force_estimator = (ForceEstimator(self.dynamics, s.tcp_frame) if s.force_estimate else None)
        self._measurement = model.has_measurement_effects()
        self.compensate = s.friction_compensation
        self._signal = model.has_signal_friction()   # friction of (qd, tau, t): numpy step only
        self.t_origin: float | None = None           # first sample's time: friction_drift's t = 0
        self.friction_on_raw = s.friction_velocity == "raw"
        self.sensing = model.sensing
        self._sense_motion = model.sensing.motion()     # encoder offset / compliance: correct q, qd
        self._lag = model.sensing.lag if np.any(model.sensing.lag) else None   # torque_lag: lead on tau
        self._width = (4 if self._lag is not None else 3) * self.n   # the lag's lead needs Q tau alone
        self.filter = LowPass(s.filter_tau, self._width)
        d = model.time_delay        # > 0: the torque lags, delay q and qd; < 0: the motion lags, delay tau
        self._delay = (DelayLine(np.concatenate([np.maximum(d, 0), np.maximum(d, 0), np.maximum(-d, 0)]))
                       if np.any(d) else None)
        self._u = np.zeros(self._width)
        self.flag_state = FlagState(self.n)
        self.rest_bias = RestBias(self.n)
        self.reset()

    def set_filter_tau(self, tau: float) -> None:
        self.filter = LowPass(tau, self._width)

    def reset(self, keep_origin: bool = False, keep_latch: bool = False) -> None:
        """Fresh state; ``keep_origin``: the restart after a backwards time jump, still the same
        recording (friction_drift's time keeps counting from its first sample); ``keep_latch``:
        latched flags stay raised until acknowledged (FlagState.restart)."""
        n = self.n
        if not keep_origin:
            self.t_origin = None
        self.filter.reset()
        if self._delay is not None:
            self._delay.reset()
        self.t_prev = None
        self.p_prev = np.zeros(n)
        self.beta_prev = np.zeros(n)
        self.r_prime = np.zeros(n)          # the disturbance estimate (both types)
        self.kalman = KalmanState(n)
        self.p_shift = np.zeros(n)          # payload_change: p_after - p_before at the last sample before it
        self._phi_filter: LowPass | None = None   # payload_change: the prefiltered step of the change
        self.r = np.zeros(n)
        self.bias_used = np.zeros(n)        # rest bias taken out of r at the last sample (FMU output)
        self.tau_f = np.zeros(n)
        self.tau_c_prev: np.ndarray | None = None    # the last corrected torque (compliance rate, lead)
        self.contact = np.zeros(n, dtype=bool)
        self.episode = np.zeros(n, dtype=bool)
        self.qd_filtered = np.zeros(n)
        self.q_filtered = np.zeros(n)
        self.contact_link = 0
        self.force = np.zeros(3)
        self.fault = False
        self.fault_reason = ""
        if keep_latch:
            self.flag_state.restart()
            self.rest_bias.restart()
        else:
            self.flag_state.reset()
            self.rest_bias.reset()
        self.collision = self.flag_state.held.copy()
        self._last_inputs: np.ndarray | None = None
        self._changed_at: float | None = None       # first sample of the current identical inputs
        self._restart_after: float | None = None
        self._h = None
        self._e = self._g = None

    # -- stage functions, shared with the offline path --------------------------
    def _friction(self, q, qd, t_rel=None, tau=None):
        """tau_f_hat; ``t_rel`` [s] since the first sample and ``tau`` (corrected) feed the friction
        effects of time and of the joint torque (ArmModel.signal_friction_torque)."""
        if not self.compensate:
            return np.zeros(np.shape(q))
        tf = self.friction(q, qd, self.band)
        if self._signal:
            tf = tf + self.model.signal_friction_torque(t_rel, qd, tau, self.band)
        return tf

    def _correct_torque(self, tau):
        m = self.model
        return (tau - m.torque_offset) / m.torque_scale

    def flag_settings(self) -> FlagSettings:
        return FlagSettings(self.thresholds, self.contact_thresholds, self._margin, self.standstill_velocity,
                            self.position_tolerance, self.dwell, self.hold_time, self.command_tolerance,
                            self.release_time)

    # -- time checks (the FMU's numpy path and the compiled path share them) -------------
    def time_check(self, t: float, inputs: np.ndarray) -> str:
        """"" to process the sample of time t, "skip" for a repeat of the last sample with the
        same inputs, else the fault's reason (time not finite or not advancing, stale inputs).
        After a backwards jump the observer restarts at the next sample that is later than the
        faulty one (latched flags stay raised until acknowledged)."""
        if not np.isfinite(t):
            return f"time {t} is not finite (sample dropped)"
        if self._restart_after is not None:
            if t > self._restart_after:
                self.reset(keep_origin=True, keep_latch=True)
                return ""
            why = f"time {t} s is not after the previous sample's {self._restart_after} s"
            self._restart_after = t
            return why
        if self.t_prev is None or t > self.t_prev:
            return self.stale_check(t, inputs)
        if t == self.t_prev and self._last_inputs is not None and np.array_equal(inputs, self._last_inputs):
            return "skip"
        if t < self.t_prev:
            self._restart_after = t
            return (f"time went backwards: {t} s after {self.t_prev} s (the observer restarts at "
                    f"the next later sample)")
        return f"repeated time {t} s with different inputs (sample dropped)"

    def stale_check(self, t: float, inputs: np.ndarray) -> str:
        """"" unless the inputs have been bit-identical since ``stale_input_time`` s or longer
        (0 = no check): a frozen sensor or master, whose samples cannot show a contact."""
        if (self.stale_time > 0 and self._changed_at is not None
                and t - self._changed_at >= self.stale_time - TIME_EPS and np.array_equal(inputs, self._last_inputs)):
            return stale_reason(t, self._changed_at, self.stale_time)
        return ""

    def fail_safe(self, reason: str) -> None:
        """Assert fault and every collision flag; the observer's state is held."""
        self.fault, self.fault_reason = True, reason
        self.collision = np.ones(self.n, dtype=bool)

    # -- streaming ---------------------------------------------------------------
    def step(self, t: float, q: np.ndarray, qd: np.ndarray, tau: np.ndarray,
             q_d: np.ndarray | None = None, qd_d: np.ndarray | None = None,
             acknowledge: bool = False) -> np.ndarray:
        """Process the sample taken at time ``t``; returns r (n,).

        ``q_d``, ``qd_d``: the commanded position and velocity (optional; they decide where the
        standstill widening applies). ``acknowledge`` releases latched collision flags.
        A sample whose time does not advance sets ``fault`` (see :meth:`time_check`).
        """
        n = self.n
        inputs = np.concatenate([q, qd, tau])
        why = self.time_check(t, inputs)
        if why == "skip":
            return self.r
        if why:
            self.fail_safe(why)
            return self.r
        self.fault, self.fault_reason = False, ""
        if self._last_inputs is None or not np.array_equal(inputs, self._last_inputs):
            self._changed_at = t
        self._last_inputs = inputs
        q_raw = q
        tau_c = self._correct_torque(tau) if self._measurement else tau
        if self.t_origin is None:
            self.t_origin = t
        t_rel = t - self.t_origin
        if self._delay is not None:
            x = self._delay(t, np.concatenate([q, qd, tau_c]))  # align motion and torque
            q, qd, tau_c = x[:n], x[n:2 * n], x[2 * n:]
        h = 0.0 if self.t_prev is None else t - self.t_prev
        tau_prev = None
        if self._sense_motion or self._lag is not None:
            tau_prev, self.tau_c_prev = self.tau_c_prev, np.array(tau_c, dtype=float)
            if self._sense_motion:
                rate = np.zeros(n) if tau_prev is None or not h > 0 else (tau_c - tau_prev) / h
                q, qd = self.sensing.true_motion(q, qd, tau_c, rate)
        u = self._u
        u[:n], u[n:2 * n] = q, qd
        if self.friction_on_raw:
            self.tau_f = self._friction(q, qd, t_rel, tau_c)
            u[2 * n:3 * n] = tau_c - self.tau_f
            if self._lag is not None:
                u[3 * n:] = tau_c
            y = self.filter(u, h)
            qf, qdf, net = y[:n], y[n:2 * n], y[2 * n:3 * n]
            if self._lag is not None:     # + Q (T s) tau: the lead on the torque's own channel
                net = net + lead(y[3 * n:], tau_c, tau_prev, h or None, self._lag, self.filter.tau) - y[3 * n:]
        else:
            u[2 * n:3 * n] = tau_c
            y = self.filter(u, h)
            qf, qdf = y[:n], y[n:2 * n]
            yt = y[2 * n:3 * n]
            if self._lag is not None:
                yt = lead(yt, tau_c, tau_prev, h or None, self._lag, self.filter.tau)
            self.tau_f = self._friction(qf, qdf, t_rel, yt)
            net = yt - self.tau_f
        p, b = self._terms(t_rel, h, qf, qdf)
        beta = net + b
        if self.t_prev is None and self.rest_bias_time > 0:
            self.r_prime = -beta            # rest bias: the arm taken at rest at its first sample
        if self.type == "kalman":
            if self.t_prev is None:
                self.kalman.start(p, self.kalman_momentum_noise)
            else:
                self.r_prime = kalman_step(self.kalman, self.r_prime, h, p, self.beta_prev, beta,
                                           self.kalman_torque_noise, self.kalman_momentum_noise,
                                           self.kalman_disturbance_intensity)
        elif self.t_prev is not None:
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
        command = None if q_d is None else (np.asarray(q_d, dtype=float), np.asarray(qd_d, dtype=float))
        self._flags(t, h, qdf, q_raw, command, acknowledge)
        if self.force_estimator is not None:
            # F_hat is evaluated while a contact is flagged, 0 otherwise (it only means
            # something then, and it keeps the contact-free step cheap)
            self.force = (self.force_estimator.estimate(qf, self.r / self.K, self.contact_link)
                          if self.contact_link else np.zeros(3))
        return self.r

    def _terms(self, t_rel: float, h: float, qf, qdf):
        """(p, C^T qd - G) of the model in force at t_rel.

        After a payload_change the changed model enters through the same prefilter as the signals
        (the prefiltered states lag the change by about filter_tau): with phi the prefiltered step
        (0 before the change, -> 1 after), p = p_b + phi (p_a - p_b - shift), b = b_b + phi (b_a - b_b).
        ``shift`` = p_a - p_b at the last sample before the change: velocities are continuous across
        it and no torque acts, so the momentum signal must not jump (payload_change.py).
        """
        if self.change_time is None:
            return self.dynamics.observer_terms(qf, qdf)
        if self._phi_filter is None or self._phi_filter.tau != self.filter.tau:
            self._phi_filter = LowPass(self.filter.tau, 1)
        step = t_rel >= self.change_time
        phi = float(self._phi_filter(np.array([1.0 if step else 0.0]), h)[0])
        if step and self.t_prev is not None and self.t_prev - self.t_origin < self.change_time:   # it is now
            self.p_shift = momentum_shift(self.dynamics, self.dynamics_after, self.q_filtered, self.qd_filtered)
        if phi == 0.0:
            return self.dynamics.observer_terms(qf, qdf)
        pa, ba = self.dynamics_after.observer_terms(qf, qdf)
        if phi >= PHI_ONE:
            return pa - self.p_shift, ba
        pb, bb = self.dynamics.observer_terms(qf, qdf)
        return pb + phi * (pa - pb - self.p_shift), bb + phi * (ba - bb)

    def terms_batch(self, t: np.ndarray, t_rel: np.ndarray, qf: np.ndarray, qdf: np.ndarray):
        """:meth:`_terms` over a stretch of rows (N, n) from a fresh start (the offline path)."""
        phi = None
        if self.change_time is not None and np.any(t_rel >= self.change_time):
            phi = lowpass_offline(t, (t_rel >= self.change_time)[:, None].astype(float), self.filter.tau)[:, 0]
        return terms_batch(self.dynamics, self.dynamics_after, self.change_time, t_rel, qf, qdf, phi, PHI_ONE)

    @property
    def standstill_margin(self) -> np.ndarray:
        return self._standstill_margin

    @standstill_margin.setter
    def standstill_margin(self, value) -> None:
        self._standstill_margin = np.asarray(value, dtype=float).copy()
        # never above what the friction model can explain at rest (flags.py)
        self._margin = np.minimum(self._standstill_margin, self.static_level)
        self._widen = bool(self.standstill_velocity > 0 and np.any(self._margin))

    def standstill_weight(self, qd):
        """1 at rest, 0 above standstill_velocity, linear in between (threshold widening)."""
        return standstill_weight(qd, self.standstill_velocity)

    def _flags(self, t, h, qdf, q, command=None, acknowledge=False) -> None:
        """Flags of self.r = K r'; with the rest bias on, self.r becomes r - b (rest_bias.py)."""
        self.qd_filtered = qdf.copy()
        fs, s = self.flag_state, self.flag_settings()
        ok, hold = fs.rest_ok(s, t, self.q_filtered, qdf, q, command)
        r = self.r
        if self.rest_bias_time > 0:
            self.r = self.rest_bias.residual(r, hold, fs.held, fs.episode, self.rest_bias_limit)
            self.bias_used = self.rest_bias.bias.copy()     # the level taken out of this sample's r
        self.collision, self.contact, self.episode = fs.flags(s, t, self.r, ok, hold, qdf, acknowledge)
        if self.rest_bias_time > 0:
            self.rest_bias.update(r, h, hold, self.episode, self.rest_bias_time, self.rest_bias_limit)
        self.contact_link = contact_link_index(self.contact)

    # -- state for FMU get/set state ------------------------------------------------
    def get_state(self) -> dict:
        """Everything the observer holds, settings in use included (JSON-serialisable)."""
        return {"t_prev": self.t_prev, "p_prev": self.p_prev.tolist(),
                "beta_prev": self.beta_prev.tolist(), "r_prime": self.r_prime.tolist(),
                "tau_f": self.tau_f.tolist(), "filter": self.filter.get_state(),
                "delay": None if self._delay is None else self._delay.get_state(),
                "K_r": self.K_r.tolist(), "K": self.K.tolist(),
                "thresholds": self.thresholds.tolist(),
                "contact_thresholds": self.contact_thresholds.tolist(),
                "standstill_margin": self.standstill_margin.tolist(),
                "timing": [self.position_tolerance, self.command_tolerance, self.dwell, self.hold_time,
                           self.release_time, self.stale_time],
                "rest_bias_time": self.rest_bias_time, "rest_bias_limit": self.rest_bias_limit.tolist(),
                "rest_bias": self.rest_bias.get_state(), "r": self.r.tolist(),
                "qd_filtered": self.qd_filtered.tolist(), "q_filtered": self.q_filtered.tolist(),
                "force": self.force.tolist(), "collision": self.collision.tolist(),
                "contact": self.contact.tolist(), "episode": self.episode.tolist(),
                "flags": self.flag_state.get_state(),
                "fault": self.fault, "fault_reason": self.fault_reason,
                "last_inputs": None if self._last_inputs is None else self._last_inputs.tolist(),
                "changed_at": self._changed_at,
                "restart_after": self._restart_after, "t_origin": self.t_origin, "p_shift": self.p_shift.tolist(),
                "change_filter": None if self._phi_filter is None else self._phi_filter.get_state(),
                "tau_c_prev": None if self.tau_c_prev is None else self.tau_c_prev.tolist(),
                "compensate": self.compensate, "filter_tau": self.filter.tau, "h": self._h,
                "type": self.type, "kalman": self.kalman.get_state(),
                "kalman_settings": [self.kalman_torque_noise.tolist(), self.kalman_momentum_noise.tolist(),
                                    self.kalman_disturbance_intensity.tolist()]}

    def set_state(self, s: dict) -> None:
        """Restore :meth:`get_state`; ValueError (nothing changed) for a state of another arm."""
        n = self.n

        def vec(key, size=n, src=s):
            v = np.array(src[key], dtype=float)
            if v.shape != (size,):
                raise ValueError(f"observer state {key} has shape {v.shape}, expected ({size},)")
            return v
        checked = {k: vec(k) for k in ("K_r", "K", "thresholds", "contact_thresholds", "standstill_margin",
                                       "p_prev", "beta_prev", "r_prime", "tau_f", "q_filtered", "qd_filtered",
                                       "rest_bias_limit", "r")}
        rest_bias_time = float(s["rest_bias_time"])
        if not (math.isfinite(rest_bias_time) and rest_bias_time >= 0) or np.any(checked["rest_bias_limit"] < 0):
            raise ValueError("observer state: rest_bias_time / rest_bias_limit out of range")
        bias = RestBias(n)
        bias.set_state(s["rest_bias"])
        checked["force"] = vec("force", 3)
        for k in ("y", "u_prev"):
            vec(k, 3 * n, s["filter"])
        if s["last_inputs"] is not None:
            vec("last_inputs", 3 * n)
        if s["type"] not in ("momentum", "kalman"):
            raise ValueError(f"observer state: unknown observer type {s['type']!r}")
        for k in ("collision", "contact", "episode"):
            if np.shape(s[k]) != (n,):
                raise ValueError(f"observer state {k} has shape {np.shape(s[k])}, expected ({n},)")
        flags = FlagState(n)
        flags.set_state(s["flags"])
        kalman = KalmanState(n)
        kalman.set_state(s["kalman"])
        for k in ("p_hat", "P_pp", "P_pd", "P_dd"):
            if getattr(kalman, k).shape != (n,):
                raise ValueError(f"observer state kalman.{k} does not have {n} values")
        ksettings = [np.array(v, dtype=float) for v in s["kalman_settings"]]
        if len(ksettings) != 3 or any(v.shape != (n,) for v in ksettings):
            raise ValueError("observer state: Kalman settings of another joint count")
        # validated: take it over
        self.K_r, self.K = checked["K_r"], checked["K"]
        self.thresholds, self.contact_thresholds = checked["thresholds"], checked["contact_thresholds"]
        (self.position_tolerance, self.command_tolerance, self.dwell, self.hold_time, self.release_time,
         self.stale_time) = (float(x) for x in s["timing"])
        self.compensate = bool(s["compensate"])
        if s["filter_tau"] != self.filter.tau:
            self.set_filter_tau(s["filter_tau"])
        self.filter.set_state(s["filter"])
        if self._delay is not None and s["delay"] is not None:
            self._delay.set_state(s["delay"])
        self.t_prev = s["t_prev"]
        self.p_prev, self.beta_prev = checked["p_prev"], checked["beta_prev"]
        self.r_prime, self.tau_f = checked["r_prime"], checked["tau_f"]
        self.type = s["type"]
        self.kalman = kalman
        self.kalman_torque_noise, self.kalman_momentum_noise, self.kalman_disturbance_intensity = ksettings
        self.rest_bias_time, self.rest_bias_limit = rest_bias_time, checked["rest_bias_limit"]
        self.rest_bias = bias
        self.r = checked["r"]          # the flagged residual of the last sample (r - b with the rest bias)
        self._h = None
        if s.get("h") is not None:      # the exact coefficients in use when the state was taken
            h = s["h"]
            e, g = foh_coefficients(h, self.K_r)
            self._h, self._e, self._g = h, e, g
            self._A, self._B = (1.0 - e) / h, g - (1.0 - e)
        self.standstill_margin = checked["standstill_margin"]
        self.q_filtered, self.qd_filtered = checked["q_filtered"], checked["qd_filtered"]
        self.force = checked["force"]
        self.collision = np.array(s["collision"], dtype=bool)
        self.contact = np.array(s["contact"], dtype=bool)
        self.episode = np.array(s["episode"], dtype=bool)
        self.contact_link = contact_link_index(self.contact)
        self.flag_state = flags
        self.fault, self.fault_reason = bool(s["fault"]), str(s["fault_reason"])
        self._last_inputs = None if s["last_inputs"] is None else np.array(s["last_inputs"], dtype=float)
        self._changed_at = s["changed_at"]
        self._restart_after = s["restart_after"]
        self.t_origin = s.get("t_origin")
        self.p_shift = np.array(s.get("p_shift", np.zeros(self.n)), dtype=float)
        self._phi_filter = None
        if s.get("change_filter") is not None:
            self._phi_filter = LowPass(self.filter.tau, 1)
            self._phi_filter.set_state(s["change_filter"])
        prev = s.get("tau_c_prev")
        self.tau_c_prev = None if prev is None else np.array(prev, dtype=float)
