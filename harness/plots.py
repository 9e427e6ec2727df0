"""Plots (matplotlib, Agg backend: no display needed)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _grid(n: int, width: float = 11.0, row_h: float = 1.6):
    fig, axes = plt.subplots(n, 1, figsize=(width, max(3.0, row_h * n)), sharex=True, squeeze=False)
    return fig, axes[:, 0]


def residual_figure(model, res, title: str | None = None):
    """Residual per joint with the thresholds the flags really use and the flagged spans.

    The threshold drawn is ``res.threshold`` (per sample: the configured one, widened at rest
    by the standstill margin), so a flag is raised exactly where r leaves the band (or stays
    latched after it: the shaded spans are ``res.collision``).
    """
    n = model.n
    fig, axes = _grid(n)
    for i, ax in enumerate(axes):
        ax.plot(res.time, res.r[:, i], lw=0.8, color="C0", label="residual r")
        th = res.threshold[:, i]
        ax.plot(res.time, th, color="C3", lw=0.7, ls="--", label="effective threshold (widened at rest)")
        ax.plot(res.time, -th, color="C3", lw=0.7, ls="--")
        flag = res.collision[:, i]
        if flag.any():
            ax.fill_between(res.time, 0, 1, where=flag, transform=ax.get_xaxis_transform(),
                            color="C3", alpha=0.15, lw=0, label="flagged (collision)")
        ax.set_ylabel(f"{model.joint_names[i]}\n[N·m]", fontsize=7)
        ax.tick_params(labelsize=7)
    handles = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    axes[0].legend(handles.values(), handles.keys(), fontsize=7, loc="upper right", ncol=len(handles))
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title or f"residual r (K_r={model.settings.K_r[0]:g}, K={model.settings.K[0]:g}, "
                 f"friction compensation {'on' if model.settings.friction_compensation else 'off'})",
                 fontsize=9)
    fig.tight_layout()
    return fig


def plot_residual(path: Path, model, rec, res, title: str | None = None) -> None:
    """:func:`residual_figure` written to ``path``."""
    fig = residual_figure(model, res, title)
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: line styles that tell overlapping runs apart (solid, dashed, dotted, dash-dot)
STYLES = ("-", "--", ":", "-.")


def agreement_figure(t, runs: dict[str, np.ndarray], truth: tuple[str, np.ndarray] | None, joint_names,
                     title: str, min_range: float = 1e-9, min_signal_range: float = 1.0):
    """Left: the runs per joint on top of each other, each in its own colour, line style and width
    (the first drawn widest, so identical curves stay visible), with the truth thin in black.
    Right: each run minus the last one (the reference), on a y-range of at least ±``min_range``
    [N·m], so that round-off is drawn as what it is, not autoscaled into apparent signal; the
    left axes span at least ±``min_signal_range`` (a joint without contact stays visibly flat)."""
    n = len(joint_names)
    names = list(runs)
    ref = names[-1]
    fig, axes = plt.subplots(n, 2, figsize=(13, max(3.0, 1.7 * n)), sharex=True, squeeze=False,
                             gridspec_kw={"width_ratios": [3, 2]})
    for i in range(n):
        ax, dx = axes[i]
        for k, name in enumerate(names):
            ax.plot(t, runs[name][:, i], color=f"C{k}", ls=STYLES[k % len(STYLES)], lw=2.4 - 0.7 * k, label=name)
        if truth is not None:
            ax.plot(t, truth[1][:, i], color="k", lw=0.6, label=truth[0])
        ax.set_ylabel(f"{joint_names[i]}\n[N·m]", fontsize=7)
        lo, hi = ax.get_ylim()
        mid = 0.5 * (lo + hi)
        if hi - lo < 2 * min_signal_range:
            ax.set_ylim(mid - min_signal_range, mid + min_signal_range)
        big = 0.0
        for k, name in enumerate(names[:-1]):
            d = runs[name][:, i] - runs[ref][:, i]
            big = max(big, float(np.nanmax(np.abs(d))) if d.size else 0.0)
            dx.plot(t, d, color=f"C{k}", ls=STYLES[k % len(STYLES)], lw=0.8, label=f"{name} − {ref}")
        half = max(min_range, 1.1 * big)
        dx.set_ylim(-half, half)
        dx.text(0.01, 0.92, f"max |Δ| {big:.2g} N·m", transform=dx.transAxes, fontsize=7, va="top")
        for a in (ax, dx):
            a.tick_params(labelsize=7)
            a.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper left", ncol=len(names) + 1)
    axes[0, 1].legend(fontsize=7, loc="upper right")
    axes[0, 0].set_title("residual r", fontsize=8)
    axes[0, 1].set_title(f"difference to the {ref} [N·m] (y-range at least ±{min_range:g})", fontsize=8)
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


def plot_agreement(path: Path, *args, **kwargs) -> None:
    """:func:`agreement_figure` written to ``path``."""
    fig = agreement_figure(*args, **kwargs)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_signals(path: Path, t, series: dict[str, np.ndarray], joint_names, title: str,
                 ylabel: str = "N·m", thresholds=None) -> None:
    """Several (N, n) signals per joint, one subplot per joint."""
    n = len(joint_names)
    fig, axes = _grid(n)
    for i, ax in enumerate(axes):
        for k, (label, y) in enumerate(series.items()):
            ax.plot(t, y[:, i], lw=0.8, label=label, color=f"C{k}")
        if thresholds is not None:
            ax.axhline(thresholds[i], color="C3", lw=0.6, ls="--")
            ax.axhline(-thresholds[i], color="C3", lw=0.6, ls="--")
        ax.set_ylabel(f"{joint_names[i]}\n[{ylabel}]", fontsize=7)
        ax.tick_params(labelsize=7)
    axes[0].legend(fontsize=7, loc="upper right", ncol=len(series))
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
