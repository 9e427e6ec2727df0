"""Generate the model-specific C of a native CollisionObserver FMU.

Two files for one URDF + parameter file (``cobs_model.h``, ``cobs_model.c``):

- the arm's constants as pinocchio loads them (``RigidBodyModel``, payload included): per
  joint the parent, the placement at q = 0, the axis, the link's mass, centre of mass and
  inertia; gravity; the TCP frame of the force estimate. ``c/cobs_dynamics.c`` evaluates G(q),
  M(q), C(q, qd)^T qd and the contact Jacobian from them;
- what the observer kernel (``observer_kernel.c``) is given by ``kernel.CompiledStep`` in the
  pythonfmu FMU: the friction basis (``CompiledFriction``), measurement correction, rotor
  inertia, input limits, the static friction level that caps the widening, settings;
- the FMU's variables exactly as the pythonfmu FMU's ``ObserverFmu`` declares them (same value
  references, names, causality, variability, units, start values).

Numbers are written with ``repr`` (shortest round-trip decimal), so the C compiler reads back
the very doubles Python holds.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
from cobot_observer_core import MomentumObserver, kernel
from cobot_observer_core.errors import ModelError
from cobot_observer_core.fmi import VarInfo
from cobot_observer_core.model import ArmModel
from cobot_observer_core.observer_fmu import ABSURD_Q, PARAMETER_RULES, ObserverFmu
from cobot_observer_core.params import save_params

NMAX = 32        # cobs_native.h COBS_NMAX


@dataclass
class Variables:
    """The FMU interface: VarInfo per value reference and where each array starts."""

    info: list[VarInfo]
    start: dict[str, int]          # base name -> first value reference (q, qd, ..., command_inputs)


class _Collect:
    """Stands in for the pythonfmu slave while ObserverFmu declares its variables."""

    def __init__(self):
        self.vars: dict[int, object] = {}
        self.modelName = None

    def register_variable(self, var, nested: bool = True) -> None:
        var.value_reference = len(self.vars)
        self.vars[var.value_reference] = var

    def log(self, *a, **k) -> None:
        pass


def observer_variables(urdf: Path, params, defaults: dict | None = None) -> Variables:
    """The pythonfmu observer FMU's variables for this model (its ObserverFmu, not the FMU)."""
    with tempfile.TemporaryDirectory(prefix="cobot_native_vars_") as tmp:
        mdir = Path(tmp) / "model"
        mdir.mkdir()
        shutil.copy2(urdf, mdir / "robot.urdf")
        save_params(params, mdir / "params.json")
        if defaults:
            (mdir / "defaults.json").write_text(json.dumps(defaults))
        (mdir / "fmu.json").write_text(json.dumps({"model_identifier": "x", "urdf": "robot.urdf",
                                                   "params": "params.json"}))
        impl = ObserverFmu(_Collect(), tmp)
    starts = {}
    for base, sl in (("q", impl.q), ("qd", impl.qd), ("tau", impl.tau), ("q_d", impl.q_d),
                     ("qd_d", impl.qd_d), ("r", impl.r), ("collision", impl.col), ("contact", impl.con),
                     ("tau_f", impl.tau_f), ("F_est", impl.F), ("K_r", impl.K_r), ("K", impl.K),
                     ("threshold", impl.th), ("contact_threshold", impl.cth),
                     ("standstill_margin", impl.ssm), ("kalman_torque_noise", impl.ktau),
                     ("kalman_momentum_noise", impl.kp), ("kalman_disturbance_intensity", impl.kd),
                     ("contact_episode", impl.ep), ("rest_bias_limit", impl.rbl), ("rest_bias", impl.rbias)):
        starts[base] = sl.start
    for name, vr in (("acknowledge", impl.ack), ("collision_any", impl.col_any), ("contact_any", impl.con_any),
                     ("fault", impl.fault), ("contact_link", impl.link), ("standstill_position_tolerance", impl.ptol),
                     ("standstill_command_tolerance", impl.ctol), ("standstill_dwell", impl.dwell),
                     ("hold_time", impl.hold), ("filter_tau", impl.ftau), ("friction_compensation", impl.fcomp),
                     ("compiled_kernel", impl.ckern), ("command_inputs", impl.cmd_on),
                     ("observer_type", impl.otype), ("stale_input_time", impl.stale),
                     ("contact_release_time", impl.release), ("contact_episode_any", impl.ep_any),
                     ("rest_bias_time", impl.rbt)):
        starts[name] = vr
    n = impl.n
    # the C layer relies on these runs of consecutive references (as the kernel does)
    assert starts["qd"] == starts["q"] + n and starts["tau"] == starts["q"] + 2 * n
    assert starts["qd_d"] == starts["q_d"] + n
    return Variables(list(impl.table.info), starts)


def _num(x: float) -> str:
    x = float(x)
    if x != x:
        return "NAN"
    if x in (float("inf"), float("-inf")):
        return "INFINITY" if x > 0 else "(-INFINITY)"
    s = repr(x)
    return s if ("." in s or "e" in s) else s + ".0"


def _arr(name: str, values, ctype: str = "double") -> str:
    vals = np.asarray(values).ravel()
    if vals.size == 0:
        vals = np.zeros(1)
    body = ", ".join(_num(v) if ctype == "double" else str(int(v)) for v in vals)
    return f"static const {ctype} {name}[{vals.size}] = {{{body}}};\n"


def _c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def check_native_model(model: ArmModel) -> MomentumObserver:
    """The observer of this model, if the native FMU can run it; ModelError says why not."""
    obs = MomentumObserver(model)
    why = kernel.unsupported(obs)
    if why:
        raise ModelError(f"no native observer FMU for this model: {why}")
    pm = model.dynamics.model
    if model.n > NMAX:
        raise ModelError(f"no native observer FMU for {model.n} joints (at most {NMAX})")
    if pm.nq != pm.nv:
        raise ModelError("no native observer FMU: the model has joints with nq != nv")
    return obs


def dynamics_constants(model: ArmModel, obs: MomentumObserver) -> dict:
    """The pinocchio model's constants the C dynamics need (payload included)."""
    pm = model.dynamics.model
    d = pm.createData()
    pin.forwardKinematics(pm, d, pin.neutral(pm))
    n = pm.nv
    out = {"parent": [], "axis": [], "place_R": [], "place_p": [], "mass": [], "com": [], "inertia": []}
    for j in range(1, pm.njoints):
        S = np.asarray(d.joints[j].S).reshape(6, -1)[:, 0]
        if np.linalg.norm(S[:3]) != 0.0 or not np.isclose(np.linalg.norm(S[3:]), 1.0, atol=1e-12):
            raise ModelError(f"no native observer FMU: joint '{pm.names[j]}' is not a revolute joint")
        out["parent"].append(int(pm.parents[j]) - 1)
        out["axis"].append(S[3:])
        P = pm.jointPlacements[j]
        out["place_R"].append(np.asarray(P.rotation))
        out["place_p"].append(np.asarray(P.translation))
        inertia = pm.inertias[j]
        out["mass"].append(float(inertia.mass))
        out["com"].append(np.asarray(inertia.lever))
        out["inertia"].append(np.asarray(inertia.inertia))
    for j, p in enumerate(out["parent"]):
        if p >= j:
            raise ModelError("no native observer FMU: joints are not ordered parents first")
    fe = obs.force_estimator
    if fe is not None:
        frame = pm.frames[fe.fid]
        parent = int(frame.parentJoint if hasattr(type(frame), "parentJoint") else frame.parent)
        out["tcp_joint"] = parent - 1
        out["tcp_p"] = np.asarray(frame.placement.translation)
        out["force_eps"], out["force_lambda_max"] = fe.eps, fe.lambda_max
        if parent < 1:
            raise ModelError(f"no native observer FMU: the TCP frame '{fe.frame}' is not on a moving link")
    else:
        out["tcp_joint"], out["tcp_p"], out["force_eps"], out["force_lambda_max"] = n - 1, np.zeros(3), 0.04, 0.05
    out["gravity"] = np.asarray(pm.gravity.linear)
    return out


def model_header(identifier: str, guid: str, model: ArmModel, variables: Variables, n_exp: int) -> str:
    s = variables.start
    lines = ["/* generated by cobot_observer.native.generate: the FMU's interface (do not edit) */",
             "#ifndef COBS_MODEL_H", "#define COBS_MODEL_H", "",
             f"#define COBS_MODEL_IDENTIFIER {_c_string(identifier)}",
             f"#define COBS_GUID {_c_string(guid)}",
             f"#define COBS_N {model.n}", f"#define COBS_N_EXP {n_exp}",
             f"#define COBS_NVARS {len(variables.info)}", ""]
    for base, vr in s.items():
        lines.append(f"#define VR_{base.upper()} {vr}")
    lines += ["", "extern const char *const COBS_VAR_NAME[COBS_NVARS];",
              "extern const char COBS_VAR_KIND[COBS_NVARS + 1];    /* r, b, i per reference */",
              "extern const unsigned char COBS_VAR_FIXED[COBS_NVARS];   /* fixed parameters */",
              "extern const char COBS_VAR_CAUSALITY[COBS_NVARS + 1];    /* i input, o output, p parameter */",
              "/* valid values per variable: 0 any, 1 finite >= 0, 2 finite > 0, 3 observer type 0 or 1 */",
              "extern const unsigned char COBS_VAR_RULE[COBS_NVARS];",
              "extern const double COBS_START_REAL[COBS_NVARS];",
              "extern const unsigned char COBS_START_BOOL[COBS_NVARS];",
              "extern const int COBS_START_INT[COBS_NVARS];",
              "", "/* the observer kernel's constants (kernel.CompiledStep) */",
              "extern const double COBS_L2[], COBS_NEG_D[], COBS_OFFSET[], COBS_SCALE[], COBS_ROTOR[];",
              "extern const double COBS_IN_LIMIT[3 * COBS_N], COBS_STATIC_LEVEL[COBS_N];",
              "extern const double COBS_BAND, COBS_STANDSTILL_VELOCITY;",
              "extern const int COBS_FRICTION_ON_RAW, COBS_MEASUREMENT, COBS_HAS_FORCE;",
              "extern const char COBS_MODEL_SUMMARY[];", "", "#endif", ""]
    return "\n".join(lines)


def model_source(model: ArmModel, obs: MomentumObserver, variables: Variables, urdf_name: str,
                 params_name: str) -> tuple[str, int]:
    """cobs_model.c and the number of exponential friction terms."""
    m = model
    n = m.n
    cf = m.compiled()
    K = cf.exp_c.shape[1]
    dyn = dynamics_constants(m, obs)
    info = variables.info
    names = ", ".join(_c_string(v.name) for v in info)
    kinds = "".join({"real": "r", "boolean": "b", "integer": "i"}[v.kind] for v in info)
    fixed = [int(v.causality == "parameter" and v.variability == "fixed") for v in info]
    caus = "".join({"input": "i", "output": "o", "parameter": "p"}[v.causality] for v in info)
    rule_code = {None: 0, ">= 0": 1, "> 0": 2}
    rules = [3 if v.name == "observer_type" else
             rule_code[PARAMETER_RULES.get(v.name.split("[")[0])] if v.causality == "parameter" else 0
             for v in info]
    sreal = [float(v.start) if v.kind == "real" and v.start is not None else 0.0 for v in info]
    sbool = [int(bool(v.start)) if v.kind == "boolean" else 0 for v in info]
    sint = [int(v.start) if v.kind == "integer" and v.start is not None else 0 for v in info]
    vel, eff = 10.0 * m.velocity_limit, 10.0 * m.effort_limit        # observer_fmu.ABSURD_FACTOR
    in_limit = np.concatenate([np.full(n, ABSURD_Q), vel, eff])
    summary = (f"{n} joints ({', '.join(m.joint_names)}), URDF {urdf_name}, parameters {params_name}; "
               f"{K} exponential friction terms; force estimate "
               f"{'on' if obs.force_estimator is not None else 'off'}")
    src = ["/* generated by cobot_observer.native.generate for one URDF + parameter file (do not edit):",
           f" * {summary}", " */", "#include <math.h>", "", '#include "cobs_model.h"',
           '#include "cobs_native.h"', "",
           f"const char *const COBS_VAR_NAME[COBS_NVARS] = {{{names}}};",
           f"const char COBS_VAR_KIND[COBS_NVARS + 1] = {_c_string(kinds)};",
           f"const unsigned char COBS_VAR_FIXED[COBS_NVARS] = {{{', '.join(map(str, fixed))}}};",
           f"const char COBS_VAR_CAUSALITY[COBS_NVARS + 1] = {_c_string(caus)};",
           f"const unsigned char COBS_VAR_RULE[COBS_NVARS] = {{{', '.join(map(str, rules))}}};",
           f"const double COBS_START_REAL[COBS_NVARS] = {{{', '.join(map(_num, sreal))}}};",
           f"const unsigned char COBS_START_BOOL[COBS_NVARS] = {{{', '.join(map(str, sbool))}}};",
           f"const int COBS_START_INT[COBS_NVARS] = {{{', '.join(map(str, sint))}}};", "",
           "/* friction basis L2[2][6 + K][n], exponents neg_d[2][K][n] (model.CompiledFriction) */",
           f"const double COBS_L2[] = {{{', '.join(map(_num, np.ravel(cf._L2)))}}};",
           f"const double COBS_NEG_D[] = {{{', '.join(map(_num, np.ravel(cf._neg_d) if K else [0.0]))}}};",
           f"const double COBS_OFFSET[] = {{{', '.join(map(_num, m.torque_offset))}}};",
           f"const double COBS_SCALE[] = {{{', '.join(map(_num, m.torque_scale))}}};",
           f"const double COBS_ROTOR[] = {{{', '.join(map(_num, m.dynamics.rotor_inertia))}}};",
           f"const double COBS_IN_LIMIT[3 * COBS_N] = {{{', '.join(map(_num, in_limit))}}};",
           f"const double COBS_STATIC_LEVEL[COBS_N] = {{{', '.join(map(_num, obs.static_level))}}};",
           f"const double COBS_BAND = {_num(obs.band)};",
           f"const double COBS_STANDSTILL_VELOCITY = {_num(obs.standstill_velocity)};",
           f"const int COBS_FRICTION_ON_RAW = {int(obs.friction_on_raw)};",
           f"const int COBS_MEASUREMENT = {int(obs._measurement)};",
           f"const int COBS_HAS_FORCE = {int(obs.force_estimator is not None)};",
           f"const char COBS_MODEL_SUMMARY[] = {_c_string(summary)};", "",
           "/* the rigid-body model as pinocchio loaded it (joint frames, axes, link inertias) */",
           _arr("parent", dyn["parent"], "int"), _arr("axis", dyn["axis"]), _arr("place_R", dyn["place_R"]),
           _arr("place_p", dyn["place_p"]), _arr("mass", dyn["mass"]), _arr("com", dyn["com"]),
           _arr("inertia", dyn["inertia"]),
           "const cobs_dyn_model_t COBS_DYN = {",
           f"    {n}, parent, axis, place_R, place_p, mass, com, inertia,",
           f"    {{{', '.join(map(_num, dyn['gravity']))}}},",
           f"    {dyn['tcp_joint']}, {{{', '.join(map(_num, dyn['tcp_p']))}}},",
           f"    {_num(dyn['force_eps'])}, {_num(dyn['force_lambda_max'])}", "};", ""]
    return "\n".join(src), K


def generate(dest: Path, identifier: str, guid: str, urdf: Path, params, model: ArmModel,
             defaults: dict | None = None) -> Variables:
    """Write cobs_model.h and cobs_model.c into ``dest``; returns the FMU's variables."""
    obs = check_native_model(model)
    variables = observer_variables(urdf, params, defaults)
    src, K = model_source(model, obs, variables, Path(urdf).name, "params.json")
    dest = Path(dest)
    (dest / "cobs_model.c").write_text(src)
    (dest / "cobs_model.h").write_text(model_header(identifier, guid, model, variables, K))
    return variables
