"""A campaign's outputs: results.csv, roc.png and the other plots, report.md."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from .campaign_runs import Execution
from .campaign_spec import OBSERVERS


TABLE_COLUMNS = ("key", "kind", "split", "trajectory", "noise_seed", "link", "point", "direction", "force",
                 "force_start", "force_duration", "max_contact_force", "max_abs_tau_ext", "faults")
STAT_COLUMNS = ("rho_det", "rho_quiet", "rho_pre", "alarm_in_window", "detected", "delay", "false_alarm",
                "peak_det", "peak_quiet", "peak_pre")


def table_rows(res: dict) -> list[dict]:
    rows = []
    for s, m in zip(res["stats"], res["meta"]):
        row = {k: (" ".join(f"{x:g}" for x in m[k]) if isinstance(m[k], list) else m[k])
               for k in TABLE_COLUMNS}
        for n in OBSERVERS:
            for k in STAT_COLUMNS:
                row[f"{n}_{k}"] = s[n][k]
        rows.append(row)
    return rows


def write_table(stage: Path, rows: list[dict]) -> list[str]:
    """results.csv always; results.parquet too when pyarrow is installed."""
    cols = list(rows[0]) if rows else list(TABLE_COLUMNS)
    with open(stage / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    written = ["results.csv"]
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return written
    pq.write_table(pa.Table.from_pylist(rows), stage / "results.parquet")
    return written + ["results.parquet"]


# -- plots -----------------------------------------------------------------------------------------
LABELS = {"compensated": "with friction compensation", "uncompensated": "without friction compensation"}


def plot_roc(path: Path, rocs: dict, xlabel: str, title: str, mark: float | None) -> None:
    from ..plots import plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    for k, (n, r) in enumerate(rocs.items()):
        g, dr, far = np.array(r["grid"]), np.array(r["detection_rate"]), np.array(r["false_alarm_rate"])
        auc = "" if r["auc"] is None else f", AUC {r['auc']:.3f}"
        o = np.lexsort((dr, far))
        a.plot(np.r_[0.0, far[o], 1.0], np.r_[0.0, dr[o], 1.0], color=f"C{k}", label=f"{LABELS[n]}{auc}")
        b.semilogx(g, dr, color=f"C{k}", label=f"detection rate, {LABELS[n]}")
        b.semilogx(g, far, color=f"C{k}", ls="--", label=f"false-alarm rate, {LABELS[n]}")
        if mark is not None:
            i = int(np.argmin(np.abs(g - mark)))
            a.plot(far[i], dr[i], "o", color=f"C{k}")
    if mark is not None:
        b.axvline(mark, color="0.5", lw=0.7)
    a.set_xlabel("false-alarm rate (held-out runs)")
    a.set_ylabel("detection rate (collision runs)")
    a.set_xlim(-0.02, 1.02)
    a.set_ylim(-0.02, 1.02)
    a.legend(fontsize=7, loc="lower right")
    a.grid(alpha=0.3)
    b.set_xlabel(xlabel)
    b.set_ylabel("rate")
    b.legend(fontsize=6)
    b.grid(alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_force(path: Path, mf: dict) -> None:
    from ..plots import plt
    links = sorted(next(iter(mf.values())))
    fig, axes = plt.subplots(1, max(1, len(links)), figsize=(max(5.0, 3.2 * len(links)), 3.4), squeeze=False)
    for ax, link in zip(axes[0], links):
        for k, n in enumerate(OBSERVERS):
            dr = mf[n][link]["detection_rate"]
            f = [float(x) for x in dr]
            ax.plot(f, list(dr.values()), "o-", color=f"C{k}", label=LABELS[n], ms=4)
        ax.set_title(link, fontsize=8)
        ax.set_xlabel("force [N]", fontsize=8)
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("detection rate at calibrated thresholds", fontsize=8)
    axes[0, 0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_delays(path: Path, summary: dict) -> None:
    from ..plots import plt
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    allv = [v for n in OBSERVERS for v in summary[n]["delays"]]
    bins = np.linspace(0.0, max(allv) if allv else 1.0, 30)
    for k, n in enumerate(OBSERVERS):
        if summary[n]["delays"]:
            ax.hist(np.array(summary[n]["delays"]) * 1e3, bins=bins * 1e3, alpha=0.55, color=f"C{k}",
                    label=f"{LABELS[n]} ({len(summary[n]['delays'])} detected)")
    ax.set_xlabel("detection delay after contact onset [ms]")
    ax.set_ylabel("runs")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- the command -----------------------------------------------------------------------------------
def report_markdown(command: str, sp: dict, res: dict, ex: Execution) -> str:
    model = sp["_model"]
    n_free = sum(m["kind"] == "free" for m in res["meta"])
    n_held = sum(m["split"] == "held-out" for m in res["meta"])
    L = ["# Campaign report", "", f"Command: `{command}`", "",
         f"Spec: `{sp['_path'].name}` — {sp.get('description', '')}", "",
         (f"Runs: {res['runs_present']} of {res['runs_total']} finished ({n_free} collision-free, "
         f"{res['runs_present'] - n_free} with contact; {n_held} on held-out trajectories). This invocation: "
         f"{ex.done} computed, {ex.skipped} already on disk, {len(ex.failed)} failed, on {ex.where} in "
         f"{ex.wall_s:.0f} s."), "",
         f"Observer type: {res['observer_type']} (params.OBSERVER_TYPES; the spec's observer.type or the "
         "parameter file's).", "",
         (f"Calibration: margin {sp['_calibration']['margin']:g} over the collision-free runs of the "
          f"calibration trajectories; settle after contact {sp['_settle']:.3g} s (excluded from false "
          "alarms)."), "",
         "## Calibrated thresholds [N·m] (moving / at rest)", "",
         "| joint | " + " | ".join(LABELS[n] for n in OBSERVERS) + " |", "|---|---|---|"]
    for j in model.joint_names:
        cells = []
        for n in OBSERVERS:
            pj = res["calibration"][n]["per_joint"][j]
            cells.append(f"{pj['threshold']:.3f} / {pj['threshold_at_rest']:.3f}")
        L.append(f"| {j} | " + " | ".join(cells) + " |")
    L += ["", "## At the calibrated thresholds", "",
          ("| observer | detected | detection rate | false alarms, held-out runs | false alarms, held-out "
           "collision-free runs | false alarms, calibration free runs | delay median / p95 / max [ms] | "
           "ROC AUC (scale) | ROC AUC (uniform N·m) |"),
          "|---|---|---|---|---|---|---|---|---|"]
    for n in OBSERVERS:
        s = res["summary"][n]
        d = s["delay_s"]
        dtxt = ("—" if d is None
                else f"{1e3 * d['median']:.0f} / {1e3 * d['p95']:.0f} / {1e3 * d['max']:.0f}")
        fa = "—" if s["false_alarm_rate_held_out"] is None else \
            f"{s['false_alarms_held_out']} / {s['held_out_runs']}"
        auc, aucu = res["roc"][n]["auc"], res["roc_uniform"][n]["auc"]
        rate = "—" if s["detection_rate"] is None else f"{s['detection_rate']:.3f}"
        fa_free = f"{s['false_alarms_held_out_free']} / {s['held_out_free_runs']}"
        L.append(f"| {LABELS[n]} | {s['detected']} / {s['collision_runs']} "
                 f"(+{s['alarm_already_on_at_contact']} already alarming) | "
                 f"{rate} | {fa} | {fa_free} | "
                 f"{s['false_alarms_calibration_free_runs']} | {dtxt} | "
                 f"{'—' if auc is None else f'{auc:.3f}'} | {'—' if aucu is None else f'{aucu:.3f}'} |")
    L += ["", "## Minimum detectable force per link [N] (every run at that force and above detected)", "",
          "| link | " + " | ".join(LABELS[n] for n in OBSERVERS)
          + " | detection rate per force (with / without) |",
          "|---|---|---|---|"]
    for link in sorted(res["min_force"]["compensated"]):
        a, b = res["min_force"]["compensated"][link], res["min_force"]["uncompensated"][link]
        rates = ", ".join(f"{f} N: {a['detection_rate'][f]:.2f} / {b['detection_rate'][f]:.2f}"
                          for f in a["detection_rate"])
        L.append(f"| {link} | {a['min_force'] if a['min_force'] is not None else '> max tested'} | "
                 f"{b['min_force'] if b['min_force'] is not None else '> max tested'} | {rates} |")
    if ex.failed:
        L += ["", "## Failed runs", ""] + [f"- `{f['key']}`: {f['error']}" for f in ex.failed]
    L += ["", ("Files: `results.csv` (one row per run), `calibrated_params.json` (with friction "
          "compensation), `calibrated_params_uncompensated.json`, `summary.json`, `roc.png` (threshold "
          "scale s x calibrated per-joint thresholds), `roc_uniform.png` (one threshold for all joints, "
          "no standstill widening), `min_force.png`, `delays.png`.")]
    return "\n".join(L) + "\n"
