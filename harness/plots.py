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
