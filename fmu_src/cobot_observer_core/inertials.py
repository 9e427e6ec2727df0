"""Link inertials: reading them from a URDF, checking them, and their parametrisations.

Conventions (those of the ``link_inertial`` effect):

* ``mass`` [kg]; ``com`` [m] the centre of mass in the link's own frame (the URDF child-link
  frame of its joint, which is also pinocchio's joint frame and DART's body frame);
* ``inertia`` [kg*m^2] (ixx, ixy, ixz, iyy, iyz, izz) about the centre of mass, axes parallel to
  the link frame. (URDF's ``<inertial>`` may rotate its axes by ``rpy``; :func:`urdf_link_inertial`
  rotates them into the link frame: I_link = R I_urdf R^T.)

Physical consistency (Wensing, Kim & Slotine, IEEE RA-L 2017): mass > 0 and the inertia about the
COM positive definite with the triangle inequalities (each principal moment below the sum of the
other two), i.e. the 4x4 pseudo-inertia J = [[Sigma, h], [h^T, m]] is positive definite, with
Sigma = tr(I_o)/2 * 1 - I_o the second moment about the link origin and h = m c.

The log-Cholesky parametrisation (Rucker & Wensing, IEEE RA-L 2022) writes J = U U^T with
U = e^alpha [[V, c], [0, 1]], V upper triangular with diagonal exp(d): every theta in R^10 is a
physically consistent inertial, and every consistent one has a theta, so a fit over theta stays
physical without constraints. With this U, m = e^(2 alpha), the COM is c and the COM's second moment
is m V V^T.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import ModelError

#: the six inertia numbers of a parameter file, in this order
INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


@dataclass(frozen=True)
class LinkInertia:
    link: str
    mass: float
    com: np.ndarray          # (3,) [m], link frame
    inertia: np.ndarray      # (3, 3) [kg m^2] about the COM, link-frame axes


def inertia_matrix(six) -> np.ndarray:
    ixx, ixy, ixz, iyy, iyz, izz = (float(x) for x in six)
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def inertia_six(I: np.ndarray) -> list[float]:
    return [float(I[0, 0]), float(I[0, 1]), float(I[0, 2]), float(I[1, 1]), float(I[1, 2]), float(I[2, 2])]


def _rpy(r, p, y) -> np.ndarray:
    """URDF's fixed-axis roll-pitch-yaw: R = Rz(y) Ry(p) Rx(r)."""
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def urdf_link_inertial(urdf_path: str | Path, joint: str) -> LinkInertia:
    """The URDF inertial of the child link of ``joint`` (zero if the link has no <inertial>)."""
    try:
        root = ET.parse(str(urdf_path)).getroot()
    except (ET.ParseError, OSError) as exc:
        raise ModelError(f"URDF {urdf_path}: cannot be parsed ({exc})") from None
    j = next((x for x in root.findall("joint") if x.get("name") == joint), None)
    if j is None or j.find("child") is None:
        raise ModelError(f"URDF {urdf_path}: no joint '{joint}' with a child link")
    link = j.find("child").get("link")
    el = next((x for x in root.findall("link") if x.get("name") == link), None)
    inert = None if el is None else el.find("inertial")
    if inert is None:
        return LinkInertia(link, 0.0, np.zeros(3), np.zeros((3, 3)))

    def nums(e, key, default):
        if e is None or e.get(key) is None:
            return np.array(default, dtype=float)
        return np.array([float(v) for v in e.get(key).split()], dtype=float)
    o = inert.find("origin")
    xyz, rpy = nums(o, "xyz", [0, 0, 0]), nums(o, "rpy", [0, 0, 0])
    m = inert.find("mass")
    mass = float(m.get("value", 0.0)) if m is not None else 0.0
    ie = inert.find("inertia")
    six = [float(ie.get(k, 0.0)) if ie is not None else 0.0 for k in INERTIA_KEYS]
    R = _rpy(*rpy)
    return LinkInertia(link, mass, xyz, R @ inertia_matrix(six) @ R.T)


def physical_problem(mass: float, com, I: np.ndarray) -> str | None:
    """None if (mass, com, I about the COM) is a physically consistent rigid body, else why not."""
    if not (np.isfinite(mass) and mass > 0):
        return f"mass must be > 0 kg, got {mass}"
    if not np.all(np.isfinite(com)):
        return f"com must be 3 finite numbers [m], got {list(com)}"
    if not np.all(np.isfinite(I)) or not np.allclose(I, I.T):
        return "inertia must be 6 finite numbers (ixx ixy ixz iyy iyz izz)"
    ev = np.linalg.eigvalsh(I)
    if ev[0] <= 0:
        return f"inertia about the COM must be positive definite (principal moments {ev.round(9).tolist()})"
    if ev[2] > ev[0] + ev[1] * (1 + 1e-9):
        return (f"inertia violates the triangle inequality (principal moments {ev.round(9).tolist()}: "
                f"the largest must not exceed the sum of the other two)")
    return None


def dynamic_params(mass: float, com, I_com: np.ndarray) -> np.ndarray:
    """pinocchio's 10 inertial parameters (m, m c, I_o: xx xy yy xz yz zz), I_o about the link origin."""
    c = np.asarray(com, dtype=float)
    Io = I_com + mass * (c @ c * np.eye(3) - np.outer(c, c))
    return np.array([mass, *(mass * c), Io[0, 0], Io[0, 1], Io[1, 1], Io[0, 2], Io[1, 2], Io[2, 2]])


def from_dynamic_params(pi: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, com, I about the COM) of pinocchio's 10 parameters (mass must be nonzero)."""
    m = float(pi[0])
    c = np.asarray(pi[1:4]) / m
    Io = np.array([[pi[4], pi[5], pi[7]], [pi[5], pi[6], pi[8]], [pi[7], pi[8], pi[9]]])
    return m, c, Io - m * (c @ c * np.eye(3) - np.outer(c, c))


def theta_of(mass: float, com, I_com: np.ndarray) -> np.ndarray:
    """Log-Cholesky parameters (alpha, d1, d2, d3, s12, s23, s13, c) of a consistent inertial."""
    Sc = 0.5 * np.trace(I_com) * np.eye(3) - I_com     # COM second moment = m V V^T
    ev, Q = np.linalg.eigh(Sc)                          # a degenerate (flat, point) body: nearly so
    Sc = (Q * np.maximum(ev, 1e-9 * max(ev.max(), mass * 1e-4))) @ Q.T
    # V upper triangular with V V^T = Sc / m: reverse-order Cholesky
    P = np.eye(3)[::-1]
    L = np.linalg.cholesky(P @ (Sc / mass) @ P)
    V = P @ L @ P
    return np.array([0.5 * np.log(mass), *np.log(np.diag(V)), V[0, 1], V[1, 2], V[0, 2], *np.asarray(com, float)])


def inertial_of_theta(theta: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, com, I about the COM) of log-Cholesky parameters: always physically consistent."""
    a, d1, d2, d3, s12, s23, s13 = theta[:7]
    V = np.array([[np.exp(d1), s12, s13], [0.0, np.exp(d2), s23], [0.0, 0.0, np.exp(d3)]])
    m = float(np.exp(2 * a))
    Sc = m * V @ V.T
    return m, np.asarray(theta[7:10], dtype=float).copy(), np.trace(Sc) * np.eye(3) - Sc


def _U(theta: np.ndarray) -> np.ndarray:
    a, d1, d2, d3, s12, s23, s13, c1, c2, c3 = theta
    return np.exp(a) * np.array([[np.exp(d1), s12, s13, c1], [0.0, np.exp(d2), s23, c2],
                                 [0.0, 0.0, np.exp(d3), c3], [0.0, 0.0, 0.0, 1.0]])


#: the entry of U each log-Cholesky parameter (after alpha) sits in, and whether it is exponentiated
_ENTRY = ((0, 0, True), (1, 1, True), (2, 2, True), (0, 1, False), (1, 2, False), (0, 2, False),
          (0, 3, False), (1, 3, False), (2, 3, False))


def _pi_of_J(J: np.ndarray) -> np.ndarray:
    S = J[:3, :3]                                   # second moment about the origin
    Io = np.trace(S) * np.eye(3) - S
    return np.array([J[3, 3], J[0, 3], J[1, 3], J[2, 3], Io[0, 0], Io[0, 1], Io[1, 1], Io[0, 2], Io[1, 2], Io[2, 2]])


def pi_and_jacobian(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """pinocchio's 10 parameters of log-Cholesky theta and d(pi)/d(theta) (10, 10), analytically:
    J = U U^T, dJ = dU U^T + U dU^T with dU one entry of U (all of U for alpha, times 2 in J)."""
    U = _U(np.asarray(theta, float))
    J = U @ U.T
    D = np.empty((10, 10))
    D[:, 0] = _pi_of_J(2.0 * J)
    for i, (r, c, ex) in enumerate(_ENTRY, start=1):
        dU = np.zeros((4, 4))
        dU[r, c] = U[r, c] if ex else U[3, 3]       # U[3, 3] = e^alpha
        dJ = dU @ U.T
        D[:, i] = _pi_of_J(dJ + dJ.T)
    return _pi_of_J(J), D


def _pi_of_J_batch(J: np.ndarray) -> np.ndarray:
    """:func:`_pi_of_J` of a stack of pseudo-inertias (..., 4, 4) -> (..., 10)."""
    S = J[..., :3, :3]
    tr = S[..., 0, 0] + S[..., 1, 1] + S[..., 2, 2]
    return np.stack([J[..., 3, 3], J[..., 0, 3], J[..., 1, 3], J[..., 2, 3],
                     tr - S[..., 0, 0], -S[..., 0, 1], tr - S[..., 1, 1], -S[..., 0, 2], -S[..., 1, 2],
                     tr - S[..., 2, 2]], axis=-1)


def pi_and_jacobian_batch(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`pi_and_jacobian` of L links at once: theta (L, 10) -> pi (L, 10), d(pi)/d(theta) (L, 10, 10)."""
    t = np.asarray(theta, float)
    L = len(t)
    ea = np.exp(t[:, 0])
    U = np.zeros((L, 4, 4))
    U[:, 0, 0], U[:, 1, 1], U[:, 2, 2] = np.exp(t[:, 1]), np.exp(t[:, 2]), np.exp(t[:, 3])
    U[:, 0, 1], U[:, 1, 2], U[:, 0, 2] = t[:, 4], t[:, 5], t[:, 6]
    U[:, 0, 3], U[:, 1, 3], U[:, 2, 3] = t[:, 7], t[:, 8], t[:, 9]
    U[:, 3, 3] = 1.0
    U *= ea[:, None, None]
    J = U @ np.swapaxes(U, 1, 2)
    D = np.empty((L, 10, 10))
    D[:, :, 0] = _pi_of_J_batch(2.0 * J)
    for i, (r, c, ex) in enumerate(_ENTRY, start=1):
        # dU has one entry: dJ = dU U^T + U dU^T, i.e. the outer product of that entry's value with U's row c
        v = U[:, r, c] if ex else U[:, 3, 3]
        dJ = np.zeros((L, 4, 4))
        dJ[:, r, :] = v[:, None] * U[:, :, c]
        dJ = dJ + np.swapaxes(dJ, 1, 2)
        D[:, :, i] = _pi_of_J_batch(dJ)
    return _pi_of_J_batch(J), D
