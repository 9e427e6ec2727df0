"""Candidates of the friction effects of the joint torque and of time (registry: signal_friction.py).

* :class:`LoadFriction` (``load_dependent_friction``): one linear column
  |tau_joint| sgn(qd) per joint, tau_joint the parallel-filtered measured torque
  (:meth:`.library.Context.tau_joint`); added to a nominal mu like the other linear laws.
* :class:`Drift` (``friction_drift``): (fc_start, fc_end) linear, the time constant by grid +
  refine (as Stribeck's vs); t restarts at each recording's start. It replaces a nominal entry.

A time-varying law is scored on held-out time as the law itself: the chronological split holds
out the *later* part of each recording and the fitted fc(t) is evaluated there (extrapolated),
never refitted as a constant.
"""
from __future__ import annotations

import numpy as np
from cobot_observer_core import effects as fx
from cobot_observer_core import friction as fr

from .library import Friction, LinearFriction


#: largest load-dependent friction coefficient a diagnosis accepts as physical: a gearbox
#: efficiency of at least 50 % (harmonic drives: typically 60-90 %). Why a bound at all: the
#: regressor |tau_meas| sgn(qd) contains the residual itself (tau_meas = tau_model + e), so where
#: the model torque is small mu -> 1 reproduces any residual of the sign of qd ("the joint's whole
#: torque is friction"): a Coulomb level or an offset of a joint moving one way would be taken for it.
MU_MAX = 0.5


class LoadFriction(LinearFriction):
    """load_dependent_friction: mu added to the nominal value (physical: 0 <= mu <= MU_MAX)."""

    def physical(self, p):
        return super().physical(p) and p["mu"] <= MU_MAX

    def variable(self):
        j = self.joint
        x = self.ctx.ds.columns(lambda s: np.abs(self.ctx.tau_joint(s)[:, j]) * fr.smooth_sign(s.qd[:, j],
                                                                                               self.ctx.band))
        return f"|tau[{self.joint_name}]| sgn(qd) [N·m]", x


class Drift(Friction):
    """friction_drift: fc_start, fc_end linear, time_constant on a log grid over 0.02..20 x the
    longest recording (beyond it the law is a linear trend)."""

    def nl_grid(self):
        T = max(float(s.t[-1] - s.t[0]) for s in self.ctx.ds.segments)
        lo, hi = 0.02 * T, 20.0 * T
        self.nl_bounds = [(lo, hi)]
        return [np.array([v]) for v in np.geomspace(lo, hi, 16)]

    def design(self, nl):
        cols = self.keyed(round(float(nl[0]), 12), lambda: self._one_joint(self._cols(
            {"fc_start": 0.0, "fc_end": 0.0, "time_constant": float(nl[0])})))
        base = self._cache.get("base")
        if base is None and self.existing():
            spec = fx.EFFECTS[self.effect]
            old, band, j = self.existing(), self.ctx.band, self.joint
            col = self.ctx.phys(lambda s: spec.torque(s.qd[:, j], old, t=s.t, band=band)[:, None], j)
            self._cache["base"] = base = -self._one_joint(col)[:, :, 0]
        return base, cols

    def parameters(self, lin, nl):
        return {"fc_start": float(lin[0]), "fc_end": float(lin[1]), "time_constant": float(nl[0])}

    def physical(self, p):
        return p["fc_start"] >= 0.0 and p["fc_end"] >= 0.0

    def variable(self):
        return "time since the recording's start [s]", self.ctx.ds.t
