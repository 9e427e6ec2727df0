"""Plots of the identification, after the paper's Fig. 4 and 5.

Per joint: friction data and both fitted models against velocity; the
angle-dependent (Fourier) part against angle, i.e. the data minus the fitted
velocity part with the fitted e..h curve; and the residual of both models.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..plots import plt

_C = {"pos": "C0", "neg": "C1"}
_SYM = {"pos": "+", "neg": "-"}


def plot_joint(path: Path, res, active: str) -> None:
    """Fig. 4/5 for one joint: vs velocity, the angle part vs angle, residuals over time.

    Data are the low-passed friction samples; model dots are the fitted models
    passed through the same filter at those samples (what was fitted); lines
    are the unfiltered model curves.
    """
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    ax_v, ax_q, ax_r = axes
    for b in res.branches():
        rw = res.rows[b.direction]
        q, qd, y, t = rw["q"], rw["qd"], rw["y"], rw["t"]
        k = b.keep
        col = _C[b.direction]
        sym = _SYM[b.direction]
        ax_v.plot(qd[k], y[k], ".", ms=1.5, color="0.6", zorder=1)
        if (~k).any():
            ax_v.plot(qd[~k], y[~k], "x", ms=3, color="C3", zorder=2)
        ax_v.plot(qd[k], b.pred[k], ".", ms=1.2, color=col, zorder=3,
                  label=f"eq. 17 ({sym}), RMSE {b.rmse:.3g} N·m")
        vs = np.linspace(b.velocity_range[0], b.velocity_range[1], 200) * b.sign
        ax_v.plot(vs, b.coulomb_viscous(vs), "--", color="k" if b.sign > 0 else "0.3", lw=1.2, zorder=4,
                  label=f"Coulomb-viscous ({sym}), RMSE {b.rmse_cv:.3g} N·m")
        # angle part: data minus the model's velocity part (filtered like the data)
        fq = y[k] - (b.pred[k] - b.fourier_part(q[k]))
        ax_q.plot(q[k], fq, ".", ms=1.5, color=col, alpha=0.35)
        qs = np.linspace(b.angle_range[0], b.angle_range[1], 300)
        ax_q.plot(qs, b.fourier_part(qs), color=col, lw=1.8, label=f"e..h fit ({sym})")
        ax_r.plot(t[k], y[k] - b.pred[k], ".", ms=1.2, color=col, label=f"eq. 17 ({sym})")
        ax_r.plot(t[k], y[k] - b.pred_cv[k], ".", ms=1.0, color="0.5" if b.sign > 0 else "0.75",
                  label=f"Coulomb-viscous ({sym})")
    ax_v.set_xlabel("qd [rad/s]")
    ax_v.set_ylabel("friction torque [N·m]")
    ax_v.set_title(f"{res.joint}: friction vs velocity (grey: data, x: MAD outliers)", fontsize=9)
    ax_v.legend(fontsize=7, markerscale=5)
    ax_q.set_xlabel("q [rad]")
    ax_q.set_ylabel("data - fitted velocity part [N·m]")
    ax_q.set_title(f"{res.joint}: angle part e sin q + f cos q + g sin 2q + h cos 2q", fontsize=9)
    ax_q.legend(fontsize=7)
    ax_r.set_xlabel("time in recording [s] (all recordings overlaid)")
    ax_r.set_ylabel("data - model [N·m]")
    ax_r.set_title(f"{res.joint}: residuals (active: {active})", fontsize=9)
    ax_r.legend(fontsize=7, markerscale=5, ncol=2)
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    if res.warnings:
        fig.text(0.01, 0.005, "warning: " + " | ".join(res.warnings)[:260], fontsize=6, color="C3")
    fig.tight_layout(rect=(0, 0.03 if res.warnings else 0, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_overview(path: Path, results) -> None:
    """Velocity part a qd + b + c exp(-d qd^2) of every identified joint, both models."""
    done = [r for r in results if r.identified]
    if not done:
        return
    n = len(done)
    cols = min(3, n)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.4 * rows), squeeze=False)
    for ax, r in zip(axes.flat, done):
        for b in r.branches():
            rw = r.rows[b.direction]
            ax.plot(rw["qd"], rw["y"], ".", ms=1, color="0.7")
            vs = np.linspace(b.velocity_range[0], b.velocity_range[1], 200) * b.sign
            mean_f = float(np.mean(b.fourier_part(rw["q"])))
            ax.plot(vs, b.velocity_part(vs) + mean_f, color=_C[b.direction], lw=1.6,
                    label=f"eq. 17 ({_SYM[b.direction]}) at mean Fourier part")
            ax.plot(vs, b.coulomb_viscous(vs), "--", color="k", lw=1)
        ax.set_title(r.joint, fontsize=9)
        ax.set_xlabel("qd [rad/s]", fontsize=8)
        ax.set_ylabel("N·m", fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
    axes.flat[0].legend(fontsize=6)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("identified friction vs velocity (grey: data; solid: eq. 17; dashed: Coulomb-viscous)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
