"""Sensing errors: what the encoders and the torque signal report is not the joint's state.

Registered in :mod:`.effects` (as :mod:`.signal_friction`'s laws are):

* ``joint_offset`` {offset [rad]}: an encoder zero error, q_meas = q + offset.
* ``joint_compliance`` {stiffness [N*m/rad]}: a compliant transmission seen by a motor-side encoder,
  q_meas = q + tau_J / stiffness and qd_meas = qd + (d tau_J/dt) / stiffness (the encoder's velocity is
  the derivative of its angle). tau_J is the torque the transmission carries, the joint torque: a
  link-side torque sensor measures exactly it, so the link dynamics stay rigid in tau_J and the
  measurement model is exact, not only quasi-static.
* ``torque_lag`` {time_constant [s]}: a first-order lag of the torque signal (a drive's or sensor's
  filter), tau_meas = 1/(T s + 1) tau_J. Arm-wide in the diagnosis (one filter in the electronics of
  every joint, like ``time_delay``); a parameter file may also give it per joint.

How the tools use them (the same definitions everywhere):

* plant (:mod:`.plant`): its controller and dynamics see the true state; its outputs are what the
  sensors report (:meth:`Sensing.sensed_motion` on the drive torque, the exact lag of the held drive
  torque, :func:`lag_step`).
* observer (:mod:`.observer`, step 1): q <- q_meas - offset - tau_c / stiffness, qd <- qd_meas -
  (d tau_c/dt) / stiffness with tau_c the corrected measured torque and its backward difference
  (:meth:`Sensing.true_motion`); the lag by a lead on the measured torque inside the prefilter Q(s) =
  1/(T_f s + 1): Q (T s + 1) tau_meas = Q tau_J exactly, i.e. y + T (u - y) / T_f with y = Q u
  (:func:`lead`). (Lagging the model side instead commutes as well but lags the residual by T.)
* diagnosis (harness/diagnosis/sensing.py): the model is evaluated at the corrected states, the lag
  applied to the model torque.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .effects import Effect, ModelParts, RegressorContext
from .errors import ModelError


@dataclass
class Sensing:
    """Per joint (n,): encoder offsets [rad], compliances 1/stiffness [rad/(N*m)], torque lags [s]."""

    offset: np.ndarray
    compliance: np.ndarray
    lag: np.ndarray

    @classmethod
    def none(cls, n: int) -> "Sensing":
        return cls(np.zeros(n), np.zeros(n), np.zeros(n))

    def motion(self) -> bool:
        """Whether the measured angle/velocity differ from the true ones."""
        return bool(np.any(self.offset) or np.any(self.compliance))

    def any(self) -> bool:
        return self.motion() or bool(np.any(self.lag))

    def true_motion(self, q, qd, tau, tau_rate):
        """(q, qd) of the joints from the measured ones, given the joint torque and its rate."""
        return q - self.offset - self.compliance * tau, qd - self.compliance * tau_rate

    def sensed_motion(self, q, qd, tau, tau_rate):
        """(q, qd) as the encoders report them (the inverse of :meth:`true_motion`)."""
        return q + self.offset + self.compliance * tau, qd + self.compliance * tau_rate


def backward_rate(t, x) -> np.ndarray:
    """dx/dt by backward differences along axis 0 (0 at the first sample): the observer's torque rate."""
    x = np.asarray(x, dtype=float)
    out = np.zeros_like(x)
    if len(x) > 1:
        out[1:] = np.diff(x, axis=0) / np.diff(np.asarray(t, dtype=float))[:, None]
    return out


def lag_step(y, u, h: float, lag: np.ndarray):
    """The first-order lag's state after h seconds of the constant input u (exact): joints with lag 0 follow u."""
    T = np.asarray(lag, dtype=float)
    e = np.exp(-h / np.where(T > 0, T, 1.0))
    return np.where(T > 0, u + (y - u) * e, u)


def lead(y, u, u_prev, h: float | None, lag: np.ndarray, filter_tau: float):
    """Q (T s + 1) of a signal, from y = Q u (prefilter 1/(T_f s + 1)): y + T dy/dt, dy/dt = (u - y)/T_f.

    Exact for the prefilter's continuous-time output. Without a prefilter (T_f = 0) the derivative is
    the backward difference of u (0 at the first sample). Its high-frequency gain is T / T_f.
    """
    if filter_tau > 0:
        return y + (lag / filter_tau) * (u - y)
    if h is None or u_prev is None or not h > 0:
        return np.array(u, dtype=float, copy=True)
    return u + lag * (u - u_prev) / h


@dataclass(frozen=True)
class SensingEffect(Effect):
    """An error of the measured angle or torque signal; kept in ModelParts.sensing.``field``."""

    field: str = ""

    def apply(self, parts: ModelParts, idx, values) -> None:
        getattr(parts.sensing, self.field)[idx] = self.value(values)

    def value(self, values) -> float:
        """The entry's value as :class:`Sensing` stores it."""
        return float(values[self.params[0]])


@dataclass(frozen=True)
class JointOffset(SensingEffect):
    """Encoder zero error: q_meas = q + offset."""

    def measure(self, q, values):
        """The angle the encoder reports for the true angle q [rad]."""
        return np.asarray(q, float) + values["offset"]

    def regressor(self, ctx: RegressorContext, j: int, values):
        """d(model torque at the corrected angle)/d(offset) = -d tau/d q_j on every joint's torque (N, n)."""
        if ctx.state_jacobian is None:
            raise ModelError(f"effect '{self.name}': the regressor needs the model's state Jacobian")
        return {"offset": -ctx.state_jacobian()[0][:, :, j]}


@dataclass(frozen=True)
class JointCompliance(SensingEffect):
    """Motor-side encoder behind a compliant transmission: q_meas = q + tau_J / stiffness."""

    def value(self, values) -> float:
        return 1.0 / values["stiffness"]

    def check_values(self, values: dict, where: str) -> None:
        if not values["stiffness"] > 0:
            raise ModelError(f"{where}: effect '{self.name}' needs stiffness > 0 [N·m/rad], "
                             f"got {values['stiffness']}")
        super().check_values(values, where)

    def measure(self, q, qd, tau, tau_rate, values):
        """(angle, velocity) the motor encoder reports for the link's (q, qd) carrying tau (and its rate)."""
        c = 1.0 / values["stiffness"]
        return np.asarray(q, float) + c * np.asarray(tau, float), np.asarray(qd, float) + c * np.asarray(tau_rate)

    def regressor(self, ctx: RegressorContext, j: int, values):
        """Linear in the compliance 1/stiffness: -(d tau/d q_j tau_j + d tau/d qd_j tau_j' + d tau/d qdd_j tau_j'')
        on every joint's torque (N, n), tau_j the joint torque (``tau_meas``) and its rates."""
        if ctx.state_jacobian is None or ctx.tau_meas is None or ctx.tau_meas_rates is None:
            raise ModelError(f"effect '{self.name}': the regressor needs the state Jacobian and the joint torque "
                             "with its first two rates")
        dq, dqd, dqdd = ctx.state_jacobian()
        rate, accel = ctx.tau_meas_rates
        col = dq[:, :, j] * ctx.tau_meas[:, j:j + 1] + dqd[:, :, j] * rate[:, j:j + 1] + dqdd[:, :, j] * accel[:, j:j + 1]
        return {"compliance": -col}


@dataclass(frozen=True)
class TorqueLag(SensingEffect):
    """tau_meas = 1/(T s + 1) tau (a causal first-order filter of the torque signal)."""

    def check_values(self, values: dict, where: str) -> None:
        if not values["time_constant"] >= 0:
            raise ModelError(f"{where}: effect '{self.name}' needs time_constant >= 0 [s], "
                             f"got {values['time_constant']}")
        super().check_values(values, where)

    @staticmethod
    def measure(t, tau, time_constant: float):
        """The lagged signal of tau sampled at t (linear between samples, started at rest)."""
        from .filters import lowpass_offline
        return lowpass_offline(np.asarray(t, float), np.asarray(tau, float), float(time_constant))

    def regressor(self, ctx: RegressorContext, j: int, values):
        """First order: 1/(T s + 1) tau ~ tau - T dtau/dt."""
        return {"time_constant": -ctx.tau_model_rate[:, j]}
