"""The compiled observer step (``observer_kernel.c``) through ctypes.

:class:`CompiledStep` runs :meth:`MomentumObserver.step` with the per-sample
arithmetic in C and pinocchio's three calls (gravity, CRBA, Coriolis matrix)
from Python in between, reading pinocchio's results through its ``data`` views
(no copies). The numpy observer stays the reference: the tests hold the two
within 1e-10 N·m, and a :class:`MomentumObserver` still owns the settings and
the state format (:meth:`CompiledStep.to_observer` / :meth:`from_observer`).

The library is compiled when an FMU is built (``cobot-observer build``) and
shipped in its resources; without it, or for an unsupported model
(``time_delay`` effects), the FMU runs the numpy observer.
"""
from __future__ import annotations

import ctypes
import platform
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

from . import effects as fx
from .observer import MomentumObserver

SOURCE = Path(__file__).with_name("observer_kernel.c")
LIBRARY_NAME = "observer_kernel.so"
ABI = 6
#: flags the library must be compiled with: no FMA contraction or fast-math, numpy's roundings
CFLAGS = ["-O2", "-std=c99", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math"]


def platform_tag() -> str:
    """Subfolder of an FMU's resources/kernel/ for this interpreter's platform, e.g. linux-x86_64."""
    return f"{sys.platform}-{platform.machine()}"


def library_path(resources: str | Path) -> Path:
    return Path(resources) / "kernel" / platform_tag() / LIBRARY_NAME
OK, FAULT, SKIP, TIME_FAULT, RESTART, STALE = 0, 1, 2, 3, 4, 5

_d, _i32, _i64, _p = ctypes.c_double, ctypes.c_int32, ctypes.c_int64, ctypes.c_void_p


class _Cobs(ctypes.Structure):
    """Mirror of ``cobs_t`` (checked against the library's sizeof at load)."""

    _fields_ = (
        [(k, _i32) for k in ("abi", "n", "n_exp", "compensate", "friction_on_raw", "measurement",
                             "widen", "has_force", "has_command", "acknowledge")]
        + [(k, _d) for k in ("band", "filter_tau", "standstill_velocity", "position_tolerance", "dwell",
                             "hold_time", "command_tolerance")]
        + [(k, _p) for k in ("L2", "neg_d", "offset", "scale", "rotor", "K_r", "K", "th", "cth", "ssm",
                             "in_limit", "inp", "cmd", "out_r", "out_tau_f", "out_F", "out_col", "out_col_any",
                             "out_con", "out_con_any", "out_fault", "out_link", "pin_g", "pin_M", "pin_C",
                             "qfd", "u", "phi", "net")]
        + [("has_prev", _i32), ("filter_started", _i32), ("restart_pending", _i32), ("contact_link", _i64)]
        + [(k, _d) for k in ("t_prev", "t_cur", "h", "filter_h", "filter_e", "filter_g", "obs_h",
                             "restart_after")]
        + [(k, _p) for k in ("y", "u_prev", "p_prev", "beta_prev", "r_prime", "r", "tau_f", "q_filtered",
                             "qd_filtered", "e", "g", "A", "B", "collision", "contact", "force", "in_prev",
                             "resting", "held", "stalled", "anchor", "rest_since", "last_above",
                             "widen_now")]
        + [("pin_ctq", _p)]          # ABI 3: C^T qd from the caller (the native FMU); NULL here
        # ABI 4: the Kalman observer's settings and state (observer_kalman.py), its switch
        + [(k, _p) for k in ("k_tau", "k_p", "k_d", "p_hat", "P_pp", "P_pd", "P_dd")]
        + [("kalman", _i32)]
        # ABI 5: the stale-input watchdog and contact episodes
        + [(k, _d) for k in ("stale_time", "release_time", "changed_at")]
        + [(k, _p) for k in ("episode", "episode_above", "out_episode", "out_episode_any")]
        # ABI 6: the rest bias (rest_bias.py)
        + [("rest_bias_time", _d), ("bias_started", _i32)]
        + [(k, _p) for k in ("rb_limit", "bias", "was_hold", "out_bias")]
    )


def load_library(path: str | Path) -> ctypes.CDLL:
    """Load a compiled kernel; raise OSError if it is missing, foreign or of another layout."""
    lib = ctypes.CDLL(str(path))
    try:
        lib.cobs_abi.restype = lib.cobs_sizeof.restype = ctypes.c_int
    except AttributeError:
        raise OSError(f"{path} is not an observer kernel (no cobs_abi)") from None
    if lib.cobs_abi() != ABI or lib.cobs_sizeof() != ctypes.sizeof(_Cobs):
        raise OSError(f"{path}: kernel ABI {lib.cobs_abi()}/{lib.cobs_sizeof()} bytes, "
                      f"expected {ABI}/{ctypes.sizeof(_Cobs)}")
    lib.cobs_pre.argtypes = [_p, _d]
    lib.cobs_pre.restype = ctypes.c_int
    lib.cobs_post.argtypes = [_p]
    lib.cobs_post.restype = _i64
    lib.cobs_outputs.argtypes = [_p]
    lib.cobs_outputs.restype = None
    return lib


def unsupported(observer: MomentumObserver) -> str | None:
    """Why this observer cannot run compiled (None: it can): an effect the registry marks as not
    compiled (``Effect.compiled``) that is active, i.e. not at its neutral values."""
    for e in observer.model.params.effects:
        spec = fx.EFFECTS[e.effect]
        if not spec.compiled and any(e.parameters.get(k) != v for k, v in spec.default.items()):
            return f"{spec.name} effects run on the numpy path only (the kernel does not evaluate them)"
    d = observer.dynamics.data
    n = observer.n
    for name in ("M", "C"):
        a = getattr(d, name)
        if a.shape != (n, n) or not a.flags.f_contiguous or a.dtype != np.float64:
            return f"pinocchio data.{name} is not a column-major {n}x{n} float64 view"
    return None


class KernelIO:
    """Where the kernel reads its inputs and writes its outputs (FMU variable arrays, or its own)."""

    def __init__(self, n: int, inputs=None, r=None, tau_f=None, F=None, collision=None,
                 collision_any=None, contact=None, contact_any=None, fault=None, link=None, command=None,
                 episode=None, episode_any=None, bias=None):
        def arr(x, size, dtype):
            a = np.zeros(size, dtype=dtype) if x is None else x
            if a.dtype != dtype or a.shape != (size,) or not a.flags.c_contiguous:
                raise ValueError(f"kernel I/O array must be contiguous {dtype} of {size}")
            return a
        self.inputs = arr(inputs, 3 * n, np.float64)
        self.command = arr(command, 2 * n, np.float64)     # q_d, qd_d
        self.r, self.tau_f, self.F = arr(r, n, np.float64), arr(tau_f, n, np.float64), arr(F, 3, np.float64)
        self.collision, self.contact = arr(collision, n, np.bool_), arr(contact, n, np.bool_)
        self.collision_any, self.contact_any = arr(collision_any, 1, np.bool_), arr(contact_any, 1, np.bool_)
        self.fault, self.link = arr(fault, 1, np.bool_), arr(link, 1, np.int64)
        self.episode, self.episode_any = arr(episode, n, np.bool_), arr(episode_any, 1, np.bool_)
        self.bias = arr(bias, n, np.float64)              # the rest bias taken out of r


class CompiledStep:
    """One observer step in C; the observer's state lives here while it runs."""

    def __init__(self, lib: ctypes.CDLL, observer: MomentumObserver, io: KernelIO | None = None,
                 input_limit: np.ndarray | None = None):
        """``input_limit`` (3n): |q|, |qd|, |tau| above it (or NaN) is a FAULT; default: only NaN/Inf."""
        why = unsupported(observer)
        if why:
            raise ValueError(why)
        self.observer = observer
        m = observer.model
        n = self.n = observer.n
        self.io = io = io or KernelIO(n)
        cf = m.compiled()
        K = cf.exp_c.shape[1]
        f64 = np.float64
        self._arrays: dict[str, np.ndarray] = {}       # everything the struct points to, kept alive
        s = self._s = _Cobs()

        def bind(field: str, a: np.ndarray) -> np.ndarray:
            assert a.flags.c_contiguous or a.ndim == 2 and a.flags.f_contiguous
            self._arrays[field] = a
            setattr(s, field, a.ctypes.data)
            return a

        s.abi, s.n, s.n_exp = ABI, n, K
        s.has_force = int(observer.force_estimator is not None)
        s.measurement = int(observer._measurement)
        s.friction_on_raw = int(observer.friction_on_raw)
        s.band = observer.band
        s.standstill_velocity = observer.standstill_velocity
        bind("L2", np.ascontiguousarray(cf._L2, dtype=f64))
        bind("neg_d", np.ascontiguousarray(cf._neg_d if K else np.zeros(1), dtype=f64))
        bind("offset", np.ascontiguousarray(m.torque_offset, dtype=f64))
        bind("scale", np.ascontiguousarray(m.torque_scale, dtype=f64))
        bind("rotor", np.ascontiguousarray(m.dynamics.rotor_inertia, dtype=f64))
        for f in ("K_r", "K", "th", "cth", "ssm"):
            bind(f, np.zeros(n))
        bind("in_limit", np.full(3 * n, np.finfo(float).max) if input_limit is None
             else np.ascontiguousarray(input_limit, dtype=f64).reshape(3 * n))
        for f, a in (("inp", io.inputs), ("cmd", io.command), ("out_r", io.r), ("out_tau_f", io.tau_f), ("out_F", io.F),
                     ("out_col", io.collision), ("out_col_any", io.collision_any),
                     ("out_con", io.contact), ("out_con_any", io.contact_any), ("out_fault", io.fault),
                     ("out_link", io.link), ("out_episode", io.episode), ("out_episode_any", io.episode_any),
                     ("out_bias", io.bias)):
            bind(f, a)
        d = observer.dynamics.data                     # the observer's own pinocchio data
        self._pm, self._pd = observer.dynamics.model, d
        # pinocchio's data views: the algorithms write g, M, C in place; the kernel reads them there
        self._g, self._M, self._C = bind("pin_g", d.g), bind("pin_M", d.M), bind("pin_C", d.C)
        qfd = bind("qfd", np.zeros(2 * n))
        self._qf, self._qdf = qfd[:n], qfd[n:]
        bind("u", np.zeros(3 * n))
        bind("phi", np.zeros(2 * (6 + K)))
        bind("net", np.zeros(n))
        for f in ("y", "u_prev"):
            bind(f, np.zeros(3 * n))
        for f in ("p_prev", "beta_prev", "r_prime", "r", "tau_f", "q_filtered", "qd_filtered",
                  "e", "g", "A", "B", "k_tau", "k_p", "k_d", "p_hat", "P_pp", "P_pd", "P_dd"):
            bind(f, np.zeros(n))
        for f in ("collision", "contact", "resting", "held", "stalled", "episode", "was_hold"):
            bind(f, np.zeros(n, dtype=bool))
        for f in ("rb_limit", "bias"):
            bind(f, np.zeros(n))
        bind("force", np.zeros(3))
        bind("in_prev", np.zeros(3 * n))
        for f in ("anchor", "rest_since", "last_above", "widen_now", "episode_above"):
            bind(f, np.zeros(n))
        self.r = self._arrays["r"]
        self._addr = ctypes.addressof(s)
        self._pre, self._post, self._outputs = lib.cobs_pre, lib.cobs_post, lib.cobs_outputs
        self._grav, self._crba, self._cor = (pin.computeGeneralizedGravity, pin.crba,
                                             pin.computeCoriolisMatrix)
        self._fe = observer.force_estimator
        self.load_settings()
        self.from_observer(observer)

    def load_settings(self) -> None:
        """Copy the observer's (tunable) settings into the kernel, e.g. after an FMU parameter change."""
        o, s, a = self.observer, self._s, self._arrays
        if not np.array_equal(a["K_r"], o.K_r):
            s.obs_h = 0.0                        # coefficients for the old gain: recompute
        if s.filter_tau != o.filter.tau:
            s.filter_h = 0.0
        a["K_r"][:], a["K"][:] = o.K_r, o.K
        a["th"][:], a["cth"][:], a["ssm"][:] = o.thresholds, o.contact_thresholds, o._margin
        s.compensate = int(o.compensate)
        s.widen = int(o._widen)
        s.position_tolerance, s.dwell, s.hold_time = o.position_tolerance, o.dwell, o.hold_time
        s.command_tolerance = o.command_tolerance
        s.stale_time, s.release_time = o.stale_time, o.release_time
        s.filter_tau = o.filter.tau
        s.kalman = int(o.type == "kalman")
        s.rest_bias_time = o.rest_bias_time
        a["rb_limit"][:] = o.rest_bias_limit
        a["k_tau"][:], a["k_p"][:] = o.kalman_torque_noise, o.kalman_momentum_noise
        a["k_d"][:] = o.kalman_disturbance_intensity

    def step(self, t: float, command: bool = False, acknowledge: bool = False) -> int:
        """Process the sample in ``io.inputs`` taken at ``t`` (``command``: read q_d, qd_d from
        ``io.command``): OK, FAULT (absurd input), SKIP (a repeat of the last sample),
        TIME_FAULT (time not finite or not advancing) or STALE (inputs unchanged for the
        observer's stale_time); nothing changes on the last four."""
        s = self._s
        s.has_command, s.acknowledge = command, acknowledge
        status = self._pre(self._addr, t)
        if status == RESTART:                  # time went backwards before: start afresh here
            self.to_observer()                 # (latched flags stay until acknowledged)
            self.observer.reset(keep_origin=True, keep_latch=True)
            self.from_observer()
            status = self._pre(self._addr, t)
        if status:
            return status
        m, d, qf = self._pm, self._pd, self._qf
        self._grav(m, d, qf)
        self._crba(m, d, qf)
        self._cor(m, d, qf, self._qdf)
        link = self._post(self._addr)
        if link and self._fe is not None:
            force = self._arrays["force"]
            force[:] = self._fe.estimate(qf, self.r / self.observer.K, int(link))
            self.io.F[:] = force
        return OK

    @property
    def t_prev(self) -> float | None:
        """Time of the last processed sample (None before the first)."""
        return self._s.t_prev if self._s.has_prev else None

    @property
    def changed_at(self) -> float:
        """Time of the first sample of the current run of unchanged inputs (the stale watchdog)."""
        return self._s.changed_at

    def write_outputs(self) -> None:
        """The current state's outputs into ``io`` (after a fault, or a repeated sample)."""
        self._outputs(self._addr)

    # -- state: the observer's format -----------------------------------------------------
    def to_observer(self, obs: MomentumObserver | None = None) -> MomentumObserver:
        """Copy the kernel's state into a MomentumObserver (then its get_state() is this state)."""
        obs = obs or self.observer
        s, a = self._s, self._arrays
        obs.t_prev = s.t_prev if s.has_prev else None
        for f in ("p_prev", "beta_prev", "r_prime", "r", "tau_f", "q_filtered", "qd_filtered", "force"):
            setattr(obs, f, a[f].copy())
        obs.collision, obs.contact = a["collision"].copy(), a["contact"].copy()
        obs.episode = a["episode"].copy()
        obs.contact_link = int(s.contact_link)
        fs = obs.flag_state
        fs.resting, fs.held, fs.stalled = a["resting"].copy(), a["held"].copy(), a["stalled"].copy()
        fs.anchor, fs.rest_since = a["anchor"].copy(), a["rest_since"].copy()
        fs.last_above, fs.widen = a["last_above"].copy(), a["widen_now"].copy()
        fs.episode, fs.episode_above = a["episode"].copy(), a["episode_above"].copy()
        obs._changed_at = s.changed_at if s.has_prev else None
        rb = obs.rest_bias
        rb.bias, rb.was_hold, rb.started = a["bias"].copy(), a["was_hold"].copy(), bool(s.bias_started)
        obs.bias_used = self.io.bias.copy()
        for f in ("p_hat", "P_pp", "P_pd", "P_dd"):
            setattr(obs.kalman, f, a[f].copy())
        obs._last_inputs = a["in_prev"].copy() if s.has_prev else None
        obs._restart_after = s.restart_after if s.restart_pending else None
        obs._h = s.obs_h if s.obs_h > 0 else None
        obs._e, obs._g, obs._A, obs._B = (a[f].copy() for f in ("e", "g", "A", "B"))
        flt = obs.filter
        flt.y, flt.u_prev, flt.started = a["y"].copy(), a["u_prev"].copy(), bool(s.filter_started)
        flt._h = s.filter_h if s.filter_h > 0 else None
        flt._e, flt._g = s.filter_e, s.filter_g
        return obs

    def from_observer(self, obs: MomentumObserver | None = None) -> None:
        """Take over a MomentumObserver's state (after its set_state() or reset())."""
        obs = obs or self.observer
        s, a = self._s, self._arrays
        s.has_prev = int(obs.t_prev is not None)
        s.t_prev = obs.t_prev if obs.t_prev is not None else 0.0
        for f in ("p_prev", "beta_prev", "r_prime", "r", "tau_f", "q_filtered", "qd_filtered", "force"):
            a[f][:] = getattr(obs, f)
        a["collision"][:], a["contact"][:] = obs.collision, obs.contact
        a["episode"][:] = obs.episode
        s.contact_link = int(obs.contact_link)
        fs = obs.flag_state
        a["resting"][:], a["held"][:], a["stalled"][:] = fs.resting, fs.held, fs.stalled
        a["anchor"][:], a["rest_since"][:] = fs.anchor, fs.rest_since
        a["last_above"][:], a["widen_now"][:] = fs.last_above, fs.widen
        a["episode_above"][:] = fs.episode_above
        s.changed_at = obs._changed_at if obs._changed_at is not None else 0.0
        rb = obs.rest_bias
        a["bias"][:], a["was_hold"][:], s.bias_started = rb.bias, rb.was_hold, int(rb.started)
        self.io.bias[:] = obs.bias_used
        for f in ("p_hat", "P_pp", "P_pd", "P_dd"):
            a[f][:] = getattr(obs.kalman, f)
        a["in_prev"][:] = obs._last_inputs if obs._last_inputs is not None else 0.0
        s.restart_pending = int(obs._restart_after is not None)
        s.restart_after = obs._restart_after if obs._restart_after is not None else 0.0
        if obs._h is not None:
            s.obs_h = obs._h
            for f, v in (("e", obs._e), ("g", obs._g), ("A", obs._A), ("B", obs._B)):
                a[f][:] = v
        else:
            s.obs_h = 0.0
        flt = obs.filter
        a["y"][:], a["u_prev"][:] = flt.y, flt.u_prev
        s.filter_started = int(flt.started)
        s.filter_h = flt._h if flt._h is not None else 0.0
        s.filter_e, s.filter_g = float(flt._e), float(flt._g)
        self.load_settings()
