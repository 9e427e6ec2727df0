"""Tune the observer for detection delay on collision-free data (``cobot-observer calibrate --tune``).

For every setting of a grid (observer type, ``K_r``, ``filter_tau``; for the Kalman type its
disturbance bandwidth, the noise covariances estimated from the data), on the user's
collision-free recordings:

1. the observer runs over every recording and ``calibrate_residuals`` (calibrate.py: threshold =
   margin * max |r| moving, standstill widening at rest) gives the setting's *clean* thresholds:
   no false alarm on these recordings, with the stated margin;
2. a contact is a torque step added to the recordings themselves, on one joint at a time, at
   ``onsets`` onset samples per recording (at rest and while moving, whatever the data hold), of
   both signs, of size ``step_ratio`` x the *reference* setting's effective threshold at the onset
   (the reference = the parameter file's own settings, calibrated the same way): every setting
   is asked to find the same contacts;
3. delay = time from the onset sample to the first sample the flag rises (|r| above the effective
   threshold), a contact not flagged within ``window`` s is missed.

The observer is linear in the torque (the friction estimate depends on q, qd only), so the
residual of a recording with the step is the clean residual plus the step's response, computed
here from the same recursions (first-order hold filter and update, or the Kalman step with the
covariance at the onset); tests/test_tune.py checks that against run_offline on the recording
with the step added.

With the rest bias (``rest_bias_time`` > 0, rest_bias.py) the flagged residual is r - b: the step
response is superposed on the raw residual and the bias recursion (start, rest onsets, the slow
path, its limit) is run on the sum over the window, which is exact up to the first crossing (before
it no flag is up, so the fast path is idle); tests/test_tune.py checks it against run_offline.

4. false alarms out of sample: each recording in turn is left out, the thresholds (and the bias
   limit) calibrated on the others, and the alarm events on the left-out one counted
   (``cv_false_alarms``); with the rest bias the observer runs again on it with those settings (its
   bias then meets the left-out pose's rest level with the others' limit).

Data: many short recordings at rest are pooled. A recording shorter than ``MIN_RECORDING`` holds no
step (named in the report) but counts for the thresholds. A recording is refused only for what
looks like a contact, a transient: its residual leaving its own rest level (the residual relative
to the level it starts at, less its median) by more than ``CONTACT_FACTOR`` x the most any other
recording's does; a static offset, which depends on the pose, is not one.

Why steps go unflagged for every setting: without the rest bias a joint resting at a static offset
s (model error at that pose) needs a threshold above |s|, and a step against the offset moves the
residual to s - c, which a step of ``step_ratio`` x threshold leaves inside the threshold whenever
|s| > (step_ratio - 1) x threshold. No gain changes that; the report counts these contacts
(``offset_misses``: the steady state, clean residual at the onset plus the step's response at the
window's end, stays within the threshold) and the rest bias removes the cause.

The setting chosen minimises the mean delay, a missed contact counting as ``window``, among the
settings with no more left-out false alarms than the reference (zero on the recordings themselves
holds for every setting by construction; this is what says a setting generalises). ``K`` is not searched: it scales the residual and the clean thresholds alike, so it
changes neither delay nor false alarms.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from cobot_observer_core import ArmModel, load_model
from cobot_observer_core.observer import MomentumObserver, ObserverResult
from cobot_observer_core.observer_kalman import KalmanState, kalman_step
from cobot_observer_core.params import Params

from ..cosim.metrics import segments
from ..errors import UserError
from ..recording import Recording, observe_recording
from .calibrate import Calibration, bias_limit, calibrate_residuals, calibration_runs, unflagged

K_R_GRID = (10.0, 25.0, 50.0, 100.0, 200.0, 400.0)          # [1/s]
FILTER_GRID = (0.0, 0.005, 0.01, 0.02, 0.05)                # [s]
KALMAN_BANDWIDTH = (25.0, 50.0, 100.0, 200.0, 400.0)        # [rad/s] disturbance bandwidth omega
KALMAN_FILTER_GRID = (0.0, 0.01, 0.02)
SETTLE = 0.5            # [s] no onset before this (observer start, the rest dwell)
WINDOW = 0.5            # [s] a contact not flagged this long after its onset is missed
MIN_RECORDING = SETTLE + WINDOW     # [s] shorter recordings hold no step (they count for the thresholds)
CONTACT_FACTOR = 2.5    # a recording whose residual leaves its rest level by this x the others' most holds a contact


@dataclass(frozen=True)
class Setting:
    type: str
    K_r: float | None          # momentum
    filter_tau: float
    bandwidth: float | None    # kalman: omega [rad/s]

    @property
    def label(self) -> str:
        if self.type == "kalman":
            return f"kalman w={self.bandwidth:g} tau={self.filter_tau:g}"
        return f"momentum K_r={self.K_r:g} tau={self.filter_tau:g}"


@dataclass
class Evaluated:
    setting: Setting
    observer: dict                       # the observer settings written for it
    cal: Calibration
    delays: np.ndarray                   # per contact [s], NaN = missed
    at_rest: np.ndarray                  # per contact: the joint was at rest at the onset
    window: float
    cv_false_alarms: int = 0             # alarm events on each recording left out of the calibration
    offset_misses: int = 0               # missed contacts whose steady state stays within the threshold
    cv_per_recording: list[int] = field(default_factory=list)

    @property
    def missed(self) -> int:
        return int(np.isnan(self.delays).sum())

    @property
    def score(self) -> float:
        """Mean delay, a missed contact counting as the whole window [s]."""
        return float(np.mean(np.where(np.isnan(self.delays), self.window, self.delays)))

    def median(self, mask=None) -> float:
        d = self.delays if mask is None else self.delays[mask]
        d = d[~np.isnan(d)]
        return float(np.median(d)) if d.size else math.nan

    @property
    def mean_threshold(self) -> float:
        return float(np.mean(self.cal.thresholds))

    def summary(self) -> dict:
        return {"setting": self.setting.label, "type": self.setting.type, "K_r": self.setting.K_r,
                "filter_tau": self.setting.filter_tau, "bandwidth": self.setting.bandwidth,
                "score_s": self.score, "median_delay_s": self.median(),
                "median_delay_rest_s": self.median(self.at_rest),
                "median_delay_moving_s": self.median(~self.at_rest), "missed": self.missed,
                "contacts": int(self.delays.size), "cv_false_alarms": self.cv_false_alarms,
                "cv_false_alarms_per_recording": self.cv_per_recording, "offset_misses": self.offset_misses,
                "thresholds": self.cal.thresholds.tolist(), "standstill_margin": self.cal.standstill_margin.tolist(),
                "rest_bias_limit": None if self.cal.rest_bias_limit is None else self.cal.rest_bias_limit.tolist(),
                "mean_threshold": self.mean_threshold}


@dataclass
class TuneResult:
    reference: Evaluated
    results: list[Evaluated]
    chosen: Evaluated
    params: Params                       # a copy of the input with the chosen observer settings
    noise: dict                          # the Kalman noise estimated from the data, per joint
    step_ratio: float
    margin: float
    seconds: float
    notes: list[str] = field(default_factory=list)


def check_data(recs: list[Recording], names: list[str]) -> list[str]:
    """Enough collision-free data to tune (at least 2 recordings, one long enough to hold a step),
    else UserError saying how much is needed; returns the notes naming recordings too short for a
    step (they count for the thresholds)."""
    dur = [float(r.time[-1] - r.time[0]) for r in recs]
    short = [f"{r.path} ({d:.2f} s)" for r, d in zip(recs, dur) if d < MIN_RECORDING]
    if len(recs) < 2 or len(short) == len(recs):
        raise UserError(f"--tune needs at least 2 collision-free recordings, one of them >= {MIN_RECORDING:g} s "
                        f"({SETTLE:g} s settling + {WINDOW:g} s to flag) to hold a contact; got {len(recs)} with "
                        f"{sum(dur):.2f} s in all, the longest {max(dur):.2f} s")
    if not short:
        return []
    return [f"{len(short)} recording(s) too short to hold a step (< {MIN_RECORDING:g} s), used for the thresholds "
            f"only: {', '.join(short)}"]


def estimate_noise(model: ArmModel, recs: list[Recording]) -> dict:
    """Per-joint noise of the torque [N*m] and of the momentum M qd [N*m*s], from the data: a robust
    standard deviation of second differences (1.4826 MAD / sqrt(6)), which smooth motion hardly enters."""
    dyn = model.dynamics.instance()
    tau_d2, p_d2 = [], []
    for r in recs:
        p, _ = dyn.observer_terms_batch(r.q, r.qd)
        tau_d2.append(np.diff(r.tau, 2, axis=0))
        p_d2.append(np.diff(p, 2, axis=0))

    def sigma(x):
        x = np.vstack(x)
        return 1.4826 * np.median(np.abs(x - np.median(x, axis=0)), axis=0) / math.sqrt(6.0)
    h = float(np.median(np.concatenate([np.diff(r.time) for r in recs])))
    return {"torque": np.maximum(sigma(tau_d2), 1e-6), "momentum": np.maximum(sigma(p_d2), 1e-9), "h": h}


def observer_settings(s: Setting, noise: dict) -> dict:
    """The parameter file's observer entries for a setting. Kalman: the disturbance intensity for a
    bandwidth omega given the torque noise, q_d = omega^2 h sigma_tau^2 (observer_kalman.py)."""
    if s.type == "momentum":
        return {"type": "momentum", "K_r": s.K_r, "filter_tau": s.filter_tau}
    st, sp = noise["torque"], noise["momentum"]
    qd = s.bandwidth ** 2 * noise["h"] * st * st
    return {"type": "kalman", "filter_tau": s.filter_tau, "kalman_torque_noise": st.tolist(),
            "kalman_momentum_noise": sp.tolist(), "kalman_disturbance_intensity": qd.tolist()}


def grid(types=("momentum", "kalman")) -> list[Setting]:
    out = []
    if "momentum" in types:
        out += [Setting("momentum", k, f, None) for f in FILTER_GRID for k in K_R_GRID]
    if "kalman" in types:
        out += [Setting("kalman", None, f, w) for f in KALMAN_FILTER_GRID for w in KALMAN_BANDWIDTH]
    return out


def _model(urdf, params: Params, observer: dict) -> ArmModel:
    p = params.copy()
    p.observer.update(observer)
    return load_model(urdf, p)


def _onsets(rec: Recording, n_on: int, window: float) -> np.ndarray:
    """Onset samples, evenly from SETTLE to the last that leaves ``window``; none if it does not fit."""
    t = rec.time
    lo, hi = t[0] + SETTLE, t[-1] - window
    if hi < lo:
        return np.zeros(0, int)
    times = np.linspace(lo, hi, n_on) if n_on > 1 else np.array([lo])
    return np.unique(np.searchsorted(t, times))


def step_response(model: ArmModel, t: np.ndarray, k0: np.ndarray, W: int) -> np.ndarray:
    """(len(k0), W, n): the residual's response to a unit torque step in the tau column from sample
    k0 on (zero before), over W samples, by the observer's own recursions from a zero state."""
    obs = MomentumObserver(model)
    n, m = model.n, len(k0)
    unit = 1.0 / model.torque_scale                 # the measurement correction of the tau column
    idx = np.minimum(k0[:, None] + np.arange(W)[None, :], len(t) - 1)
    hh = t[idx] - t[np.maximum(idx - 1, 0)]          # h of each step (the first one: into the onset)
    tau_f = obs.filter.tau
    y = np.zeros((m, n))
    u_prev = np.zeros((m, n))
    beta_prev = np.zeros((m, n))
    out = np.zeros((m, W, n))
    if obs.type == "kalman":
        P = kalman_covariance(model, t, k0 - 1)
        st = KalmanState(n)
        st.p_hat, st.P_pp, st.P_pd, st.P_dd = np.zeros((m, n)), P[0], P[1], P[2]
    rp = np.zeros((m, n))
    for i in range(W):
        h = hh[:, i][:, None]
        u = np.broadcast_to(unit, (m, n))
        if tau_f == 0.0:
            y = u.copy()
        else:                                         # filters.LowPass, first-order hold
            a = (1.0 / tau_f) * h
            e, g = np.exp(-a), 1.0 + np.expm1(-a) / a
            y = y * e + ((1.0 - e) * u_prev + g * (u - u_prev))
        u_prev = u
        beta = y
        if obs.type == "kalman":
            rp = kalman_step(st, rp, h, np.zeros((m, n)), beta_prev, beta, obs.kalman_torque_noise,
                             obs.kalman_momentum_noise, obs.kalman_disturbance_intensity)
        else:                                         # observer.py, p = 0
            a = obs.K_r * h
            e, g = np.exp(-a), 1.0 + np.expm1(-a) / a
            rp = e * rp + (g - (1.0 - e)) * beta_prev - g * beta
        beta_prev = beta
        out[:, i] = obs.K * rp
    return out


def kalman_covariance(model: ArmModel, t: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(3, len(at), n): the Kalman covariance (pp, pd, dd) after the samples ``at`` of a run over
    time t (it depends on the time stamps only, not on the data)."""
    obs = MomentumObserver(model)
    n = model.n
    st = KalmanState(n)
    st.start(np.zeros(n), obs.kalman_momentum_noise)
    want = {int(k): i for i, k in enumerate(at)}
    out = np.zeros((3, len(at), n))
    z = np.zeros(n)
    for k in range(int(np.max(at)) + 1):
        if k > 0:
            kalman_step(st, z, float(t[k] - t[k - 1]), z, z, z, obs.kalman_torque_noise,
                        obs.kalman_momentum_noise, obs.kalman_disturbance_intensity)
        if k in want:
            out[:, want[k]] = st.P_pp, st.P_pd, st.P_dd
    return out


def _calibrated(model: ArmModel, cal: Calibration, contact_thresholds=None) -> ArmModel:
    """The model with a calibration's thresholds, widening and bias limit (the parameter file's
    contact-threshold rule: half the thresholds unless it states them)."""
    s = model.settings
    cth = 0.5 * cal.thresholds if contact_thresholds is None else np.asarray(contact_thresholds, float)
    return dataclasses.replace(model, settings=dataclasses.replace(
        s, thresholds=cal.thresholds.copy(), contact_thresholds=cth, standstill_margin=cal.standstill_margin.copy(),
        rest_bias_limit=s.rest_bias_limit if cal.rest_bias_limit is None else cal.rest_bias_limit.copy()))


def _stepped_bias(o: ObserverResult, t: np.ndarray, k0: np.ndarray, idx: np.ndarray, r_step: np.ndarray,
                  T_b: float, limit: np.ndarray) -> np.ndarray:
    """(onsets, W, n): the rest bias the flags use over each window of the run with the step (raw
    residual ``r_step``), by rest_bias.RestBias's recursion before any flag: rest onsets, the slow path
    where the joint holds a pose, the limit."""
    m, W, n = r_step.shape
    hold = o.hold[idx]                                      # (onsets, W, n)
    prev = o.hold[np.maximum(idx - 1, 0)]
    onset = hold & ~prev & (idx > 0)[:, :, None]
    out = np.zeros((m, W, n))
    b = o.bias[k0].copy()                                   # the bias in use at the onset (before its update)
    for i in range(W):
        if i > 0:                                           # the update after the sample before
            kp = idx[:, i - 1]
            h = (t[kp] - t[kp - 1])[:, None]
            alpha = -np.expm1(-h / T_b)
            b = np.where(hold[:, i - 1], np.clip(b + alpha * (r_step[:, i - 1] - b), -limit, limit), b)
        b = np.where(onset[:, i], np.clip(r_step[:, i], -limit, limit), b)
        out[:, i] = b
    return out


def evaluate(urdf, params: Params, setting: Setting, observer: dict, recs: list[Recording],
             onsets: list[np.ndarray], sizes: list[np.ndarray] | None, margin: float, rest_weight: float,
             window: float, limit: np.ndarray | None = None) -> tuple[Evaluated, list]:
    """Clean thresholds and the delays of the injected contacts for one setting. ``sizes``
    (per recording (onsets, n)): the contact sizes; None = step_ratio is applied by the caller
    (the reference run returns its effective thresholds at the onsets instead)."""
    model = _model(urdf, params, observer)
    biased = model.settings.rest_bias_time > 0
    fixed = limit is not None
    runs, limit = calibration_runs(model, recs, margin, limit)
    pairs = [(o.r, o.rest_weight) for o in runs]
    cal = calibrate_residuals(pairs, model.joint_names, margin, model.settings.standstill_velocity, rest_weight,
                              cap=model.static_friction_level())
    cal.rest_bias_limit = limit
    cth = params.observer.get("contact_thresholds")
    cth = None if cth is None else model.settings.contact_thresholds
    cv = []
    for i in range(len(runs)):
        rest = pairs[:i] + pairs[i + 1:]
        ci = calibrate_residuals(rest, model.joint_names, margin, model.settings.standstill_velocity, rest_weight,
                                 cap=model.static_friction_level())
        if biased:       # the left-out pose's own run, with the others' thresholds and bias limit
            ci.rest_bias_limit = limit if fixed else bias_limit(runs[:i] + runs[i + 1:], model.n, margin)
            res = observe_recording(_calibrated(model, ci, cth), recs[i])
            cv.append(len(segments((np.abs(res.r) > res.threshold).any(axis=1))))
        else:
            cv.append(len(segments(ci.flags(*pairs[i]).any(axis=1))))
    delays, rest, effs, offset_misses = [], [], [], 0
    for rec, o, k0, c in zip(recs, runs, onsets, sizes or [None] * len(recs)):
        eff = cal.effective(o.rest_weight)
        effs.append(eff[k0])
        if c is None or not len(k0):
            continue
        t = rec.time
        W = int(np.max(np.searchsorted(t, t[k0] + window, side="right") - k0))
        W = max(2, min(W, len(t) - int(k0.min())))
        resp = step_response(model, t, k0, W)
        idx = np.minimum(k0[:, None] + np.arange(W)[None, :], len(t) - 1)
        th = eff[idx]                                # (onsets, W, n)
        raw = o.r + o.bias if biased else o.r
        dt = t[idx] - t[k0][:, None]
        for sign in (1.0, -1.0):
            r_step = raw[idx] + sign * c[:, None, :] * resp
            e = r_step - _stepped_bias(o, t, k0, idx, r_step, model.settings.rest_bias_time, limit) \
                if biased else r_step
            above = np.abs(e) > th
            above &= (dt <= window + 1e-12)[:, :, None]
            first = np.argmax(above, axis=1)         # (onsets, n)
            hit = above.any(axis=1)
            d = np.where(hit, np.take_along_axis(dt[:, :, None].repeat(o.r.shape[1], 2),
                                                 first[:, None, :], 1)[:, 0, :], np.nan)
            # a contact whose steady state stays inside the threshold: no gain can flag it
            offset_misses += int((~hit & (np.abs(e[:, -1]) <= th[:, -1])).sum())
            delays.append(d.ravel())
            rest.append((o.rest_weight[k0] >= rest_weight).ravel())
    ev = Evaluated(setting, observer, cal, np.concatenate(delays) if delays else np.zeros(0),
                   np.concatenate(rest) if rest else np.zeros(0, bool), window, int(sum(cv)), offset_misses, cv)
    return ev, effs


def departures(model: ArmModel, recs: list[Recording]) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Per recording and joint: how far the residual leaves its own rest level, max |e - median e|
    (e: the residual less the level it starts at, i.e. the rest bias frozen after the start and the
    rest onsets, no thresholds; a static offset, whatever the pose, is 0, a transient its size; the
    observer's own start left out), the largest |r| (no bias), and e itself."""
    s = model.settings
    probe = unflagged(dataclasses.replace(model, settings=dataclasses.replace(s, rest_bias_time=1e12)))
    dep, peak, es = [], [], []
    for r in recs:
        res = observe_recording(probe, r)
        e = res.r
        peak.append(np.abs(e + res.bias).max(axis=0))
        # the start is left out: the observer takes the arm at rest from its first sample's raw torque,
        # and e then settles from that sample's noise to the filtered level (not a contact); it is left
        # for standstill_dwell (the time the flags wait before trusting a rest), at most half the recording
        skip = min(s.standstill_dwell, 0.5 * (r.time[-1] - r.time[0]))
        keep = r.time >= r.time[0] + skip
        e = np.where(keep[:, None], e, np.median(e[keep], axis=0))    # the start at the rest level
        dep.append(np.abs(e - np.median(e, axis=0)).max(axis=0))
        es.append(e)
    return np.array(dep), np.array(peak), es


def check_contacts(urdf, params: Params, observer: dict, recs: list[Recording]) -> None:
    """Refuse a recording whose residual leaves its rest level (:func:`departures`) by more than
    CONTACT_FACTOR x the largest |residual| of all the other recordings on some joint: it holds a
    contact (or motion the others lack). Its own static offset does not count."""
    model = _model(urdf, params, observer)
    dep, peak, es = departures(model, recs)
    for i, r in enumerate(recs):
        others = np.delete(peak, i, axis=0).max(axis=0)
        ratio = dep[i] / np.maximum(others, 1e-9)
        j = int(np.argmax(ratio))
        if ratio[j] > CONTACT_FACTOR:
            e = es[i][:, j]
            k = int(np.argmax(np.abs(e - np.median(e))))
            raise UserError(f"--tune: {r.path} looks like it holds a contact: joint {model.joint_names[j]}'s "
                            f"residual leaves its rest level by {dep[i, j]:.3g} N·m at t = {r.time[k]:.2f} s, "
                            f"{ratio[j]:.1f}x the largest residual of any other recording ({others[j]:.3g} N·m); "
                            f"a transient, not a pose's static offset: tune on collision-free recordings only "
                            f"(remove it)")


def tune(urdf, params: Params, recs: list[Recording], *, margin: float, rest_weight: float,
         step_ratio: float = 1.5, types=("momentum", "kalman"), onsets: int = 12, window: float = WINDOW,
         progress: bool = True, limit: np.ndarray | None = None) -> TuneResult:
    """Search the grid; returns the chosen setting and every setting's delays (module docstring)."""
    from ..progress import bar
    base = load_model(urdf, params)
    notes = check_data(recs, base.joint_names)
    noise = estimate_noise(base, recs)
    o = params.observer
    ref_obs = {k: o[k] for k in ("type", "K_r", "filter_tau", "kalman_torque_noise", "kalman_momentum_noise",
                                 "kalman_disturbance_intensity")}
    check_contacts(urdf, params, ref_obs, recs)
    ons = [_onsets(r, onsets, window) for r in recs]
    ref_setting = Setting(o["type"], o["K_r"] if np.isscalar(o["K_r"]) else None, float(o["filter_tau"]), None)
    _, effs = evaluate(urdf, params, ref_setting, ref_obs, recs, ons, None, margin, rest_weight, window, limit)
    sizes = [step_ratio * e for e in effs]
    ref, _ = evaluate(urdf, params, ref_setting, ref_obs, recs, ons, sizes, margin, rest_weight, window, limit)
    results = []
    for s in bar(grid(types), desc="tune", unit="setting", disable=not progress):
        ev, _ = evaluate(urdf, params, s, observer_settings(s, noise), recs, ons, sizes, margin, rest_weight,
                         window, limit)
        results.append(ev)
    ok = [e for e in results + [ref] if e.cv_false_alarms <= ref.cv_false_alarms]
    chosen = min(ok, key=lambda e: (e.score, e.missed))
    p = params.copy()
    p.observer.update(chosen.observer)
    if chosen is ref:
        notes.append("no setting of the grid is faster than the parameter file's own: kept")
    return TuneResult(ref, results, chosen, p, {k: (v.tolist() if hasattr(v, "tolist") else v)
                                                  for k, v in noise.items()},
                      step_ratio, margin, float(sum(r.time[-1] - r.time[0] for r in recs)), notes)

