"""The vocabulary of named physical effects: one place per effect.

Each effect declares its parameters (SI units), how it changes the torque
(``torque``) and its regressor, i.e. d(torque)/d(parameter) for the parameters
that enter linearly (``regressor``). The parameter file, the observer, the
plant, identification and diagnosis all go through this registry, so a new
effect is added here and nowhere else.

Sign conventions (torques at the joint, N*m, the paper's eq. 1):
    M(q) qdd + C(q,qd) qd + G(q) + tau_f = tau_d + tau_ext
friction effects add to tau_f; ``rotor_inertia`` adds I*qdd (M's diagonal);
``payload`` changes the last link's inertia (``payload_change``: from a time on), ``link_inertial`` replaces one
link's; measurement effects describe how
the *measured* torque differs from tau_d:
    tau_meas(t) = scale * [L tau_d](t - delay) + offset,   L = 1/(T s + 1) (torque_lag)
(delay < 0: the measured motion lags instead, q_meas(t) = q(t + delay)), and how the measured angle
differs from the joint's (sensing.py): q_meas = q + offset + tau_J / stiffness (joint_offset,
joint_compliance).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np

from . import friction as fr
from .errors import ModelError

SUFFIXES = ("_pos", "_neg")


@dataclass
class ModelParts:
    """What the effects of a parameter file add up to, per joint: filled by :meth:`Effect.apply`
    and read by ``model.load_model`` (observer model), the plant (what it simulates) and the
    compiled kernel (what it can evaluate)."""

    n: int
    friction: list = field(default_factory=list)      # per joint: [(FrictionEffect, values)]
    plant_only: list = field(default_factory=list)    # per joint: [(plant-only effect, values)]
    signal_friction: list = field(default_factory=list)  # per joint: [(SignalFriction, values)] (tau, t)
    rotor_inertia: np.ndarray | None = None
    payload: tuple[float, list[float]] | None = None
    payload_change: tuple[float, list[float], float] | None = None   # (mass, com, time): payload_change.py
    #: joint index -> the corrected inertial of its child link (mass, com, inertia about the COM or None)
    link_inertials: dict = field(default_factory=dict)
    torque_offset: np.ndarray | None = None
    torque_scale: np.ndarray | None = None
    time_delay: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)
    sensing: object = None   # sensing.Sensing: encoder offsets, compliances, torque lags (sensing.py)

    def __post_init__(self):
        from .sensing import Sensing
        n = self.n
        self.friction = [[] for _ in range(n)]
        self.plant_only = [[] for _ in range(n)]
        self.signal_friction = [[] for _ in range(n)]
        self.rotor_inertia, self.torque_offset = np.zeros(n), np.zeros(n)
        self.torque_scale, self.time_delay = np.ones(n), np.zeros(n)
        self.sensing = Sensing.none(n)


@dataclass
class RegressorContext:
    """Signals an effect's regressor may need (arrays of shape (N, n))."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray | None = None
    tau_model: np.ndarray | None = None        # nominal model torque
    tau_model_rate: np.ndarray | None = None   # d(tau_model)/dt
    band: float = fr.DEFAULT_ZERO_VELOCITY_BAND
    payload_regressor: Callable[[], np.ndarray] | None = None  # (N, n, 10)
    tau_meas: np.ndarray | None = None         # measured joint torque (filtered; load_dependent_friction)
    t: np.ndarray | None = None                # (N,) [s] since the recording's start (friction_drift)
    body_regressor: Callable[[int], np.ndarray] | None = None  # joint index -> (N, n, 10) of its body
    #: () -> (d tau/d q, d tau/d qd, d tau/d qdd), each (N, n, n) [row, torque, state] (sensing.py)
    state_jacobian: Callable[[], tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
    tau_meas_rates: tuple[np.ndarray, np.ndarray] | None = None  # d/dt, d2/dt2 of tau_meas (joint_compliance)


@dataclass(frozen=True)
class Motion:
    """A motion that tells an effect apart from look-alikes (for an ambiguous diagnosis).

    It applies when its effect is among the ambiguous candidates and, unless ``confused_with``
    is empty, one of those effects is too; of all that apply, the lowest ``rank`` is suggested
    (ranks compare across effects). ``{j}`` in ``text`` stands for the joint's name.
    """

    rank: int
    text: str
    confused_with: tuple[str, ...] = ()


@dataclass(frozen=True)
class Diagnosis:
    """How ``cobot-observer diagnose`` (harness/diagnosis/) treats an effect; the FMUs ignore it.

    group: the diagnosis library's candidate class (linear_friction, stribeck, rotor_inertia,
        payload, offset, scale, delay; load_friction, drift: harness/diagnosis/library_friction.py);
        per_joint: one candidate per joint, else one for the arm;
    varies_with: the variable of its "residual vs ..." plot ("qd", "q", "t" or "tau");
    nonnegative: parameters that must be >= 0 for a fit to count as physical;
    simpler_than: effects of which it is a limiting case (preferred unless those are significantly better);
    equivalent_to: effects it equals on slow motion (the same first-order expansion, e.g. a delay and a
        lag): preferred over them like ``simpler_than`` unless they are significantly better, and a
        finding that the data cannot tell from them says so with ``equivalence(p, fmt)``'s words;
    changes: parameters reported as change_<p> against the nominal value (or the neutral default);
    amplitudes: (name, (a, b)): harmonic amplitudes hypot(a, b) reported with their std;
    motions: what to do to tell it apart from look-alikes;
    finding(p, derived, fmt) / parameters(p, unc, fmt, pm): the report's words for a finding and for
        its parameters (fmt formats a number with an optional unit, pm(k) is "k = value ± std unit").
    """

    group: str
    per_joint: bool = True
    varies_with: str = "qd"
    nonnegative: tuple[str, ...] = ()
    simpler_than: tuple[str, ...] = ()
    equivalent_to: tuple[str, ...] = ()
    changes: tuple[str, ...] = ()
    amplitudes: tuple[tuple[str, tuple[str, str]], ...] = ()
    motions: tuple[Motion, ...] = ()
    finding: Callable[..., str] | None = None
    parameters: Callable[..., str] | None = None
    equivalence: Callable[..., str] | None = None


@dataclass(frozen=True)
class Effect:
    """Base: a named effect with its parameters and their units."""

    name: str
    params: tuple[str, ...]
    units: Mapping[str, str]
    description: str
    scope: str = "joint"           # "joint": needs a joint name; "arm": joint is null
    kind: str = "friction"         # friction | inertia | payload | measurement
    directional: bool = False      # may use _pos/_neg suffixes
    nonlinear: tuple[str, ...] = ()  # parameters that do not enter linearly
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    default: Mapping[str, float] = field(default_factory=dict)  # neutral values
    plant_only: bool = False       # the plant simulates it; the observer's model cannot express it
    diagnosis: Diagnosis | None = None  # a candidate of the sim-to-real diagnosis (None: not one)
    compiled: bool = True          # the observer's compiled kernel evaluates it (False: numpy step)

    def apply(self, parts: ModelParts, idx: list[int], values: Mapping[str, object]) -> None:
        """Add this effect (joints ``idx``, 0-based) to what the model is made of."""
        raise NotImplementedError(f"effect '{self.name}' does not say how it enters the model")

    # ---- parameter handling -------------------------------------------------
    def parameter_names(self, parameters: Mapping[str, object]) -> list[str]:
        """The concrete parameter names used in a file entry (with suffixes)."""
        names = []
        for p in self.params:
            if p in parameters:
                names.append(p)
            else:
                names.extend(p + s for s in SUFFIXES)
        return names

    def validate(self, parameters: Mapping[str, object], where: str) -> dict:
        """Check names and values; return a clean dict of floats (or lists)."""
        if not isinstance(parameters, Mapping):
            raise ModelError(f"{where}: 'parameters' must be an object")
        allowed = set(self.params)
        if self.directional:
            allowed |= {p + s for p in self.params for s in SUFFIXES}
        unknown = sorted(set(parameters) - allowed)
        if unknown:
            raise ModelError(f"{where}: unknown parameter(s) {unknown} for effect "
                             f"'{self.name}' (expected {list(self.params)})")
        out: dict = {}
        for p in self.params:
            if p in parameters:
                out[p] = self._value(parameters[p], p, where)
            elif self.directional and all(p + s in parameters for s in SUFFIXES):
                for s in SUFFIXES:
                    out[p + s] = self._value(parameters[p + s], p + s, where)
            else:
                hint = f" (or {p}_pos and {p}_neg)" if self.directional else ""
                raise ModelError(f"{where}: effect '{self.name}' is missing parameter '{p}'{hint}")
        self.check_values(out, where)
        return out

    def _value(self, v, name: str, where: str):
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ModelError(f"{where}: parameter '{name}' must be a number, got {v!r}") from None
        if not np.isfinite(x):
            raise ModelError(f"{where}: parameter '{name}' is not finite ({v!r})")
        return x

    def check_values(self, values: dict, where: str) -> None:
        for name, (lo, hi) in self.bounds.items():
            for key in (name, name + "_pos", name + "_neg"):
                if key in values and not (lo <= values[key] <= hi):
                    raise ModelError(f"{where}: parameter '{key}' = {values[key]} is outside "
                                     f"[{lo}, {hi}] for effect '{self.name}'")

    def branch_values(self, values: Mapping[str, float], sign: int) -> dict:
        suffix = "_pos" if sign > 0 else "_neg"
        return {p: values[p] if p in values else values[p + suffix] for p in self.params}


# ---------------------------------------------------------------------------
# Friction effects: tau_f contribution of one joint, from (q, qd) of that joint
# ---------------------------------------------------------------------------
#: The basis every friction law is written in: tau = sum_k L_k phi_k(q, qd) + sum_i c_i exp(-d_i qd^2),
#: phi = (qd, 1, sin q, cos q, sin 2q, cos 2q). All laws of the vocabulary (and the paper's eq. 14-17)
#: are of this form, which lets the observer evaluate a whole arm's friction in a few array operations.
BASIS = ("qd", "one", "sin", "cos", "sin2", "cos2")


@dataclass(frozen=True)
class Branch:
    """Basis coefficients of one velocity branch of a friction law."""

    lin: Mapping[str, float]
    exp: tuple[tuple[float, float], ...] = ()


def basis_functions(q, qd) -> dict[str, np.ndarray]:
    sq, cq = np.sin(q), np.cos(q)
    return {"qd": qd, "one": np.ones_like(qd), "sin": sq, "cos": cq, "sin2": 2 * sq * cq,
            "cos2": 1 - 2 * sq * sq}


def eval_branch(b: Branch, q, qd):
    phi = basis_functions(np.asarray(q, float) + 0 * np.asarray(qd, float), np.asarray(qd, float))
    out = np.zeros(np.shape(phi["qd"]))
    for k, c in b.lin.items():
        out = out + c * phi[k]
    for c, d in b.exp:
        out = out + c * np.exp(-d * phi["qd"] ** 2)
    return out


@dataclass(frozen=True)
class FrictionEffect(Effect):
    """A friction law evaluated per velocity branch, faded out towards qd = 0 (friction.branch_weights).

    ``law(s, **branch_params) -> Branch`` gives the basis coefficients of the
    branch of sign s (+1 for qd > 0, -1 for qd < 0).
    """

    law: Callable[..., Branch] | None = None

    def apply(self, parts: ModelParts, idx, values) -> None:
        parts.friction[idx[0]].append((self, values))

    def branch(self, values: Mapping[str, float], sign: int) -> Branch:
        return self.law(float(sign), **self.branch_values(values, sign))

    def torque(self, q, qd, values: Mapping[str, float],
               band: float = fr.DEFAULT_ZERO_VELOCITY_BAND):
        """Friction torque [N*m] of this effect (continuous across qd = 0, zero at rest)."""
        wp, wn = fr.branch_weights(qd, band)
        pos = eval_branch(self.branch(values, +1), q, qd)
        neg = eval_branch(self.branch(values, -1), q, qd)
        return wp * pos + wn * neg

    def regressor(self, ctx: RegressorContext, j: int, values: Mapping[str, float]):
        """Columns d(tau_f)/d(p) for each linear parameter p (nonlinear ones held)."""
        q, qd = ctx.q[:, j], ctx.qd[:, j]
        cols = {}
        for name in self.parameter_names(values):
            base = name[:-4] if name.endswith(SUFFIXES) else name
            if base in self.nonlinear:
                continue
            unit = {k: (v if _base(k) in self.nonlinear else 0.0) for k, v in values.items()}
            unit[name] = 1.0
            cols[name] = self.torque(q, qd, unit, ctx.band)
        return cols


def _base(name: str) -> str:
    return name[:-4] if name.endswith(SUFFIXES) else name


def _coulomb(s, fc):
    return Branch({"one": s * fc})


def _viscous(s, fv):
    return Branch({"qd": fv})


def _stribeck(s, fs_minus_fc, vs):
    return Branch({}, ((s * fs_minus_fc, 1.0 / vs ** 2),))


def _ripple(s, b1, b2, b3, b4):
    return Branch({"sin": b1, "cos": b2, "sin2": b3, "cos2": b4})


def _eq17(s, a, b, c, d, e, f, g, h):
    return Branch({"qd": a, "one": b, "sin": e, "cos": f, "sin2": g, "cos2": h}, ((c, d),))


NM, NMS, RAD_S, KGM2 = "N.m", "N.m.s/rad", "rad/s", "kg.m2"
NAN = float("nan")


# -- the diagnosis report's words, per effect (see Diagnosis) ----------------------------------
def _ripple_finding(p, d, fmt):
    a1, a2 = d.get("amplitude_1q", 0.0), d.get("amplitude_2q", 0.0)
    main, other = ((a2, "2q"), (a1, "1q")) if a2 >= a1 else ((a1, "1q"), (a2, "2q"))
    what = (f"position-dependent torque ripple, {fmt(main[0], 'N·m')} at {main[1]} "
            f"({fmt(other[0], 'N·m')} at {other[1]})")
    if main[1] == "1q":
        what += " — 1q-periodic, which is also what a link mass/COM error looks like"
    return what


def _payload_parameters(p, unc, fmt, pm):
    c = p["com"]
    cu = [unc.get(f"com[{i}]", NAN) for i in range(3)]
    return (f"{pm('mass')}, com = ({', '.join(fmt(x) for x in c)}) ± "
            f"({', '.join(fmt(x) for x in cu)}) m")

EFFECTS: dict[str, Effect] = {}


def register(effect: Effect) -> Effect:
    EFFECTS[effect.name] = effect
    return effect


register(FrictionEffect(
    "coulomb_friction", ("fc",), {"fc": NM}, "Coulomb friction fc*sgn(qd)",
    directional=True, law=_coulomb, default={"fc": 0.0},
    diagnosis=Diagnosis(
        "linear_friction", nonnegative=("fc",), simpler_than=("stribeck_friction", "friction_drift"),
        changes=("fc",),
        finding=lambda p, d, fmt: (f"Coulomb friction missing, "
                                   f"{fmt(d.get('change_fc', p.get('fc', NAN)), 'N·m')}"),
        parameters=lambda p, unc, fmt, pm: (pm("fc") if "fc" in p
                                            else f"fc = {fmt(p['fc_pos'])}/{fmt(p['fc_neg'])} N·m"))))
register(FrictionEffect(
    "viscous_friction", ("fv",), {"fv": NMS}, "viscous friction fv*qd",
    directional=True, law=_viscous, default={"fv": 0.0},
    diagnosis=Diagnosis(
        "linear_friction", nonnegative=("fv",), changes=("fv",),
        finding=lambda p, d, fmt: (f"viscous friction missing, "
                                   f"{fmt(d.get('change_fv', p.get('fv', NAN)), 'N·m·s/rad')}"),
        parameters=lambda p, unc, fmt, pm: (pm("fv") if "fv" in p
                                            else f"fv = {fmt(p['fv_pos'])}/{fmt(p['fv_neg'])} N·m·s/rad"))))
register(FrictionEffect(
    "stribeck_friction", ("fs_minus_fc", "vs"), {"fs_minus_fc": NM, "vs": RAD_S},
    "extra static friction (fs-fc)*exp(-(qd/vs)^2)*sgn(qd)", directional=True,
    nonlinear=("vs",), law=_stribeck, bounds={"vs": (1e-6, 1e3)},
    default={"fs_minus_fc": 0.0, "vs": 0.05},
    diagnosis=Diagnosis(
        "stribeck",
        motions=(Motion(20, "sweep {j} slowly through zero velocity and at several constant speeds",
                        ("coulomb_friction", "viscous_friction")),),
        finding=lambda p, d, fmt: (f"low-speed (Stribeck) friction, "
                                   f"fs−fc = {fmt(p['fs_minus_fc'], 'N·m')} "
                                   f"below vs = {fmt(p['vs'], 'rad/s')}"),
        parameters=lambda p, unc, fmt, pm: f"{pm('fs_minus_fc')}, {pm('vs')}")))
register(FrictionEffect(
    "position_ripple", ("b1", "b2", "b3", "b4"), {k: NM for k in ("b1", "b2", "b3", "b4")},
    "position-dependent friction b1 sin q + b2 cos q + b3 sin 2q + b4 cos 2q (eq. 14)",
    directional=True, law=_ripple, default={k: 0.0 for k in ("b1", "b2", "b3", "b4")},
    diagnosis=Diagnosis(
        "linear_friction", varies_with="q",
        amplitudes=(("amplitude_1q", ("b1", "b2")), ("amplitude_2q", ("b3", "b4"))),
        motions=(Motion(60, "move {j} over its whole range at a constant speed, in both directions"),),
        finding=_ripple_finding,
        parameters=lambda p, unc, fmt, pm: ", ".join(pm(k) for k in ("b1", "b2", "b3", "b4") if k in p))))
register(FrictionEffect(
    "stribeck_fourier", tuple("abcdefgh"),
    {"a": NMS, "b": NM, "c": NM, "d": "s2/rad2", "e": NM, "f": NM, "g": NM, "h": NM},
    "the paper's eq. 17 per direction: a qd + b + c exp(-d qd^2) + e sin q + f cos q"
    " + g sin 2q + h cos 2q", directional=True, nonlinear=("d",), law=_eq17,
    bounds={"d": (0.0, 1e6)}, default={k: 0.0 for k in "abcdefgh"}))


# ---------------------------------------------------------------------------
# Stick-slip friction with an internal state: the plant's truth only
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class StickSlipFriction(Effect):
    """LuGre friction (Canudas de Wit, Olsson, Astrom & Lischinsky, IEEE TAC 40(3), 1995).

    A bristle deflection z [rad] per joint carries the stiction:

        g(qd)  = fc + (fs - fc) exp(-(qd/vs)^2)            Stribeck curve [N*m]
        dz/dt  = qd - sigma0 |qd| z / g(qd)
        tau_f  = sigma0 z + sigma1 dz/dt + fv qd

    Why LuGre rather than Karnopp: Karnopp's stick test needs the net torque on
    the joint *without* friction, i.e. the coupled multi-joint forward dynamics
    solved for the friction that zeroes the acceleration of every stuck joint at
    once (an LCP in DART terms). LuGre only needs a state the plant's own
    integrator carries next to (q, qd), gives presliding (a held joint deflects
    by at most fs/sigma0 and then stops), breakaway at fs, the Stribeck drop and
    stick-slip, and never evaluates sgn(qd) or a zero-velocity band.

    ``plant_only``: the observer's friction basis (effects.BASIS) is a function
    of (q, qd) only, so it cannot evaluate a law with a state. ``load_model``
    accepts the entry and keeps it in ``ArmModel.plant_only_friction``; the
    observer's ``friction_torque`` (and the compiled kernel) never include it.
    """

    def apply(self, parts: ModelParts, idx, values) -> None:
        parts.plant_only[idx[0]].append((self, values))
        parts.notes.append(f"{self.name} is plant-only (not in the observer's friction)")

    def check_values(self, values: dict, where: str) -> None:
        super().check_values(values, where)
        if values["fs"] < values["fc"]:
            raise ModelError(f"{where}: effect '{self.name}' needs fs >= fc (breakaway at least the "
                             f"Coulomb level), got fs = {values['fs']}, fc = {values['fc']}")

    @staticmethod
    def stribeck(qd, values):
        """g(qd) [N*m]: the steady-state sliding friction without the viscous part."""
        fc, fs, vs = values["fc"], values["fs"], values["vs"]
        return fc + (fs - fc) * np.exp(-(np.asarray(qd, float) / vs) ** 2)

    def bristle_rate(self, z, qd, values):
        """dz/dt [rad/s]."""
        qd = np.asarray(qd, float)
        return qd - values["sigma0"] * np.abs(qd) * z / self.stribeck(qd, values)

    def torque(self, z, qd, values):
        """tau_f [N*m] at bristle state z and velocity qd (no position dependence)."""
        qd = np.asarray(qd, float)
        return values["sigma0"] * z + values["sigma1"] * self.bristle_rate(z, qd, values) + values["fv"] * qd

    def regressor(self, ctx: RegressorContext, j: int, values):
        raise ModelError(f"effect '{self.name}' is plant-only (a LuGre law with a bristle state): it "
                         "has no regressor in the observer's friction basis; identification and diagnosis "
                         "cannot fit it")


register(StickSlipFriction(
    "lugre_friction", ("fc", "fs", "vs", "sigma0", "sigma1", "fv"),
    {"fc": NM, "fs": NM, "vs": RAD_S, "sigma0": "N.m/rad", "sigma1": NMS, "fv": NMS},
    "stick-slip (LuGre): bristle state z, dz/dt = qd - sigma0 |qd| z / g(qd), "
    "g = fc + (fs - fc) exp(-(qd/vs)^2), tau_f = sigma0 z + sigma1 dz/dt + fv qd; plant-only",
    nonlinear=("vs", "sigma0", "sigma1"), plant_only=True,
    bounds={"fc": (0.0, 1e4), "fs": (1e-9, 1e4), "vs": (1e-6, 1e3), "sigma0": (1e-3, 1e9),
            "sigma1": (0.0, 1e7), "fv": (0.0, 1e5)},
    default={"fc": 1.0, "fs": 1.0, "vs": 0.05, "sigma0": 1e4, "sigma1": 0.0, "fv": 0.0}))


# ---------------------------------------------------------------------------
# Motor/gear cogging: a position-periodic torque at many periods per joint turn; the plant's truth only
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class CoggingTorque(Effect):
    """Cogging torque of a motor and gear, tau = amplitude * sin(periods * q + phase) [N*m].

    Permanent-magnet motors pull towards their detent positions, and the gear's tooth
    meshing repeats once per tooth: seen at the joint, a conservative torque with
    ``periods`` (magnet poles x gear ratio / a common factor, tooth count, ...) periods
    per joint turn. It does no work over a closed path (mean power ~ 0): it is not
    friction, and no effect of the observer's vocabulary has 10+ periods per turn.

    ``plant_only``: the plant adds it to the joint's torque losses (with the friction
    switch); ``load_model`` keeps it in ``ArmModel.plant_only_friction``; the observer,
    identification and diagnosis never model it (diagnosis reports it as unexplained).
    """

    def apply(self, parts: ModelParts, idx, values) -> None:
        parts.plant_only[idx[0]].append((self, values))
        parts.notes.append(f"{self.name} is plant-only (not in the observer's model)")

    @staticmethod
    def position_torque(q, values):
        """tau [N*m] at joint angle q [rad] (the sign convention of tau_f: it opposes the drive)."""
        return values["amplitude"] * np.sin(values["periods"] * np.asarray(q, float) + values["phase"])

    def regressor(self, ctx: RegressorContext, j: int, values):
        raise ModelError(f"effect '{self.name}' is plant-only (cogging at many periods per turn): "
                         "identification and diagnosis cannot fit it")


register(CoggingTorque(
    "cogging_torque", ("amplitude", "periods", "phase"), {"amplitude": NM, "periods": "1", "phase": "rad"},
    "motor/gear cogging amplitude*sin(periods*q + phase), periods per joint turn; plant-only",
    nonlinear=("periods", "phase"), plant_only=True,
    bounds={"amplitude": (0.0, 1e4), "periods": (1.0, 1e4)},
    default={"amplitude": 0.0, "periods": 50.0, "phase": 0.0}))


# ---------------------------------------------------------------------------
# Other effects
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class RotorInertia(Effect):
    def apply(self, parts: ModelParts, idx, values) -> None:
        parts.rotor_inertia[idx[0]] += values["inertia"]

    def regressor(self, ctx: RegressorContext, j: int, values):
        return {"inertia": ctx.qdd[:, j]}


@dataclass(frozen=True)
class Payload(Effect):
    """A point mass rigidly attached to the last moving link.

    ``com`` is in the frame of the child link of the last movable joint.
    """

    def apply(self, parts: ModelParts, idx, values) -> None:
        parts.payload = (values["mass"], values["com"])

    def validate(self, parameters, where):
        if not isinstance(parameters, Mapping):
            raise ModelError(f"{where}: 'parameters' must be an object")
        unknown = sorted(set(parameters) - {"mass", "com"})
        if unknown:
            raise ModelError(f"{where}: unknown parameter(s) {unknown} for effect 'payload'")
        if "mass" not in parameters or "com" not in parameters:
            raise ModelError(f"{where}: effect 'payload' needs 'mass' and 'com'")
        mass = self._value(parameters["mass"], "mass", where)
        if mass < 0:
            raise ModelError(f"{where}: payload mass must be >= 0, got {mass}")
        com = parameters["com"]
        if not isinstance(com, (list, tuple)) or len(com) != 3:
            raise ModelError(f"{where}: payload 'com' must be a list of 3 numbers [m]")
        return {"mass": mass, "com": [self._value(c, "com", where) for c in com]}

    def regressor(self, ctx: RegressorContext, j: int, values):
        """Columns for (mass, m*cx, m*cy, m*cz) of every joint at once: (N, n) each."""
        Y = ctx.payload_regressor()  # (N, n, 10): m, mc(3), I(6)
        return {"mass": Y[:, :, 0], "m_cx": Y[:, :, 1], "m_cy": Y[:, :, 2], "m_cz": Y[:, :, 3]}


@dataclass(frozen=True)
class Measurement(Effect):
    """How the measured torque differs from the drive torque (``target``: the ModelParts field)."""

    target: str = ""

    def apply(self, parts: ModelParts, idx, values) -> None:
        getattr(parts, self.target)[idx] = values[self.params[0]]

    def regressor(self, ctx: RegressorContext, j: int, values):
        if self.name == "torque_offset":
            return {"offset": np.ones(len(ctx.q))}
        if self.name == "torque_scale":   # d(scale*tau)/d(scale) at scale = 1
            return {"scale": ctx.tau_model[:, j]}
        if self.name == "time_delay":     # tau(t - delay) ~ tau - delay * dtau/dt
            return {"delay": -ctx.tau_model_rate[:, j]}
        raise KeyError(self.name)


register(RotorInertia(
    "rotor_inertia", ("inertia",), {"inertia": KGM2},
    "reflected rotor inertia added to M's diagonal", kind="inertia",
    bounds={"inertia": (0.0, 1e4)}, default={"inertia": 0.0},
    diagnosis=Diagnosis(
        "rotor_inertia", changes=("inertia",),
        motions=(Motion(50, "accelerate {j} quickly at low gravity load, and hold poses with different "
                            "gravity load",
                        ("torque_scale",)),),
        finding=lambda p, d, fmt: (f"unmodelled (rotor) inertia, "
                                   f"{fmt(d.get('change_inertia', NAN), 'kg·m²')}"),
        parameters=lambda p, unc, fmt, pm: f"total {pm('inertia')}")))
register(Payload(
    "payload", ("mass", "com"), {"mass": "kg", "com": "m"},
    "point mass on the last link (com in that link's frame)", scope="arm", kind="payload",
    default={"mass": 0.0},
    diagnosis=Diagnosis(
        "payload", per_joint=False,
        motions=(Motion(40, "move the wrist joints and hold several poses, so that the payload's gravity and "
                            "inertia show on other joints than {j}"),),
        finding=lambda p, d, fmt: (f"payload on the last link, {fmt(p['mass'], 'kg')} at com "
                                   f"({', '.join(fmt(x) for x in p['com'])}) m"),
        parameters=_payload_parameters)))
register(Measurement(
    "torque_offset", ("offset",), {"offset": NM}, "measured torque = torque + offset",
    kind="measurement", target="torque_offset", default={"offset": 0.0},
    diagnosis=Diagnosis(
        "offset", changes=("offset",),
        motions=(Motion(10, "move {j} through both velocity directions (qd must change sign)",
                        ("coulomb_friction", "stribeck_friction")),),
        finding=lambda p, d, fmt: (f"torque measurement offset, "
                                   f"{fmt(d.get('change_offset', p['offset']), 'N·m')}"),
        parameters=lambda p, unc, fmt, pm: pm("offset"))))
register(Measurement(
    "torque_scale", ("scale",), {"scale": "1"}, "measured torque = scale * torque",
    kind="measurement", target="torque_scale", bounds={"scale": (1e-3, 1e3)}, default={"scale": 1.0},
    diagnosis=Diagnosis(
        "scale", changes=("scale",),
        motions=(Motion(30, "move {j} at several constant speeds under different loads/poses, so that its "
                            "speed varies independently of its torque",
                        ("viscous_friction", "coulomb_friction")),),
        finding=lambda p, d, fmt: (f"torque gain error, measured = {p['scale']:.4g} × model torque (a "
                                   f"sensor/drive gain, or link inertial parameters off by about that factor)"),
        parameters=lambda p, unc, fmt, pm: pm("scale"))))
def _delay_finding(p, d, fmt):
    ms = fmt(abs(p["delay"]) * 1e3, "ms")
    return (f"torque measurement lags the motion by {ms}" if p["delay"] >= 0
            else f"measured motion lags the torque by {ms} (the encoders' signal is late)")


register(Measurement(
    "time_delay", ("delay",), {"delay": "s"},
    "measured torque lags the motion by delay (delay < 0: the measured motion lags the torque by -delay)",
    kind="measurement", target="time_delay", compiled=False, bounds={"delay": (-10.0, 10.0)}, default={"delay": 0.0},
    diagnosis=Diagnosis(
        "delay", per_joint=False, equivalent_to=("torque_lag",),
        motions=(Motion(70, "excite with faster motion (higher harmonics), where a lag and an inertia "
                            "differ"),),
        finding=_delay_finding,
        parameters=lambda p, unc, fmt, pm: (f"delay = {fmt(p['delay'] * 1e3)} ± "
                                            f"{fmt(unc.get('delay', NAN) * 1e3)} ms"),
        equivalence=lambda p, fmt: (f"on this motion equally a first-order lag of the torque signal, time "
                                    f"constant {fmt(p['delay'] * 1e3, 'ms')}: delay ≡ lag at low frequency, "
                                    f"both tau − T·dtau/dt to first order" if p["delay"] > 0 else ""))))


# ---------------------------------------------------------------------------
# Friction of (qd, tau, t): the joint's transmitted torque, the time since the recording's start
# (signal_friction.py: the laws; the observer's numpy step evaluates them, the kernel does not)
# ---------------------------------------------------------------------------
from .signal_friction import FrictionDrift, LoadDependentFriction  # noqa: E402  (needs the classes above)

register(LoadDependentFriction(
    "load_dependent_friction", ("mu",), {"mu": "1"},
    "friction growing with the transmitted torque, mu*|tau_j|*sgn(qd) (tau_j: the joint's measured "
    "torque; gearbox/harmonic-drive losses)", compiled=False, default={"mu": 0.0},
    diagnosis=Diagnosis(
        "load_friction", nonnegative=("mu",), changes=("mu",),
        motions=(Motion(25, "move {j} at the same speeds under different gravity loads, both raising and "
                            "lowering them (torque and velocity of opposite signs): load-dependent friction "
                            "grows with |torque| whatever its sign, a gain error follows the signed torque, "
                            "viscous friction the speed only",
                        ("torque_scale", "viscous_friction", "coulomb_friction", "rotor_inertia")),),
        finding=lambda p, d, fmt: (f"load-dependent (gearbox) friction, mu = {p['mu']:.3g}: friction grows "
                                   f"by {100 * p['mu']:.3g} % of the torque the joint transmits"),
        parameters=lambda p, unc, fmt, pm: pm("mu"))))
register(FrictionDrift(
    "friction_drift", ("fc_start", "fc_end", "time_constant"),
    {"fc_start": NM, "fc_end": NM, "time_constant": "s"},
    "Coulomb level relaxing with time, [fc_end + (fc_start - fc_end) exp(-t/time_constant)]*sgn(qd), "
    "t since the recording's start (joints warming up)", nonlinear=("time_constant",), compiled=False,
    default={"fc_start": 0.0, "fc_end": 0.0, "time_constant": 60.0},
    diagnosis=Diagnosis(
        "drift", nonnegative=("fc_start", "fc_end"), varies_with="t",
        motions=(Motion(15, "record longer, or repeat the same trajectory later (minutes apart): a drifting "
                            "level changes between repeats, a constant one does not",
                        ("coulomb_friction", "torque_offset", "stribeck_friction")),),
        finding=lambda p, d, fmt: (f"friction drifting in time, Coulomb level {fmt(p['fc_start'], 'N·m')} "
                                   f"at the start → {fmt(p['fc_end'], 'N·m')}, time constant "
                                   f"{fmt(p['time_constant'], 's')}"),
        parameters=lambda p, unc, fmt, pm: f"{pm('fc_start')}, {pm('fc_end')}, {pm('time_constant')}")))


# ---------------------------------------------------------------------------
# A payload picked up or put down during a recording (payload_change.py: the effect, the model after it)
# ---------------------------------------------------------------------------
from .payload_change import PayloadChange  # noqa: E402  (needs the classes above)


def _change_finding(p, d, fmt):
    m = p["mass"]
    lo, hi = d.get("time_ci95", (NAN, NAN))
    half = max(p["time"] - lo, hi - p["time"]) if np.isfinite(lo) and np.isfinite(hi) else NAN
    return (f"payload {'picked up' if m > 0 else 'put down'} at t = {p['time']:.5g} s (± {fmt(half, 's')}) "
            f"since the recording's start: {fmt(abs(m), 'kg')} at com ({', '.join(fmt(x) for x in p['com'])}) m on "
            f"the last link (before {fmt(d.get('mass_before', NAN), 'kg')}, after "
            f"{fmt(d.get('mass_after', NAN), 'kg')})")


register(PayloadChange(
    "payload_change", ("mass", "com", "time"), {"mass": "kg", "com": "m", "time": "s"},
    "point mass added to (mass > 0, picked up) or removed from (mass < 0, put down) the last link at time "
    "[s] since the recording's start (com in that link's frame)", scope="arm", kind="payload", compiled=False,
    default={"mass": 0.0, "com": [0.0, 0.0, 0.0], "time": 0.0},
    diagnosis=Diagnosis(
        "payload_change", per_joint=False, varies_with="t",
        motions=(Motion(42, "keep the motion the same before and after the pick-up/put-down (or record each "
                            "load separately): a change in time and a constant load, offset or drift then "
                            "differ on both sides", ("payload", "torque_offset", "friction_drift")),),
        finding=_change_finding,
        parameters=lambda p, unc, fmt, pm: (f"{pm('mass')}, com = ({', '.join(fmt(x) for x in p['com'])}) m, "
                                            f"{pm('time')}"))))


@dataclass(frozen=True)
class LinkInertial(Effect):
    """The corrected inertial of the child link of ``joint`` (it replaces the URDF's <inertial>).

    ``mass`` [kg] and ``com`` [m, 3] (the COM in the link's frame) are the corrected totals;
    ``inertia`` [kg*m^2, 6: ixx ixy ixz iyy iyz izz] is about the COM, axes parallel to the link
    frame (URDF's convention, with URDF's ``rpy`` of <inertial> already applied); when omitted the
    URDF's inertia about the COM is kept. The body must be physically consistent (mass > 0,
    inertia positive definite, triangle inequalities): :mod:`.inertials`. Only this link's share of
    a body that pinocchio merged from fixed-joint children is replaced (dynamics.RigidBodyModel).
    """

    def apply(self, parts: ModelParts, idx, values) -> None:
        parts.link_inertials[idx[0]] = (values["mass"], list(values["com"]), values.get("inertia"))

    def validate(self, parameters, where):
        from .inertials import inertia_matrix, physical_problem
        if not isinstance(parameters, Mapping):
            raise ModelError(f"{where}: 'parameters' must be an object")
        unknown = sorted(set(parameters) - {"mass", "com", "inertia"})
        if unknown:
            raise ModelError(f"{where}: unknown parameter(s) {unknown} for effect 'link_inertial' "
                             "(expected mass, com, inertia)")
        if "mass" not in parameters or "com" not in parameters:
            raise ModelError(f"{where}: effect 'link_inertial' needs 'mass' [kg] and 'com' [m, 3]")
        out = {"mass": self._value(parameters["mass"], "mass", where)}
        for key, size in (("com", 3), ("inertia", 6)):
            v = parameters.get(key)
            if v is None and key == "inertia":
                continue
            if not isinstance(v, (list, tuple)) or len(v) != size:
                raise ModelError(f"{where}: link_inertial '{key}' must be a list of {size} numbers")
            out[key] = [self._value(x, key, where) for x in v]
        I = inertia_matrix(out["inertia"]) if "inertia" in out else np.eye(3)
        why = physical_problem(out["mass"], out["com"], I)
        if why:
            raise ModelError(f"{where}: link_inertial is not a physical rigid body: {why}")
        return out

    def regressor(self, ctx: RegressorContext, j: int, values):
        """Columns d(tau)/d(pi) of the link's 10 inertial parameters (pinocchio's order), (N, n) each."""
        Y = ctx.body_regressor(j)
        return {k: Y[:, :, i] for i, k in enumerate(("m", "mcx", "mcy", "mcz", "Ixx", "Ixy", "Iyy", "Ixz",
                                                     "Iyz", "Izz"))}


def _resolved_text(r, fmt) -> str:
    """What a link's fit resolves (harness/diagnosis/inertial.resolved_change), in words: a mass and a COM
    shift only where their 95 % intervals exclude no change, else the first moment m·c the torques see."""
    m, h, c = r["mass"], r["first_moment"], r["com"]

    def vec(x, k=1.0):
        return "(" + ", ".join(fmt(v * k) for v in x) + ")"
    moment = (f"first moment m·c changed by {vec(h['change'])} ± {vec([1.96 * s for s in h['std']])} kg·m")
    if m["resolved"] and c["resolved"]:
        return (f"{r['link']}: mass {m['change']:+.3g} ± {1.96 * m['std']:.2g} kg, COM shifted by "
                f"{vec(c['change'], 1e3)} ± {vec([1.96 * s for s in c['std']], 1e3)} mm")
    if m["resolved"]:
        return f"{r['link']}: mass {m['change']:+.3g} ± {1.96 * m['std']:.2g} kg (COM not resolved), {moment}"
    if h["resolved"]:
        return (f"{r['link']}: {moment} (mass and COM not separately resolved: mass change "
                f"{m['change']:+.2g} ± {1.96 * m['std']:.2g} kg)")
    return f"{r['link']}: no change of its mass or first moment resolved (only its higher base parameters)"


def _link_finding(p, d, fmt):
    if "links" in d:                               # the whole arm at once (rigid-body identification)
        moved = [x for x in d["links"].values() if "resolved" in x
                 and (x["resolved"]["mass"]["resolved"] or x["resolved"]["first_moment"]["resolved"])]
        per = "; ".join(_resolved_text(x["resolved"], fmt) for x in moved)
        bp = d.get("base_parameters")
        base = ""
        if bp:
            top = bp["resolved"][:3]
            base = (f"{len(bp['resolved'])} of the {bp['count']} base parameters the motion excites changed"
                    + (": " + "; ".join(f"{b['expression']} {b['change']:+.3g} ± {1.96 * b['std']:.2g} {b['unit']}"
                                        for b in top) if top else ""))
        body = "; ".join(x for x in (base, per and f"of single links, {per}") if x) or "no change resolved"
        return f"rigid-body parameters of the arm (every link at once): {body}"
    if "resolved" in d:
        return f"link inertial of {_resolved_text(d['resolved'], fmt)}"
    dc = d.get("change_com", [NAN] * 3)
    return (f"link mass/COM of {d.get('link', 'its child link')} off by {fmt(d.get('change_mass', NAN), 'kg')} "
            f"({d.get('change_mass_percent', NAN):+.0f} %), COM shifted by "
            f"({', '.join(fmt(x * 1e3) for x in dc)}) mm")


def _link_parameters(p, unc, fmt, pm):
    if "mass" not in p:                            # the whole arm: "<joint>.mass", "<joint>.com", ...
        joints = [k[:-5] for k in p if k.endswith(".mass")]
        return "; ".join(f"{j}: mass = {fmt(p[j + '.mass'])} ± {fmt(unc.get(j + '.mass', NAN))} kg, com = ("
                         + ", ".join(fmt(x) for x in p[j + ".com"]) + ") m" for j in joints)
    inertia = p.get("inertia")
    return (f"{pm('mass')}, com = ({', '.join(fmt(x) for x in p['com'])}) m"
            + (f", inertia about the COM = ({', '.join(fmt(x) for x in inertia)}) kg·m²" if inertia else ""))


register(LinkInertial(
    "link_inertial", ("mass", "com", "inertia"), {"mass": "kg", "com": "m", "inertia": KGM2},
    "the child link's inertial: mass, com (link frame), inertia about the COM (link-frame axes)",
    kind="inertia", default={},
    diagnosis=Diagnosis(
        "link_inertial", changes=("mass",), varies_with="q",
        motions=(Motion(35, "hold several poses and move {j} and the joints beyond it independently (their "
                            "relative angles varied under gravity), so that the candidate links' gravity and "
                            "inertia torques differ", ("link_inertial",)),
                 Motion(45, "hold poses with different gravity load and accelerate {j}: a link inertial changes "
                            "the torques of every joint before the link, a gain or ripple only its own",
                        ("position_ripple", "torque_scale", "payload"))),
        finding=_link_finding, parameters=_link_parameters)))


def get(name: str, where: str = "parameter file") -> Effect:
    try:
        return EFFECTS[name]
    except KeyError:
        raise ModelError(f"{where}: unknown effect '{name}' (known: {', '.join(EFFECTS)})") from None


# ---------------------------------------------------------------------------
# Sensing errors: the encoders' angle and the torque signal (sensing.py: the measurement models; the
# observer's numpy step corrects them, the kernel does not)
# ---------------------------------------------------------------------------
from .sensing import JointCompliance, JointOffset, TorqueLag  # noqa: E402  (needs the classes above)

#: what tells an encoder offset, a compliance and a link inertial apart (they all bend the gravity torques)
_SENSING_MOTIONS = (
    Motion(32, "hold {j} at the same angles under different loads (another payload, or the joints beyond it "
               "folded differently): an encoder offset shifts the angle by the same amount at every load, a "
               "compliance by an amount proportional to the joint's torque", ("joint_offset", "joint_compliance")),
    Motion(34, "hold poses where {j}'s own gravity torque is small but the links beyond it are loaded, and "
               "poses where it is large: a compliance deflects in proportion to {j}'s torque, a link inertial "
               "changes the gravity torques of the joints before that link at any load of {j}",
           ("link_inertial", "payload", "torque_scale")),
    Motion(36, "move {j} alone over its range with the other joints held: an encoder offset shifts the whole "
               "gravity pattern of the joints before and at {j} along q[{j}], a link inertial scales it",
           ("link_inertial", "torque_offset", "position_ripple")),
)

register(JointOffset(
    "joint_offset", ("offset",), {"offset": "rad"}, "encoder zero error: measured angle = angle + offset",
    kind="measurement", field="offset", nonlinear=("offset",), compiled=False,
    bounds={"offset": (-math.pi, math.pi)}, default={"offset": 0.0},
    diagnosis=Diagnosis(
        "joint_offset", changes=("offset",), varies_with="q", motions=_SENSING_MOTIONS,
        finding=lambda p, d, fmt: (f"encoder zero offset, the measured angle is "
                                   f"{fmt(d.get('change_offset', p['offset']), 'rad')} "
                                   f"({fmt(math.degrees(d.get('change_offset', p['offset'])), '°')}) off the "
                                   f"true one: it bends the gravity torques of this joint and the joints before it"),
        parameters=lambda p, unc, fmt, pm: pm("offset"))))
register(JointCompliance(
    "joint_compliance", ("stiffness",), {"stiffness": "N.m/rad"},
    "compliant transmission seen by a motor-side encoder: measured angle = angle + joint torque / stiffness",
    kind="measurement", field="compliance", nonlinear=("stiffness",), compiled=False,
    bounds={"stiffness": (1e-9, 1e12)}, default={"stiffness": 1e12},   # rigid to 1e-10 rad per N·m (JSON has no inf)
    diagnosis=Diagnosis(
        "joint_compliance", varies_with="tau", motions=_SENSING_MOTIONS,
        finding=lambda p, d, fmt: (f"compliant transmission behind the encoder, stiffness "
                                   f"{fmt(p['stiffness'], 'N·m/rad')}: the measured angle is off the link's by "
                                   f"the joint torque / stiffness, up to {fmt(d.get('deflection_max', NAN), 'rad')} "
                                   f"here (it grows with the torque; an encoder offset would not)"),
        parameters=lambda p, unc, fmt, pm: pm("stiffness"))))
register(TorqueLag(
    "torque_lag", ("time_constant",), {"time_constant": "s"},
    "first-order lag of the torque signal: measured torque = 1/(time_constant s + 1) torque",
    kind="measurement", field="lag", nonlinear=("time_constant",), compiled=False,
    bounds={"time_constant": (0.0, 10.0)}, default={"time_constant": 0.0},
    diagnosis=Diagnosis(
        "lag", per_joint=False,
        motions=(Motion(68, "excite with faster motion (higher harmonics): a lag attenuates and shifts the torque "
                            "by a frequency-dependent phase, a delay shifts it by the same time at every frequency",
                        ("time_delay",)),),
        finding=lambda p, d, fmt: (f"torque signal lags through a first-order filter, time constant "
                                   f"{fmt(p['time_constant'] * 1e3, 'ms')}"),
        parameters=lambda p, unc, fmt, pm: (f"time_constant = {fmt(p['time_constant'] * 1e3)} ± "
                                            f"{fmt(unc.get('time_constant', NAN) * 1e3)} ms"))))
