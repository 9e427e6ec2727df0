"""Collision and contact flags from the residual: standstill widening, latching, time faults.

Streaming (:class:`FlagState`, one call per sample) and offline (:func:`offline_flags`,
whole arrays) give the same flags; the compiled kernel mirrors the streaming form.

Rules (the safety function; README "Detection at rest" states the resulting blind zone):

* **Widening at rest.** A resting joint's friction holds it anywhere within its static
  level, so its residual may reach that level without a contact. Its thresholds are
  widened there by ``margin`` (at most the friction model's static level), weighted by
  ``standstill_weight(qd_filtered)`` and only for a joint that is *at rest*:
  - with a command (q_d, qd_d): commanded to rest (|qd_d| < standstill_velocity), not stalled
    (commanded to move while it did not move, until it moves again), and at
    its commanded position (|q - q_d| <= command_tolerance, which must admit the servo error
    stiction alone can hold). A joint pinned away from its command, or commanded to move but
    not moving, is not at rest;
  - without one: resting (|qd_filtered| < standstill_velocity) for at least ``dwell``
    seconds without drifting more than ``position_tolerance`` from where it came to rest
    (a joint pushed while resting starts its rest anew).
* **Latching.** A collision flag, once raised, stays raised while |r| is above the
  *un-widened* contact threshold, and drops only after ``hold_time`` seconds below it, or
  on an acknowledge. A contact that stalls its joint therefore stays flagged. A flag latched
  when the observer restarts (time went backwards) stays raised until it is acknowledged
  (:meth:`FlagState.restart`): the restarted residual cannot tell whether the contact ended.
* **Contact episodes** (not latching, not a safety flag): an episode rises with the collision
  flag (|r| above the widened threshold) and ends once |r| has stayed at or below its release
  level for ``release_time``. The release level is the contact threshold (+ widening) while the
  joint moves, and the (widened) threshold itself while it *holds a pose*: with a command,
  commanded to rest and not stalled; without one, resting (|qd_filtered| below
  standstill_velocity). At rest friction may hold any residual up to its static level after a
  touch has ended (the arm does not spring back past stiction), often above the contact level,
  so there the latch would never fall; each touch of a held pose is its own episode instead.
* **Faults** (bad inputs, time that does not advance) assert every collision flag; that is
  the caller's part (observer.py, observer_fmu.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


#: [s] slack of the hold and dwell comparisons: hosts pass communication points that differ from
#: a recording's time stamps by rounding (t = k h summed, or from integer nanoseconds), and a
#: sample that falls exactly on a hold or dwell boundary must be decided the same everywhere
TIME_EPS = 1e-9


def standstill_weight(qd, standstill_velocity: float) -> np.ndarray:
    """Weight of the standstill widening: 1 at rest, 0 above standstill_velocity, linear between.

    The one implementation (streaming, offline and ``calibrate`` use it); a few in-place numpy
    calls because it runs every observer step.
    """
    if standstill_velocity <= 0:
        return np.zeros(np.shape(qd))
    w = np.abs(qd)
    w *= -1.0 / standstill_velocity
    w += 1.0
    return np.maximum(w, 0.0, out=w)


@dataclass
class FlagSettings:
    """Per-joint thresholds [N*m] and the timing of widening and latching."""

    thresholds: np.ndarray
    contact_thresholds: np.ndarray
    margin: np.ndarray                  # widening at rest, already capped by the friction model
    standstill_velocity: float          # [rad/s]
    position_tolerance: float           # [rad] drift from where a joint came to rest (no command)
    dwell: float                        # [s] time at rest before widening (no command)
    hold_time: float                    # [s] a raised flag drops this long after |r| < contact level
    command_tolerance: float = 5e-3     # [rad] |q - q_d| above it: pinned away from the command
    release_time: float = 0.05          # [s] a contact episode ends this long after |r| <= its release level

    @property
    def widens(self) -> bool:
        return bool(self.standstill_velocity > 0 and np.any(self.margin))


def blind_zone_at_rest(thresholds, margin) -> np.ndarray:
    """Per joint, the largest |r| a joint resting by the no-command rule (after the dwell, not
    pushed beyond the position tolerance) may carry unflagged: threshold + capped margin [N*m]."""
    return np.asarray(thresholds, dtype=float) + np.asarray(margin, dtype=float)


def as_external_torque(level, K) -> np.ndarray:
    """A residual level [N*m] as the external joint torque that reaches it: r -> K tau_ext in steady
    state (eq. 13), so level / K (inf where K = 0: nothing is detected)."""
    level, K = np.asarray(level, dtype=float), np.asarray(K, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(K > 0, level / np.where(K > 0, K, 1.0), np.inf)


def command_rest(q, qd_d, q_d, standstill_velocity: float, tol: float) -> np.ndarray:
    """Commanded to rest at its commanded position (NaN commands: not at rest)."""
    with np.errstate(invalid="ignore"):
        return (np.abs(qd_d) < standstill_velocity) & (np.abs(np.asarray(q) - q_d) <= tol)


class FlagState:
    """The streaming flag logic's state (per joint)."""

    def __init__(self, n: int):
        self.n = n
        self.reset()

    def reset(self) -> None:
        n = self.n
        self.resting = np.zeros(n, dtype=bool)
        self.anchor = np.zeros(n)
        self.rest_since = np.zeros(n)
        self.held = np.zeros(n, dtype=bool)
        self.stalled = np.zeros(n, dtype=bool)
        self.last_above = np.full(n, -np.inf)
        self.widen = np.zeros(n)
        self.episode = np.zeros(n, dtype=bool)
        self.episode_above = np.full(n, -np.inf)

    def restart(self) -> None:
        """A fresh rest and episode state after the observer restarted; a latched flag survives
        until it is acknowledged (``last_above`` = +inf: held whatever the residual does)."""
        held = self.held.copy()
        self.reset()
        self.held = held
        self.last_above = np.where(held, np.inf, -np.inf)

    def rest_ok(self, s: FlagSettings, t: float, qf, qdf, q, command) -> tuple[np.ndarray, np.ndarray]:
        """(where the widening may apply, where the joint holds a pose) at this sample; updates the
        rest state. Holding a pose (the episodes' release at rest): commanded to rest and not
        stalled with a command, resting without one."""
        still = np.abs(qdf) < s.standstill_velocity
        if command is not None:
            q_d, qd_d = command
            with np.errstate(invalid="ignore"):
                moving_cmd = ~(np.abs(qd_d) < s.standstill_velocity)       # NaN counts as moving
            self.stalled = (self.stalled | (still & moving_cmd)) & still
            hold = still & ~self.stalled & ~moving_cmd
            return hold & command_rest(q, qd_d, q_d, s.standstill_velocity, s.command_tolerance), hold
        new = still & (~self.resting | (np.abs(qf - self.anchor) > s.position_tolerance))
        self.anchor = np.where(new, qf, self.anchor)
        self.rest_since = np.where(new, t, self.rest_since)
        self.resting = still
        return still & (t - self.rest_since >= s.dwell - TIME_EPS), still

    def update(self, s: FlagSettings, t: float, r, qf, qdf, q, command=None, acknowledge: bool = False):
        """(collision, contact, episode) for the residual r of the sample at time t."""
        ok, hold = self.rest_ok(s, t, qf, qdf, q, command)
        return self.flags(s, t, r, ok, hold, qdf, acknowledge)

    def flags(self, s: FlagSettings, t: float, r, ok, hold, qdf, acknowledge: bool = False):
        """:meth:`update` after :meth:`rest_ok` gave (ok, hold) for this sample (the rest bias,
        rest_bias.py, takes its part in between)."""
        a = np.abs(r)
        if s.widens:
            w = standstill_weight(qdf, s.standstill_velocity)
            w *= s.margin
            self.widen = np.where(ok, w, 0.0)
        else:
            self.widen = np.zeros(self.n)
        raw = a > s.thresholds + self.widen
        contact = a > s.contact_thresholds + self.widen
        above = raw | (a > s.contact_thresholds)
        # +inf (latched across a restart) stays until an acknowledge
        self.last_above = np.where(above & (self.last_above != np.inf), t, self.last_above)
        if acknowledge:
            self.held = raw
            self.last_above = np.where(above, t, -np.inf)
        else:
            self.held = raw | (self.held & (above | (t - self.last_above < s.hold_time - TIME_EPS)))
        level = np.where(hold, s.thresholds, s.contact_thresholds) + self.widen
        ep_above = raw | (a > level)
        self.episode_above = np.where(ep_above, t, self.episode_above)
        self.episode = raw | (self.episode & (ep_above | (t - self.episode_above < s.release_time - TIME_EPS)))
        return self.held.copy(), contact, self.episode.copy()

    STATE = ("resting", "anchor", "rest_since", "held", "last_above", "widen", "stalled", "episode",
             "episode_above")
    BOOL = ("resting", "held", "stalled", "episode")

    def get_state(self) -> dict:
        return {k: getattr(self, k).tolist() for k in self.STATE}

    def set_state(self, d: dict) -> None:
        for k in self.STATE:
            if k in d:
                v = np.array(d[k], dtype=bool if k in self.BOOL else float)
                if v.shape != (self.n,):
                    raise ValueError(f"flag state {k} has shape {v.shape}, expected ({self.n},)")
                setattr(self, k, v)


def _ffill_index(mask: np.ndarray) -> np.ndarray:
    """Per column, the index of the last True at or before each row (-1 before the first)."""
    idx = np.where(mask, np.arange(len(mask))[:, None], -1)
    return np.maximum.accumulate(idx, axis=0)


def _first_beyond(x: np.ndarray, a: int, e: int, tol: float) -> int:
    """First index in (a, e) where |x - x[a]| > tol, else e; searched in growing chunks, so a long
    rest that re-anchors often costs its length, not its length squared."""
    k, chunk = a, 256
    while k < e:
        stop = min(e, k + chunk)
        out = np.flatnonzero(np.abs(x[k:stop] - x[a]) > tol)
        if out.size:
            return k + int(out[0])
        k, chunk = stop, chunk * 2
    return e


def rest_state_offline(s: FlagSettings, t, qf, qdf, q, command=None) -> tuple[np.ndarray, np.ndarray]:
    """:meth:`FlagState.rest_ok` over a recording (N, n): (widening may apply, holds a pose)."""
    still = np.abs(qdf) < s.standstill_velocity
    if command is not None:
        q_d, qd_d = command
        with np.errstate(invalid="ignore"):
            moving_cmd = ~(np.abs(qd_d) < s.standstill_velocity)
        # stalled: set where commanded to move while still, reset where the joint moves
        stalled = _ffill_index(still & moving_cmd) > _ffill_index(~still)
        hold = still & ~stalled & ~moving_cmd
        return hold & command_rest(q, qd_d, q_d, s.standstill_velocity, s.command_tolerance), hold
    N, n = qf.shape
    since = np.full((N, n), np.inf)
    tol = s.position_tolerance
    for j in range(n):
        st = still[:, j]
        starts = np.flatnonzero(st & ~np.concatenate([[False], st[:-1]]))
        ends = np.flatnonzero(st & ~np.concatenate([st[1:], [False]])) + 1
        x = qf[:, j]
        for a, e in zip(starts, ends):
            # the rest restarts wherever the joint drifts beyond tol from its anchor
            while a < e:
                b = _first_beyond(x, a, e, tol)
                since[a:b, j] = t[a]
                a = b
    return still & (t[:, None] - since >= s.dwell - TIME_EPS), still


def rest_ok_offline(s: FlagSettings, t, qf, qdf, q, command=None) -> np.ndarray:
    """:meth:`FlagState.rest_ok`'s widening mask over a recording (N, n)."""
    return rest_state_offline(s, t, qf, qdf, q, command)[0]


def _latch(t, raw, above, hold: float) -> np.ndarray:
    """Raised by ``raw``, held while ``above`` and for ``hold`` s after (FlagState.update's rule)."""
    li = _ffill_index(above)
    last_above = np.where(li >= 0, t[np.maximum(li, 0)], -np.inf)
    cont = above | (t[:, None] - last_above < hold - TIME_EPS)
    prev = np.concatenate([np.zeros((1, cont.shape[1]), bool), cont[:-1]])
    run_start = _ffill_index(cont & ~prev)
    return cont & (_ffill_index(raw) >= run_start) & (run_start >= 0)


def latch_offline(s: FlagSettings, t, a, raw) -> np.ndarray:
    """:meth:`FlagState.update`'s latch over a recording: a raised flag holds while |r| is
    above the contact threshold and for hold_time after."""
    return _latch(t, raw, raw | (a > s.contact_thresholds), s.hold_time)


def offline_flags(s: FlagSettings, t, r, qf, qdf, q, command=None, latched=None):
    """(collision, contact, widening, rest weight, episode) over a recording; the flags equal
    FlagState.update per sample. The rest weight (N, n) is standstill_weight where the joint is
    at rest by the rules above, else 0: the widening is margin * rest weight. ``latched`` (n,):
    flags latched when this stretch started after a restart (held throughout: no acknowledge)."""
    a = np.abs(r)
    if s.standstill_velocity > 0:
        ok, hold = rest_state_offline(s, t, qf, qdf, q, command)
        w = np.where(ok, standstill_weight(qdf, s.standstill_velocity), 0.0)
    else:
        w, hold = np.zeros_like(a), np.zeros(a.shape, bool)
    widen = w * s.margin if s.widens else np.zeros_like(a)
    raw = a > s.thresholds + widen
    contact = a > s.contact_thresholds + widen
    collision = latch_offline(s, t, a, raw)
    if latched is not None:
        collision |= np.asarray(latched, bool)
    level = np.where(hold, s.thresholds, s.contact_thresholds) + widen
    episode = _latch(t, raw, raw | (a > level), s.release_time)
    return collision, contact, widen, w, episode
