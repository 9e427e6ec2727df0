"""The one parameter-file format: named physical effects per joint + observer settings.

    {
      "format": "cobot-observer-params", "version": 1,
      "robot": "cobot6r",                       # optional, informative
      "joints": ["j1", ...],                    # optional; must match the URDF
      "effects": [{"effect": "coulomb_friction", "joint": "j1",
                   "parameters": {"fc": 1.2}}, ...],
      "observer": {"type": "momentum", "K_r": 25, "K": 0.95, "filter_tau": 0.05,
                   "thresholds": {"j1": 7.0, ...}, "contact_thresholds": null,
                   "friction_compensation": true, "zero_velocity_band": 0.01,
                   "friction_velocity": "raw", "standstill_margin": "auto",
                   "standstill_velocity": 0.05}
    }

JSON or TOML (same structure). Per-joint observer values may be a number
(all joints), a list in joint order, or an object keyed by joint name.
Unknown top-level keys are kept (``extra``) so tools can round-trip notes.
"""
from __future__ import annotations

import copy
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from . import effects as fx
from .errors import ModelError

FORMAT = "cobot-observer-params"
VERSION = 1

#: observer types (observer.type): "momentum" = the first-order momentum observer (eq. 13/20),
#: "kalman" = the Kalman momentum observer (observer_kalman.py; Wahrburg et al. 2018)
OBSERVER_TYPES = ("momentum", "kalman")

OBSERVER_DEFAULTS: dict[str, Any] = {
    "type": "momentum",           # one of OBSERVER_TYPES
    "K_r": 25.0,                  # observer gain [1/s] (paper: 25)
    "K": 0.95,                    # proportional gain of eq. 13/20 (paper: 0.95)
    "filter_tau": 0.05,           # prefilter time constant [s] (paper eq. 19)
    "thresholds": 7.0,            # collision threshold on |r| [N*m]
    "contact_thresholds": None,   # lower "contact" level [N*m]; None = half the threshold
    "friction_compensation": True,
    "zero_velocity_band": 0.01,   # [rad/s] see friction.direction_weight
    "friction_velocity": "raw",   # evaluate friction on "raw" or "filtered" qd
    "standstill_margin": "auto",  # [N*m] added to thresholds at rest; "auto" = static friction level
    "standstill_velocity": 0.05,  # [rad/s] below this the margin fades in (linearly to |qd| = 0)
    "standstill_position_tolerance": 0.001,  # [rad] a joint further from its command (or from
                                  # where it came to rest) is not at rest: no widening
    "standstill_command_tolerance": 0.005,  # [rad] with command inputs: further from q_d = pinned,
                                  # not at rest (stiction alone holds a servo error below it)
    "standstill_dwell": 0.5,      # [s] without a command, widen only after this long at rest
    "hold_time": 0.5,             # [s] a raised collision flag drops this long after |r| < contact level
    "contact_release_time": 0.05,  # [s] a contact episode ends this long after |r| <= its release level
    "stale_input_time": 1.0,      # [s] q, qd, tau bit-identical this long while time advances: a fault
                                  # (a frozen sensor or master); 0 = no check
    "rest_bias_time": 0.0,        # [s] rest bias (rest_bias.py): time constant of the residual's rest
                                  # level while a joint holds a pose; 0 = off
    "rest_bias_limit": None,      # [N*m] per joint: the most the rest bias absorbs; None = the thresholds
    "tcp_frame": None,            # frame for the contact-force estimate; None = last frame of the URDF
    "force_estimate": True,       # compute F_hat = (J_v^T)^+ r at tcp_frame
    # Kalman observer only (observer_kalman.py), per joint:
    "kalman_torque_noise": 1.0,   # [N*m] std of the per-sample torque noise (process noise on p)
    "kalman_momentum_noise": 0.01,  # [N*m*s] std of the per-sample momentum measurement M qd
    "kalman_disturbance_intensity": 1e4,  # [N^2*m^2/s] random-walk intensity of the disturbance
}
KALMAN_KEYS = ("kalman_torque_noise", "kalman_momentum_noise", "kalman_disturbance_intensity")
PER_JOINT = ("K_r", "K", "thresholds", "contact_thresholds", "standstill_margin",
             "rest_bias_limit") + KALMAN_KEYS


@dataclass
class EffectEntry:
    effect: str
    joint: str | None
    parameters: dict

    def to_dict(self) -> dict:
        return {"effect": self.effect, "joint": self.joint, "parameters": copy.deepcopy(self.parameters)}


@dataclass
class Params:
    """A parsed, validated parameter file (joint names not yet checked against a URDF)."""

    effects: list[EffectEntry] = field(default_factory=list)
    observer: dict = field(default_factory=lambda: dict(OBSERVER_DEFAULTS))
    joints: list[str] | None = None
    robot: str | None = None
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = {"format": FORMAT, "version": VERSION}
        if self.robot is not None:
            d["robot"] = self.robot
        if self.joints is not None:
            d["joints"] = list(self.joints)
        d["effects"] = [e.to_dict() for e in self.effects]
        d["observer"] = {k: v for k, v in self.observer.items()}
        d.update(copy.deepcopy(self.extra))
        return d

    def copy(self) -> "Params":
        return params_from_dict(self.to_dict(), "params")

    def find(self, effect: str, joint: str | None) -> EffectEntry | None:
        for e in self.effects:
            if e.effect == effect and e.joint == joint:
                return e
        return None

    def set_effect(self, effect: str, joint: str | None, parameters: Mapping) -> None:
        """Add an effect, replacing an existing entry of the same effect and joint."""
        spec = fx.get(effect)
        clean = spec.validate(dict(parameters), f"effect '{effect}' on joint {joint!r}")
        old = self.find(effect, joint)
        if old is not None:
            old.parameters = clean
        else:
            self.effects.append(EffectEntry(effect, joint, clean))


def params_from_dict(d: Any, where: str) -> Params:
    """Validate a decoded parameter file; raise ModelError naming the problem."""
    if not isinstance(d, Mapping):
        raise ModelError(f"{where}: top level must be an object")
    if d.get("format") != FORMAT:
        raise ModelError(f"{where}: 'format' must be \"{FORMAT}\" (got {d.get('format')!r})")
    if d.get("version") != VERSION:
        raise ModelError(f"{where}: unsupported version {d.get('version')!r} (this tool reads {VERSION})")
    joints = d.get("joints")
    if joints is not None and (not isinstance(joints, list) or not all(isinstance(j, str) for j in joints)):
        raise ModelError(f"{where}: 'joints' must be a list of URDF joint names")
    raw_effects = d.get("effects", [])
    if not isinstance(raw_effects, list):
        raise ModelError(f"{where}: 'effects' must be a list")
    entries: list[EffectEntry] = []
    seen = set()
    for i, e in enumerate(raw_effects):
        w = f"{where}: effects[{i}]"
        if not isinstance(e, Mapping) or "effect" not in e:
            raise ModelError(f"{w}: each effect needs an 'effect' name")
        unknown = sorted(set(e) - {"effect", "joint", "parameters", "note"})
        if unknown:
            raise ModelError(f"{w}: unknown key(s) {unknown}")
        spec = fx.get(str(e["effect"]), w)
        joint = e.get("joint")
        if spec.scope == "joint" and not isinstance(joint, str):
            if not (spec.kind == "measurement" and joint is None):
                raise ModelError(f"{w}: effect '{spec.name}' needs a 'joint' (URDF joint name)")
        if spec.scope == "arm" and joint is not None:
            raise ModelError(f"{w}: effect '{spec.name}' acts on the whole arm; 'joint' must be null")
        key = (spec.name, joint)
        if key in seen:
            raise ModelError(f"{w}: effect '{spec.name}' appears twice for joint {joint!r}")
        seen.add(key)
        entries.append(EffectEntry(spec.name, joint, spec.validate(e.get("parameters", {}), w)))
    observer = validate_observer(d.get("observer", {}), f"{where}: observer")
    extra = {k: copy.deepcopy(v) for k, v in d.items()
             if k not in ("format", "version", "robot", "joints", "effects", "observer")}
    return Params(entries, observer, joints, d.get("robot"), extra)


def validate_observer(obs: Any, where: str) -> dict:
    if not isinstance(obs, Mapping):
        raise ModelError(f"{where}: must be an object")
    unknown = sorted(set(obs) - set(OBSERVER_DEFAULTS))
    if unknown:
        raise ModelError(f"{where}: unknown setting(s) {unknown} (known: {list(OBSERVER_DEFAULTS)})")
    out = dict(OBSERVER_DEFAULTS)
    out.update(copy.deepcopy(dict(obs)))
    for key in PER_JOINT:
        v = out[key]
        if (key in ("contact_thresholds", "rest_bias_limit") and v is None) or (key == "standstill_margin"
                                                                             and v == "auto"):
            continue
        vals = v.values() if isinstance(v, Mapping) else (v if isinstance(v, list) else [v])
        for x in vals:
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise ModelError(f"{where}: '{key}' must be finite numbers, got {x!r}")
            if key in ("K_r", "kalman_momentum_noise", "kalman_disturbance_intensity") and x <= 0:
                raise ModelError(f"{where}: {key} must be > 0, got {x}")
            if key != "K_r" and x < 0:
                raise ModelError(f"{where}: '{key}' must be >= 0, got {x}")
    for key in ("filter_tau", "zero_velocity_band", "standstill_velocity", "standstill_position_tolerance",
                "standstill_command_tolerance", "standstill_dwell", "hold_time", "contact_release_time",
                "stale_input_time", "rest_bias_time"):
        x = out[key]
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x < 0:
            raise ModelError(f"{where}: '{key}' must be a number >= 0, got {x!r}")
    if not isinstance(out["friction_compensation"], bool):
        raise ModelError(f"{where}: 'friction_compensation' must be true or false")
    if out["tcp_frame"] is not None and not isinstance(out["tcp_frame"], str):
        raise ModelError(f"{where}: 'tcp_frame' must be a frame name or null")
    if not isinstance(out["force_estimate"], bool):
        raise ModelError(f"{where}: 'force_estimate' must be true or false")
    if out["type"] not in OBSERVER_TYPES:
        raise ModelError(f"{where}: unknown observer type {out['type']!r} (allowed: "
                         f"{', '.join(OBSERVER_TYPES)})")
    if out["friction_velocity"] not in ("raw", "filtered"):
        raise ModelError(f"{where}: 'friction_velocity' must be \"raw\" or \"filtered\"")
    return out


def per_joint(value: Any, joint_names: list[str], key: str, where: str = "observer") -> list[float]:
    """Expand a number / list / {joint: value} observer setting to a list in joint order."""
    n = len(joint_names)
    if isinstance(value, Mapping):
        missing = [j for j in joint_names if j not in value]
        extra = [j for j in value if j not in joint_names]
        if extra:
            raise ModelError(f"{where}: '{key}' names unknown joint(s) {extra}")
        if missing:
            raise ModelError(f"{where}: '{key}' has no value for joint(s) {missing}")
        return [float(value[j]) for j in joint_names]
    if isinstance(value, list):
        if len(value) != n:
            raise ModelError(f"{where}: '{key}' has {len(value)} values, the URDF has {n} joints")
        return [float(v) for v in value]
    return [float(value)] * n


MAX_TEXT_BYTES = 64 * 1024 ** 2   # parameter files, scenarios: far larger means a wrong file


def read_text_file(path: str | Path, what: str, max_bytes: int = MAX_TEXT_BYTES) -> str:
    """UTF-8 text of a small input file, or ModelError naming the problem."""
    path = Path(path)
    if not path.exists():
        raise ModelError(f"{what} {path}: not found")
    if not path.is_file():
        raise ModelError(f"{what} {path}: not a regular file")
    size = path.stat().st_size
    if size > max_bytes:
        raise ModelError(f"{what} {path}: {size / 1024 ** 2:.0f} MiB is larger than the "
                         f"{max_bytes / 1024 ** 2:.0f} MiB a {what} may have")
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise ModelError(f"{what} {path}: not UTF-8 text") from None
    except OSError as exc:
        raise ModelError(f"{what} {path}: cannot be read ({exc.strerror})") from None


def read_json_file(path: str | Path, what: str):
    """Decoded JSON of a small input file, or ModelError naming the problem."""
    text = read_text_file(path, what)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ModelError(f"{what} {path}: malformed JSON ({exc})") from None


def load_params(path: str | Path) -> Params:
    path = Path(path)
    text = read_text_file(path, "parameter file")
    try:
        if path.suffix.lower() == ".toml":
            import tomllib
            d = tomllib.loads(text)
        else:
            d = json.loads(text)
    except Exception as exc:  # json.JSONDecodeError / tomllib.TOMLDecodeError
        raise ModelError(f"parameter file {path}: malformed ({exc})") from None
    return params_from_dict(d, f"parameter file {path}")


def save_params(params: Params, path: str | Path) -> None:
    """Write JSON atomically (temporary file + rename)."""
    path = Path(path)
    text = json.dumps(params.to_dict(), indent=2) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.chmod(tmp, 0o644)          # mkstemp makes it 0600; a parameter file is meant to be shared
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
