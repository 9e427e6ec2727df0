"""Tables of ``identify``: table.csv (the paper's Table 1 layout) and report.md."""
from __future__ import annotations

import csv
from pathlib import Path

from .fit import COEFS

TABLE_HEADER = ["joint", *COEFS, "RMSE", "fc", "fv", "RMSE_coulomb_viscous", "samples"]


def write_table(path: Path, results) -> None:
    """Rows joint(+)/joint(-): eq. 17 a..h and RMSE, then Coulomb-viscous fc, fv and RMSE.

    Units: a, fv N·m·s/rad; b, c, e..h, fc and the RMSEs N·m; d s²/rad². The
    baseline is fv*qd + fc (+) and fv*qd - fc (-), i.e. fc is the project
    format's fc_pos / fc_neg.
    """
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(TABLE_HEADER)
        for r in results:
            for b in r.branches():
                sym = "+" if b.direction == "pos" else "-"
                w.writerow([f"{r.joint}({sym})", *(f"{b.coef[k]:.6g}" for k in COEFS),
                            f"{b.rmse:.6g}", f"{b.fc:.6g}", f"{b.fv:.6g}", f"{b.rmse_cv:.6g}", b.samples])


def _f(x, fmt=".4g") -> str:
    return "–" if x is None else format(x, fmt)


def reference_cv(ref_path, joint: str) -> dict[str, tuple[float, float]] | None:
    """(fc, fv) per direction of a reference file's coulomb/viscous effects for a joint (or None)."""
    from cobot_observer_core.params import load_params
    p = load_params(ref_path)
    c, v = p.find("coulomb_friction", joint), p.find("viscous_friction", joint)
    if c is None and v is None:
        return None
    out = {}
    for d in ("pos", "neg"):
        cp = {} if c is None else c.parameters
        vp = {} if v is None else v.parameters
        out[d] = (cp.get("fc", cp.get(f"fc_{d}", 0.0)), vp.get("fv", vp.get(f"fv_{d}", 0.0)))
    return out


def _reference_table(ref, results) -> list[str]:
    rows = []
    for r in results:
        cv = reference_cv(ref, r.joint) if r.identified else None
        if cv is None:
            continue
        for b in r.branches():
            fc, fv = cv[b.direction]
            sym = "+" if b.direction == "pos" else "-"
            rows.append(f"| {r.joint}({sym}) | {b.fc:.4g} | {fc:.4g} | {100 * (b.fc / fc - 1):+.0f} % | "
                        f"{b.fv:.4g} | {fv:.4g} | {100 * (b.fv / fv - 1):+.0f} % |" if fc and fv else
                        f"| {r.joint}({sym}) | {b.fc:.4g} | {fc:.4g} | | {b.fv:.4g} | {fv:.4g} | |")
    if not rows:
        return []
    return ["", "Coulomb-viscous fit against the reference's own coulomb/viscous values (fc of the "
            "direction: the torque is fv·qd ± fc):", "",
            "| joint | fc fit | fc reference | diff. | fv fit | fv reference | diff. |",
            "|---|---|---|---|---|---|---|", *rows]


def report_md(summary: dict, results) -> str:
    """A human-readable summary of the run (all numbers as in summary.json / table.csv)."""
    st = summary["settings"]
    ref = summary.get("reference")
    lines = ["# Friction identification report", ""]
    if summary.get("command"):
        lines += ["Made by:", "", "```", summary["command"], "```", ""]
    lines += [f"URDF `{summary['urdf']}`, parameter file `{summary['params']}`, "
              f"{len(summary['recordings'])} recording(s): "
              + ", ".join(f"`{Path(p).name}`" for p in summary["recordings"]) + ".", "",
              f"Method `{st['method']}` ({st['filter']}, tau = {st['filter_tau']} s); samples slower than "
              f"{st['min_velocity']} rad/s or within {st['reversal_window']:.3g} s of a reversal/stop dropped; "
              f"MAD outliers k = {st['mad_k']}. Active model in friction.json: "
              f"**{summary['active_model']}**.", "",
              "## Table 1 layout (eq. 17 and the Coulomb-viscous baseline)", "",
              "| joint | a | b | c | d | e | f | g | h | RMSE | fc | fv | RMSE c-v |"
              + (" RMSE reference |" if ref else ""),
              "|---" * (13 + (1 if ref else 0)) + "|"]
    for r in results:
        for b in r.branches():
            sym = "+" if b.direction == "pos" else "-"
            lines.append(f"| {r.joint}({sym}) | " + " | ".join(_f(b.coef[k]) for k in COEFS)
                         + f" | {_f(b.rmse)} | {_f(b.fc)} | {_f(b.fv)} | {_f(b.rmse_cv)} |"
                         + (f" {_f(b.rmse_ref)} |" if ref else ""))
    lines += ["", "Units: a, fv N·m·s/rad; b, c, e–h, fc, RMSE N·m; d s²/rad². Baseline: fv·qd ± fc."]
    if ref:
        lines.append(f"Reference model (`{ref}`): its friction through the same filter, on the same samples.")
        lines += _reference_table(ref, results)
    if summary.get("validation"):
        lines += ["", "## Held-out recordings: observer residual (run_offline) by friction model", "",
                  "| recording | compensation | " + " | ".join(f"{j} RMS / peak" for j in summary["joints"])
                  + " |", "|---|---|" + "---|" * len(summary["joints"])]
        for rec, d in summary["validation"].items():
            for v, x in d.items():
                lines.append(f"| {rec} | {v} | " + " | ".join(
                    f"{x['rms'][j]:.3g} / {x['peak'][j]:.3g}" for j in summary["joints"]) + " |")
        lines.append("")
        lines.append("N·m. The reference is the --compare file; no compensation keeps the input "
                     "parameter file (rotor inertia etc.) with friction_compensation false.")
    lines += ["", "## Samples and warnings", "",
              "| joint | identified | kept +/- | MAD outliers +/- | sweeps +/- | velocity range [rad/s] | "
              "angle range [rad] |", "|---|---|---|---|---|---|---|"]
    for r in results:
        if r.identified:
            p, n = r.pos, r.neg
            lines.append(f"| {r.joint} | yes | {p.samples} / {n.samples} | {p.outliers} / {n.outliers} | "
                         f"{r.samples['sweeps']['pos']} / {r.samples['sweeps']['neg']} | "
                         f"{p.velocity_range[0]:.2f}–{p.velocity_range[1]:.2f} / "
                         f"{n.velocity_range[0]:.2f}–{n.velocity_range[1]:.2f} | "
                         f"{p.angle_range[0]:.2f}…{p.angle_range[1]:.2f} / "
                         f"{n.angle_range[0]:.2f}…{n.angle_range[1]:.2f} |")
        else:
            lines.append(f"| {r.joint} | **no** | | | | | |")
    lines.append("")
    for r in results:
        for w in r.warnings:
            lines.append(f"- **{r.joint}**: {w}")
    for w in summary.get("global_warnings", []):
        lines.append(f"- {w}")
    lines.append("")
    return "\n".join(lines)
