"""Friction laws of the paper and of the Coulomb-viscous baseline.

All functions are elementwise over numpy arrays. Direction-dependent models
(the paper's Table 1 has one coefficient set per velocity sign) are evaluated
per branch and faded in across zero velocity by :func:`branch_weights`, so
the torque is continuous in ``qd``, does not chatter on encoder noise, and is
zero at rest: at qd = 0 the friction of a joint is whatever holds it (anywhere
within its static level), so nothing is claimed there, neither a Coulomb mean
nor a position ripple.
"""
from __future__ import annotations

import numpy as np

#: Half width [rad/s] of the band around qd = 0 in which the positive and the
#: negative branch are blended linearly (see :func:`direction_weight`).
DEFAULT_ZERO_VELOCITY_BAND = 0.01


def direction_weight(qd, band: float = DEFAULT_ZERO_VELOCITY_BAND):
    """Weight w of the positive-velocity branch: tau = w*tau_pos + (1-w)*tau_neg.

    w = clip(1/2 + qd/(2*band), 0, 1). Outside |qd| < band the model is exactly
    the branch of that direction, so identification there is unaffected; inside,
    sgn(qd) is replaced by the continuous ramp 2w-1 = clip(qd/band, -1, 1).
    band = 0 gives the discontinuous textbook sign function (w(0) = 1/2).
    """
    qd = np.asarray(qd, dtype=float)
    if band <= 0.0:
        return 0.5 * (1.0 + np.sign(qd))
    return np.clip(0.5 + qd / (2.0 * band), 0.0, 1.0)


def branch_weights(qd, band: float = DEFAULT_ZERO_VELOCITY_BAND):
    """Weights (w_pos, w_neg) of the two velocity branches: tau = w_pos*tau_pos + w_neg*tau_neg.

    w_pos = max(sigma, 0), w_neg = max(-sigma, 0) with the smooth sign
    sigma = clip(qd/band, -1, 1). Outside |qd| < band the model is exactly the
    branch of that direction (identification there is unaffected); inside, each
    branch fades linearly to 0 at qd = 0, where a resting joint's friction is
    unknown within its static level (the observer widens its thresholds there
    instead). band = 0 gives the textbook sign function with tau(0) = 0.
    """
    s = smooth_sign(qd, band)
    return np.maximum(s, 0.0), np.maximum(-s, 0.0)


def smooth_sign(qd, band: float = DEFAULT_ZERO_VELOCITY_BAND):
    """Continuous sgn(qd): clip(qd/band, -1, 1) (2w-1 of :func:`direction_weight`; the compiled
    kernel computes it the same way, qd * (1/band))."""
    qd = np.asarray(qd, dtype=float)
    if band <= 0.0:
        return np.sign(qd)
    return np.clip(qd * (1.0 / band), -1.0, 1.0)


def fourier_position(q, b1, b2, b3, b4):
    """Eq. 14: F_p(q) = B1 sin q + B2 cos q + B3 sin 2q + B4 cos 2q."""
    return b1 * np.sin(q) + b2 * np.cos(q) + b3 * np.sin(2 * q) + b4 * np.cos(2 * q)


def stribeck_velocity(qd, fc, fs, vs, fv, sign=None):
    """Eq. 15: F_v = [fc + (fs - fc) exp(-|qd/vs|^2)] sgn(qd) + fv qd.

    ``sign`` overrides sgn(qd) (e.g. +1 on the positive branch, or a smooth sign).
    """
    s = np.sign(qd) if sign is None else sign
    return (fc + (fs - fc) * np.exp(-np.abs(qd / vs) ** 2)) * s + fv * qd


def stribeck_fourier_eq16(q, qd, fc, fs, vs, fv, b1, b2, b3, b4, sign=None):
    """Eq. 16: tau_f = F_p(q) + F_v(qd)."""
    return fourier_position(q, b1, b2, b3, b4) + stribeck_velocity(qd, fc, fs, vs, fv, sign)


def stribeck_fourier_eq17(q, qd, a, b, c, d, e, f, g, h):
    """Eq. 17, the fitting form of one velocity direction.

    tau_f = a qd + b + c exp(-d qd^2) + e sin q + f cos q + g sin 2q + h cos 2q.
    On the branch of sign s it equals eq. 16 with a = fv, b = s fc,
    c = s (fs - fc), d = 1/vs^2 and e..h = B1..B4.
    """
    return (a * qd + b + c * np.exp(-d * qd * qd) + e * np.sin(q) + f * np.cos(q)
            + g * np.sin(2 * q) + h * np.cos(2 * q))


def coulomb_viscous(qd, fc, fv, band: float = DEFAULT_ZERO_VELOCITY_BAND):
    """The Lee & Song baseline: tau_f = fc sgn(qd) + fv qd, faded out at rest like every law
    here (branch_weights: (fc + fv |qd|) sigma; equal to it outside the zero-velocity band)."""
    s = smooth_sign(qd, band)
    return fc * s + fv * np.asarray(qd, dtype=float) * np.abs(s)
