"""Rest bias: the level a joint's residual holds while the arm holds a pose, taken out before the flags.

At rest a real arm's residual sits at a static offset that depends on the pose (model error of
gravity, sensor offsets, friction holding the joint), so thresholds calibrated on some poses raise
false alarms on others, and a threshold that covers every offset is blind to a touch that moves
the residual towards zero. With ``rest_bias_time`` T_b > 0 (opt-in) the observer flags
e = r - b instead of r, b the joint's rest level (per joint, |b| <= ``rest_bias_limit`` L):

* **start**: the observer takes the arm to be at rest at its first sample: the disturbance estimate
  starts at the static value -beta (observer.py; no start-up transient) and b at that residual;
  after a restart (time went backwards) b is kept;
* **rest onset**: where a joint comes to hold a pose (flags.py's "holds a pose") with no flag raised,
  b restarts at its residual then;
* **slow path**: while the joint holds a pose and no contact episode is up, b follows the raw
  residual r with time constant T_b (a slow drift is absorbed; a touch rises far faster);
* **fast path**: during a contact episode b is frozen while |e| is above half the episode's peak
  or the residual still moves (|r - s| > the contact threshold, s the residual low-passed over
  ``contact_release_time``); once the contact has let go (below half its peak) and the residual is
  steady, b follows it over ``contact_release_time``: the level friction holds after a touch becomes
  the new rest level, so the episode ends and the next touch is its own;
* b is frozen while the joint moves (does not hold a pose) and on faulty samples.

What it costs, bounded by L: a contact present at the start or at a rest onset without a flag, one
rising slower than about threshold / T_b, and one that relaxes below half its peak and holds there
are absorbed up to L; beyond L the rest shows (the blind zone for them is threshold + widening + L).
A contact that stays near its peak (a clamp) keeps b frozen and stays flagged while it lasts.
``rest_bias_limit`` defaults to the thresholds; ``calibrate`` sets it to margin x the largest
residual at rest in the collision-free data (what the thresholds would need without the bias).

The numpy step, the offline path (a per-sample loop over the same code), the compiled kernel
(observer_kernel.c) and the native FMU run these operations in this order.
"""
from __future__ import annotations

import math

import numpy as np

#: a contact episode counts as let go once |e| is at most this fraction of its peak
RELEASE_FRACTION = 0.5


def rate(h: float, T: float) -> float:
    """The share of the way a first-order filter of time constant T goes in a step h (1 if T = 0)."""
    return -math.expm1(-h / T) if T > 0 else 1.0


class RestBias:
    """Per-joint rest bias state (module docstring)."""

    STATE = ("bias", "ref", "peak", "was_hold", "started")

    def __init__(self, n: int):
        self.n = n
        self.reset()

    def reset(self) -> None:
        n = self.n
        self.bias = np.zeros(n)
        self.ref = np.zeros(n)            # the residual low-passed over contact_release_time
        self.peak = np.zeros(n)           # the current episode's peak |e|
        self.was_hold = np.ones(n, bool)  # (no rest onset at the first sample: the start sets b)
        self.started = False

    def restart(self) -> None:
        """After a restart: b is kept (the restarted residual cannot tell what changed)."""
        bias, started = self.bias.copy(), self.started
        self.reset()
        self.bias, self.started = bias, started

    def residual(self, r, hold, held, episode, limit) -> np.ndarray:
        """e = r - b for this sample; first the start and the rest onsets (``held``, ``episode``:
        the flags of the sample before)."""
        if not self.started:
            self.bias = np.clip(r, -limit, limit)
            self.ref = np.array(r, dtype=float)
            self.started = True
        else:
            onset = hold & ~self.was_hold & ~held & ~episode
            self.bias = np.where(onset, np.clip(r, -limit, limit), self.bias)
        return r - self.bias

    def update(self, r, e, h: float, hold, episode, contact_thresholds, T_b: float, T_rel: float,
               limit) -> None:
        """After the flags of this sample (``episode``): the slow and the fast path."""
        a = np.abs(e)
        self.peak = np.where(episode, np.maximum(self.peak, a), 0.0)
        self.ref = self.ref + rate(h, T_rel) * (r - self.ref)
        slow = hold & ~episode
        fast = hold & episode & (a <= RELEASE_FRACTION * self.peak) & (np.abs(r - self.ref) <= contact_thresholds)
        alpha = np.where(fast, rate(h, T_rel), rate(h, T_b))
        moved = np.clip(self.bias + alpha * (r - self.bias), -limit, limit)
        self.bias = np.where(slow | fast, moved, self.bias)
        self.was_hold = np.array(hold, dtype=bool)

    def get_state(self) -> dict:
        return {"bias": self.bias.tolist(), "ref": self.ref.tolist(), "peak": self.peak.tolist(),
                "was_hold": self.was_hold.tolist(), "started": bool(self.started)}

    def set_state(self, d: dict) -> None:
        vals = {}
        for k in ("bias", "ref", "peak", "was_hold"):
            v = np.array(d[k], dtype=bool if k == "was_hold" else float)
            if v.shape != (self.n,):
                raise ValueError(f"rest bias state {k} has shape {v.shape}, expected ({self.n},)")
            vals[k] = v
        for k, v in vals.items():
            setattr(self, k, v)
        self.started = bool(d["started"])
