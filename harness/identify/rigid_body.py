"""``identify --rigid-body``: every link's inertial, friction and rotor inertia at once, from the user's recordings.

What the UR10e's authors did for their arm (Mamedov & Mikhel 2020), as one weighted least-squares problem
on the diagnosis's filtered data (parallel filtering, :mod:`..diagnosis.signals`):

    tau_meas - tau_URDF = sum_k Y_k (pi_k - pi_k,URDF)                      every link (rigid_body.py)
                          + fc_j sgn(qd_j) + fv_j qd_j + I_j qdd_j + o_j    per moving joint

* link inertials: physically consistent (log-Cholesky), regularised toward the URDF (MAP), COM in a box
  around the link: :class:`..diagnosis.rigid_body.ArmInertials`;
* Coulomb, viscous, rotor inertia: non-negative (bounded least squares), offsets free;
* both parts alternated until the fit-data cost stops falling (each step is exact for its part given the
  other: the inertials by variable projection of the linear part, the linear part by bounded LS).

Only the base parameters (the combinations the motion excites) are identified; the report says how many
and which links' masses and first moments are resolved. Outputs in DIR: ``params.json`` (a complete parameter
file: the input one with these effects set), ``summary.json``, ``report.md`` and ``rigid_body.png``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from cobot_observer_core import load_model
from cobot_observer_core.params import save_params
from scipy.optimize import lsq_linear

from ..diagnosis.fitting import Fit, Term
from ..diagnosis.library import MOVING, Context, LinearFriction, Offset, RotorInertia
from ..diagnosis.rigid_body import ArmInertials
from ..diagnosis.signals import Options, make_dataset
from ..diagnosis.stats import hac_for
from ..diagnosis.uncertainty import uncertainty
from ..outputs import staged_output, write_json
from ..plots import plt
from ..recording import read_recording, refuse_implausible, warn

#: alternations of the inertial and the linear part (stops earlier when the cost no longer falls)
MAX_ROUNDS = 6
#: per-joint effects of the fit (non-negative ones are bounded below by zero)
JOINT_EFFECTS = (("coulomb_friction", LinearFriction, True), ("viscous_friction", LinearFriction, True),
                 ("rotor_inertia", RotorInertia, True), ("torque_offset", Offset, False))


def joint_terms(ctx: Context) -> list[tuple[Term, bool]]:
    """(term, non-negative) of the per-joint effects on the joints that move."""
    qd = np.abs(ctx.ds.qd[ctx.ds.fit_rows])
    moving = np.percentile(qd, 95, axis=0) > MOVING
    out = []
    for j in np.flatnonzero(moving):
        for eff, cls, nonneg in JOINT_EFFECTS:
            lin = ["fc"] if eff == "coulomb_friction" else ["fv"] if eff == "viscous_friction" else \
                ["inertia"] if eff == "rotor_inertia" else ["offset"]
            out.append((Term(cls(eff, int(j), ctx, lin, []), np.zeros(0)), nonneg))
    return out


def _linear_step(terms, nonneg, e, w, rows, base):
    """Bounded weighted LS of the linear terms on e - base (fit rows): their theta, stacked."""
    designs = [t.cand.design(t.nl)[1] for t in terms]
    A = np.concatenate([(C[rows] * w[None, :, None]).reshape(-1, C.shape[2]) for C in designs], axis=1)
    y = ((e - base)[rows] * w[None, :]).reshape(-1)
    sc = np.maximum(np.linalg.norm(A, axis=0), 1e-300)
    lb = np.array([0.0 if nn else -np.inf for nn, C in zip(nonneg, designs) for _ in range(C.shape[2])])
    res = lsq_linear(A / sc, y, bounds=(lb * sc, np.full(A.shape[1], np.inf)), lsmr_tol="auto", method="bvls")
    return res.x / sc


def _fit_of(terms: list[Term], th_lin: np.ndarray, n: int) -> Fit:
    """The Fit of the alternation's result (the inertial term first, then the bounded linear terms)."""
    theta, contrib = [], []
    k = 0
    for t in terms:
        b, C = t.cand.design(t.nl)
        p = C.shape[2]
        th = th_lin[k:k + p] if p else np.zeros(0)
        k += p
        c = (0.0 if b is None else b) + (C @ th if p else 0.0)
        theta.append(th)
        contrib.append(np.broadcast_to(c, C.shape[:2]).copy())
    return Fit(terms, theta, sum(contrib), contrib, np.arange(n))


def fit_rigid_body(ctx: Context, w: np.ndarray) -> tuple[list[Term], np.ndarray]:
    """Alternate the whole arm's inertials (MAP, variable projection) and the bounded linear joint terms."""
    ds, e = ctx.ds, ctx.e
    rows, J = ds.fit_rows, np.arange(ctx.n)
    arm = ArmInertials("link_inertial", None, ctx)
    jt = joint_terms(ctx)
    lin = [t for t, _ in jt]
    nonneg = [nn for _, nn in jt]
    from ..diagnosis.fitting import _projector
    theta = arm.theta0
    cost = np.inf
    th_lin = np.zeros(sum(t.cand.design(t.nl)[1].shape[2] for t in lin))
    for _ in range(MAX_ROUNDS):
        # inertials with the linear terms projected out (they are refitted with every theta) ...
        theta = arm.refine(e[rows], w, rows, J, _projector(lin, w, rows, J))
        base, _ = arm.design(theta)
        # ... then the linear terms, bounded, given the inertials
        th_lin = _linear_step(lin, nonneg, e, w, rows, base)
        pred = base.copy()
        k = 0
        for t in lin:
            C = t.cand.design(t.nl)[1]
            pred += C @ th_lin[k:k + C.shape[2]]
            k += C.shape[2]
        c = float(np.sum(((e - pred)[rows] * w) ** 2))
        if c >= cost * (1 - 1e-6):
            break
        cost = c
    return [Term(arm, theta)] + lin, th_lin


def identify_rigid_body(urdf, params, recordings, out, validate=(), plot: bool = True, command: str | None = None,
                        force: bool = False, opt: Options | None = None) -> dict:
    """Fit, write DIR/params.json, summary.json, report.md (+ rigid_body.png); return the summary."""
    opt = opt or Options()
    model = load_model(urdf, params)
    model.require_observer_expressible("identify --rigid-body")
    recs = [read_recording(p, model.n) for p in recordings]
    vrecs = [read_recording(p, model.n) for p in validate]
    refuse_implausible(recs + vrecs, force, "identify")
    for r in recs + vrecs:
        warn(r.warnings)
    ds = make_dataset(recs, vrecs, model.n, opt)
    ctx = Context(ds, model)
    names, n = model.joint_names, model.n
    # feasible weighted LS: weights from the nominal, then the fitted residual (noise-weighted per joint)
    w = 1.0 / np.maximum(np.sqrt(np.mean(ctx.e[ds.fit_rows] ** 2, axis=0)), np.maximum(ds.noise, 1e-9))
    terms, th = fit_rigid_body(ctx, w)
    fit = _fit_of(terms, th, n)
    r = (ctx.e - fit.pred)[ds.fit_rows]
    w = 1.0 / np.maximum(np.sqrt(np.mean(r * r, axis=0)), np.maximum(ds.noise, 1e-9))
    terms, th = fit_rigid_body(ctx, w)
    fit = _fit_of(terms, th, n)
    unc = uncertainty(fit, ctx.e, w, ds.fit_rows, hac_for(ds, opt.hac_min_window))
    arm = terms[0].cand
    p_arm = fit.term_params(0)
    derived = arm.derived(p_arm, unc[0].get("_cov"))
    U, s = arm.base_directions()
    te = ds.test_rows
    rmse = lambda pred, j: float(np.sqrt(np.mean((ctx.e - pred)[te, j] ** 2)))
    before = {names[j]: rmse(np.zeros_like(ctx.e), j) for j in range(n)}
    after = {names[j]: rmse(fit.pred, j) for j in range(n)}
    new = model.params.copy()
    if new.joints is None:
        new.joints = list(names)
    for joint, values in arm.entries(p_arm):
        new.set_effect("link_inertial", joint, values)
    joint_values = {}
    for k, t in enumerate(terms[1:], start=1):
        p = fit.term_params(k)
        joint_values.setdefault(t.cand.joint_name, {})[t.cand.effect] = p
        new.set_effect(t.cand.effect, t.cand.joint_name, p)
    notes = new.extra.setdefault("notes", [])
    if isinstance(notes, list):
        notes.append("link inertials, Coulomb/viscous friction, rotor inertia and torque offsets by "
                     "cobot-observer identify --rigid-body")
    summary = {
        "joints": names, "urdf": str(urdf), "command": command,
        "data": {"fit": [str(p) for p in recordings], "validate": [str(p) for p in validate],
                 "rows_fit": int(ds.fit_rows.sum()), "rows_held_out": int(te.sum())},
        "base_parameters": {"count": int(len(s)), "of": int(len(arm.pi0)),
                            "rule": "singular values of the scaled, weighted whole-arm regressor above "
                                    "1e-3 x the largest"},
        "links": derived["links"], "base_parameter_changes": derived.get("base_parameters"),
        "joint_effects": joint_values,
        "rmse_held_out": {"nominal": before, "identified": after},
        "params_file": "params.json",
    }
    with staged_output(out) as stage:
        save_params(new, stage / "params.json")
        write_json(stage / "summary.json", summary)
        (stage / "report.md").write_text(_report(summary), encoding="utf-8")
        if plot:
            _plot(stage / "rigid_body.png", names, before, after)
    return summary


def _report(s: dict) -> str:
    from cobot_observer_core.effects import _resolved_text

    from ..diagnosis.report import _fmt
    names = s["joints"]
    L = ["# Rigid-body identification (link inertials, friction, rotor inertia)", ""]
    if s.get("command"):
        L += ["Regenerate with:", "", "```", s["command"], "```", ""]
    b = s["base_parameters"]
    L += [f"Fit data: {', '.join(Path(p).name for p in s['data']['fit'])}; held out: "
          f"{', '.join(Path(p).name for p in s['data']['validate']) or 'the last part of each recording'} "
          f"({s['data']['rows_fit']} fit rows, {s['data']['rows_held_out']} held out).", "",
          f"The motion excites {b['count']} of the arm's {b['of']} inertial parameters (base parameters: "
          f"{b['rule']}); the others stay at the URDF's values (the prior).", "",
          "| joint | nominal held-out RMSE [N·m] | identified | change |", "|---|---|---|---|"]
    for j in names:
        a, c = s["rmse_held_out"]["nominal"][j], s["rmse_held_out"]["identified"][j]
        L.append(f"| {j} | {_fmt(a)} | {_fmt(c)} | {(c / a - 1) * 100:+.0f}% |" if a > 0 else f"| {j} | | | |")
    bc = s.get("base_parameter_changes")
    if bc:
        L += ["", f"## Base parameters that changed ({len(bc['resolved'])} of {bc['count']}; 95 % intervals)", "",
              "A base parameter is one inertial parameter plus what the motion cannot tell from it (QR with column "
              "pivoting of the scaled regressor, Gautier & Khalil 1990); only these combinations are identified.", "",
              "| base parameter | change from the URDF |", "|---|---|"]
        L += [f"| {b['expression']} | {b['change']:+.4g} ± {1.96 * b['std']:.2g} {b['unit']} |" for b in bc["resolved"]]
    L += ["", "## Links (what the data resolve, 95 % intervals)", ""]
    for j, x in s["links"].items():
        L.append(f"- {_resolved_text(x['resolved'], _fmt)}" if "resolved" in x else f"- {x['link']}")
    L += ["", "## Joints", "", "| joint | fc [N·m] | fv [N·m·s/rad] | rotor inertia [kg·m²] | offset [N·m] |",
          "|---|---|---|---|---|"]
    for j in names:
        v = s["joint_effects"].get(j, {})
        get = lambda e, k: _fmt(v[e][k]) if e in v else "—"
        L.append(f"| {j} | {get('coulomb_friction', 'fc')} | {get('viscous_friction', 'fv')} | "
                 f"{get('rotor_inertia', 'inertia')} | {get('torque_offset', 'offset')} |")
    return "\n".join(L) + "\n\n![held-out RMSE](rigid_body.png)\n"


def _plot(path, names, before, after):
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(names)), 3.4))
    ax.bar(x - 0.2, [before[j] for j in names], 0.4, label="nominal URDF", color="0.6")
    ax.bar(x + 0.2, [after[j] for j in names], 0.4, label="identified", color="tab:blue")
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=20, ha="right", fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("held-out RMSE [N·m]")
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
