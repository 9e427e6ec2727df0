"""The CollisionObserver FMU's behaviour (the pythonfmu slave class only delegates here).

Timing: ``doStep(t, h)`` processes the input sample of time ``t`` (the inputs
the master set before the call) and its outputs are the residual *of that
sample*. Outputs change only in ``doStep`` (the model description declares no
direct input dependencies). A master that records outputs at ``t + h`` after the
step (``fmpy simulate``) therefore shows sample k's residual one communication
step later; the values are those of the offline API.

Fail-safe (the principle: whenever the observer cannot vouch for its residual, ``fault`` and
every collision flag are asserted until it can again):

* before the first processed sample (after instantiation, reset, initialisation) the outputs
  read ``fault`` = ``collision`` = true;
* bad inputs (NaN, Inf, |q| > 100 rad, |qd| > 10x the URDF velocity limit, |tau| > 10x the
  effort limit; a limit <= 0 in the URDF counts as none) never raise: the observer state is
  held, a warning names the input, and the next sane sample recovers;
* time that does not advance (a communication point not after the last sample's, or a
  repeated one with other inputs; an exact repeat is only skipped) or is not finite; after
  time went backwards the observer restarts at the next later sample
  (observer.MomentumObserver.time_check), and a flag latched then stays until acknowledged;
* stale inputs: q, qd, tau bit-identical for ``stale_input_time`` s while time advances;
* a refused step (h <= 0, not initialised, after fmi2Terminate, an unusable parameter).

Parameters: an invalid value of a tunable parameter set after initialisation is refused at
once (error-level message; the value in use stays and reads back); before initialisation
``fmi2ExitInitializationMode`` fails with the message. A restored FMU state restores the mode
(initialised or not) and re-derives the parameters in use from its variable values; a
serialized state carries a checksum and the model's identity and joint count, and one that
does not match is refused (the instance stays as it was, outputs fail-safe).

Detection at rest (flags.py): with ``command_inputs`` true, the inputs ``q_d[i]``,
``qd_d[i]`` (commanded position, velocity) decide where a joint is at rest and its
thresholds may be widened; without them a joint must rest ``standstill_dwell`` s
first. Collision flags latch: they stay raised while |r| is above the contact
threshold and ``hold_time`` s after; ``acknowledge`` releases them. ``contact_episode[i]`` is
their non-latching companion: one episode per touch, released at the threshold where the
joint holds a pose (flags.py). The blind zone at rest, per joint, is
``threshold + min(standstill_margin, static friction)`` on the residual, i.e. that divided by
K as external torque (r -> K tau_ext; documentation/index.html in the FMU lists both).

Observer type: the parameter ``observer_type`` (0 = first-order momentum observer, eq. 13/20;
1 = Kalman momentum observer, observer_kalman.py, with ``kalman_torque_noise``,
``kalman_momentum_noise``, ``kalman_disturbance_intensity``), start values from the
parameter file's ``observer.type`` and settings.

Parameters of variability "fixed" (K_r, K, filter_tau, compiled_kernel,
command_inputs, observer_type and the Kalman settings) cannot change after initialisation: setting one is refused with
an error-level log message and the value stays the one in use (it reads back so),
never accepted and silently ignored. (pythonfmu 0.7 turns any exception in
fmi2SetReal into fmi2Fatal, so the status itself cannot say fmi2Error.)

Speed: the step runs compiled (``kernel.CompiledStep``, the library built into
``resources/kernel/`` by ``cobot-observer build``) unless the parameter
``compiled_kernel`` is false, the library is absent or the model needs the
numpy path; the log says which at initialisation. Both give the same outputs
(tests: within 1e-10 N·m). Bulk get/set index the variable arrays once per call.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from . import kernel
from .errors import ModelError
from .fmi import VariableTable, patch_model_description
from .model import load_model
from .observer import MomentumObserver, stale_reason
from .params import OBSERVER_TYPES

ABSURD_Q = 100.0       # rad
ABSURD_FACTOR = 10.0   # x URDF velocity / effort limit
STATE_FORMAT, STATE_VERSION = "cobot-observer-fmu-state", 4

#: valid values of the parameters (by base name): "> 0" or ">= 0" (finite); observer_type 0 or 1
PARAMETER_RULES = {"K_r": "> 0", "K": ">= 0", "threshold": ">= 0", "contact_threshold": ">= 0",
                   "standstill_margin": ">= 0", "standstill_position_tolerance": ">= 0",
                   "standstill_command_tolerance": ">= 0", "standstill_dwell": ">= 0", "hold_time": ">= 0",
                   "filter_tau": ">= 0", "kalman_torque_noise": ">= 0", "kalman_momentum_noise": "> 0",
                   "kalman_disturbance_intensity": "> 0", "stale_input_time": ">= 0",
                   "contact_release_time": ">= 0", "rest_bias_time": ">= 0", "rest_bias_limit": ">= 0"}


def value_problem(base: str, value) -> str:
    """Why ``value`` is not valid for parameter ``base`` ("" if it is)."""
    if base == "observer_type":
        return "" if value in range(len(OBSERVER_TYPES)) else "0 = momentum, 1 = kalman"
    rule = PARAMETER_RULES.get(base)
    if rule is None:
        return ""
    v = float(value)
    if not np.isfinite(v) or v < 0 or (rule == "> 0" and v <= 0):
        return f"must be {rule}"
    return ""


def read_fmu_model(resources: str | Path):
    """Load the URDF + parameter file packed in the FMU's resources/model/."""
    model_dir = Path(resources) / "model"
    meta = json.loads((model_dir / "fmu.json").read_text())
    params = model_dir / meta["params"] if meta.get("params") else None
    return meta, load_model(model_dir / meta["urdf"], params)


def apply_build_defaults(table: VariableTable, resources: str | Path) -> None:
    """Start values baked in by a scenario-specific build (resources/model/defaults.json)."""
    f = Path(resources) / "model" / "defaults.json"
    if f.is_file():
        table.apply_defaults(json.loads(f.read_text()), str(f))


class ObserverFmu:
    def __init__(self, slave, resources: str):
        self.slave = slave
        self.meta, self.model = read_fmu_model(resources)
        slave.modelName = self.meta["model_identifier"]
        m, s = self.model, self.model.settings
        n = self.n = m.n
        self.obs = MomentumObserver(m)
        T = self.table = VariableTable(slave)
        self.q = T.add_array("q", n, "real", "input", "continuous", "rad", 0.0, "joint angle")
        self.qd = T.add_array("qd", n, "real", "input", "continuous", "rad/s", 0.0, "joint velocity")
        self.tau = T.add_array("tau", n, "real", "input", "continuous", "N.m", 0.0, "joint torque")
        self.q_d = T.add_array("q_d", n, "real", "input", "continuous", "rad", 0.0,
                               "commanded joint angle (read if command_inputs)")
        self.qd_d = T.add_array("qd_d", n, "real", "input", "continuous", "rad/s", 0.0,
                                "commanded joint velocity (read if command_inputs)")
        self.ack = T.add("acknowledge", "boolean", "input", "discrete", None, False,
                         "release latched collision flags (while true, flags do not latch)")
        self.r = T.add_array("r", n, "real", "output", "continuous", "N.m", None,
                             "residual: estimated external torque (with the rest bias: less its rest level)")
        self.col = T.add_array("collision", n, "boolean", "output", "discrete", None, None,
                               "|r| above the collision threshold")
        self.col_any = T.add("collision", "boolean", "output", "discrete", None, None,
                             "any joint in collision (also asserted on fault)")
        self.con = T.add_array("contact", n, "boolean", "output", "discrete", None, None,
                               "|r| above the lower contact threshold")
        self.con_any = T.add("contact", "boolean", "output", "discrete", None, None, "any joint in contact")
        self.fault = T.add("fault", "boolean", "output", "discrete", None, None,
                           "the observer cannot vouch for its residual (no sample processed yet, input "
                           "NaN/Inf/absurd or stale, time not advancing, a refused step); outputs fail-safe")
        self.tau_f = T.add_array("tau_f", n, "real", "output", "continuous", "N.m", None,
                                 "friction torque compensated")
        self.link = T.add("contact_link", "integer", "output", "discrete", None, None,
                          "most distal joint in contact, 1-based (its child link); 0 = none")
        self.F = T.add_array("F_est", 3, "real", "output", "continuous", "N", None,
                             "contact force on the contact link (at its distal end), (J_v^T)^+ r/K "
                             "(world axes); NaN where undefined (fewer than 3 joints before the link)")
        self.K_r = T.add_array("K_r", n, "real", "parameter", "fixed", "1/s", list(s.K_r), "observer gain")
        self.K = T.add_array("K", n, "real", "parameter", "fixed", None, list(s.K), "proportional gain (eq. 13)")
        self.th = T.add_array("threshold", n, "real", "parameter", "tunable", "N.m", list(s.thresholds),
                              "collision threshold")
        self.cth = T.add_array("contact_threshold", n, "real", "parameter", "tunable", "N.m",
                               list(s.contact_thresholds), "contact threshold")
        self.ssm = T.add_array("standstill_margin", n, "real", "parameter", "tunable", "N.m",
                               list(s.standstill_margin),
                               "threshold widening at rest (capped by the model's static friction)")
        self.ptol = T.add("standstill_position_tolerance", "real", "parameter", "tunable", "rad",
                          s.standstill_position_tolerance,
                          "a joint further from its command (or from where it came to rest) is not at rest")
        self.ctol = T.add("standstill_command_tolerance", "real", "parameter", "tunable", "rad",
                          s.standstill_command_tolerance,
                          "with command inputs: a joint further than this from q_d is pinned, not at rest")
        self.dwell = T.add("standstill_dwell", "real", "parameter", "tunable", "s", s.standstill_dwell,
                           "without command inputs: time at rest before the widening applies")
        self.hold = T.add("hold_time", "real", "parameter", "tunable", "s", s.hold_time,
                          "a raised collision flag drops this long after |r| < contact threshold")
        self.ftau = T.add("filter_tau", "real", "parameter", "fixed", "s", s.filter_tau,
                          "prefilter time constant (0 = off)")
        self.fcomp = T.add("friction_compensation", "boolean", "parameter", "tunable", None,
                           s.friction_compensation, "compensate friction")
        self.ckern = T.add("compiled_kernel", "boolean", "parameter", "fixed", None, True,
                           "run the compiled step of resources/kernel (false: the numpy reference)")
        self.cmd_on = T.add("command_inputs", "boolean", "parameter", "fixed", None, False,
                            "read q_d, qd_d (the controller's command) to decide where joints are at rest")
        # appended after the others: the value references above stay those of earlier builds
        self.otype = T.add("observer_type", "integer", "parameter", "fixed", None,
                           OBSERVER_TYPES.index(s.type),
                           "0 = first-order momentum observer (eq. 13/20), 1 = Kalman momentum observer")
        self.ktau = T.add_array("kalman_torque_noise", n, "real", "parameter", "fixed", "N.m",
                                list(s.kalman_torque_noise), "Kalman: std of the per-sample torque noise")
        self.kp = T.add_array("kalman_momentum_noise", n, "real", "parameter", "fixed", "N.m.s",
                              list(s.kalman_momentum_noise), "Kalman: std of the momentum measurement")
        self.kd = T.add_array("kalman_disturbance_intensity", n, "real", "parameter", "fixed", "N2.m2/s",
                              list(s.kalman_disturbance_intensity),
                              "Kalman: random-walk intensity of the external torque")
        self.stale = T.add("stale_input_time", "real", "parameter", "tunable", "s", s.stale_input_time,
                           "q, qd, tau bit-identical this long while time advances: fault (0 = no check)")
        self.release = T.add("contact_release_time", "real", "parameter", "tunable", "s", s.contact_release_time,
                             "a contact episode ends this long after |r| <= its release level")
        self.ep = T.add_array("contact_episode", n, "boolean", "output", "discrete", None, None,
                              "contact episode (not latching): raised with the collision flag, released "
                              "at the threshold where the joint holds a pose, else at the contact threshold")
        self.ep_any = T.add("contact_episode", "boolean", "output", "discrete", None, None,
                            "any joint in a contact episode")
        self.rbt = T.add("rest_bias_time", "real", "parameter", "fixed", "s", s.rest_bias_time,
                         "rest bias (rest_bias.py): time constant of the rest level taken out of r while a joint "
                         "holds a pose (0 = off)")
        self.rbl = T.add_array("rest_bias_limit", n, "real", "parameter", "fixed", "N.m", list(s.rest_bias_limit),
                               "rest bias: the most it absorbs")
        self.rbias = T.add_array("rest_bias", n, "real", "output", "continuous", "N.m", None,
                                 "rest bias: the rest level taken out of r (0 when off)")
        apply_build_defaults(T, resources)
        self.resources = Path(resources)
        self.kernel: kernel.CompiledStep | None = None
        self._kernel_wanted: bool | None = None          # compiled_kernel when the step was set up
        self.vel_limit = ABSURD_FACTOR * m.velocity_limit
        self.eff_limit = ABSURD_FACTOR * m.effort_limit
        self._in = slice(self.q.start, self.tau.stop)          # q, qd, tau are consecutive
        self._vin = list(range(self.q.start, self.tau.stop))
        self._inputs = T.reals[self._in]                        # a view: set_real's fast path
        self._in_limit = np.concatenate([np.full(n, ABSURD_Q), self.vel_limit, self.eff_limit])
        self._dirty = True
        self._initialized = False
        self._terminated = False
        info = T.info
        self._fixed = np.array([i for i, v in enumerate(info)
                                if v.causality == "parameter" and v.variability == "fixed"], dtype=np.intp)
        self._settable = np.array([v.causality in ("input", "parameter") for v in info])
        self._param = np.array([v.causality == "parameter" for v in info])
        self._base = [v.name.split("[")[0] for v in info]
        self._faulted = False
        self._fail_safe_outputs()          # nothing processed yet: the observer cannot vouch for r

    # -- FMI callbacks -----------------------------------------------------------------
    def exit_initialization_mode(self) -> None:
        self._apply_parameters(initial=True)
        self._setup_kernel()
        self._initialized = True

    def terminate(self) -> None:
        self._terminated = True

    def _setup_kernel(self) -> None:
        """Use the compiled step if asked for and possible; say which path runs."""
        self.kernel = None
        self._kernel_wanted = bool(self.table.bools[self.ckern])
        if not self._kernel_wanted:
            self.slave.log("observer step: numpy reference (compiled_kernel = false)", _status("ok"))
            return
        lib_path = kernel.library_path(self.resources)
        T, one = self.table, lambda vr: slice(vr, vr + 1)
        io = kernel.KernelIO(self.n, inputs=self._inputs, command=T.reals[self.q_d.start:self.qd_d.stop],
                             r=T.reals[self.r], tau_f=T.reals[self.tau_f],
                             F=T.reals[self.F], collision=T.bools[self.col],
                             collision_any=T.bools[one(self.col_any)], contact=T.bools[self.con],
                             contact_any=T.bools[one(self.con_any)], fault=T.bools[one(self.fault)],
                             link=T.ints[one(self.link)], episode=T.bools[self.ep],
                             episode_any=T.bools[one(self.ep_any)], bias=T.reals[self.rbias])
        try:
            lib = kernel.load_library(lib_path)
        except OSError as exc:
            self.slave.log(f"observer step: numpy reference; no usable compiled kernel ({exc})",
                           _status("warning"))
            return
        try:
            self.kernel = kernel.CompiledStep(lib, self.obs, io, self._in_limit)
        except ValueError as exc:          # kernel.unsupported: the model needs the numpy step
            self.slave.log(f"observer step: numpy reference; {exc}", _status("warning"))
            return
        self.slave.log(f"observer step: compiled ({lib_path.parent.name}/{lib_path.name})", _status("ok"))

    def _parameter_problem(self) -> str:
        """The first invalid parameter value, named ("" if all are valid)."""
        T = self.table
        values = {}
        for i, v in enumerate(T.info):
            if v.causality == "parameter":
                x = T.ints[i] if v.kind == "integer" else T.reals[i] if v.kind == "real" else None
                if x is not None:
                    values.setdefault(self._base[i], []).append(x)
        for base, vals in values.items():
            for x in vals:
                why = value_problem(base, x)
                if why:
                    shown = vals[0] if len(vals) == 1 else [float(y) for y in vals]
                    return f"parameter {base} = {shown} is invalid ({why})"
        return ""

    def _apply_parameters(self, initial: bool = False) -> None:
        problem = self._parameter_problem()
        if problem:
            raise ModelError(problem)
        R, B = self.table.reals, self.table.bools
        o = self.obs
        if initial:
            o.K_r, o.K = R[self.K_r].copy(), R[self.K].copy()
            o.type = OBSERVER_TYPES[int(self.table.ints[self.otype])]
            o.kalman_torque_noise, o.kalman_momentum_noise, o.kalman_disturbance_intensity = (
                R[x].copy() for x in (self.ktau, self.kp, self.kd))
            ftau = float(R[self.ftau])
            if ftau != o.filter.tau:
                o.set_filter_tau(ftau)
            o.rest_bias_time, o.rest_bias_limit = float(R[self.rbt]), R[self.rbl].copy()
        o.thresholds, o.contact_thresholds = R[self.th].copy(), R[self.cth].copy()
        o.position_tolerance = float(R[self.ptol])
        o.command_tolerance = float(R[self.ctol])
        o.dwell, o.hold_time = float(R[self.dwell]), float(R[self.hold])
        o.stale_time, o.release_time = float(R[self.stale]), float(R[self.release])
        o.standstill_margin = R[self.ssm].copy()
        o.compensate = bool(B[self.fcomp])
        if self.kernel is not None:
            self.kernel.load_settings()
        self._dirty = False

    def set_real(self, vrs, values) -> None:
        if vrs == self._vin and not self._terminated:    # all inputs in order: every step of most masters
            self._inputs[:] = values
            return
        idx = self.table.indices(vrs)
        vals = np.asarray(values, dtype=float)
        keep = self._refuse(idx, vals)
        self.table.reals[idx[keep]] = vals[keep]
        if self._param[idx[keep]].any():
            self._dirty = True

    def set_boolean(self, vrs, values) -> None:
        idx = self.table.indices(vrs)
        vals = np.asarray(values, dtype=bool)
        keep = self._refuse(idx, vals)
        self.table.bools[idx[keep]] = vals[keep]
        if keep.any() and not (idx.size == 1 and idx[0] == self.ack):    # the acknowledge input is read per step
            self._dirty = True

    def set_integer(self, vrs, values) -> None:
        idx = self.table.indices(vrs)
        vals = np.asarray(values, dtype=np.int64)
        keep = self._refuse(idx, vals)
        self.table.ints[idx[keep]] = vals[keep]
        if keep.any():
            self._dirty = True

    def _refuse(self, idx: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Mask of the values that may be set, the others refused with an error-level message
        (the value in use stays): anything after fmi2Terminate, outputs, fixed parameters after
        initialisation, and invalid values of tunable ones (pythonfmu 0.7 makes an exception here
        fmi2Fatal, so the status stays fmi2OK)."""
        if not idx.size:
            return np.ones(0, dtype=bool)
        if self._terminated:
            self.slave.log("set after fmi2Terminate: the FMU is terminated; value(s) not set", _status("error"))
            return np.zeros(idx.size, dtype=bool)
        keep = self._settable[idx].copy()
        if not keep.all():
            names = [self.table.info[i].name for i in idx[~keep]]
            self.slave.log(f"{', '.join(names)}: outputs cannot be set; value not set", _status("error"))
        if not self._initialized:
            return keep
        fixed = np.isin(idx, self._fixed)
        if fixed.any():
            names = [self.table.info[i].name for i in idx[fixed]]
            self.slave.log(f"parameter(s) {', '.join(names)} are fixed: they cannot change after "
                           f"initialisation; value not set (still the one in use)", _status("error"))
        keep &= ~fixed
        for k in np.flatnonzero(keep & self._param[idx]):
            vr = int(idx[k])
            why = value_problem(self._base[vr], values[k])
            if why:
                keep[k] = False
                self.slave.log(f"parameter {self.table.info[vr].name} = {values[k]} is invalid ({why}); value "
                               "not set (still the one in use)", _status("error"))
        return keep

    def do_step(self, t: float, h: float) -> bool:
        if not (self._initialized and not self._terminated):
            return self._refused(t, "doStep: the FMU is not initialised" if not self._terminated
                                 else "doStep after fmi2Terminate")
        if not h > 0.0:
            return self._refused(t, f"doStep: communication step size must be > 0, got {h}")
        if self._dirty:
            try:
                self._apply_parameters()
            except ModelError as exc:
                return self._refused(t, str(exc))
        command = bool(self.table.bools[self.cmd_on])
        ack = bool(self.table.bools[self.ack])
        k = self.kernel
        if k is not None:
            status = k.step(t, command, ack)
            if status == kernel.FAULT:
                return self._fault(t)
            if status == kernel.TIME_FAULT:
                return self._fault(t, self._time_problem(t, k.t_prev))
            if status == kernel.STALE:
                return self._fault(t, stale_reason(t, k.changed_at, self.obs.stale_time))
            if self._faulted:
                self._clear_fault(t)
                if status == kernel.SKIP:
                    k.write_outputs()
            return True
        R, B = self.table.reals, self.table.bools
        q, qd, tau = R[self.q], R[self.qd], R[self.tau]
        if self._check(q, qd, tau):
            return self._fault(t)
        o = self.obs
        o.step(t, q, qd, tau, *((R[self.q_d], R[self.qd_d]) if command else (None, None)), acknowledge=ack)
        if o.fault:
            return self._fault(t, o.fault_reason)
        if self._faulted:
            self._clear_fault(t)
        R[self.r] = o.r
        R[self.rbias] = o.bias_used
        R[self.tau_f] = o.tau_f
        B[self.col] = o.collision
        B[self.con] = o.contact
        B[self.ep] = o.episode
        B[self.col_any] = b"\x01" in o.collision.tobytes()
        B[self.con_any] = o.contact_link > 0
        B[self.ep_any] = b"\x01" in o.episode.tobytes()
        B[self.fault] = False
        self.table.ints[self.link] = o.contact_link
        R[self.F] = o.force
        return True

    @staticmethod
    def _time_problem(t: float, t_prev) -> str:
        if not np.isfinite(t):
            return f"communication point {t} is not finite"
        return f"time {t} s does not advance past the last sample's {t_prev!r} s (or went backwards before)"

    def _fail_safe_outputs(self) -> None:
        B = self.table.bools
        B[self.col] = True
        B[self.col_any] = True
        B[self.fault] = True

    def _refused(self, t: float, problem: str) -> bool:
        """A step that is not taken: error-level message, outputs fail-safe, fmi2Discard."""
        self.slave.log(f"t={t}: {problem}; outputs fail-safe (fault, collision asserted)", _status("error"))
        self._faulted = True
        self._fail_safe_outputs()
        return False

    def _fault(self, t: float, problem: str = "") -> bool:
        """Bad input or time: hold the state, assert every collision flag and ``fault`` (fail-safe)."""
        R = self.table.reals
        if not self._faulted:
            problem = problem or self._check(R[self.q], R[self.qd], R[self.tau]) or "input rejected"
            self.slave.log(f"t={t}: fault, {problem}; outputs fail-safe (collision asserted)",
                           _status("warning"))
        self._faulted = True
        self._fail_safe_outputs()
        return True

    def _clear_fault(self, t: float) -> None:
        self.slave.log(f"t={t}: inputs sane again, fault cleared", _status("ok"))
        self._faulted = False

    def _check(self, q, qd, tau) -> str:
        # one comparison for the sane case (NaN compares False, so it lands in the slow path);
        # the byte test is a fast .all() on a 3n-bool array
        if b"\x00" not in (np.abs(self.table.reals[self._in]) <= self._in_limit).tobytes():
            return ""
        for name, x, lim in (("q", q, ABSURD_Q), ("qd", qd, self.vel_limit), ("tau", tau, self.eff_limit)):
            for i, v in enumerate(x):
                bound = lim if np.isscalar(lim) else lim[i]
                if not np.isfinite(v):
                    return f"input {name}[{i + 1}] = {v}"
                if abs(v) > bound:
                    return f"input {name}[{i + 1}] = {v} is absurd (|{name}| > {bound:g})"
        return "unknown"

    # -- state (rollback masters) ------------------------------------------------------
    def get_state(self) -> dict:
        if self.kernel is not None:
            self.kernel.to_observer()
        return {"format": STATE_FORMAT, "version": STATE_VERSION, "model": self.meta["model_identifier"],
                "n": self.n, "table": self.table.state(), "observer": self.obs.get_state(),
                "faulted": self._faulted, "initialized": self._initialized, "terminated": self._terminated}

    def _state_problem(self, s) -> str:
        if not isinstance(s, dict):
            return "not a state of this FMU"
        if "invalid" in s:
            return s["invalid"]
        if s.get("format") != STATE_FORMAT or s.get("version") != STATE_VERSION:
            return f"a state of another format or version ({s.get('format')!r} {s.get('version')!r})"
        if s.get("model") != self.meta["model_identifier"] or s.get("n") != self.n:
            return (f"a state of another model ({s.get('model')!r}, {s.get('n')!r} joints; this FMU: "
                    f"{self.meta['model_identifier']!r}, {self.n})")
        tab = s.get("table", {})
        sizes = [len(tab.get(k, ())) for k in ("reals", "bools", "ints")]
        if sizes != [len(self.table.info)] * 3:
            return f"a state with {sizes} variable values, this FMU has {len(self.table.info)}"
        return ""

    def set_state(self, s: dict) -> None:
        """Restore a state: its variables, observer and mode; the parameters in use are re-derived
        from its variable values. A state that does not fit is refused: an error-level message, the
        instance unchanged but for its outputs, which read fail-safe."""
        problem = self._state_problem(s)
        if not problem:
            before = self.get_state()
            try:
                self._restore(s)
            except Exception as exc:        # ModelError, ValueError, KeyError, TypeError: a foreign state
                self._restore(before)
                problem = f"the state cannot be restored ({type(exc).__name__}: {exc})"
        if problem:
            self.slave.log(f"fmi2SetFMUstate: {problem}; state not restored, outputs fail-safe", _status("error"))
            self._faulted = True
            self._fail_safe_outputs()

    def _restore(self, s: dict) -> None:
        self.table.set_state(s["table"])
        self.obs.set_state(s["observer"])
        self._faulted = bool(s["faulted"])
        self._initialized, self._terminated = bool(s["initialized"]), bool(s["terminated"])
        if self._initialized:              # the parameters in use: those of the restored variables
            self._apply_parameters(initial=True)
            if self._kernel_wanted != bool(self.table.bools[self.ckern]):
                self._setup_kernel()
            elif self.kernel is not None:
                self.kernel.from_observer()
        self._dirty = not self._initialized

    def to_xml(self, root):
        # outputs change only in doStep: no direct feed-through from any input
        deps = {i: [] for i, v in enumerate(self.table.info) if v.causality == "output"}
        return patch_model_description(root, self.table, deps)


def _status(name: str):
    from pythonfmu.enums import Fmi2Status
    return getattr(Fmi2Status, name)
