"""Candidates of the sensing errors (registry: cobot_observer_core/sensing.py).

* :class:`JointOffset` (``joint_offset``) and :class:`JointCompliance` (``joint_compliance``): the
  encoder's angle is not the joint's. The nominal model is evaluated at the corrected states,
  q = q_meas - offset - tau_J c, qd = qd_meas - tau_J' c, qdd = qdd_meas - tau_J'' c (c = 1/stiffness;
  ``Sensing.true_motion``), and the candidate predicts the change of every joint's torque,

      delta_tau = F[tau_model(corrected states)] - F[tau_model(nominal states)]     (F: parallel filter)

  exactly, not linearised: the file that is written is this model. The fit is Gauss-Newton (chord
  method) from the linearised column d tau/d x_j (x = offset or c), which converges in 2-3 model
  evaluations (the torque is nearly linear in x); each evaluation is one pass of pinocchio's RNEA over
  the recording (about 20 ms per 4000 samples). tau_J, the torque the transmission carries, is the
  measured torque (corrected for the nominal offset, scale, lag and delay), smoothed like q and qd
  (signals.state_filter) and differentiated twice: the observer uses the measured torque too, so a written
  compliance means the same in both. (Its noise enters only through the angle, scaled by 1/stiffness:
  ~1e-5 rad, unlike load_dependent_friction's regressor, which takes the noise in as torque.)
* :class:`Lag` (``torque_lag``): one first-order lag of every joint's torque signal, its time constant on
  a grid + refine (as ``time_delay``), delta_tau = s0 (L_T tau_model - L_T0 tau_model). At the slow
  frequencies of most motions a lag and a delay are the same first-order correction tau - T tau';
  the registry says so (``Diagnosis.equivalent_to``): a tie is written as the delay and named with the lag.
"""
from __future__ import annotations

import math

import numpy as np
from cobot_observer_core.filters import lowpass_offline
from scipy.signal import sosfiltfilt

from .library import Candidate, Context
from .signals import Segment, state_filter


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """a . b without BLAS: a threaded ddot on a busy machine spins for milliseconds on 1e4 elements."""
    return float(np.sum(a * b))


def lagged(t: np.ndarray, x: np.ndarray, lag) -> np.ndarray:
    """The first-order lag 1/(T s + 1) of each column of x (T: one value or one per column), at rest at t[0]."""
    x = np.asarray(x, dtype=float)
    lag = np.broadcast_to(np.asarray(lag, dtype=float), (x.shape[1],))
    out = x.copy()
    for T in set(lag.tolist()) - {0.0}:
        cols = np.flatnonzero(lag == T)
        out[:, cols] = lowpass_offline(t, x[:, cols], T)
    return out


def joint_torque(ctx: Context, s: Segment) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(tau_J, d tau_J/dt, d2 tau_J/dt2) (Nf, n): the torque the joints transmit, aligned with the motion.

    The measured torque corrected for the nominal offset and scale, smoothed as q and qd are, its nominal
    lag undone (tau + T tau') and its nominal delay taken back (the motion at t carries tau_meas(t + delay)).
    """
    cache = ctx.__dict__.setdefault("_joint_torque", {})
    if id(s) not in cache:
        tau = sosfiltfilt(state_filter(s.fs, ctx.ds.cutoff), (s.tau_raw - ctx.o0) / ctx.s0, axis=0)
        if np.any(ctx.lag0):
            tau = tau + ctx.lag0 * np.gradient(tau, s.t, axis=0)
        if np.any(ctx.d0):
            tau = np.column_stack([np.interp(np.clip(s.t + d, s.t[0], s.t[-1]), s.t, tau[:, j])
                                   for j, d in enumerate(ctx.d0)])
        rate = np.gradient(tau, s.t, axis=0)
        cache[id(s)] = (tau, rate, np.gradient(rate, s.t, axis=0))
    return cache[id(s)]


def true_states(ctx: Context, s: Segment, offset=None, compliance=None):
    """(q, qd, qdd) at full rate of the joints under these encoder offsets and compliances (n,) (default:
    the nominal model's), from the segment's smoothed measured states (the registry's Sensing.true_motion)."""
    from cobot_observer_core.sensing import Sensing
    nominal = ctx.model.sensing
    sense = Sensing(nominal.offset if offset is None else np.asarray(offset, float),
                    nominal.compliance if compliance is None else np.asarray(compliance, float), nominal.lag)
    if not np.any(sense.compliance):
        return s.q - sense.offset, s.qd, s.qdd
    tau, rate, accel = joint_torque(ctx, s)
    q, qd = sense.true_motion(s.q, s.qd, tau, rate)
    return q, qd, s.qdd - sense.compliance * accel


class SensedMotion(Candidate):
    """An error of joint j's measured angle (``field`` of Sensing), one nonlinear parameter x, fitted exactly."""

    field = ""
    step = 1.0            # the finite-difference step of the linearised column (units of x)
    bounds = (-1.0, 1.0)

    fits_all_joints = True          # Selector.joints_for: it changes several joints' torques at once

    def __post_init__(self):
        ctx, j = self.ctx, self.joint
        self.nl_names = [self.field]
        self.nl_bounds = [self.bounds]
        self.x0 = float(getattr(ctx.model.sensing, self.field)[j])
        col = self.design(np.array([self.x0 + self.step]))[0] / self.step    # d delta_tau / d x at x0
        self._cache["col"] = col
        fit = ctx.ds.fit_rows
        rms = np.sqrt(np.mean(col[fit] ** 2, axis=0)) if fit.any() else np.zeros(ctx.n)
        # the joints whose torque it changes (an offset of a vertical first axis changes none: no candidate)
        self.own = np.flatnonzero(rms > 1e-3 * rms.max()) if rms.max() > 1e-12 else np.array([], int)
        # testable at all: a gross error (GROSS) would show above the in-band noise on some joint (as a joint
        # that does not move gets no friction candidate; the residual is not looked at)
        self.valid = len(self.own) > 0 and bool(np.any(self.gross() * rms > ctx.ds.noise))

    @property
    def joints(self) -> np.ndarray:
        return self.own

    def values(self, x: float) -> np.ndarray:
        v = np.array(getattr(self.ctx.model.sensing, self.field), dtype=float)
        v[self.joint] = x
        return v

    def design(self, nl):
        x = float(nl[0])
        ctx, ds = self.ctx, self.ctx.ds

        def make():
            full = [ds.filtered(s, ctx.model_torque(s, *ctx.states(s, **{self.field: self.values(x)})))
                    for s in ds.segments]
            return (ctx.s0 * ctx._delayed(full, ctx.d0) - ctx.s0 * ctx.X
                    if x != self.x0 else np.zeros((ds.N, ctx.n)))
        return self.keyed(round(x, 15), make), np.zeros((ds.N, ctx.n, 0))

    def refine(self, r: np.ndarray, w: np.ndarray, rows, J, project=None) -> np.ndarray:
        """Weighted LS of x for the residual r (fit rows, joints J): Gauss-Newton with the linearised
        column at the nominal value as its (fixed) Jacobian, the model evaluated exactly at every step."""
        g = (self._cache["col"][rows][:, J] * w[None, :]).reshape(-1)
        if project is not None:
            g = project(g)
        gg = _dot(g, g)
        x = float(self._cache.get("last", self.x0))
        if not gg > 0:
            return np.array([self.x0])
        lo, hi = self.bounds
        for _ in range(8):
            b = self.design(np.array([x]))[0][rows][:, J]
            y = ((r - b) * w[None, :]).reshape(-1)
            if project is not None:
                y = project(y)
            dx = _dot(g, y) / gg
            x_new = min(max(x + dx, lo), hi)
            if abs(x_new - x) <= 1e-4 * self.step:      # 1e-7 rad of offset: the torque moves < 1e-5 N·m
                break
            x = x_new
        self._cache["last"] = x
        return np.array([x])

    def gross(self) -> float:
        """|x| of a gross error of this kind (what any recording worth diagnosing would show)."""
        raise NotImplementedError

    def existing(self):
        return {}

    def magnitudes(self, p: dict, unc: dict) -> list[tuple[str, float, float]]:
        """Rule (e): the change of x from the nominal value, with its std."""
        x, std = self.x_and_std(p, unc)
        return [(f"{self.field} change", x - self.x0, std)]

    def x_and_std(self, p, unc) -> tuple[float, float]:
        raise NotImplementedError


class JointOffset(SensedMotion):
    """joint_offset on joint j: the encoder's zero error [rad] (replaces a nominal one)."""

    field, step, bounds = "offset", 1e-3, (-0.5, 0.5)

    def gross(self):
        return 0.1                        # [rad], 6°

    def existing(self):
        return {"offset": self.x0}

    def parameters(self, lin, nl):
        return {"offset": float(nl[0])}

    def x_and_std(self, p, unc):
        return p["offset"], float(unc.get("offset", math.nan))

    def variable(self):
        return f"q[{self.joint_name}] [rad]", self.ctx.ds.q[:, self.joint]


class JointCompliance(SensedMotion):
    """joint_compliance on joint j: fitted as the compliance c = 1/stiffness [rad/(N*m)] (the torque is
    linear in it); written as the stiffness (replaces a nominal one). Physical: c > 0."""

    field, step, bounds = "compliance", 1e-5, (-1e-2, 1e-2)

    def gross(self):
        """The compliance that deflects the joint by 0.05 rad at its largest torque."""
        top = float(np.max(np.abs(self.tau_rows()[self.ctx.ds.fit_rows]))) if self.ctx.ds.fit_rows.any() else 0.0
        return 0.05 / top if top > 0 else 0.0

    def existing(self):
        return {"stiffness": 1.0 / self.x0} if self.x0 > 0 else {}

    def parameters(self, lin, nl):
        c = float(nl[0])
        return {"stiffness": 1.0 / c if c != 0 else math.inf}

    def physical(self, p):
        return math.isfinite(p["stiffness"]) and p["stiffness"] > 0

    def x_and_std(self, p, unc):
        k, std_k = p["stiffness"], float(unc.get("stiffness", math.nan))
        if not (math.isfinite(k) and k != 0):
            return 0.0, math.nan
        return 1.0 / k, std_k / (k * k)             # delta method: d(1/k) = dk / k^2

    def derived(self, p: dict, cov=None) -> dict:
        k = p["stiffness"]
        tau = self.tau_rows()
        top = float(np.max(np.abs(tau[self.ctx.ds.valid]))) if len(tau) else math.nan
        return {"compliance": 1.0 / k if k else math.nan, "deflection_max": top / k if k else math.nan}

    def tau_rows(self) -> np.ndarray:
        j = self.joint
        return self.ctx.ds.columns(lambda s: joint_torque(self.ctx, s)[0][:, j])

    def variable(self):
        return f"joint torque tau[{self.joint_name}] [N·m] (the deflection grows with it)", self.tau_rows()


class Lag(Candidate):
    """One first-order lag of all joints' torque signal (torque_lag): replaces the nominal one."""

    def __post_init__(self):
        self.nl_names = ["time_constant"]

    @classmethod
    def applies(cls, ctx):
        return len(set(np.round(ctx.lag0, 12))) == 1       # one nominal lag to replace

    def nl_grid(self):
        dt = min(1.0 / s.fs for s in self.ctx.ds.segments)
        hi = self.ctx.max_delay
        self.nl_bounds = [(0.0, hi)]
        return [np.array([v]) for v in np.arange(0.0, hi + 1e-12, max(dt / 2, hi / 50))]

    def design(self, nl):
        T = max(float(nl[0]), 0.0)
        ctx = self.ctx
        b = self.keyed(round(T, 12), lambda: ctx.s0 * (ctx._delayed(ctx.Xf, ctx.d0, np.full(ctx.n, T)) - ctx.X))
        return b, np.zeros((ctx.ds.N, ctx.n, 0))

    def existing(self):
        T = float(self.ctx.lag0[0])
        return {"time_constant": T} if T > 0 else {}

    def parameters(self, lin, nl):
        return {"time_constant": float(nl[0])}

    def physical(self, p):
        return p["time_constant"] > 0.0

    def variable(self):
        rate = np.gradient(self.ctx.tau_model, axis=0) / np.gradient(self.ctx.ds.t)[:, None]
        k = int(np.argmax(np.std(rate, axis=0)))
        return f"d(model torque)/dt [{self.ctx.names[k]}] [N·m/s]", rate[:, k]
