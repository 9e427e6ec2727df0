"""One internal sub-step of :class:`~.dart_arm.DartArm`: semi-implicit Euler, Heun (RK2) or RK4.

Each stage loads the joint and external forces for its state (``arm._apply_inputs``)
and calls DART's forward dynamics. ``arm._tau_f_dart`` ends as the step's friction
torque (the stages' weighted mean for Heun and RK4). With stick-slip friction
(``arm.stick_slip``, see :mod:`.stick_slip`) the bristle state z rides along:
every stage sees the z of its own stage, advanced from the step's start with that
stage's velocity, and the step ends with z advanced by the integrator's own
velocity average (the one q is advanced with).
"""
from __future__ import annotations

import numpy as np


def euler_substep(arm, tau: np.ndarray, h: float, has_ext: bool) -> None:
    """DART's semi-implicit Euler (what World.step does without the constraint solver)."""
    skel = arm.skel
    ss = arm.stick_slip
    z0 = ss.z if ss is not None else None
    arm._apply_inputs(tau, z=z0)
    skel.computeForwardDynamics()
    skel.integrateVelocities(h)
    skel.integratePositions(h)
    if has_ext:
        skel.clearExternalForces()
    if ss is not None:          # like q: advanced with the new velocity
        ss.z = ss.advance(z0, arm._from_dart(skel.getVelocities()), h)


def heun_substep(arm, tau: np.ndarray, h: float, has_ext: bool) -> None:
    """One Heun (explicit trapezoidal, 2nd order) step: two forward-dynamics evaluations."""
    skel = arm.skel
    ss = arm.stick_slip
    q0 = skel.getPositions()
    v0 = skel.getVelocities()
    z0 = z1 = None
    if ss is not None:
        z0 = ss.z
        z1 = ss.advance(z0, arm._from_dart(v0), h)
    arm._apply_inputs(tau, q0, v0, z0)
    skel.computeForwardDynamics()
    a0 = skel.getAccelerations()
    if has_ext:
        skel.clearExternalForces()
    tf0 = arm._tau_f_dart.copy() if arm._has_friction else None
    q1 = q0 + h * v0
    v1 = v0 + h * a0
    skel.setPositions(q1)
    skel.setVelocities(v1)
    arm._apply_inputs(tau, q1, v1, z1)
    skel.computeForwardDynamics()
    a1 = skel.getAccelerations()
    if has_ext:
        skel.clearExternalForces()
    skel.setPositions(q0 + (0.5 * h) * (v0 + v1))
    skel.setVelocities(v0 + (0.5 * h) * (a0 + a1))
    if tf0 is not None:
        arm._tau_f_dart += tf0
        arm._tau_f_dart *= 0.5
    if ss is not None:
        ss.z = ss.advance(z0, arm._from_dart(0.5 * (v0 + v1)), h)


def rk4_substep(arm, tau: np.ndarray, h: float, has_ext: bool) -> None:
    """One classical RK4 step of (q, qd) using DART forward dynamics per stage."""
    skel = arm.skel
    ss = arm.stick_slip
    n = arm.n
    q0 = skel.getPositions()
    v0 = skel.getVelocities()
    z0 = ss.z if ss is not None else None
    tf_sum = np.zeros(n) if arm._has_friction else None
    dq = np.zeros(n)
    dv = np.zeros(n)
    q, v, z = q0, v0, z0
    for w, c in ((1.0, 0.5), (2.0, 0.5), (2.0, 1.0), (1.0, 0.0)):
        arm._apply_inputs(tau, q, v, z)
        skel.computeForwardDynamics()
        a = skel.getAccelerations()
        if has_ext:
            skel.clearExternalForces()
        if tf_sum is not None:
            tf_sum += w * arm._tau_f_dart
        dq += w * v
        dv += w * a
        if c:
            if ss is not None:
                z = ss.advance(z0, arm._from_dart(v), c * h)
            q = q0 + (c * h) * v
            v = v0 + (c * h) * a
            skel.setPositions(q)
            skel.setVelocities(v)
    skel.setPositions(q0 + (h / 6.0) * dq)
    skel.setVelocities(v0 + (h / 6.0) * dv)
    if tf_sum is not None:
        arm._tau_f_dart[:] = tf_sum / 6.0
    if ss is not None:
        ss.z = ss.advance(z0, arm._from_dart(dq / 6.0), h)
