"""Plots of a co-simulation run (like the paper's Fig. 9, 12-13 and 15-16)."""
from __future__ import annotations

from pathlib import Path

from ..plots import plot_signals, plt


def plot_scenario(out: Path, res, summary: dict, sc: dict) -> None:
    t = res.time
    names = res.joint_names
    plot_signals(out / "trajectory.png", t, {"q": res.plant["q_true"]}, names,
                 f"{Path(sc['_path']).stem}: joint trajectory (Fig. 9)", ylabel="rad")
    for name, o in res.observers.items():
        s = summary["observers"][name]
        th = [sc_th(sc, name, j) for j in range(len(names))]
        plot_signals(out / f"residual_{name}.png", t,
                     {"r (observer)": o["r"], "tau_ext = J^T F (truth)": res.plant["tau_ext"]}, names,
                     f"{Path(sc['_path']).stem} / {name}: residual vs external torque; detected={s['detected']}, "
                     f"delay={_fmt(s['detection_delay'])} s, false alarms={s['false_alarms']}",
                     thresholds=th if all(x is not None for x in th) else None)
    fig, ax = plt.subplots(2, 1, figsize=(9, 4), sharex=True)
    ax[0].plot(t, res.plant["contact_force"], lw=0.8)
    ax[0].set_ylabel("|F| [N]")
    ax[1].plot(t, res.plant["tcp_speed"], lw=0.8)
    ax[1].set_ylabel("TCP speed [m/s]")
    ax[1].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(out / "contact.png", dpi=110)
    plt.close(fig)


def sc_th(sc, name, j):
    p = next(o for o in sc["observers"] if o["name"] == name)["parameters"]
    th = p.get("threshold")
    if th is None:
        return None
    return th[j] if isinstance(th, list) else th


def _fmt(x):
    return "n/a" if x is None else f"{x:.3f}"

