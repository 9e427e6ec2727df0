"""Friction laws that depend on more than the joint's (q, qd): registered in :mod:`.effects`.

The observer's friction basis (effects.BASIS) is a function of (q, qd) only. Two effects of the
vocabulary need another signal of the same sample:

* ``load_dependent_friction``: tau_f = mu |tau_j| sgn(qd_j), tau_j the torque the joint
  transmits (the harmonic-drive effect: gearbox losses grow with the load). The observer uses
  the measured torque of the sample (corrected by torque_offset/torque_scale, i.e. its estimate
  of the drive torque; it has no acceleration to model it from), the plant the drive torque its
  controller applies over the step (which is what its sensor reports). Diagnosis regresses on the
  *modelled* torque (:func:`modelled_signal_friction`): a regressor made of the measured torque of
  the same sample holds that sample's noise, which then "explains" the noise. The law is the same
  one solved for the modelled torque: tau_j = tau_rest + mu |tau_j| s (s = sgn(qd), tau_rest the
  model's torque without this friction) gives tau_j = tau_rest / (1 - mu sgn(tau_rest) s), so the
  friction is mu |tau_rest| s / (1 - mu sgn(tau_rest) s); where the model is right and the sensor
  noiseless, that is exactly mu |tau_meas| s.
* ``friction_drift``: a Coulomb level relaxing with time (joints warming up),
  fc(t) = fc_end + (fc_start - fc_end) exp(-t / time_constant), t [s] since the recording's
  start: the observer's first sample (the FMU's or the offline run's start), the plant's
  simulation time, diagnosis each recording's own start (t restarts at every recording).

Both are faded toward qd = 0 like every friction law (friction.smooth_sign, i.e. w_pos - w_neg
of friction.branch_weights). The compiled observer kernel does not evaluate them
(``compiled=False``): a model that has them runs the numpy step.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import friction as fr
from .effects import Effect, ModelParts, RegressorContext
from .errors import ModelError


@dataclass(frozen=True)
class SignalFriction(Effect):
    """A friction law of (qd, tau, t) of one joint; kept in ModelParts.signal_friction."""

    def apply(self, parts: ModelParts, idx, values) -> None:
        parts.signal_friction[idx[0]].append((self, values))

    def torque(self, qd, values, *, tau=None, t=None, band: float = fr.DEFAULT_ZERO_VELOCITY_BAND):
        """Friction torque [N*m] of this effect (continuous across qd = 0, zero at rest)."""
        raise NotImplementedError

    def regressor(self, ctx: RegressorContext, j: int, values):
        raise NotImplementedError


@dataclass(frozen=True)
class LoadDependentFriction(SignalFriction):
    """tau_f = mu |tau| sgn(qd), 0 <= mu < 1 dimensionless.

    mu < 1: the friction stays below the torque the joint transmits (mu >= 1 would mean a drive
    that cannot move its joint; a gearbox of efficiency eta has mu of about 1 - eta).
    """

    def check_values(self, values: dict, where: str) -> None:
        if not 0.0 <= values["mu"] < 1.0:
            raise ModelError(f"{where}: effect '{self.name}' needs 0 <= mu < 1 (friction growing with the "
                             f"transmitted torque, below it), got mu = {values['mu']}")
        super().check_values(values, where)

    def torque(self, qd, values, *, tau=None, t=None, band=fr.DEFAULT_ZERO_VELOCITY_BAND):
        if tau is None:
            raise ModelError(f"effect '{self.name}' needs the joint torque")
        return values["mu"] * np.abs(np.asarray(tau, float)) * fr.smooth_sign(qd, band)

    def regressor(self, ctx, j, values):
        if ctx.tau_meas is None:
            raise ModelError(f"effect '{self.name}': the regressor needs the measured joint torque")
        return {"mu": np.abs(ctx.tau_meas[:, j]) * fr.smooth_sign(ctx.qd[:, j], ctx.band)}

    def torque_of_rest(self, qd, values, tau_rest, band=fr.DEFAULT_ZERO_VELOCITY_BAND):
        """The friction when the transmitted torque is tau_rest + this friction (the law solved for a
        modelled torque, see the module doc): mu |tau_rest| s / (1 - mu sgn(tau_rest) s)."""
        s = fr.smooth_sign(qd, band)
        tau_rest = np.asarray(tau_rest, float)
        mu = float(values["mu"])
        return mu * np.abs(tau_rest) * s / (1.0 - mu * np.sign(tau_rest) * s)


@dataclass(frozen=True)
class FrictionDrift(SignalFriction):
    """Coulomb level fc(t) = fc_end + (fc_start - fc_end) exp(-t/time_constant), times sgn(qd)."""

    def check_values(self, values: dict, where: str) -> None:
        if not values["time_constant"] > 0:
            raise ModelError(f"{where}: effect '{self.name}' needs time_constant > 0 [s], "
                             f"got {values['time_constant']}")
        super().check_values(values, where)

    @staticmethod
    def decay(t, time_constant: float):
        """exp(-t/time_constant), t [s] since the recording's start (clipped at 0: no level before it)."""
        return np.exp(-np.maximum(np.asarray(t, float), 0.0) / time_constant)

    def level(self, t, values):
        """fc(t) [N*m]."""
        e = self.decay(t, values["time_constant"])
        return values["fc_end"] + (values["fc_start"] - values["fc_end"]) * e

    def torque(self, qd, values, *, tau=None, t=None, band=fr.DEFAULT_ZERO_VELOCITY_BAND):
        if t is None:
            raise ModelError(f"effect '{self.name}' needs the time since the recording's start")
        return self.level(t, values) * fr.smooth_sign(qd, band)

    def regressor(self, ctx, j, values):
        if ctx.t is None:
            raise ModelError(f"effect '{self.name}': the regressor needs the time since the recording's start")
        e = self.decay(ctx.t, values["time_constant"])
        s = fr.smooth_sign(ctx.qd[:, j], ctx.band)
        return {"fc_start": e * s, "fc_end": (1.0 - e) * s}


def modelled_signal_friction(terms: list, t, qd, tau_rest, band: float = fr.DEFAULT_ZERO_VELOCITY_BAND):
    """(N, n) a model's signal friction when the transmitted torque is the modelled one.

    ``terms``: per joint [(SignalFriction, values)] (ArmModel.signal_friction); ``tau_rest`` (N, n):
    the model's torque without them. Time-dependent terms add; the load-dependent ones see the
    modelled torque with those included and are solved for it (their mu summed:
    :meth:`LoadDependentFriction.torque_of_rest`).
    """
    qd = np.asarray(qd, float)
    out = np.zeros(qd.shape)
    for j, jt in enumerate(terms):
        mu = 0.0
        for spec, values in jt:
            if isinstance(spec, LoadDependentFriction):
                mu += float(values["mu"])
            else:
                out[:, j] += spec.torque(qd[:, j], values, t=t, band=band)
        if mu:
            load = next(spec for spec, _ in jt if isinstance(spec, LoadDependentFriction))
            out[:, j] += load.torque_of_rest(qd[:, j], {"mu": mu}, tau_rest[:, j] + out[:, j], band)
    return out
