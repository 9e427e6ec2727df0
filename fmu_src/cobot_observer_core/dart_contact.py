"""External forces on :class:`~.dart_arm.DartArm`: a set point force and a compliant obstacle.

A mixin: it uses the arm's skeleton, bodies and joint ordering (``skel``,
``_body``, ``_perm``, ``_from_dart``, ``_world_frame``) and the state set up in
``DartArm.__init__`` (``_contact_*``, ``_obs_*``).
"""
from __future__ import annotations

import math

import dartpy as dart
import numpy as np

from .dart_urdf import vec3 as _vec3


class ContactMixin:
    """Point force, obstacle contact, link-point kinematics and J^T F."""

    # ---------------------------------------------------------------- inputs
    def set_contact_force(self, link: str | None, point: np.ndarray, force_world: np.ndarray) -> None:
        """Apply ``force_world`` [N, world] at ``point`` [m, link frame]; link None removes it."""
        if link is None:
            self._contact_body = None
            self._contact_force = np.zeros(3)
            return
        body = self._body(link)
        self._contact_point = _vec3(point, "point")
        self._contact_force = _vec3(force_world, "force_world")
        self._contact_body = body

    def set_obstacle(
        self,
        link: str | None,
        point: np.ndarray | None = None,
        plane_point_world: np.ndarray | None = None,
        plane_normal_world: np.ndarray | None = None,
        stiffness: float = 0.0,
        damping: float = 0.0,
    ) -> None:
        """Compliant half-space contact of a link point with the plane (point, normal).

        The normal points out of the obstacle.  With penetration depth
        ``d = (p0 - p)·n`` the force is ``F = max(0, k d - c v·n) n`` while
        ``d > 0``, zero otherwise.  ``link=None`` disables the obstacle.
        """
        if link is None:
            self._obs_body = None
            return
        body = self._body(link)
        pt = _vec3(point, "point")
        p0 = _vec3(plane_point_world, "plane_point_world")
        nrm = _vec3(plane_normal_world, "plane_normal_world")
        norm = float(np.linalg.norm(nrm))
        if norm < 1e-12:
            raise ValueError("plane_normal_world must be non-zero")
        k, c = float(stiffness), float(damping)
        if not (k >= 0 and c >= 0 and math.isfinite(k) and math.isfinite(c)):
            raise ValueError(f"stiffness and damping must be finite and >= 0, got {stiffness}, {damping}")
        self._obs_point, self._obs_plane_point, self._obs_normal = pt, p0, nrm / norm
        self._obs_k, self._obs_c = k, c
        self._obs_body = body
        self._obs_s = self._obs_sd = 0.0

    def set_obstacle_offset(self, s: float, sd: float) -> None:
        """Move the obstacle surface by ``s`` [m] into the obstacle (along -normal), at rate ``sd``.

        Lets a caller give the obstacle its own dynamics (e.g. an ISO/TS 15066
        body region: effective mass on a holding spring).
        """
        self._obs_s, self._obs_sd = float(s), float(sd)

    def obstacle_depth(self) -> tuple[float, float]:
        """(penetration [m], penetration rate [m/s]) of the obstacle contact point now."""
        body = self._obs_body
        if body is None:
            return 0.0, 0.0
        p = body.getTransform().multiply(self._obs_point)
        v = body.getLinearVelocity(self._obs_point, self._world_frame, self._world_frame)
        nrm = self._obs_normal
        return (float(np.dot(self._obs_plane_point - p, nrm)) - self._obs_s,
                -float(np.dot(v, nrm)) - self._obs_sd)

    # ------------------------------------------------------------ kinematics
    def link_point_world(self, link: str, point: np.ndarray) -> np.ndarray:
        """World position [m] of ``point`` given in the link frame."""
        return self._body(link).getTransform().multiply(_vec3(point, "point"))

    def link_point_velocity(self, link: str, point: np.ndarray) -> np.ndarray:
        """World linear velocity [m/s] of ``point`` given in the link frame."""
        return self._body(link).getLinearVelocity(_vec3(point, "point"), self._world_frame, self._world_frame)

    def point_jacobian(self, link: str, point: np.ndarray) -> np.ndarray:
        """3 x n world-frame linear Jacobian of a link point (joint order)."""
        return self._point_jacobian_dart(self._body(link), _vec3(point, "point"))[:, self._perm_cols()]

    def _perm_cols(self) -> slice | np.ndarray:
        return slice(None) if self._perm is None else self._perm

    def _point_jacobian_dart(self, body: dart.dynamics.BodyNode, point: np.ndarray) -> np.ndarray:
        return self.skel.getLinearJacobian(body, point, self._world_frame)

    # -------------------------------------------------------- contact forces
    def _obstacle_force_now(self) -> np.ndarray | None:
        """Obstacle force (world) at the current state, None if inactive/not touching."""
        body = self._obs_body
        if body is None:
            return None
        p = body.getTransform().multiply(self._obs_point)  # getTransform(): w.r.t. world
        nrm = self._obs_normal
        depth = float(np.dot(self._obs_plane_point - p, nrm)) - self._obs_s
        if depth <= 0.0:
            return None
        v = body.getLinearVelocity(self._obs_point, self._world_frame, self._world_frame)
        fn = self._obs_k * depth - self._obs_c * (float(np.dot(v, nrm)) + self._obs_sd)
        if fn <= 0.0:
            return None
        return fn * nrm

    @property
    def obstacle_force(self) -> np.ndarray:
        """World-frame obstacle force at the current state (3,)."""
        f = self._obstacle_force_now()
        return np.zeros(3) if f is None else f

    @property
    def contact_force(self) -> np.ndarray:
        """Total world-frame external force currently applied (set force + obstacle) (3,)."""
        f = self._contact_force.copy() if self._contact_body is not None else np.zeros(3)
        fo = self._obstacle_force_now()
        if fo is not None:
            f += fo
        return f

    @property
    def tau_ext(self) -> np.ndarray:
        """Joint torque J^T F exerted by the external force(s) at the current state."""
        tau = np.zeros(self.n)
        if self._contact_body is not None:
            tau += self._point_jacobian_dart(self._contact_body, self._contact_point).T @ self._contact_force
        fo = self._obstacle_force_now()
        if fo is not None:
            tau += self._point_jacobian_dart(self._obs_body, self._obs_point).T @ fo
        return self._from_dart(tau)
