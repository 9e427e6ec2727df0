"""Friction laws that depend on more than the joint's (q, qd): registered in :mod:`.effects`.

The observer's friction basis (effects.BASIS) is a function of (q, qd) only. Two effects of the
vocabulary need another signal of the same sample:

* ``load_dependent_friction``: tau_f = mu |tau_j| sgn(qd_j), tau_j the torque the joint
  transmits (the harmonic-drive effect: gearbox losses grow with the load). The observer uses
  the measured torque of the sample (corrected by torque_offset/torque_scale, i.e. its estimate
  of the drive torque), the plant the drive torque its controller applies over the step (which
  is what its sensor reports), diagnosis the parallel-filtered measured torque.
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
