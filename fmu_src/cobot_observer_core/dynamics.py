"""Rigid-body dynamics from a URDF via pinocchio: M(q), C(q,qd)^T qd, G(q).

Explicit model/data objects, as in pinocchio's examples. Rotor (reflected)
inertia is added to M's diagonal; because it is constant it adds nothing to
C^T qd (the paper's inertia compensation, eq. 21 gives one way to compute it).
"""
from __future__ import annotations

import copy
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from itertools import repeat
from pathlib import Path

import numpy as np
import pinocchio as pin

from .errors import ModelError

_REVOLUTE = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")


def reflected_inertia(I_reducer: float, I_motor: float, I_belt1: float, i_m: float,
                      I_belt2: float = 0.0, i_b: float = 0.0) -> float:
    """Eq. 21: Iz = I_reducer + (I_motor + I_belt1) i_m^2 + I_belt2 i_b^2 [kg*m^2]."""
    return I_reducer + (I_motor + I_belt1) * i_m ** 2 + I_belt2 * i_b ** 2


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    type: str
    lower: float
    upper: float
    velocity: float
    effort: float
    friction: float
    damping: float


def read_urdf_joints(urdf_path: str | Path) -> dict[str, UrdfJoint]:
    """Joint limits and <dynamics friction damping> from the URDF text."""
    try:
        root = ET.parse(str(urdf_path)).getroot()
    except (ET.ParseError, OSError) as exc:
        raise ModelError(f"URDF {urdf_path}: cannot be parsed ({exc})") from None
    if root.tag != "robot":
        raise ModelError(f"URDF {urdf_path}: root element is <{root.tag}>, expected <robot>")
    out = {}
    for j in root.findall("joint"):
        lim = j.find("limit")
        dyn = j.find("dynamics")

        def num(el, key, default):
            if el is None or el.get(key) is None:
                return default
            try:
                return float(el.get(key))
            except ValueError:
                raise ModelError(f"URDF {urdf_path}: joint '{j.get('name')}' has a "
                                 f"non-numeric {key}={el.get(key)!r}") from None
        out[j.get("name")] = UrdfJoint(
            j.get("name"), j.get("type", ""), num(lim, "lower", -np.inf),
            num(lim, "upper", np.inf), num(lim, "velocity", np.inf), num(lim, "effort", np.inf),
            num(dyn, "friction", 0.0), num(dyn, "damping", 0.0))
    return out


def build_pinocchio_model(urdf_path: str | Path) -> pin.Model:
    """Fixed-base pinocchio model; every movable joint must be revolute."""
    path = Path(urdf_path)
    if not path.is_file():
        raise ModelError(f"URDF {path}: file not found")
    urdf_joints = read_urdf_joints(path)  # clear XML errors before pinocchio's
    try:
        model = pin.buildModelFromUrdf(str(path))
    except Exception as exc:  # pinocchio raises ValueError/RuntimeError with long text
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelError(f"URDF {path}: pinocchio cannot load it ({first})") from None
    for jid in range(1, model.njoints):
        jm = model.joints[jid]
        if jm.shortname() not in _REVOLUTE:
            name = model.names[jid]
            # the URDF's word for it ("prismatic"), not pinocchio's class name ("JointModelPY")
            kind = urdf_joints[name].type if name in urdf_joints else jm.shortname()
            raise ModelError(f"URDF {path}: joint '{name}' is a {kind} joint; "
                             "only revolute joints (with limits) are supported")
    if model.nv == 0:
        raise ModelError(f"URDF {path}: no movable joints")
    problem = serial_chain_problem(model)
    if problem:
        raise ModelError(f"URDF {path}: {problem}")
    return model


def serial_chain_problem(model: pin.Model) -> str | None:
    """Why the moving joints are not one serial chain from the base (None: they are).

    The observer's model assumes a chain: the payload sits on the last link, contact isolation
    takes the most distal joint in contact, and the force estimate's point is the next joint's
    origin. On a tree (a side branch such as revolute gripper fingers) each of these would pick
    a link of another branch, so such a URDF is refused rather than silently misread.
    """
    children: dict[int, list[int]] = {}
    for j in range(1, model.njoints):
        children.setdefault(int(model.parents[j]), []).append(j)
    for parent, kids in sorted(children.items()):
        if len(kids) > 1:
            where = "the base" if parent == 0 else f"the link of joint '{model.names[parent]}'"
            names = " and ".join(f"'{model.names[k]}'" for k in kids)
            return (f"not a serial chain: {where} carries the moving joints {names} (a side branch, e.g. "
                    "gripper fingers); the observer needs one chain of revolute joints from the base to "
                    "the tool: make the side branch's joints fixed")
    return None


class RigidBodyModel:
    """M(q), C(q,qd)^T qd and G(q) for a fixed-base revolute arm.

    ``rotor_inertia`` (n,) is added to M's diagonal. ``payload`` is an optional
    (mass, com) point mass on the last moving link (com in that link's frame).
    ``link_inertials``: {joint index: (mass, com, inertia six or None)}, the corrected inertial
    of that joint's child link (effect ``link_inertial``, conventions in :mod:`.inertials`).
    """

    def __init__(self, urdf_path: str | Path, rotor_inertia=None, payload=None, link_inertials=None):
        self.urdf_path = str(urdf_path)
        self.model = build_pinocchio_model(urdf_path)
        for j, value in sorted((link_inertials or {}).items()):
            self._replace_link_inertial(j, *value)
        if payload is not None and payload[0] > 0:
            mass, com = payload
            last = self.model.njoints - 1
            self.model.inertias[last] = self.model.inertias[last] + pin.Inertia(
                float(mass), np.asarray(com, dtype=float), np.zeros((3, 3)))
        self.data = self.model.createData()
        self.n = self.model.nv
        self.joint_names = [self.model.names[j] for j in range(1, self.model.njoints)]
        self.rotor_inertia = (np.zeros(self.n) if rotor_inertia is None
                              else np.asarray(rotor_inertia, dtype=float).reshape(self.n))
        self._diag = np.diag_indices(self.n)
        M = pin.crba(self.model, self.data, np.linspace(0.3, 1.1, self.n))
        self.crba_symmetric = bool(self.n == 1 or np.any(np.tril(M, -1)))
        self.gravity_vector = np.array(self.model.gravity.linear)

    def _replace_link_inertial(self, j: int, mass: float, com, inertia) -> None:
        """Replace the URDF inertial of joint j's child link in pinocchio's body of joint j + 1.

        pinocchio merges the links hanging on fixed joints into the body of their moving joint
        (expressed in the joint frame, which is the child link's frame): only this link's share is
        swapped, pi_body <- pi_body - pi_urdf + pi_new (pinocchio's 10 parameters are additive).
        """
        from .inertials import dynamic_params, inertia_matrix, urdf_link_inertial
        jid = j + 1
        old = urdf_link_inertial(self.urdf_path, self.model.names[jid])
        I_new = old.inertia if inertia is None else inertia_matrix(inertia)
        pi = (self.model.inertias[jid].toDynamicParameters() - dynamic_params(old.mass, old.com, old.inertia)
              + dynamic_params(float(mass), np.asarray(com, dtype=float), I_new))
        self.model.inertias[jid] = pin.Inertia.FromDynamicParameters(pi)

    def with_point_mass(self, mass: float, com) -> "RigidBodyModel":
        """A copy whose last moving link carries an extra point mass ``mass`` (any sign: a negative one
        removes mass) at ``com`` (that link's frame): pi_last + pi_point (effect ``payload_change``)."""
        from .payload_change import point_mass_params
        c = copy.copy(self)
        c.model = self.model.copy()
        last = c.model.njoints - 1
        c.model.inertias[last] = pin.Inertia.FromDynamicParameters(
            c.model.inertias[last].toDynamicParameters() + point_mass_params(mass, com))
        c.data = c.model.createData()
        return c

    def body_regressor(self, q, qd, qdd) -> np.ndarray:
        """d(tau)/d(pi) of every body's 10 inertial parameters (pinocchio's joint-torque regressor),
        (n, n, 10): [joint torque, body, parameter]."""
        Y = pin.computeJointTorqueRegressor(self.model, self.data, q, qd, qdd)
        return Y.reshape(self.n, self.n, 10).copy()

    def instance(self) -> "RigidBodyModel":
        """The same model with its own pinocchio ``data``: one per observer, so that two
        observers of one arm can step in two threads (pinocchio writes its results into data)."""
        c = copy.copy(self)
        c.data = self.model.createData()
        return c

    # -- single sample ---------------------------------------------------------
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) + diag(rotor_inertia), symmetric (n, n)."""
        M = self._crba(q)
        M[self._diag] += self.rotor_inertia
        return M

    def _crba(self, q: np.ndarray) -> np.ndarray:
        """pinocchio's M(q), made symmetric if this pinocchio fills only the upper triangle."""
        M = pin.crba(self.model, self.data, q)
        return M if self.crba_symmetric else np.triu(M) + np.triu(M, 1).T

    def coriolis_transpose(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """C(q, qd)^T qd (pinocchio's C satisfies M_dot = C + C^T, eq. 6)."""
        C = pin.computeCoriolisMatrix(self.model, self.data, q, qd)
        return C.T @ qd

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def observer_terms(self, q: np.ndarray, qd: np.ndarray):
        """(p, C^T qd - G): the two model quantities of the momentum observer (eq. 10).

        p = (M + diag(I_rotor)) qd. The same three pinocchio calls (gravity, CRBA,
        Coriolis matrix) as the compiled kernel (observer_kernel.c) and the batch form.
        """
        m, d = self.model, self.data
        g = pin.computeGeneralizedGravity(m, d, q)
        p = self._crba(q) @ qd
        p += self.rotor_inertia * qd
        C = pin.computeCoriolisMatrix(m, d, q, qd)
        b = C.T @ qd
        b -= g
        return p, b

    def observer_terms_batch(self, q: np.ndarray, qd: np.ndarray, chunk: int = 4096):
        """observer_terms over (N, n) arrays: pinocchio per sample, the rest vectorised per chunk.

        ``map`` over the rows instead of an indexed loop: pinocchio returns fresh arrays, which
        are stacked once per chunk (bounded memory for any N).
        """
        N, n = q.shape
        m, d = self.model, self.data
        gravity, crba, coriolis = pin.computeGeneralizedGravity, pin.crba, pin.computeCoriolisMatrix
        p = np.empty((N, n))
        b = np.empty((N, n))
        for s in range(0, N, chunk):
            qs, qds = q[s:s + chunk], qd[s:s + chunk]
            G = np.array(list(map(gravity, repeat(m), repeat(d), qs)))
            M = np.array(list(map(crba, repeat(m), repeat(d), qs)))
            C = np.array(list(map(coriolis, repeat(m), repeat(d), qs, qds)))
            if not self.crba_symmetric:
                M = np.triu(M) + np.swapaxes(np.triu(M, 1), 1, 2)
            p[s:s + chunk] = np.einsum("kij,kj->ki", M, qds) + self.rotor_inertia * qds
            b[s:s + chunk] = np.einsum("kij,ki->kj", C, qds) - G
        return p, b

    def inverse_dynamics(self, q, qd, qdd) -> np.ndarray:
        """M qdd + C qd + G with rotor inertia (the rigid-body part of eq. 1)."""
        return pin.rnea(self.model, self.data, q, qd, qdd) + self.rotor_inertia * qdd

    def state_jacobian(self, q, qd, qdd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(d tau/d q, d tau/d qd, d tau/d qdd) of :meth:`inverse_dynamics`, each (n, n) [torque, state]
        (pinocchio's analytical RNEA derivatives; Carpentier & Mansard 2018)."""
        m, d = self.model, self.data
        pin.computeRNEADerivatives(m, d, q, qd, qdd)
        M = np.triu(d.M) + np.triu(d.M, 1).T
        M[self._diag] += self.rotor_inertia
        return d.dtau_dq.copy(), d.dtau_dv.copy(), M

    def frame_jacobian(self, q: np.ndarray, frame: str, point=None) -> np.ndarray:
        """6 x n world-aligned Jacobian of a point fixed in ``frame`` (default its origin)."""
        if not self.model.existFrame(frame):
            raise ModelError(f"URDF {self.urdf_path}: no link or frame named '{frame}'")
        fid = self.model.getFrameId(frame)
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        J = pin.computeFrameJacobian(self.model, self.data, q, fid, pin.LOCAL_WORLD_ALIGNED)
        if point is not None:
            R = self.data.oMf[fid].rotation
            r = R @ np.asarray(point, dtype=float)
            J = J.copy()
            J[:3] += -_skew(r) @ J[3:]   # v_p = v_o + w x r
        return J

    def frame_position(self, q, frame: str, point=None) -> np.ndarray:
        fid = self.model.getFrameId(frame)
        pin.forwardKinematics(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        M = self.data.oMf[fid]
        p = np.zeros(3) if point is None else np.asarray(point, dtype=float)
        return M.rotation @ p + M.translation

    def last_link_regressor(self, q, qd, qdd) -> np.ndarray:
        """d(tau)/d(pi) for the 10 inertial parameters of the last moving link, (n, 10)."""
        Y = pin.computeJointTorqueRegressor(self.model, self.data, q, qd, qdd)
        return Y[:, -10:].copy()


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
