"""A model = URDF + parameter file, resolved against the URDF's joints.

The URDF's ``<dynamics friction=.. damping=..>`` count as nominal
``coulomb_friction``/``viscous_friction``; an entry of the same effect and
joint in the parameter file replaces the URDF value.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import effects as fx
from . import friction as fr
from .dynamics import RigidBodyModel, read_urdf_joints
from .errors import ModelError
from .params import KALMAN_KEYS, Params, load_params, per_joint
from .payload_change import changed_dynamics


class CompiledFriction:
    """All friction effects of an arm in basis form (effects.BASIS), evaluated at once.

    tau_f = w_pos P + w_neg N with P, N the positive/negative branches summed over
    effects and w_pos, w_neg = max(+-clip(qd/band, -1, 1), 0) (friction.branch_weights):
    a handful of array operations per sample whatever the effect count.
    """

    def __init__(self, friction_terms: list[list[tuple[fx.FrictionEffect, dict]]]):
        n = len(friction_terms)
        self.n = n
        self.lin = np.zeros((2, len(fx.BASIS), n))       # [pos/neg, basis, joint]
        exps: list[tuple[int, int, float, float]] = []   # (branch, joint, c, d)
        for j, terms in enumerate(friction_terms):
            for spec, values in terms:
                for b, sign in ((0, +1), (1, -1)):
                    br = spec.branch(values, sign)
                    for k, c in br.lin.items():
                        self.lin[b, fx.BASIS.index(k), j] += c
                    exps.extend((b, j, c, d) for c, d in br.exp)
        # exponential terms: stack them as K layers of (n,) coefficient arrays per branch
        K = max([sum(1 for e in exps if e[0] == b and e[1] == j) for b in (0, 1) for j in range(n)] + [0])
        self.exp_c = np.zeros((2, K, n))
        self.exp_d = np.zeros((2, K, n))
        fill = np.zeros((2, n), dtype=int)
        for b, j, c, d in exps:
            self.exp_c[b, fill[b, j], j] = c
            self.exp_d[b, fill[b, j], j] = d
            fill[b, j] += 1
        self.any = bool(np.any(self.lin) or np.any(self.exp_c))
        self._phi = np.ones((len(fx.BASIS), n))          # work buffers of the one-sample path
        self._neg_d = -self.exp_d if self.exp_c.shape[1] else None
        self._phi2 = np.ones((2, len(fx.BASIS) + K, n))
        self._L2 = np.concatenate([self.lin, self.exp_c], axis=1)

    def one(self, q: np.ndarray, qd: np.ndarray, band: float) -> np.ndarray:
        """One sample, (n,) arrays: the observer's and the plant's per-step path.

        Written for few numpy calls (each costs ~0.2-1.5 us on 7-vectors, the arithmetic is
        nothing): both branches and the exponential terms go through one product and one sum.
        """
        if not self.any:
            return np.zeros(self.n)
        ph = self._phi2                    # (2, 6 + K, n): basis rows, then exp rows per branch
        base = self._phi
        sq = np.sin(q, out=base[2])
        cq = np.cos(q, out=base[3])
        base[0] = qd
        np.multiply(sq, cq, out=base[4])
        base[4] += base[4]                 # sin 2q = 2 sin q cos q
        np.multiply(cq, cq, out=base[5])
        base[5] -= sq * sq                 # cos 2q = cos^2 q - sin^2 q
        ph[:, :6] = base
        if self._neg_d is not None:
            np.exp(self._neg_d * (qd * qd), out=ph[:, 6:])
        both = (self._L2 * ph).sum(axis=1)           # (2, n): positive, negative branch
        # branch weights max(+-sigma, 0), sigma = clip(qd/band, -1, 1) (friction.branch_weights)
        if band <= 0:
            sg = np.sign(qd)
        else:
            sg = qd * (1.0 / band)
            np.minimum(np.maximum(sg, -1.0, out=sg), 1.0, out=sg)
        pos, neg = both
        pos *= np.maximum(sg, 0.0)
        sg *= -1.0
        neg *= np.maximum(sg, 0.0)
        pos += neg
        return pos

    def for_instance(self) -> "CompiledFriction":
        """A copy with its own work buffers (coefficients shared): one per observer or plant,
        so that two of them stepping in two threads do not write each other's buffers."""
        c = copy.copy(self)
        c._phi = self._phi.copy()
        c._phi2 = self._phi2.copy()
        return c

    def __call__(self, q, qd, band: float) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        if q.ndim == 1 and qd.shape == q.shape == (self.n,):
            return self.one(q, qd, band)
        if not self.any:
            return np.zeros(np.broadcast(q, qd).shape)
        sq, cq = np.sin(q), np.cos(q)
        phi = np.stack(np.broadcast_arrays(qd, np.ones_like(qd), sq, cq, 2 * sq * cq, 1 - 2 * sq * sq))
        shape = (len(fx.BASIS),) + (1,) * (phi.ndim - 2) + (self.n,)
        pos = (self.lin[0].reshape(shape) * phi).sum(axis=0)
        neg = (self.lin[1].reshape(shape) * phi).sum(axis=0)
        qd2 = qd * qd
        for k in range(self.exp_c.shape[1]):
            pos = pos + self.exp_c[0, k] * np.exp(-self.exp_d[0, k] * qd2)
            neg = neg + self.exp_c[1, k] * np.exp(-self.exp_d[1, k] * qd2)
        wp, wn = fr.branch_weights(qd, band)
        return wp * pos + wn * neg


@dataclass
class ObserverSettings:
    K_r: np.ndarray
    K: np.ndarray
    filter_tau: float
    thresholds: np.ndarray
    contact_thresholds: np.ndarray
    friction_compensation: bool
    zero_velocity_band: float
    friction_velocity: str
    standstill_margin: np.ndarray     # [N*m] per joint, added to thresholds at rest
    standstill_velocity: float
    standstill_position_tolerance: float = 1e-3
    standstill_command_tolerance: float = 5e-3
    standstill_dwell: float = 0.5
    hold_time: float = 0.5
    contact_release_time: float = 0.05
    stale_input_time: float = 1.0
    tcp_frame: str | None = None
    force_estimate: bool = True
    type: str = "momentum"            # params.OBSERVER_TYPES
    kalman_torque_noise: np.ndarray | None = None      # [N*m] per joint (observer_kalman.py)
    kalman_momentum_noise: np.ndarray | None = None    # [N*m*s]
    kalman_disturbance_intensity: np.ndarray | None = None  # [N^2*m^2/s]
    rest_bias_time: float = 0.0       # [s] rest bias (rest_bias.py); 0 = off
    rest_bias_limit: np.ndarray | None = None   # [N*m] per joint, the most the rest bias absorbs


@dataclass
class ArmModel:
    urdf_path: str
    params: Params
    dynamics: RigidBodyModel
    joint_names: list[str]
    friction_terms: list[list[tuple[fx.FrictionEffect, dict]]]  # per joint
    rotor_inertia: np.ndarray
    payload: tuple[float, list[float]] | None
    torque_offset: np.ndarray
    torque_scale: np.ndarray
    time_delay: np.ndarray
    velocity_limit: np.ndarray
    effort_limit: np.ndarray
    position_limits: np.ndarray  # (n, 2)
    settings: ObserverSettings
    sources: list[str] = field(default_factory=list)
    compiled_friction: CompiledFriction | None = None
    #: per joint, the plant-only friction effects (``Effect.plant_only``, e.g. ``lugre_friction``):
    #: the plant simulates them, the observer does not compensate them (friction_torque excludes them)
    plant_only_friction: list[list[tuple[fx.Effect, dict]]] = field(default_factory=list)
    #: per joint, the friction effects of (qd, tau, t) (signal_friction.py: load_dependent_friction,
    #: friction_drift): observer (numpy step) and plant add them to friction_torque's basis laws
    signal_friction: list[list[tuple[fx.Effect, dict]]] = field(default_factory=list)
    #: joint index -> corrected inertial of its child link (mass, com, inertia six or None): ``link_inertial``
    link_inertials: dict = field(default_factory=dict)
    #: ``payload_change`` (mass, com, time) and the rigid-body model after it (None: no change)
    payload_change: tuple[float, list[float], float] | None = None
    dynamics_after: RigidBodyModel | None = None
    #: encoder offsets, compliances, torque lags (sensing.Sensing; None: none): joint_offset, joint_compliance,
    #: torque_lag
    sensing: object = None

    def __post_init__(self):
        if self.sensing is None:
            from .sensing import Sensing
            self.sensing = Sensing.none(len(self.joint_names))

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def friction_torque(self, q, qd, band: float | None = None) -> np.ndarray:
        """Sum of all friction effects, tau_f(q, qd), shape like q ((n,) or (N, n))."""
        band = self.settings.zero_velocity_band if band is None else band
        return self.compiled()(q, qd, band)

    def has_signal_friction(self) -> bool:
        return any(self.signal_friction)

    def signal_friction_torque(self, t, qd, tau, band: float | None = None) -> np.ndarray:
        """Sum of the friction effects of the joint torque and of time, shape like qd ((n,) or (N, n)).

        ``t`` [s]: time since the recording's start (scalar, or (N,) with (N, n) signals);
        ``tau``: the joint torque the gearbox transmits (the measured one, corrected for
        torque_offset/torque_scale; the plant's drive torque).
        """
        qd = np.asarray(qd, dtype=float)
        band = self.settings.zero_velocity_band if band is None else band
        tau = np.broadcast_to(np.asarray(tau, dtype=float), qd.shape)
        t = np.asarray(t, dtype=float)
        out = np.zeros(qd.shape)
        for j, terms in enumerate(self.signal_friction):
            for spec, values in terms:
                out[..., j] += spec.torque(qd[..., j], values, tau=tau[..., j], t=t, band=band)
        return out

    def compiled(self) -> CompiledFriction:
        """All friction effects in basis form (built once)."""
        if self.compiled_friction is None:
            self.compiled_friction = CompiledFriction(self.friction_terms)
        return self.compiled_friction

    def friction_torque_by_effect(self, q, qd, band: float | None = None) -> np.ndarray:
        """Reference evaluation, effect by effect (equals friction_torque)."""
        q = np.asarray(q, dtype=float)
        qd = np.asarray(qd, dtype=float)
        band = self.settings.zero_velocity_band if band is None else band
        out = np.zeros(np.broadcast(q, qd).shape)
        for j, terms in enumerate(self.friction_terms):
            for spec, values in terms:
                out[..., j] += spec.torque(q[..., j], qd[..., j], values, band)
        return out

    def static_friction_level(self) -> np.ndarray:
        """Per joint, the largest friction the model has at zero velocity: max over q and
        direction of |tau_f(q, +-0)| (the branch values at the edge of the zero-velocity band).

        At rest the real friction takes whatever value holds the joint, anywhere up to this
        level (more with stiction, which the model does not know), while the model claims 0
        there: this is what it can explain of a resting joint's residual, and the most the
        standstill widening may add.
        """
        band = max(self.settings.zero_velocity_band, 1e-6)
        qs = np.linspace(-np.pi, np.pi, 73)
        Q = np.tile(qs[:, None], (1, self.n))
        up = self.friction_torque(Q, np.full_like(Q, band), band)
        dn = self.friction_torque(Q, np.full_like(Q, -band), band)
        level = np.maximum(np.abs(up), np.abs(dn)).max(axis=0)
        for j, terms in enumerate(self.signal_friction):   # a drifting Coulomb level: its largest value
            for spec, values in terms:                     # (load-dependent friction: no a-priori bound)
                if "fc_start" in values:
                    level[j] += max(abs(values["fc_start"]), abs(values["fc_end"]))
        return level

    def has_plant_only_effects(self) -> bool:
        return any(self.plant_only_friction)

    def require_observer_expressible(self, what: str) -> None:
        """ModelError if the model carries plant-only effects ``what`` cannot use."""
        names = sorted({f"{spec.name} on {self.joint_names[j]}" for j, terms in enumerate(self.plant_only_friction)
                        for spec, _ in terms})
        if names:
            raise ModelError(f"{what}: the parameter file has plant-only effect(s) ({', '.join(names)}): "
                             "a law the observer's model cannot express (a stick-slip state, cogging); use "
                             "the observer's parameter file here (the plant-only file is the plant's truth)")

    def change_time(self) -> float | None:
        """[s since the recording's start] when the payload changes (None: it does not)."""
        return None if self.dynamics_after is None else float(self.payload_change[2])

    def has_measurement_effects(self) -> bool:
        return bool(np.any(self.torque_offset) or np.any(self.torque_scale != 1.0)
                    or np.any(self.time_delay) or (self.sensing is not None and self.sensing.any()))


def load_model(urdf_path: str | Path, params: Params | str | Path | None = None) -> ArmModel:
    """Build an ArmModel; raise ModelError with one clear message on bad input."""
    urdf_path = str(urdf_path)
    if params is None:
        params = Params()
    elif not isinstance(params, Params):
        params = load_params(params)
    probe = RigidBodyModel(urdf_path)
    names = probe.joint_names
    n = len(names)
    if params.joints is not None and list(params.joints) != names:
        raise ModelError(f"parameter file lists joints {params.joints}, but the URDF's "
                         f"movable joints are {names} ({n} joints)")
    urdf_joints = read_urdf_joints(urdf_path)

    parts = fx.ModelParts(n)            # what the effects add up to (each effect says how: Effect.apply)
    given = {(e.effect, e.joint) for e in params.effects}
    sources = []
    for j, name in enumerate(names):
        uj = urdf_joints.get(name)
        if uj is None:
            continue
        if uj.friction and ("coulomb_friction", name) not in given:
            fx.EFFECTS["coulomb_friction"].apply(parts, [j], {"fc": uj.friction})
            sources.append(f"{name}: coulomb_friction fc={uj.friction} from URDF <dynamics>")
        if uj.damping and ("viscous_friction", name) not in given:
            fx.EFFECTS["viscous_friction"].apply(parts, [j], {"fv": uj.damping})
            sources.append(f"{name}: viscous_friction fv={uj.damping} from URDF <dynamics>")

    for e in params.effects:
        spec = fx.EFFECTS[e.effect]
        if e.joint is not None and e.joint not in names:
            raise ModelError(f"parameter file: effect '{e.effect}' names joint '{e.joint}', "
                             f"which is not a movable joint of the URDF ({names})")
        idx = list(range(n)) if e.joint is None else [names.index(e.joint)]
        before = len(parts.notes)
        spec.apply(parts, idx, e.parameters)
        sources.extend(f"{e.joint}: {note}" for note in parts.notes[before:])
    friction, plant_only, rotor, payload = parts.friction, parts.plant_only, parts.rotor_inertia, parts.payload
    offset, scale, delay = parts.torque_offset, parts.torque_scale, parts.time_delay

    dyn = RigidBodyModel(urdf_path, rotor_inertia=rotor, payload=payload, link_inertials=parts.link_inertials)
    change = parts.payload_change
    dyn_after = (None if change is None or change[0] == 0
                 else changed_dynamics(dyn, change[0], change[1]))   # payload_change.py
    obs = params.observer
    th = np.array(per_joint(obs["thresholds"], names, "thresholds"))
    ct = (0.5 * th if obs["contact_thresholds"] is None
          else np.array(per_joint(obs["contact_thresholds"], names, "contact_thresholds")))
    settings = ObserverSettings(
        K_r=np.array(per_joint(obs["K_r"], names, "K_r")),
        K=np.array(per_joint(obs["K"], names, "K")),
        filter_tau=float(obs["filter_tau"]), thresholds=th, contact_thresholds=ct,
        friction_compensation=bool(obs["friction_compensation"]),
        zero_velocity_band=float(obs["zero_velocity_band"]),
        friction_velocity=str(obs["friction_velocity"]),
        standstill_margin=np.zeros(len(names)), standstill_velocity=float(obs["standstill_velocity"]),
        standstill_position_tolerance=float(obs["standstill_position_tolerance"]),
        standstill_command_tolerance=float(obs["standstill_command_tolerance"]),
        standstill_dwell=float(obs["standstill_dwell"]), hold_time=float(obs["hold_time"]),
        contact_release_time=float(obs["contact_release_time"]),
        stale_input_time=float(obs["stale_input_time"]),
        tcp_frame=obs["tcp_frame"], force_estimate=bool(obs["force_estimate"]), type=str(obs["type"]),
        rest_bias_time=float(obs["rest_bias_time"]),
        rest_bias_limit=(th.copy() if obs["rest_bias_limit"] is None
                         else np.array(per_joint(obs["rest_bias_limit"], names, "rest_bias_limit"))),
        **{k: np.array(per_joint(obs[k], names, k)) for k in KALMAN_KEYS})
    lim = [urdf_joints.get(nm) for nm in names]
    arm = ArmModel(
        urdf_path=urdf_path, params=params, dynamics=dyn, joint_names=names,
        friction_terms=friction, rotor_inertia=rotor, payload=payload,
        torque_offset=offset, torque_scale=scale, time_delay=delay,
        # a limit of 0 (some exporters write effort="0" velocity="0") or below states nothing:
        # read as no limit, else every sample would be "absurd"
        velocity_limit=np.array([u.velocity if u and u.velocity > 0 else np.inf for u in lim]),
        effort_limit=np.array([u.effort if u and u.effort > 0 else np.inf for u in lim]),
        position_limits=np.array([[u.lower, u.upper] if u else [-np.inf, np.inf] for u in lim]),
        settings=settings, sources=sources, plant_only_friction=plant_only,
        signal_friction=parts.signal_friction, link_inertials=parts.link_inertials,
        payload_change=change, dynamics_after=dyn_after, sensing=parts.sensing)
    settings.standstill_margin = (arm.static_friction_level() if obs["standstill_margin"] == "auto"
                                  else np.array(per_joint(obs["standstill_margin"], names,
                                                          "standstill_margin")))
    return arm
