"""The Kalman momentum observer (``observer.type = "kalman"``), after Wahrburg et al. 2018.

Per joint i a two-state filter on the generalized momentum p_i and the disturbance d_i
(the external torque, sign as in observer.py), the disturbance a random walk:

    dp/dt = beta + d + w_tau,   dd/dt = w_d,   measurement  z = p = (M(q) + diag(I_rotor)) qd + v

with beta = tau - tau_f_hat + C^T(q, qd) qd - G(q) (the same model terms, prefilter and friction
as the first-order observer, observer.py), w_tau white torque noise of per-sample standard
deviation sigma_tau (``kalman_torque_noise`` [N*m]), w_d white of intensity q_d = sigma_d^2
(``kalman_disturbance_intensity`` [N^2*m^2/s]: d drifts by sigma_d sqrt(T) in T), v of
standard deviation sigma_p
(``kalman_momentum_noise`` [N*m*s]). The residual is r = K d_hat.

Step from sample k-1 to k with the actual step h = t_k - t_{k-1} (jittered time stamps are
exact; nothing is cached per step), beta trapezoidal over the step:

    predict   p- = p + h ((beta_{k-1} + beta_k)/2 + d),   d- = d
              P- = F P F^T + Q,   F = [[1, h], [0, 1]],
              Q = q_d [[h^3/3, h^2/2], [h^2/2, h]] + diag((sigma_tau h)^2, 0)
    update    S = P-_pp + sigma_p^2,  k = P-[:, p] / S,  nu = z_k - p-
              x = x- + k nu,   P = (I - k [1 0]) P-

The first sample starts p = z_0, d = 0, P = diag(sigma_p^2, 0). Everything is element-wise
on per-joint arrays, in the order the compiled kernel (observer_kernel.c, ``cobs_kalman``)
repeats: the two agree to rounding.
"""
from __future__ import annotations

import numpy as np


class KalmanState:
    """The filter's state per joint: momentum estimate and the 2x2 covariance (pp, pd, dd)."""

    def __init__(self, n: int):
        self.p_hat = np.zeros(n)
        self.P_pp = np.zeros(n)
        self.P_pd = np.zeros(n)
        self.P_dd = np.zeros(n)

    def start(self, p: np.ndarray, sigma_p: np.ndarray) -> None:
        """First sample: the momentum is measured, the disturbance taken as 0 (known exactly)."""
        self.p_hat = np.array(p, dtype=float)
        self.P_pp = sigma_p * sigma_p
        self.P_pd = np.zeros_like(self.P_pp)
        self.P_dd = np.zeros_like(self.P_pp)

    def get_state(self) -> dict:
        return {k: getattr(self, k).tolist() for k in ("p_hat", "P_pp", "P_pd", "P_dd")}

    def set_state(self, d: dict) -> None:
        for k in ("p_hat", "P_pp", "P_pd", "P_dd"):
            setattr(self, k, np.array(d[k], dtype=float))


def kalman_step(st: KalmanState, d: np.ndarray, h: float, z, beta_prev, beta,
                sigma_tau, sigma_p, q_d) -> np.ndarray:
    """One predict/update over the step h; updates ``st`` and returns the new d_hat."""
    bm = (beta_prev + beta) * 0.5
    p_m = st.p_hat + h * (bm + d)
    sd2 = q_d
    th = sigma_tau * h
    hc = h * st.P_dd
    a = st.P_pp + h * (st.P_pd + st.P_pd + hc) + (th * th + sd2 * h * h * h / 3.0)
    b = st.P_pd + hc + sd2 * h * h * 0.5
    c = st.P_dd + sd2 * h
    S = a + sigma_p * sigma_p
    k1 = a / S
    k2 = b / S
    nu = z - p_m
    st.p_hat = p_m + k1 * nu
    d_new = d + k2 * nu
    st.P_pp = a - k1 * a
    st.P_pd = b - k1 * b
    st.P_dd = c - k2 * b
    return d_new


def kalman_offline(t, p, beta, sigma_tau, sigma_p, q_d, d0=None) -> np.ndarray:
    """d_hat over a recording (N, n): :func:`kalman_step` per sample from a fresh start (the
    disturbance estimate starting at ``d0``, default 0)."""
    N, n = p.shape
    st = KalmanState(n)
    st.start(p[0], sigma_p)
    out = np.zeros((N, n))
    if d0 is not None:
        out[0] = d0
    d = out[0]
    for k in range(1, N):
        d = kalman_step(st, d, float(t[k] - t[k - 1]), p[k], beta[k - 1], beta[k], sigma_tau, sigma_p, q_d)
        out[k] = d
    return out

