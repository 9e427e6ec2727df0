"""The plant's stick-slip friction: every joint's ``lugre_friction`` evaluated at once.

The law and its parameters are the registry's (``effects.StickSlipFriction``);
this is the plant's vectorised form with the bristle state z [rad] per joint
(joints without the effect have no state and no torque from it).
:class:`~.dart_arm.DartArm` carries z next to (q, qd) in its integrator: every
stage evaluates the torque at that stage's (qd, z), and z is advanced from the
step's start with the stage's velocity held, solved exactly,

    z(h) = z0 exp(-a h) + qd (1 - exp(-a h)) / a,   a = sigma0 |qd| / g(qd) >= 0,

so the bristle relaxation (rate a, up to ~1e5 1/s when sliding) never limits
the step size; only the stuck joint's bristle spring sigma0 on the joint
inertia does (explicit stages: keep internal_dt * sqrt(sigma0 / I) well below 1).
"""
from __future__ import annotations

import numpy as np

from .effects import Effect, StickSlipFriction


class StickSlip:
    """LuGre friction of an arm: arrays over joints (user order)."""

    def __init__(self, terms: list[list[tuple[Effect, dict]]]):
        n = len(terms)
        self.n = n
        cols = {k: np.zeros(n) for k in ("fc", "fs", "vs", "sigma0", "sigma1", "fv")}
        cols["vs"][:] = 1.0
        cols["fs"][:] = 1.0
        mask = np.zeros(n, dtype=bool)
        for j, ts in enumerate(terms):
            for spec, values in ts:
                if not isinstance(spec, StickSlipFriction):
                    raise ValueError(f"plant-only effect '{spec.name}' has no plant implementation")
                if mask[j]:
                    raise ValueError(f"joint {j}: more than one stick-slip law")
                mask[j] = True
                for k in cols:
                    cols[k][j] = values[k]
        self.mask = mask
        self.any = bool(mask.any())
        # joints without the effect: sigma0 = sigma1 = fv = 0, so their z (which then just integrates
        # qd) never produces a torque; ``bristle`` and ``reset`` report / set zero there
        self.fc, self.fs, self.vs = cols["fc"], cols["fs"], cols["vs"]
        self.sigma0, self.sigma1, self.fv = cols["sigma0"], cols["sigma1"], cols["fv"]
        self.z = np.zeros(n)

    def reset(self, z=None) -> None:
        self.z = np.zeros(self.n) if z is None else np.where(self.mask, np.asarray(z, float), 0.0)

    @property
    def bristle(self) -> np.ndarray:
        return np.where(self.mask, self.z, 0.0)

    def stribeck(self, qd: np.ndarray) -> np.ndarray:
        """g(qd) = fc + (fs - fc) exp(-(qd/vs)^2) [N*m]."""
        x = qd / self.vs
        return self.fc + (self.fs - self.fc) * np.exp(-x * x)

    def _rate_coefficient(self, qd: np.ndarray) -> np.ndarray:
        """a = sigma0 |qd| / g(qd) [1/s], dz/dt = qd - a z."""
        return self.sigma0 * np.abs(qd) / self.stribeck(qd)

    def torque(self, qd: np.ndarray, z: np.ndarray) -> np.ndarray:
        """tau_f = sigma0 z + sigma1 dz/dt + fv qd (zero on joints without the effect)."""
        zdot = qd - self._rate_coefficient(qd) * z
        return self.sigma0 * z + self.sigma1 * zdot + self.fv * qd

    def advance(self, z0: np.ndarray, qd: np.ndarray, h: float) -> np.ndarray:
        """z after h with qd held: exact solution z0 e^(-ah) + qd h (1 - e^(-ah))/(ah) of dz/dt = qd - a z."""
        ah = np.maximum(self._rate_coefficient(qd) * h, 1e-300)
        em = np.expm1(-ah)                      # e^(-ah) - 1, accurate for small ah
        return z0 * (1.0 + em) - (qd * h) * (em / ah)
