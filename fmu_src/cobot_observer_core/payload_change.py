"""A payload picked up or put down during a recording: ``payload_change`` (registered in :mod:`.effects`).

Parameters (SI units):

* ``mass`` [kg]: the *signed change* of a point mass on the last link, > 0 picked up, < 0 put down
  (putting down what ``payload`` carries from the start is ``mass = -payload.mass`` at the same
  ``com``; a partial put down, -0.4 of a 1.2 kg payload, is allowed);
* ``com`` [m, 3]: where that point mass sits, in the frame ``payload`` uses (the child link of the
  last movable joint);
* ``time`` [s] >= 0: when, counted from the recording's first sample (the observer's first sample,
  the plant's simulation start, each recording's start in ``diagnose``): a sample taken at t with
  t - t_start >= time sees the changed link.

The last link's 10 inertial parameters change by those of the point mass, pi_after = pi_before +
pi_point(mass, com) (pinocchio's parameters are additive); the body after the change must be a
physical rigid body (mass > 0, inertia positive definite, triangle inequalities), which
``load_model`` checks with one error line. One change per parameter file (one entry of the arm).

Velocities are continuous across the change: the plant (DART) keeps qd when the body's mass
changes, i.e. the object arrives with the link's velocity and exerts no impulse. The model momentum
p = M(q) qd then jumps by Delta M(q) qd without any torque, so the observer keeps its momentum
signal continuous: from the change on it uses p_after - (p_after - p_before) at the last sample
before the change (:func:`momentum_shift`). The compiled kernel does not evaluate it
(``compiled=False``): a model that has it runs the observer's numpy step; the native FMU refuses it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .effects import Effect, ModelParts, RegressorContext
from .errors import ModelError


def point_mass_params(mass: float, com) -> np.ndarray:
    """pinocchio's 10 inertial parameters (m, m c, inertia about the link origin in the order
    xx, xy, yy, xz, yz, zz) of a point mass ``mass`` (any sign) at ``com``; linear in the mass."""
    c = np.asarray(com, dtype=float)
    I = float(c @ c) * np.eye(3) - np.outer(c, c)
    return float(mass) * np.array([1.0, *c, I[0, 0], I[0, 1], I[1, 1], I[0, 2], I[1, 2], I[2, 2]])


def after(t, time: float) -> np.ndarray:
    """True where a sample at t [s since the recording's start] sees the changed link."""
    return np.asarray(t, dtype=float) >= time


@dataclass(frozen=True)
class PayloadChange(Effect):
    """A point mass added to (mass > 0) or removed from (mass < 0) the last link at ``time``."""

    def apply(self, parts: ModelParts, idx, values) -> None:
        if parts.payload_change is not None:
            raise ModelError("parameter file: more than one payload_change entry (one change per file)")
        parts.payload_change = (values["mass"], list(values["com"]), values["time"])

    def validate(self, parameters, where):
        if not isinstance(parameters, Mapping):
            raise ModelError(f"{where}: 'parameters' must be an object")
        unknown = sorted(set(parameters) - {"mass", "com", "time"})
        if unknown:
            raise ModelError(f"{where}: unknown parameter(s) {unknown} for effect 'payload_change' "
                             "(expected mass, com, time)")
        missing = [k for k in ("mass", "com", "time") if k not in parameters]
        if missing:
            raise ModelError(f"{where}: effect 'payload_change' needs 'mass' [kg, signed], 'com' [m, 3] and "
                             f"'time' [s]; missing {missing}")
        com = parameters["com"]
        if not isinstance(com, (list, tuple)) or len(com) != 3:
            raise ModelError(f"{where}: payload_change 'com' must be a list of 3 numbers [m]")
        out = {"mass": self._value(parameters["mass"], "mass", where),
               "com": [self._value(c, "com", where) for c in com],
               "time": self._value(parameters["time"], "time", where)}
        if out["time"] < 0:
            raise ModelError(f"{where}: payload_change 'time' must be >= 0 s (since the recording's start), "
                             f"got {out['time']}")
        return out

    def regressor(self, ctx: RegressorContext, j: int, values):
        """Columns for (mass, m*cx, m*cy, m*cz) of every joint, (N, n) each, zero before ``time``."""
        if ctx.t is None:
            raise ModelError("effect 'payload_change': the regressor needs the time since the recording's start")
        Y = ctx.payload_regressor()                         # (N, n, 10): m, mc(3), I(6)
        h = after(ctx.t, values["time"])[:, None]
        return {"mass": h * Y[:, :, 0], "m_cx": h * Y[:, :, 1], "m_cy": h * Y[:, :, 2], "m_cz": h * Y[:, :, 3]}


def changed_dynamics(dyn, mass: float, com):
    """The rigid-body model after the change (a copy of ``dyn``); ModelError if not physical."""
    from .inertials import from_dynamic_params, physical_problem
    out = dyn.with_point_mass(mass, com)
    last = out.model.njoints - 1
    pi = out.model.inertias[last].toDynamicParameters()
    why = (f"mass must be > 0 kg, got {pi[0]:.6g}" if not pi[0] > 0
           else physical_problem(*from_dynamic_params(pi)))
    if why:
        raise ModelError(f"parameter file: payload_change of {mass:g} kg at {list(com)} leaves the last link "
                         f"'{out.model.names[last]}' not a physical rigid body ({why}); a put down (mass < 0) "
                         "can only remove what the link carries")
    return out


def momentum_shift(before, after_dyn, q, qd) -> np.ndarray:
    """p_after - p_before at (q, qd): what the observer subtracts from the momentum from the change on."""
    return after_dyn.observer_terms(q, qd)[0] - before.observer_terms(q, qd)[0]


def terms_batch(before, after_dyn, change_time: float | None, t_rel, q, qd, phi=None, phi_one: float = 1.0 - 1e-12):
    """(p, C^T qd - G) over rows (N, n) from a fresh start, with a payload_change at ``change_time``
    (None: none): the changed model from it on, the momentum kept continuous (its jump p_after - p_before
    at the last row before the change subtracted). ``phi`` (N,): the weight of the changed model (the
    observer's prefiltered step), default the step itself; a weight >= ``phi_one`` counts as 1."""
    p, b = before.observer_terms_batch(q, qd)
    t_rel = np.asarray(t_rel, dtype=float)
    if change_time is None or not np.any(t_rel >= change_time):
        return p, b
    step = t_rel >= change_time
    phi = step.astype(float) if phi is None else np.asarray(phi, dtype=float)
    k = int(np.argmax(step))                     # first row of the change
    lo = max(k - 1, 0)
    pa, ba = after_dyn.observer_terms_batch(q[lo:], qd[lo:])
    shift = pa[0] - p[k - 1] if k > 0 else np.zeros(p.shape[1])
    pa, ba, ph = pa[k - lo:], ba[k - lo:], phi[k:, None]
    full = ph >= phi_one
    p[k:] = np.where(full, pa - shift, p[k:] + ph * (pa - p[k:] - shift))
    b[k:] = np.where(full, ba, b[k:] + ph * (ba - b[k:]))
    return p, b
