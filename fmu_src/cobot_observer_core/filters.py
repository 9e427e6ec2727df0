"""First-order low-pass prefilter Q(s) = 1/(tau s + 1) (the paper's eq. 19).

Discretised exactly for inputs that are linear between samples (first-order
hold), at any, also varying, sample time h:

    a = h / tau,  e = exp(-a),  g = 1 - (1 - e)/a
    y_k = e y_{k-1} + (1 - e) u_{k-1} + g (u_k - u_{k-1})

Sampled, band-limited signals are best interpolated linearly, so this neither
lags (zero-order hold on u_{k-1}) nor leads (hold on u_k) by half a sample.
The filter starts at rest on the first sample (y_0 = u_0): no start-up transient.
"""
from __future__ import annotations

import math

import numpy as np
# Imported eagerly on purpose: a Python host (fmpy simulate) aborted at process exit in 19 of 40
# runs when the FMU did not load scipy.signal, 1 of 30 when it did. The cause is pythonfmu's
# exit-time use-after-free; the import only moves the heap layout (docs/interop.md, "Exit aborts").
from scipy.signal import lfilter


#: Sample intervals within this relative tolerance count as equal: time stamps like k*dt carry
#: float rounding, and recomputing exp() for every rounding difference changes nothing but speed.
STEP_RTOL = 1e-9


def same_step(h: float, h_ref: float | None) -> bool:
    return h_ref is not None and abs(h - h_ref) <= STEP_RTOL * h_ref


def uniform_steps(h: np.ndarray) -> bool:
    return bool(np.all(np.abs(h - h[0]) <= STEP_RTOL * h[0]))


def foh_coefficients(h: float, rate) -> tuple[np.ndarray, np.ndarray]:
    """(e, g) of the first-order-hold update for decay rate(s) ``rate`` [1/s]."""
    a = np.asarray(rate, dtype=float) * h
    e = np.exp(-a)
    g = 1.0 + np.expm1(-a) / a
    return e, g


class LowPass:
    """Streaming first-order low-pass on a vector signal (one sample per call)."""

    def __init__(self, tau: float, size: int):
        if not (tau >= 0.0 and math.isfinite(tau)):
            raise ValueError(f"filter time constant must be >= 0, got {tau}")
        self.tau = float(tau)
        self.size = size
        self.reset()

    def reset(self) -> None:
        self.y = np.zeros(self.size)
        self.u_prev = np.zeros(self.size)
        self.started = False
        self._h = None
        self._e = self._g = 0.0

    def __call__(self, u: np.ndarray, h: float) -> np.ndarray:
        """Filter sample ``u`` taken ``h`` seconds after the previous one."""
        if self.tau == 0.0 or not self.started:
            self.y[:] = u
            self.u_prev[:] = u
            self.started = True
            return self.y
        if not same_step(h, self._h):
            e, g = foh_coefficients(h, 1.0 / self.tau)
            self._h, self._e, self._g = h, float(e), float(g)
        self.y *= self._e
        self.y += (1.0 - self._e) * self.u_prev + self._g * (u - self.u_prev)
        self.u_prev[:] = u
        return self.y

    def get_state(self) -> dict:
        # the step the coefficients were computed for: a restored filter must reuse exactly it
        return {"y": self.y.tolist(), "u_prev": self.u_prev.tolist(), "started": self.started,
                "h": self._h}

    def set_state(self, s: dict) -> None:
        self.y = np.array(s["y"], dtype=float)
        self.u_prev = np.array(s["u_prev"], dtype=float)
        self.started = bool(s["started"])
        self._h = None
        if s.get("h") is not None and self.tau > 0:
            e, g = foh_coefficients(s["h"], 1.0 / self.tau)
            self._h, self._e, self._g = s["h"], float(e), float(g)


def lowpass_offline(t: np.ndarray, u: np.ndarray, tau: float) -> np.ndarray:
    """The same filter over a whole recording (N, m); vectorised for uniform steps."""
    u = np.asarray(u, dtype=float)
    if tau == 0.0 or len(t) < 2:
        return u.copy()
    h = np.diff(t)
    y = np.empty_like(u)
    y[0] = u[0]
    if uniform_steps(h):
        e, g = foh_coefficients(float(h[0]), 1.0 / tau)
        e, g = float(e), float(g)
        # y_k - e y_{k-1} = (1-e-g) u_{k-1} + g u_k, started at rest on u_0
        x = u - u[0]
        y = lfilter([g, 1.0 - e - g], [1.0, -e], x, axis=0) + u[0]
        y[0] = u[0]
        return y
    e, g = foh_coefficients(h, 1.0 / tau)
    for k in range(1, len(t)):
        y[k] = e[k - 1] * y[k - 1] + (1.0 - e[k - 1]) * u[k - 1] + g[k - 1] * (u[k] - u[k - 1])
    return y


class DelayLine:
    """x(t - delay) by linear interpolation of the samples seen so far.

    Before the first sample the first sample is held. Used to align the motion
    with a torque measurement that lags it (effect ``time_delay``).
    """

    def __init__(self, delay: np.ndarray):
        self.delay = np.asarray(delay, dtype=float)
        self.reset()

    def reset(self) -> None:
        self.t: list[float] = []
        self.x: list[np.ndarray] = []

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        self.t.append(t)
        self.x.append(np.array(x, dtype=float))
        horizon = t - float(self.delay.max()) - 1e-12
        while len(self.t) > 2 and self.t[1] <= horizon:  # keep one sample before the horizon
            self.t.pop(0)
            self.x.pop(0)
        ts = np.array(self.t)
        xs = np.array(self.x)
        out = np.empty_like(xs[-1])
        for j, d in enumerate(self.delay):
            out[j] = np.interp(t - d, ts, xs[:, j]) if d > 0 else xs[-1, j]
        return out

    def get_state(self) -> dict:
        return {"t": list(self.t), "x": [v.tolist() for v in self.x]}

    def set_state(self, s: dict) -> None:
        self.t = list(s["t"])
        self.x = [np.array(v, dtype=float) for v in s["x"]]


def delay_offline(t: np.ndarray, x: np.ndarray, delay: np.ndarray) -> np.ndarray:
    out = np.array(x, dtype=float, copy=True)
    for j, d in enumerate(np.asarray(delay, dtype=float)):
        if d > 0:
            out[:, j] = np.interp(t - d, t, x[:, j])
    return out
