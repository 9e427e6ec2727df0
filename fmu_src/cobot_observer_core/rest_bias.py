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
* **adaptation**: while the joint holds a pose and no contact episode is up on it, b follows the
  raw residual r with time constant T_b: a slow drift, and the level friction holds after a touch
  once the touch's episode has ended, are absorbed; a touch rises far faster than T_b;
* b is frozen while the joint moves (does not hold a pose), while its contact episode is up (a
  contact that holds the residual above the threshold, a clamp, stays flagged for as long as it
  lasts) and on faulty samples.

What it costs, bounded by L: a contact present at the start or at a rest onset without a flag, and
one rising slower than about threshold / T_b, are absorbed up to L; beyond L the rest shows (for
them the blind zone at rest is threshold + widening + L).
``rest_bias_limit`` defaults to the thresholds; ``calibrate`` sets it to margin x the largest
residual at rest in the collision-free data (what the thresholds would need without the bias).

The numpy step, the offline path (a per-sample loop over the same code), the compiled kernel
(observer_kernel.c) and the native FMU run these operations in this order.
"""
from __future__ import annotations

import math

import numpy as np


def rate(h: float, T: float) -> float:
    """The share of the way a first-order filter of time constant T goes in a step h (1 if T = 0)."""
    return -math.expm1(-h / T) if T > 0 else 1.0


class RestBias:
    """Per-joint rest bias state (module docstring)."""

    STATE = ("bias", "was_hold", "started")

    def __init__(self, n: int):
        self.n = n
        self.reset()

    def reset(self) -> None:
        n = self.n
        self.bias = np.zeros(n)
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
            self.started = True
        else:
            onset = hold & ~self.was_hold & ~held & ~episode
            self.bias = np.where(onset, np.clip(r, -limit, limit), self.bias)
        return r - self.bias

    def update(self, r, h: float, hold, episode, T_b: float, limit) -> None:
        """After the flags of this sample (``episode``): the adaptation over the step h."""
        moved = np.clip(self.bias + rate(h, T_b) * (r - self.bias), -limit, limit)
        self.bias = np.where(hold & ~episode, moved, self.bias)
        self.was_hold = np.array(hold, dtype=bool)

    def get_state(self) -> dict:
        return {"bias": self.bias.tolist(), "was_hold": self.was_hold.tolist(), "started": bool(self.started)}

    def set_state(self, d: dict) -> None:
        vals = {}
        for k in ("bias", "was_hold"):
            v = np.array(d[k], dtype=bool if k == "was_hold" else float)
            if v.shape != (self.n,):
                raise ValueError(f"rest bias state {k} has shape {v.shape}, expected ({self.n},)")
            vals[k] = v
        for k, v in vals.items():
            setattr(self, k, v)
        self.started = bool(d["started"])
