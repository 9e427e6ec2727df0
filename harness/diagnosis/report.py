"""Words and pictures: one sentence per finding, the motion that separates an
ambiguity, PNG plots and the markdown report."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from cobot_observer_core import effects as fx

from ..plots import plt


def _diagnosis(effect: str):
    """The registry's ``Diagnosis`` of an effect (None for an unknown effect or one without)."""
    spec = fx.EFFECTS.get(effect)
    return None if spec is None else spec.diagnosis


def _display_unit(unit: str) -> str:
    return "" if unit == "1" else unit.replace(".", "·").replace("m2", "m²")


UNITS = {p: _display_unit(u) for spec in fx.EFFECTS.values() if spec.diagnosis is not None
         for p, u in spec.units.items()}


def separating_motion(best, alts) -> str:
    """The motion that would tell the candidates apart (a practical suggestion)."""
    effects = {best.effect} | {a.effect for a in alts}
    j = best.joint_name or next((a.joint_name for a in alts if a.joint_name), None) or "the joints"
    motions = [m for e in effects if _diagnosis(e) is not None for m in _diagnosis(e).motions
               if not m.confused_with or effects & set(m.confused_with)]
    if motions:
        return min(motions, key=lambda m: m.rank).text.format(j=j)
    return f"excite {j} so that the candidates' regressors vary independently"


def _fmt(x: float, unit: str = "") -> str:
    if x is None or not math.isfinite(x):
        return "n/a"
    a = abs(x)
    s = f"{x:.3g}" if a >= 1e-3 or a == 0 else f"{x:.2e}"
    return f"{s} {unit}".strip()


def change_text(before: float, after: float, unit: str = "N·m") -> str:
    """'2.4 → 1.1 N·m'; with as many digits (up to 6) as it takes to show a change the rounding hid
    ('2.2512 → 2.2534 N·m', never '2.25 → 2.25'), else 'unchanged at 2.25 N·m'."""
    a, b = _fmt(before), _fmt(after)
    for digits in (4, 5, 6):
        if a != b or not (math.isfinite(before) and math.isfinite(after)):
            break
        a, b = f"{before:.{digits}g}", f"{after:.{digits}g}"
    if a == b:
        return f"unchanged at {_fmt(after, unit)}"
    return f"{a} → {b} {unit}".rstrip()


def tolerated_rise_text(x: dict) -> str:
    """The report's line for a joint whose held-out RMSE rises with an accepted effect by less than
    rule (d)'s tolerance (``worse_within_tolerance``)."""
    ch = change_text(x["without"], x["with"])
    how = f"is {ch} with it" if ch.startswith("unchanged") else f"rises with it, {ch}"
    return (f"- stays although {x['joint']}'s held-out RMSE {how}: by less than the rule's tolerance "
            f"{_fmt(x['tolerance'], 'N·m')} (a tenth of that joint's practical floor), a change this data "
            "does not resolve")


def parameter_text(effect: str, p: dict, unc: dict) -> str:
    def pm(k):
        return f"{k} = {_fmt(p[k])} ± {_fmt(unc.get(k, float('nan')))} {UNITS.get(k, '')}".strip()
    dg = _diagnosis(effect)
    if dg is not None and dg.parameters is not None:
        return dg.parameters(p, unc, _fmt, pm)
    return ", ".join(f"{k} = {v}" for k, v in p.items())


#: what orders the findings and how the report says it
ORDER_TEXT = ("largest first, by the held-out torque each explains (the root of the drop in mean squared held-out "
              "residual when it is added to the final model without it)")
RMSE_TEXT = "held-out RMSE of the final model without this effect → with it"


def sentence(f: dict) -> str:
    """'elbow_joint: position-dependent friction ripple, 1.1 N·m at 2q; explains 2.1 N·m RMS of its
    held-out torque (89% of its nominal residual power; held-out RMSE of the final model without this
    effect → with it: 2.4 → 1.1 N·m).'"""
    e, p, d = f["effect"], f["parameters"], f.get("derived", {})
    who = f["joint"] or "whole arm"
    share = f.get("explained_fraction")
    rb, ra = f["rmse_before"], f["rmse_after"]
    if isinstance(rb, dict):
        k = max(rb, key=lambda j: rb[j] ** 2 - ra[j] ** 2)
        on = f"{k}'s"
        rb, ra = rb[k], ra[k]
    else:
        on = "its"
    explained = f.get("torque_explained")
    size = (f"; explains {_fmt(explained, 'N·m')} RMS of {on} held-out torque" if explained is not None else "")
    share_txt = f"{share:.0%} of {on} nominal residual power; " if share is not None else ""
    rmse = f" ({share_txt}{RMSE_TEXT}: {change_text(rb, ra)})"
    dg = _diagnosis(e)
    what = dg.finding(p, d, _fmt) if dg is not None and dg.finding is not None else e
    alike = [k for k in f.get("also_consistent_with", []) if dg is not None and k.split(":")[0] in dg.equivalent_to]
    if alike and dg.equivalence is not None and dg.equivalence(p, _fmt):
        what += f" ({dg.equivalence(p, _fmt)})"      # the data cannot tell it from an equivalent effect
    eq = f.get("equivalent")
    same = ""
    if eq:
        others = [c for c in eq["candidates"] if c["key"] != f["key"]]
        same = (f" On this motion it is the same torque as {' or '.join(_member(c) for c in others)}: not told "
                f"apart, written as this one; to separate them, {eq['separating_motion']}.")
    return f"{who}: {what}{size}{rmse}.{same}"


def _member(c: dict) -> str:
    """'a payload', 'wrist_3_link (j6)', 'torque_offset on j1': one member of an equivalence class."""
    if c["effect"] == "payload":
        return f"a payload of {_fmt(c['parameters']['mass'], 'kg')}"
    if c["effect"] == "link_inertial":
        return f"a mass change of {c['joint']}'s child link"
    return f"{c['effect']} on {c['joint'] or 'the arm'}"


# ---------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------
COLORS = {"before": "0.6", "after": "tab:blue", "published": "tab:orange", "effect": "tab:red"}


def _held_out_axis(ds, rows):
    """Time axis for held-out rows of several recordings laid end to end (and the boundaries)."""
    x = np.zeros(ds.N)
    starts, offset = [], 0.0
    for i, idx in ds.segment_slices(rows):
        t = ds.t[idx]
        x[idx] = t - t[0] + offset
        starts.append((offset, ds.segments[i].name))
        offset = x[idx[-1]] + 1.0
    return x, starts


def plot_rmse(path, names, result):
    x = np.arange(len(names))
    series = [("nominal model", result["rmse_before"], COLORS["before"])]
    if "compare" in result:
        series.append((f"compare: {Path(result['compare']['params_file']).name}", result["compare"]["rmse"],
                       COLORS["published"]))
    series.append(("diagnosed model", result["rmse_after"], COLORS["after"]))
    wd = 0.8 / len(series)
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(names)), 3.6))
    for k, (label, vals, c) in enumerate(series):
        v = [vals[j] for j in names]
        ax.bar(x + (k - (len(series) - 1) / 2) * wd, v, wd, label=label, color=c)
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("held-out RMSE [N·m]")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", alpha=0.3)
    ax.set_title("torque residual on held-out data, per joint")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def plot_residual_time(path, ctx, final, names):
    ds = ctx.ds
    rows = ds.test_rows
    x, starts = _held_out_axis(ds, rows)
    n = len(names)
    fig, axes = plt.subplots(n, 1, figsize=(10, 1.5 * n + 0.8), sharex=True)
    axes = np.atleast_1d(axes)
    before, after = ctx.e, ctx.e - final.fit.pred
    for j, ax in enumerate(axes):
        for m, (i, idx) in enumerate(ds.segment_slices(rows)):
            ax.plot(x[idx], before[idx, j], color=COLORS["before"], lw=0.8, label="nominal" if m == 0 else None)
            ax.plot(x[idx], after[idx, j], color=COLORS["after"], lw=0.8, label="diagnosed" if m == 0 else None)
        for s0, _ in starts[1:]:
            ax.axvline(s0 - 0.5, color="k", lw=0.5)
        ax.set_ylabel(f"{names[j]}\n[N·m]", fontsize=7)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, loc="upper right")
    axes[0].set_title("residual tau_meas − tau_model on held-out data ("
                      + "; ".join(nm for _, nm in starts) + ")", fontsize=8)
    axes[-1].set_xlabel("held-out time [s] (recordings end to end)")
    fig.tight_layout()
    fig.savefig(path, dpi=65)
    plt.close(fig)


def plot_finding(path, ctx, final, k, f, names, max_points: int = 1500):
    """Held-out residual without the finding vs its explaining variable, the fitted effect, and with it."""
    ds = ctx.ds
    rows = np.flatnonzero(ds.test_rows)
    if len(rows) > max_points:
        rows = rows[np.linspace(0, len(rows) - 1, max_points).astype(int)]
    term = next(t for t in final.fit.terms if t.cand.key == f["key"])
    kk = final.fit.terms.index(term)
    j = names.index(f["where"]["joint"])
    contrib = final.fit.contrib[kk][rows, j]
    after = (ctx.e - final.fit.pred)[rows, j]
    label, var = term.cand.variable()
    v = var[rows]
    fig, ax = plt.subplots(figsize=(6, 3.2))
    ax.plot(v, after + contrib, ".", ms=2, color=COLORS["before"], label="residual without this effect")
    ax.plot(v, contrib, ".", ms=2, color=COLORS["effect"], label="fitted effect")
    ax.plot(v, after, ".", ms=2, color=COLORS["after"], label="residual with it")
    ax.set_xlabel(label, fontsize=8)
    ax.set_ylabel(f"{names[j]} [N·m]", fontsize=8)
    ax.legend(fontsize=7, markerscale=4)
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{k + 1}: {f['effect']} on {f['joint'] or 'the arm'} (held-out, {names[j]})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=70)
    plt.close(fig)


def plot_locate(path, result, names):
    rel0 = [result["locate"][j]["relative"] or 0.0 for j in names]
    rel1 = [result["locate_after"][j]["relative"] or 0.0 for j in names]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(names)), 3.2))
    ax.bar(x - 0.2, np.array(rel0) * 100, 0.4, color=COLORS["before"], label="nominal model")
    ax.bar(x + 0.2, np.array(rel1) * 100, 0.4, color=COLORS["after"], label="diagnosed model")
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("residual RMS / torque RMS [%]")
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", alpha=0.3)
    ax.set_title("how much torque the model misses (all analysed data)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


# ---------------------------------------------------------------------------
# markdown
# ---------------------------------------------------------------------------
def _region_text(reg: list[dict], at_noise: bool = False) -> str:
    if at_noise:
        return "at the noise level"
    out = [f"{r['region']} ({r['energy_fraction']:.0%} of the residual energy in {r['time_fraction']:.0%} "
           f"of the time)" for r in reg if r["lift"] >= 1.5][:2]
    return "; ".join(out) if out else "spread over the motion"


def _window_text(w: list[dict]) -> str:
    return "; ".join(f"{x['recording']} {x['t_start']:.1f}–{x['t_end']:.1f} s (RMS {x['rms']:.3g})"
                     for x in w) or "no window stands out"


def next_step_commands(result: dict) -> list[str]:
    """The commands that use this diagnosis (``DIR`` is the output folder, as given), with the
    program as the user's shell reaches it (``invocation.program``)."""
    import shlex

    from ..invocation import program
    exe = program()
    out = result.get("out", "DIR")
    params = shlex.quote(str(Path(out) / "params.json"))
    urdf = shlex.quote(str(result.get("urdf", "URDF")))
    rec = shlex.quote(str((result["data"]["validate"] or result["data"]["fit"])[0]))
    obs = shlex.quote(str(Path(out) / "observe"))
    return [f"{exe} observe --urdf {urdf} --params {params} {rec} --out {obs}",
            f"{exe} build --urdf {urdf} --params {params} --out build/diagnosed",
            f"{exe} calibrate --urdf {urdf} --params {params} RECORDING... "
            f"--out {shlex.quote(str(Path(out) / 'calibrated.json'))}"]


def next_steps(result: dict) -> list[str]:
    c = next_step_commands(result)
    return ["## Next steps", "",
            "Run the observer with the diagnosed model on a recording (residual, collision events):", "",
            "```", c[0], "```", "",
            "Build the observer and plant FMUs with it:", "", "```", c[1], "```", "",
            "Set collision thresholds for it from collision-free recordings:", "", "```", c[2], "```", ""]


def unexplained_section(result: dict) -> list[str]:
    """What the diagnosed model still misses, per joint (diagnosis.json -> unexplained)."""
    un = result["unexplained"]
    L = ["## What stays unexplained", "", f"Rule: {result['unexplained_rule']}.", "",
         "| joint | held-out RMSE after | unexplained share of the nominal residual power | x noise | "
         "above noise | structure |", "|---|---|---|---|---|---|"]
    for j in result["joints"]:
        u = un[j]
        st = "; ".join(f"{c['text']} (p·K = {c['p_bonferroni']:.2g})" for c in u["structure"]) or "none significant"
        ratio = f"{u['ratio_to_noise']:.1f}" if u["ratio_to_noise"] is not None else "n/a"
        L.append(f"| {j} | {_fmt(u['rmse'], 'N·m')} | {u['fraction']:.0%} | {ratio} | "
                 f"{'yes' if u['above_noise'] else 'no'} | {st} |")
    return L + [""]


def explained_shares(result: dict) -> dict[str, dict]:
    """Per joint: the share of its nominal held-out residual power all accepted effects explain together
    (1 - after² / before²) and the sum of the shares its findings state (each one leave-one-out: the final
    model without it -> with it, so overlapping effects do not add up to the total)."""
    out = {}
    for j in result["joints"]:
        b, a = result["rmse_before"][j], result["rmse_after"][j]
        own = [f["explained_fraction"] for f in result["findings"]
               if f["where"]["joint"] == j and f.get("explained_fraction") is not None]
        out[j] = {"total": 1.0 - (a / b) ** 2 if b > 0 else None, "sum_of_findings": float(sum(own)),
                  "findings": len(own)}
    return out


def shares_table(result: dict) -> list[str]:
    """Markdown: what the accepted effects explain per joint, together and as the findings state it."""
    L = ["Share of each joint's nominal held-out residual power that the accepted effects explain:", "",
         "| joint | all accepted effects together | sum of its findings' stated shares | findings |",
         "|---|---|---|---|"]
    for j, x in explained_shares(result).items():
        tot = "" if x["total"] is None else f"{x['total']:.0%}"
        L.append(f"| {j} | {tot} | {x['sum_of_findings']:.0%} | {x['findings']} |")
    return L + ["", "A finding's share is its own (the final model without it → with it); effects that overlap "
                    "on a joint explain part of the same torque, so their shares need not add up to the total."]


def write_report(stage: Path, result: dict, ctx, final, sel, plot: bool = True) -> None:
    names = result["joints"]
    L = ["# Sim-to-real mismatch diagnosis", ""]
    if result.get("command"):
        L += ["Regenerate with:", "", "```", result["command"], "```", ""]
    d = result["data"]
    held = (f"Held-out data: {', '.join(Path(p).name for p in d['validate'])}." if d["validate"]
            else f"Held-out data: {d['split']}.")
    rows = (f"Rows (at {d['analysis_rate_hz']:.4g} Hz after filtering): {d['rows_fit']} fit, "
            f"{d['rows_held_out']} held out, {d['rows_excluded']} excluded.")
    L += [f"Fit data: {', '.join(Path(p).name for p in d['fit'])}. " + held, rows, ""]
    for note in d["notes"]:
        L.append(f"- note: {note}")
    for w in result.get("data_warnings", []):
        L.append(f"- **data warning**: {w}")
    L += ["", "## Result", "", result["summary"], ""]
    if result["findings"]:
        L += [f"Accepted, {ORDER_TEXT}:", ""]
        L += [f"{k + 1}. {f['explanation']}" for k, f in enumerate(result["findings"])]
    if result.get("dropped"):
        L += ["", "Accepted during the selection but dropped by the final refit (not written to the parameter "
              "file):", ""]
        L += [f"- {x['effect']} on {x['joint'] or 'the arm'}: {x['reason']}." for x in result["dropped"]]
    if result["ambiguous"]:
        L += ["", "Equivalent on this data (one member written to the parameter file, the class named):", ""]
        L += [f"- {a['text']}: to tell them apart, {a['separating_motion']}." for a in result["ambiguous"]]
    if result.get("removed"):
        L += ["", "Entered the model and left it again once later effects were in (backward elimination):", ""]
        L += [f"- step {x['step']}: {x['candidate']}: {x['reason']}." for x in result["removed"]]
    L += ["", "Held-out RMSE per joint [N·m]:", ""]
    has_cmp = "compare" in result
    head = "| joint | torque RMS | nominal | " + ("compare | " if has_cmp else "") + "diagnosed | change |"
    L += [head, "|" + "---|" * (head.count("|") - 1)]
    for j in names:
        b, a = result["rmse_before"][j], result["rmse_after"][j]
        row = f"| {j} | {_fmt(result['torque_rms_held_out'][j])} | {_fmt(b)} | "
        if has_cmp:
            row += f"{_fmt(result['compare']['rmse'][j])} | "
        row += f"{_fmt(a)} | {(a / b - 1) * 100:+.0f}% |" if b > 0 else f"{_fmt(a)} | |"
        L.append(row)
    if has_cmp:
        L += ["", f"compare = the nominal model with `{result['compare']['params_file']}`."]
    if result["findings"]:
        L += ["", *shares_table(result)]
    L += ["", (f"`params.json` = the input parameters + the accepted effects; reloaded through `load_model` it "
              f"reproduces the held-out RMSE above to {result['check_params_file']['max_abs_difference']:.2g} N·m."),
          ""]
    if plot:
        plot_rmse(stage / "rmse.png", names, result)
        plot_residual_time(stage / "residual_time.png", ctx, final, names)
        plot_locate(stage / "locate.png", result, names)
        L += ["![held-out RMSE](rmse.png)", "", "![residual over time](residual_time.png)", ""]
    L += ["## Findings", ""]
    for k, f in enumerate(result["findings"]):
        L += [f"### {k + 1}. {f['effect']} — {f['joint'] or 'whole arm'}", "", f["explanation"], ""]
        L.append(f"- parameters (total, as written to params.json): "
                 f"{parameter_text(f['effect'], f['parameters'], {kk: v['std'] for kk, v in f['uncertainty'].items()})}")
        ci = ", ".join(f"{kk} [{_fmt(v['ci95'][0])}, {_fmt(v['ci95'][1])}]" for kk, v in f["uncertainty"].items())
        L.append(f"- 95% confidence intervals (HAC sandwich): {ci}")
        if f.get("previous"):
            L.append(f"- nominal model had: {f['previous']}")
        rb, ra = f["rmse_before"], f["rmse_after"]
        if isinstance(rb, dict):
            L.append(f"- {RMSE_TEXT}: " + ", ".join(f"{j} {change_text(rb[j], ra[j], '')}" for j in rb))
        else:
            L.append(f"- {RMSE_TEXT}, {f['joint']}: {change_text(rb, ra)}")
        L.append(f"- where: {_region_text(f['where']['regions'])}; explaining variable {f['where']['variable']}")
        L += [tolerated_rise_text(x) for x in f.get("worse_within_tolerance", [])]
        if f.get("also_consistent_with"):
            L.append(f"- also consistent with (more parameters, not better on held-out data): "
                     f"{', '.join(f['also_consistent_with'])}")
        if plot:
            png = f"finding_{k + 1}.png"
            plot_finding(stage / png, ctx, final, k, f, names)
            L += ["", f"![finding {k + 1}]({png})"]
        L.append("")
    L += unexplained_section(result)
    L += next_steps(result)
    L += ["## Locate: where the nominal model misses torque", ""]
    L += ["| joint | residual RMS | torque RMS | relative | after diagnosis | concentrated in | worst windows |",
          "|---|---|---|---|---|---|---|"]
    for j in names:
        x, y = result["locate"][j], result["locate_after"][j]
        rel = f"{x['relative']:.0%}" if x["relative"] is not None else "n/a"
        rel2 = f"{y['relative']:.0%}" if y["relative"] is not None else "n/a"
        L.append(f"| {j} | {_fmt(x['residual_rms'])} | {_fmt(x['torque_rms'])} | {rel} | {rel2} | "
                 f"{_region_text(x['regions'], x['at_noise_level'])} | "
                 f"{_window_text([] if x['at_noise_level'] else x['windows'])} |")
    if plot:
        L += ["", "![relative residual](locate.png)"]
    L += ["", "## Collision-like events", ""]
    ev = result["collision_like_events"]
    if ev:
        L.append(f"{len(ev)} short, large burst(s) of the residual that the model cannot explain were found and "
                 "excluded (±0.25 s) from fitting and scoring:")
        L.append("")
        for e in ev:
            L.append(f"- {e['recording']} {e['t_start']:.2f}–{e['t_end']:.2f} s: "
                     + ", ".join(f"{j} {_fmt(v, 'N·m')}" for j, v in e["peak"].items()))
    else:
        L.append("None found.")
    L += ["", "## Method", "", f"Acceptance rule: {result['rule']}", "",
          (f"Signals: q and qd low-passed (zero-phase Butterworth, {2 * result['options']['cutoff']:g} Hz), qdd "
          f"= d/dt of the filtered qd; measured torque and every model column through the same zero-phase "
          f"{result['options']['cutoff']:g} Hz filter (parallel filtering), decimated to about "
          f"{10 * result['options']['cutoff']:g} Hz, {result['options']['trim']:g} s trimmed at both ends. "
          "Parameter uncertainty: HAC sandwich covariance of the weighted least-squares estimate (quadratic-"
          "spectral kernel on prewhitened scores, at least what the estimated noise process gives; 95 % intervals "
          "with the fixed-b critical value; nonlinear parameters through their Jacobian, derived ones by the "
          "delta method)."), "",
          "In-band torque noise per joint [N·m]: "
          + ", ".join(f"{j} {_fmt(v)}" for j, v in result["noise_in_band"].items())
          + (f" ({result['noise']['method']}). {result['noise']['statement']}" if result.get("noise") else ""), ""]
    (stage / "report.md").write_text("\n".join(L) + "\n", encoding="utf-8")
