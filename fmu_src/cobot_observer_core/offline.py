"""The observer over a whole recording (the offline path): the same result as
:meth:`~.observer.MomentumObserver.step` per sample, vectorised.

Friction, measurement correction and the prefilter act on whole columns, pinocchio is
mapped over the rows (``RigidBodyModel.observer_terms_batch``), the momentum update is a
first-order recursion (``lfilter`` on uniform steps) and the flags come from
:func:`.flags.offline_flags`. Time that does not advance splits the recording into
stretches that each start afresh, as the streaming observer restarts (``time_check``);
stale inputs (``stale_check``) are fault rows the observer steps over.
"""
from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from .contact import contact_link_index
from .errors import InputError
from .filters import delay_offline, foh_coefficients, lowpass_offline, uniform_steps
from .flags import TIME_EPS, FlagState, offline_flags, standstill_weight
from .model import ArmModel
from .observer import MomentumObserver, ObserverResult
from .observer_kalman import kalman_offline
from .sensing import backward_rate, lead
from .rest_bias import RestBias


def check_inputs(t, q, qd, tau, n: int, *, time_faults: bool = False) -> None:
    """Shape, finiteness and (unless ``time_faults``) strictly increasing time of a recording."""
    t = np.asarray(t)
    if t.ndim != 1 or len(t) < 2:
        raise InputError("a recording needs at least 2 samples")
    for name, x in (("q", q), ("qd", qd), ("tau", tau)):
        x = np.asarray(x)
        if x.shape != (len(t), n):
            raise InputError(f"{name} has shape {x.shape}, expected ({len(t)}, {n}) for {n} joints")
        bad = ~np.isfinite(x)
        if bad.any():
            k, j = np.argwhere(bad)[0]
            raise InputError(f"{name}[{j + 1}] is not finite at row {k + 1} (t={t[k]})")
    if not np.all(np.isfinite(t)):
        raise InputError("time has non-finite values")
    dt = np.diff(t)
    if not time_faults and np.any(dt <= 0):
        k = int(np.argmax(dt <= 0)) + 1
        raise InputError(f"time must increase strictly: row {k + 1} has t={t[k]} after t={t[k - 1]}")


def stale_rows(t, inputs, stale_time: float) -> np.ndarray:
    """Rows whose inputs have been bit-identical for ``stale_time`` s or longer (0: none), as
    :meth:`MomentumObserver.stale_check` rejects them; for a recording whose time increases."""
    N = len(t)
    if stale_time <= 0 or N < 2:
        return np.zeros(N, bool)
    same = np.concatenate([[False], np.all(inputs[1:] == inputs[:-1], axis=1)])
    if not same.any():
        return np.zeros(N, bool)
    run_start = np.maximum.accumulate(np.where(~same, np.arange(N), 0))
    return same & (t - t[run_start] >= stale_time - TIME_EPS)


def time_segments(t, inputs, stale_time: float = 0.0) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Split a recording where time does not advance, as :meth:`MomentumObserver.time_check` does.

    Returns (segments: row indices each processed from a fresh start, fault rows, skipped rows:
    exact repeats whose outputs are those of the row before). Stale rows (``stale_time``) are
    faults inside a segment: the observer holds its state over them.
    """
    N = len(t)
    segments, faults, skips = [], [], []
    if np.all(np.diff(t) > 0):               # the common case, without a Python loop
        stale = stale_rows(t, inputs, stale_time)
        return [np.flatnonzero(~stale)], np.flatnonzero(stale), np.zeros(0, int)
    cur: list[int] = [0]
    t_prev, last, restart_after, changed_at = t[0], 0, None, t[0]
    for k in range(1, N):
        if restart_after is not None:
            if t[k] > restart_after:         # the observer restarts here
                restart_after, cur, t_prev, last, changed_at = None, [k], t[k], k, t[k]
                continue
            restart_after = t[k]
            faults.append(k)
            continue
        if t[k] > t_prev:
            same = np.array_equal(inputs[k], inputs[last])
            if same and stale_time > 0 and t[k] - changed_at >= stale_time - TIME_EPS:
                faults.append(k)
                continue
            if not same:
                changed_at = t[k]
            cur.append(k)
            t_prev, last = t[k], k
        elif t[k] == t_prev and np.array_equal(inputs[k], inputs[last]):
            skips.append(k)
        elif t[k] < t_prev:
            faults.append(k)
            restart_after = t[k]
            segments.append(np.array(cur))
            cur = []
        else:
            faults.append(k)
    segments.append(np.array(cur))
    segments = [sg for sg in segments if len(sg)]
    return segments, np.array(faults, int), np.array(skips, int)


def run_offline(model: ArmModel, t, q, qd, tau, *, filter_tau: float | None = None,
                q_d=None, qd_d=None) -> ObserverResult:
    """The observer over a whole recording; equals :meth:`MomentumObserver.step` per sample.

    Vectorised: friction, measurement correction and the prefilter act on whole
    columns; only the pinocchio calls run per sample. ``q_d``, ``qd_d`` (N, n): the commanded
    motion, if recorded. Rows whose time does not advance and rows of stale inputs are faults
    (every collision flag set), exact repeats keep the outputs of the row before, as in the
    streaming observer; flags latched when time went backwards stay raised after the restart.
    """
    t = np.asarray(t, dtype=float)
    q, qd, tau = (np.asarray(x, dtype=float) for x in (q, qd, tau))
    n = model.n
    check_inputs(t, q, qd, tau, n, time_faults=True)
    command = None if q_d is None else (np.asarray(q_d, dtype=float), np.asarray(qd_d, dtype=float))
    stale_time = model.settings.stale_input_time
    inputs = np.hstack([q, qd, tau])
    if np.all(np.diff(t) > 0) and not stale_rows(t, inputs, stale_time).any():
        return _run_segment(model, t, q, qd, tau, filter_tau, command, t[0])   # one stretch
    segs, faults, _repeats = time_segments(t, inputs, stale_time)
    parts, latched, bias = [], None, None
    for ix in segs:
        parts.append(_run_segment(model, t[ix], q[ix], qd[ix], tau[ix], filter_tau,
                                  None if command is None else (command[0][ix], command[1][ix]), t[0], latched,
                                  bias))
        latched = parts[-1].collision[-1]     # held when the next restart comes
        bias = parts[-1].bias_state           # the rest bias is kept across a restart
    N = len(t)
    first = parts[0]
    out = {f: (None if getattr(first, f) is None else np.zeros((N,) + getattr(first, f).shape[1:],
                                                               dtype=getattr(first, f).dtype))
           for f in ("r", "collision", "collision_any", "contact", "tau_f", "qd_filtered", "threshold",
                     "contact_link", "force", "fault", "widening", "rest_weight", "episode", "bias", "hold")}
    written = np.zeros(N, bool)
    for ix, res in zip(segs, parts):
        for f, arr in out.items():
            if arr is not None:
                arr[ix] = getattr(res, f)
        written[ix] = True
    # rows not processed: repeats and faults take the row before (faults: flags asserted)
    for k in range(N):
        if not written[k] and k > 0:
            for f, arr in out.items():
                if arr is not None:
                    arr[k] = arr[k - 1]
    if len(faults):
        out["fault"][faults] = True
        out["collision"][faults] = True
        out["collision_any"][faults] = True
    return ObserverResult(t, **out)


def corrected_signals(model: ArmModel, t, q, qd, tau) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The observer's step 1 over whole columns: tau <- (tau - offset)/scale, the motion (time_delay > 0)
    or the torque (< 0) delayed to align them, then q, qd corrected for the encoders' errors
    (joint_offset, joint_compliance on the aligned torque and its backward difference)."""
    tau_c = (np.asarray(tau, dtype=float) - model.torque_offset) / model.torque_scale
    d = model.time_delay
    if np.any(d):
        q, qd = delay_offline(t, q, np.maximum(d, 0)), delay_offline(t, qd, np.maximum(d, 0))
        tau_c = delay_offline(t, tau_c, np.maximum(-d, 0))
    if model.sensing.motion():
        q, qd = model.sensing.true_motion(q, qd, tau_c, backward_rate(t, tau_c))
    return q, qd, tau_c


def _run_segment(model: ArmModel, t, q, qd, tau, filter_tau, command, t_origin: float,
                 latched=None, bias: RestBias | None = None) -> ObserverResult:
    """One stretch of strictly increasing time from a fresh observer (``t_origin``: the recording's
    first time, friction_drift's t = 0, as the streaming observer keeps it across a restart;
    ``latched``: the flags held when it restarted; ``bias``: the rest bias state then)."""
    obs = MomentumObserver(model)
    if filter_tau is not None:
        obs.set_filter_tau(filter_tau)
    n = model.n
    q_raw = q
    q, qd, tau_c = corrected_signals(model, t, q, qd, tau)
    ftau = obs.filter.tau
    lag = obs._lag
    prev = None if lag is None else np.vstack([tau_c[:1], tau_c[:-1]])   # the sample before (lead without Q)
    h = None if lag is None else np.concatenate([[0.0], np.diff(t)])[:, None]
    if obs.friction_on_raw:
        tau_f = obs._friction(q, qd, t - t_origin, tau_c)
        cols = [q, qd, tau_c - tau_f] + ([] if lag is None else [tau_c])
        y = lowpass_offline(t, np.hstack(cols), ftau)
        qf, qdf, net = y[:, :n], y[:, n:2 * n], y[:, 2 * n:3 * n]
        if lag is not None:
            net = net + _lead(y[:, 3 * n:], tau_c, prev, h, lag, ftau) - y[:, 3 * n:]
    else:
        y = lowpass_offline(t, np.hstack([q, qd, tau_c]), ftau)
        qf, qdf = y[:, :n], y[:, n:2 * n]
        yt = y[:, 2 * n:] if lag is None else _lead(y[:, 2 * n:], tau_c, prev, h, lag, ftau)
        tau_f = obs._friction(qf, qdf, t - t_origin, yt)
        net = yt - tau_f
    N = len(t)
    p, beta = obs.terms_batch(t, t - t_origin, qf, qdf)      # the changed model after a payload_change
    beta += net
    r_prime = np.zeros((N, n))
    on_bias = obs.rest_bias_time > 0
    r0 = -beta[0] if on_bias else None       # rest bias: the arm taken at rest at its first sample
    if obs.type == "kalman":
        r_prime = kalman_offline(t, p, beta, obs.kalman_torque_noise, obs.kalman_momentum_noise,
                                 obs.kalman_disturbance_intensity, r0)
    elif N > 1:
        h = np.diff(t)
        if uniform_steps(h):
            drive = np.zeros((N, n))
            e, g = foh_coefficients(float(h[0]), obs.K_r)
            drive[1:] = ((1.0 - e) * (np.diff(p, axis=0) / h[0] - beta[:-1])
                         - g * np.diff(beta, axis=0))
            for j in range(n):
                if r0 is None:
                    r_prime[:, j] = lfilter([1.0], [1.0, -e[j]], drive[:, j])
                else:                        # zi = r'_0 makes y_0 = r'_0 (drive_0 = 0)
                    r_prime[:, j] = lfilter([1.0], [1.0, -e[j]], drive[:, j], zi=[r0[j]])[0]
        else:
            if r0 is not None:
                r_prime[0] = r0
            for k in range(1, N):
                e, g = foh_coefficients(h[k - 1], obs.K_r)
                r_prime[k] = (e * r_prime[k - 1] + (1.0 - e) * ((p[k] - p[k - 1]) / h[k - 1] - beta[k - 1])
                              - g * (beta[k] - beta[k - 1]))
    r = r_prime * obs.K
    b = hold = None
    if on_bias:
        col, con, widen, rest_w, episode, r, b, hold, bias = flags_with_rest_bias(obs, t, r, qf, qdf, q_raw,
                                                                                 command, latched, bias)
    else:
        col, con, widen, rest_w, episode = offline_flags(obs.flag_settings(), t, r, qf, qdf, q_raw, command,
                                                         latched)
    force = None
    link = contact_link_index(con)
    if obs.force_estimator is not None:
        force = np.zeros((N, 3))
        for k in np.flatnonzero(link):
            force[k] = obs.force_estimator.estimate(qf[k], r[k] / obs.K, int(link[k]))
    return ObserverResult(t, r, col, col.any(axis=1), con, tau_f, qdf.copy(), obs.thresholds + widen,
                          np.asarray(link).reshape(N), force, np.zeros(N, bool), widen, rest_w, episode, b, bias,
                          hold)


def flags_with_rest_bias(obs: MomentumObserver, t, r_raw, qf, qdf, q, command, latched, bias):
    """The flags with the rest bias (rest_bias.py): sample by sample, as the streaming observer
    (the bias depends on the flags before it). Returns (collision, contact, widening, rest weight,
    episode, r - b, b, where the joint holds a pose, the bias state at the end)."""
    N, n = r_raw.shape
    s = obs.flag_settings()
    fs = FlagState(n)
    if latched is not None:                  # a restart: flags latched then stay (FlagState.restart)
        fs.held = np.asarray(latched, bool).copy()
        fs.restart()
    if bias is None:
        bias = RestBias(n)
    else:
        bias.restart()
    out = {k: np.zeros((N, n), bool) for k in ("col", "con", "ep", "hold")}
    widen, w, e, b = (np.zeros((N, n)) for _ in range(4))
    for k in range(N):
        cmd = None if command is None else (command[0][k], command[1][k])
        ok, hold = fs.rest_ok(s, t[k], qf[k], qdf[k], q[k], cmd)
        out["hold"][k] = hold
        e[k] = bias.residual(r_raw[k], hold, fs.held, fs.episode, obs.rest_bias_limit)
        b[k] = bias.bias
        out["col"][k], out["con"][k], out["ep"][k] = fs.flags(s, t[k], e[k], ok, hold, qdf[k])
        widen[k] = fs.widen
        if s.standstill_velocity > 0:
            w[k] = np.where(ok, standstill_weight(qdf[k], s.standstill_velocity), 0.0)
        bias.update(r_raw[k], t[k] - t[k - 1] if k else 0.0, hold, out["ep"][k], obs.rest_bias_time,
                    obs.rest_bias_limit)
    return out["col"], out["con"], widen, w, out["ep"], e, b, out["hold"], bias


def _lead(y, u, u_prev, h, lag, filter_tau):
    """sensing.lead over whole columns (h (N, 1), 0 at the first row: no derivative there)."""
    if filter_tau > 0:
        return lead(y, u, u_prev, None, lag, filter_tau)
    out = np.array(u, dtype=float, copy=True)
    ok = h[:, 0] > 0
    out[ok] = u[ok] + lag * (u[ok] - u_prev[ok]) / h[ok]
    return out
