"""Contact isolation and contact-force estimation from the residual.

Isolation: tau_ext = J_c(q)^T F only loads the joints between the base and the
contact link, so the most distal joint whose residual crosses its contact
threshold names the link in contact (its child link, or one further out when
the force happens to pass through that joint's axis: "most likely").

Force: the residual estimates tau_ext = r / K (eq. 13: r -> K tau_ext), and a pure
force F at a point p of the contact link gives tau_ext = J_v(p)^T F (eq. 2). The link is
the isolated one (above); p is its distal end (the next joint's origin; the TCP frame on
the last link), the one point of the link known without geometry. So
F_hat = (J_v J_v^T + lambda^2 I)^-1 J_v tau_ext, a damped pseudo-inverse whose damping
grows only near singularities (Nakamura; Chiaverini):
lambda^2 = lambda_max^2 (1 - (sigma_min/eps)^2) when sigma_min < eps, else 0.
F_hat is NaN where it is not defined: a contact link with fewer than three joints
before it, or a Jacobian without rank 3 there (then no force explains the torques
uniquely). A force elsewhere on the link comes out with an error that grows with its
distance from p.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

from .errors import ModelError


def contact_link_index(flags: np.ndarray) -> np.ndarray | int:
    """1-based index of the most distal flagged joint (0 = no contact); works on (n,) or (N, n)."""
    flags = np.asarray(flags, bool)
    if flags.ndim == 1:          # the per-step case: the last True byte, without a reduction
        return flags.tobytes().rfind(b"\x01") + 1
    n = flags.shape[-1]
    idx = np.where(flags, np.arange(1, n + 1), 0)
    out = idx.max(axis=-1)
    return int(out) if np.ndim(out) == 0 else out


class ForceEstimator:
    """F_hat on the contact link from the external-torque estimate (own pinocchio data)."""

    def __init__(self, dynamics, frame: str | None = None, eps: float = 0.04, lambda_max: float = 0.05):
        self.dyn = dynamics
        model = dynamics.model
        if frame is None:
            frame = model.frames[len(model.frames) - 1].name
        if not model.existFrame(frame):
            raise ModelError(f"observer tcp_frame '{frame}' is not a link or frame of the URDF")
        self.frame = frame
        self.fid = model.getFrameId(frame)
        self.data = model.createData()      # own data: no interference with the observer's
        self.eps, self.lambda_max = eps, lambda_max

    def point_jacobian(self, q: np.ndarray, link: int) -> np.ndarray:
        """3 x n linear Jacobian (world axes) of the distal end of the child link of joint ``link``
        (1-based): the origin of joint link + 1, or the TCP frame for the last joint."""
        m, d, n = self.dyn.model, self.data, self.dyn.n
        if link >= n:
            J = pin.computeFrameJacobian(m, d, q, self.fid, pin.LOCAL_WORLD_ALIGNED)
            return np.asarray(J).reshape(6, n)[:3]
        pin.computeJointJacobians(m, d, q)
        J = pin.getJointJacobian(m, d, link, pin.LOCAL_WORLD_ALIGNED)   # at joint `link`'s origin
        rel = d.oMi[link + 1].translation - d.oMi[link].translation
        Jv = np.array(J[:3])
        Jv -= _skew(rel) @ J[3:]                                         # v_p = v_o + w x (p - o)
        return Jv

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """3 x n linear Jacobian of the TCP frame."""
        return self.point_jacobian(q, self.dyn.n)

    def estimate(self, q: np.ndarray, tau_ext: np.ndarray, link: int | None = None) -> np.ndarray:
        """F_hat [N] (world axes) on the child link of joint ``link`` (1-based; None: the TCP)."""
        link = self.dyn.n if link is None else int(link)
        if link < 3:
            return np.full(3, np.nan)
        Jv = self.point_jacobian(q, link)
        A = Jv @ Jv.T
        ev = np.linalg.eigvalsh(A)
        if ev[0] <= 1e-12 * max(ev[-1], 1e-300):
            return np.full(3, np.nan)
        s_min = float(np.sqrt(max(ev[0], 0.0)))
        lam2 = 0.0 if s_min >= self.eps else self.lambda_max ** 2 * (1.0 - (s_min / self.eps) ** 2)
        return np.linalg.solve(A + lam2 * np.eye(3), Jv @ tau_ext)


def _skew(v) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
