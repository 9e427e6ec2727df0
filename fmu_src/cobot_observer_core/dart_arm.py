"""DART (dartpy) physics model of a fixed-base serial arm with revolute joints.

This is the plant side of the co-simulation (later wrapped as the ``ArmPlant``
FMU).  Equation of motion simulated::

    (M(q) + diag(I_r)) qdd + C(q, qd) qd + G(q) + tau_f = tau_drive + tau_ext

with ``tau_ext = J(q)^T F`` for a point force ``F`` (world frame) acting on a
point of a link, and ``tau_f = friction(q, qd) + stick_slip(qd, z)``: a
stateless callable plus, optionally, LuGre stick-slip friction whose bristle
state z the integrator carries next to (q, qd) (:mod:`.stick_slip`).

Modules: URDF loading in :mod:`.dart_urdf`, the integrators' sub-steps in
:mod:`.dart_integrators`, the external forces (set force, compliant obstacle)
in :mod:`.dart_contact`; this one holds the arm, its state and its dynamics.

Implementation notes (dartpy 6.20):

* The URDF is loaded with ``dartpy.utils.DartLoader`` using a FIXED root joint
  and a *zero* default inertia for links without ``<inertial>`` (DART's default
  is 1 kg with identity inertia, which would change the dynamics).
* dartpy exposes no rotor-inertia / armature setter (``DegreeOfFreedom`` has
  only spring, damping and Coulomb friction).  DART's forward dynamics treats
  joint damping implicitly: it solves ``(M + h*D) qdd = tau - D*qd - b(q, qd)``
  with ``h`` the skeleton time step and ``b`` the Coriolis+gravity bias.  With
  ``D = I_r / h`` and the joint force augmented by ``(I_r / h) * qd`` this is
  exactly ``(M + diag(I_r)) qdd = tau - b``: the reflected rotor inertia is
  added to the diagonal of the joint-space inertia (no gyroscopic terms), and
  ``Skeleton.getMassMatrix()`` does *not* contain it (``mass_matrix()`` adds it).
  URDF ``<dynamics damping/friction>`` values are therefore overwritten (and
  Coulomb friction / springs are zeroed); friction comes from the callable.
* Default integration is DART's semi-implicit (symplectic) Euler performed on
  the skeleton directly (``computeForwardDynamics``, ``integrateVelocities``,
  ``integratePositions``), i.e. what ``World.step`` does without the
  constraint solver.  ``integrator="rk2"`` (Heun) and ``"rk4"`` (classical RK4)
  run on top of DART's forward dynamics instead.  Joint position/velocity/effort limits are not
  enforced; there is no collision detection.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import dartpy as dart
import numpy as np

from .dart_contact import ContactMixin
from .dart_integrators import euler_substep, heun_substep, rk4_substep
from .dart_urdf import load_skeleton, prepare_urdf
from .dart_urdf import vec3 as _vec3
from .stick_slip import StickSlip

__all__ = ["DartArm", "FrictionFn"]

FrictionFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


class DartArm(ContactMixin):
    """Fixed-base revolute arm simulated with DART.

    Vectors (q, qd, torques) are ordered as ``joint_names``.  Points on links are
    given in the URDF link frame; forces and plane data in the world frame.
    """

    def __init__(
        self,
        urdf_path: str,
        *,
        gravity: bool = True,
        rotor_inertia: np.ndarray | None = None,
        friction: FrictionFn | None = None,
        internal_dt: float = 1e-4,
        joint_names: list[str] | None = None,
        integrator: str = "euler",
        stick_slip: StickSlip | None = None,
    ) -> None:
        path = Path(urdf_path)
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise ValueError(f"cannot read URDF {urdf_path!r}: {exc}") from exc
        text, movable = prepare_urdf(raw, str(urdf_path))

        self.skel: dart.dynamics.Skeleton = load_skeleton(text, path)
        skel = self.skel
        nd = skel.getNumDofs()
        dof_joints = [""] * nd  # joint name of each DART dof
        for joint in skel.getJoints():
            ndj = joint.getNumDofs()
            if ndj == 0:
                continue
            if ndj != 1 or joint.getType() != "RevoluteJoint":
                raise ValueError(f"joint {joint.getName()!r} loaded by DART as {joint.getType()}")
            dof_joints[joint.getIndexInSkeleton(0)] = joint.getName()
        if sorted(dof_joints) != sorted(movable):
            raise ValueError(
                f"URDF {urdf_path!r}: DART DOFs {dof_joints} do not match URDF movable "
                f"joints {movable} (disconnected links or unsupported joint?)"
            )

        if joint_names is None:
            self.joint_names: list[str] = dof_joints
        else:
            names = list(joint_names)
            if sorted(names) != sorted(dof_joints):
                raise ValueError(
                    f"joint_names {names} must be a permutation of the URDF revolute "
                    f"joints {dof_joints}"
                )
            self.joint_names = names
        self.n: int = nd
        perm = np.array([dof_joints.index(nm) for nm in self.joint_names], dtype=int)
        # _perm: user index -> DART dof index; None when identical
        self._perm: np.ndarray | None = None if np.array_equal(perm, np.arange(nd)) else perm
        self._inv_perm: np.ndarray | None = None if self._perm is None else np.argsort(perm)

        if rotor_inertia is None:
            ir = np.zeros(nd)
        else:
            ir = np.array(rotor_inertia, dtype=float).reshape(-1)
            if ir.shape != (nd,) or not np.all(np.isfinite(ir)) or np.any(ir < 0):
                raise ValueError(f"rotor_inertia must be {nd} finite values >= 0, got {rotor_inertia!r}")
        self.rotor_inertia: np.ndarray = ir.copy()  # user order
        self._ir_dart: np.ndarray = self._to_dart(ir).copy()
        self._has_ir: bool = bool(np.any(self._ir_dart > 0))

        if not (internal_dt > 0 and math.isfinite(internal_dt)):
            raise ValueError(f"internal_dt must be > 0, got {internal_dt!r}")
        self.internal_dt: float = float(internal_dt)
        if integrator not in ("euler", "rk2", "rk4"):
            raise ValueError(f"integrator must be 'euler' (semi-implicit), 'rk2' (Heun) or 'rk4', "
                             f"got {integrator!r}")
        self.integrator: str = integrator
        self.friction: FrictionFn | None = friction
        if stick_slip is not None and stick_slip.n != nd:
            raise ValueError(f"stick_slip has {stick_slip.n} joints, the arm {nd}")
        if stick_slip is not None and not stick_slip.any:
            stick_slip = None
        self.stick_slip: StickSlip | None = stick_slip   # bristle state z rides in the integrator
        self._has_friction: bool = friction is not None or stick_slip is not None
        self.gravity: bool = bool(gravity)
        skel.setGravity(np.array([0.0, 0.0, -9.81]) if gravity else np.zeros(3))

        # DART joint properties: no springs, no Coulomb friction, damping used
        # only as the rotor-inertia carrier (see module docstring).
        for i in range(nd):
            dof = skel.getDof(i)
            dof.setSpringStiffness(0.0)
            dof.setCoulombFriction(0.0)
            dof.setDampingCoefficient(0.0)
        self._h: float = -1.0  # time step currently configured in DART
        self._ir_over_h: np.ndarray = np.zeros(nd)
        self._set_substep(self.internal_dt)

        self._bodies: dict[str, dart.dynamics.BodyNode] = {
            skel.getBodyNode(i).getName(): skel.getBodyNode(i) for i in range(skel.getNumBodyNodes())
        }
        self._world_frame = dart.dynamics.Frame.World()

        # external inputs (persist across reset)
        self._contact_body: dart.dynamics.BodyNode | None = None
        self._contact_point: np.ndarray = np.zeros(3)
        self._contact_force: np.ndarray = np.zeros(3)
        self._obs_body: dart.dynamics.BodyNode | None = None
        self._obs_point: np.ndarray = np.zeros(3)
        self._obs_plane_point: np.ndarray = np.zeros(3)
        self._obs_normal: np.ndarray = np.array([0.0, 0.0, 1.0])
        self._obs_k: float = 0.0
        self._obs_c: float = 0.0
        self._obs_s: float = 0.0
        self._obs_sd: float = 0.0

        # work buffers (DART order)
        self._force_buf: np.ndarray = np.zeros(nd)
        self._tau_f_dart: np.ndarray = np.zeros(nd)
        self.time: float = 0.0
        self.n_internal_steps: int = 0

        self._check_inertia()
        self.reset(np.zeros(nd))

    # ------------------------------------------------------------------ setup
    def _check_inertia(self) -> None:
        """Reject models whose joints move no inertia (singular mass matrix)."""
        self.skel.setPositions(np.zeros(self.n))
        d = np.diag(self.skel.getMassMatrix()) + self._ir_dart
        bad = [self.skel.getDof(i).getName() for i in range(self.n) if not d[i] > 1e-12]
        if bad:
            raise ValueError(f"joints {bad} move no inertia (massless subtree, no rotor inertia)")

    def _set_substep(self, h: float) -> None:
        """Configure DART's time step and the rotor-inertia damping carrier for step h."""
        if h == self._h:
            return
        self.skel.setTimeStep(h)
        if self._has_ir:
            self._ir_over_h = self._ir_dart / h
            for i in range(self.n):
                self.skel.getDof(i).setDampingCoefficient(float(self._ir_over_h[i]))
        self._h = h

    # ------------------------------------------------------ ordering helpers
    def _to_dart(self, v: np.ndarray) -> np.ndarray:
        """User joint order -> DART dof order."""
        return v if self._inv_perm is None else v[self._inv_perm]

    def _from_dart(self, v: np.ndarray) -> np.ndarray:
        """DART dof order -> user joint order (copy when permuted)."""
        return v if self._perm is None else v[self._perm]

    def _vecn(self, x: np.ndarray | list[float], what: str) -> np.ndarray:
        a = np.array(x, dtype=float).reshape(-1)
        if a.shape != (self.n,) or not np.all(np.isfinite(a)):
            raise ValueError(f"{what} must be {self.n} finite numbers, got shape {a.shape}")
        return a

    def _body(self, link: str) -> dart.dynamics.BodyNode:
        try:
            return self._bodies[link]
        except KeyError:
            raise ValueError(f"unknown link {link!r}; known links: {sorted(self._bodies)}") from None

    def add_point_mass(self, mass: float, com, link: str | None = None) -> None:
        """Attach a point mass (payload) rigidly to ``link``.

        Default link: the child of the last movable joint, whose frame is the one
        the ``payload`` effect's ``com`` is expressed in (as in pinocchio's model).
        """
        if mass <= 0:
            return
        self.change_point_mass(mass, com, link)

    def change_point_mass(self, mass: float, com, link: str | None = None) -> None:
        """Add a point mass of any sign (a negative one removes mass) at ``com`` to ``link`` (default as
        :meth:`add_point_mass`): the effect ``payload_change``, applied while the arm moves (qd is kept)."""
        body = (self.skel.getJoint(self.joint_names[-1]).getChildBodyNode() if link is None
                else self._body(link))
        c = _vec3(com, "payload com")
        cx = np.array([[0.0, -c[2], c[1]], [c[2], 0.0, -c[0]], [-c[1], c[0], 0.0]])
        point = np.zeros((6, 6))          # DART spatial tensor: [angular; linear] about the body origin
        point[:3, :3] = -mass * cx @ cx
        point[:3, 3:] = mass * cx
        point[3:, :3] = -mass * cx
        point[3:, 3:] = mass * np.eye(3)
        inertia = body.getInertia()
        inertia.setSpatialTensor(inertia.getSpatialTensor() + point)
        body.setInertia(inertia)

    def set_link_inertial(self, link: str, mass: float, com, inertia: np.ndarray) -> None:
        """Replace ``link``'s inertial: mass [kg], com [m] in its frame, inertia (3, 3) [kg m^2] about
        the COM with link-frame axes (effect ``link_inertial``). DART keeps links on fixed joints as
        their own body nodes, so this changes that link only."""
        body = self._body(link)
        I = np.asarray(inertia, dtype=float).reshape(3, 3)
        if not (mass > 0 and np.all(np.isfinite(I))):
            raise ValueError(f"link {link!r}: mass must be > 0 and the inertia finite")
        new = dart.dynamics.Inertia()
        new.setMass(float(mass))
        new.setLocalCOM(_vec3(com, "link com"))
        new.setMoment(I)
        body.setInertia(new)

    @property
    def link_names(self) -> list[str]:
        """Names of all links (DART body nodes), including fixed-joint links."""
        return list(self._bodies)

    # ------------------------------------------------------------------ state
    def reset(self, q0: np.ndarray, qd0: np.ndarray | None = None, z0: np.ndarray | None = None) -> None:
        """Set the state (z0: stick-slip bristle deflection, default 0), time = 0; inputs are kept."""
        q = self._vecn(q0, "q0")
        qd = np.zeros(self.n) if qd0 is None else self._vecn(qd0, "qd0")
        self.skel.setPositions(self._to_dart(q))
        self.skel.setVelocities(self._to_dart(qd))
        self.skel.clearExternalForces()
        self._tau_f_dart[:] = 0.0
        if self.stick_slip is not None:
            self.stick_slip.reset(None if z0 is None else self._vecn(z0, "z0"))
        self.time = 0.0
        self.n_internal_steps = 0

    @property
    def q(self) -> np.ndarray:
        """Joint positions [rad] (copy)."""
        return self._from_dart(self.skel.getPositions())

    @property
    def qd(self) -> np.ndarray:
        """Joint velocities [rad/s] (copy)."""
        return self._from_dart(self.skel.getVelocities())

    @property
    def bristle(self) -> np.ndarray:
        """Stick-slip bristle deflection z [rad] per joint (zeros without stick-slip friction)."""
        return np.zeros(self.n) if self.stick_slip is None else self.stick_slip.bristle

    @property
    def tau_f(self) -> np.ndarray:
        """Friction torque used in the last internal step (applied as -tau_f)."""
        return self._from_dart(self._tau_f_dart).copy()

    # ------------------------------------------------------------- dynamics
    def mass_matrix(self) -> np.ndarray:
        """Joint-space inertia M(q) + diag(rotor_inertia) at the current state."""
        M = self.skel.getMassMatrix()
        M[np.diag_indices(self.n)] += self._ir_dart
        return M if self._perm is None else M[np.ix_(self._perm, self._perm)]

    def gravity_forces(self) -> np.ndarray:
        """Gravity torque G(q) (zero if gravity is off)."""
        return self._from_dart(self.skel.getGravityForces())

    def coriolis_forces(self) -> np.ndarray:
        """Coriolis/centrifugal torque C(q, qd) qd."""
        return self._from_dart(self.skel.getCoriolisForces())

    def kinetic_energy(self) -> float:
        """Kinetic energy including rotor inertia [J]."""
        v = self.skel.getVelocities()
        return float(self.skel.computeKineticEnergy() + 0.5 * np.dot(self._ir_dart, v * v))

    def potential_energy(self) -> float:
        """Gravitational potential energy [J] (DART's, with its gravity vector)."""
        return float(self.skel.computePotentialEnergy())

    # ----------------------------------------------------------- integration
    def _apply_inputs(self, tau: np.ndarray, q: np.ndarray | None = None, v: np.ndarray | None = None,
                      z: np.ndarray | None = None) -> None:
        """Load joint forces and external forces for the current DART state.

        Joint force = tau_drive - friction(q, qd) - stick_slip(qd, z) + (I_r / h) qd (the last
        term cancels DART's explicit damping term, see module docstring). ``q``, ``v``: the
        current DART state when the caller has it (saves two DART reads); ``z``: the stage's
        bristle state (user order), required with stick-slip friction.
        """
        skel = self.skel
        buf = self._force_buf
        np.copyto(buf, tau)
        fric = self.friction
        if self._has_ir or self._has_friction:
            if v is None:
                v = skel.getVelocities()
            if self._has_ir:
                buf += self._ir_over_h * v
            if self._has_friction:
                perm = self._perm
                vu = v if perm is None else v[perm]
                tf = None
                if fric is not None:
                    if q is None:
                        q = skel.getPositions()
                    tf = np.asarray(fric(q if perm is None else q[perm], vu), dtype=float)
                ss = self.stick_slip
                if ss is not None:
                    ts = ss.torque(vu, ss.z if z is None else z)
                    tf = ts if tf is None else tf + ts
                self._tau_f_dart[:] = tf if perm is None else tf[self._inv_perm]
                buf -= self._tau_f_dart
        skel.setForces(buf)
        if self._contact_body is not None:
            self._contact_body.addExtForce(self._contact_force, self._contact_point, False, True)
        if self._obs_body is not None:
            fo = self._obstacle_force_now()
            if fo is not None:
                self._obs_body.addExtForce(fo, self._obs_point, False, True)

    def step(self, tau_drive: np.ndarray, dt: float) -> None:
        """Advance by ``dt`` with ``tau_drive`` held constant.

        Uses ``ceil(dt / internal_dt)`` equal sub-steps (semi-implicit Euler or
        RK4); friction and the obstacle force are re-evaluated in every sub-step
        (every RK4 stage).
        """
        if not (dt >= 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be finite and >= 0, got {dt!r}")
        if dt == 0.0:
            return
        tau = self._to_dart(self._vecn(tau_drive, "tau_drive"))
        nsub = max(1, math.ceil(dt / self.internal_dt - 1e-9))
        h = dt / nsub
        self._set_substep(h)
        has_ext = self._contact_body is not None or self._obs_body is not None
        substep = {"euler": euler_substep, "rk2": heun_substep, "rk4": rk4_substep}[self.integrator]
        for _ in range(nsub):
            substep(self, tau, h, has_ext)
        self.time += dt
        self.n_internal_steps += nsub
