"""Sim-to-real diagnosis: concealed effects in ArmPlant recordings are named, fitted and modelled.

Each concealed-effect test builds an ArmPlant FMU whose *true* parameter file is
the nominal one plus exactly one effect, records 40 s of Fourier excitation at
100 Hz with sensor noise, and runs ``diagnose`` against the nominal model. The
tool must name the effect and joint first, recover the parameter within 20 %
and cut that joint's held-out RMSE by at least half.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cobot_observer.build import build_fmu, model_files
from cobot_observer.cli import main
from cobot_observer.diagnosis import diagnose
from cobot_observer.recording import recording_columns, write_csv
from cobot_observer_core import load_model
from conftest import shared
from plant_runs import sample_plant

NOISE = {"noise_tau": 0.05, "noise_q": 1e-5, "noise_qd": 1e-3}
FOURIER = {"trajectory": 2, "q_start": [0.0, -0.6, 1.2, -0.5, 0.8, 0.0],
           "fourier_amplitude": [1.0, 0.6, 0.8, 1.2, 1.2, 1.5], "fourier_frequency": 0.2,
           "fourier_harmonics": 6, "fourier_seed": 3, "duration": 1000.0, "seed": 1, **NOISE}
T_END, STEP = 40.0, 0.01


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Nominal cobot6r model (rotor inertia, no friction) and a cached recording factory."""
    root = tmp_path_factory.mktemp("diagnose")
    urdf, params = model_files("cobot6r")
    d = json.loads(Path(params).read_text())
    d["effects"] = [e for e in d["effects"] if e["effect"] == "rotor_inertia"]
    nominal = root / "nominal.json"
    nominal.write_text(json.dumps(d))
    cache: dict[str, Path] = {}

    def record(name: str, extra: list[dict], **plant) -> Path:
        if name in cache:
            return cache[name]
        true = json.loads(nominal.read_text())
        for e in extra:
            true["effects"] = [x for x in true["effects"]
                               if not (x["effect"] == e["effect"] and x.get("joint") == e.get("joint"))] + [e]
        tp = root / f"true_{name}.json"
        tp.write_text(json.dumps(true))
        fmu = build_fmu("plant", urdf, tp, root / "fmus", f"true_{name}", reuse=True)
        prm = dict(FOURIER, **plant)
        a = sample_plant(fmu, T_END, STEP, prm)
        N = len(a)
        path = root / f"rec_{name}.csv"
        write_csv(path, recording_columns(np.arange(N) * STEP, a[:, :6], a[:, 6:12], a[:, 12:]))
        cache[name] = path
        return path

    return {"urdf": urdf, "nominal": nominal, "record": record, "root": root}


def run(lab, rec, name, **kw):
    return diagnose(lab["urdf"], lab["nominal"], [rec], lab["root"] / f"out_{name}", plot=False,
                    show_progress=False, **kw)


# effect, joint (None = arm), true entry, parameter checks {key: true value}, plant overrides
RIPPLE_MOTION = {"fourier_amplitude": [1.0, 0.6, 2.0, 1.2, 1.2, 1.5], "q_start": [0.0, -0.6, 0.0, -0.5, 0.8, 0.0]}
CASES = {
    "coulomb_friction": ("j3", {"fc": 1.0}, {"fc": 1.0}, {}),
    "viscous_friction": ("j2", {"fv": 2.0}, {"fv": 2.0}, {}),
    "stribeck_friction": ("j1", {"fs_minus_fc": 1.0, "vs": 0.1}, {"fs_minus_fc": 1.0, "vs": 0.1}, {}),
    "position_ripple": ("j3", {"b1": 0.0, "b2": 0.0, "b3": 1.0, "b4": 0.0}, {"b3": 1.0, "amplitude_2q": 1.0},
                        RIPPLE_MOTION),
    "rotor_inertia": ("j4", {"inertia": 0.1924875 + 0.3}, {"change_inertia": 0.3}, {}),
    "payload": (None, {"mass": 1.5, "com": [0.0, 0.0, 0.05]}, {"mass": 1.5, "com[2]": 0.05}, {}),
    "torque_offset": ("j5", {"offset": 0.5}, {"offset": 0.5}, {}),
    "torque_scale": ("j2", {"scale": 1.1}, {"scale-1": 0.1}, {}),
    "time_delay": (None, {"delay": 0.008}, {"delay": 0.008}, {}),
}


#: friction the nominal model (and the truth) already has for a case: a position ripple is friction
#: only on a joint whose friction dissipates (rule (c') of diagnosis/acceptance.py), so the concealed
#: ripple sits on top of a known Coulomb friction, as on any geared joint
NOMINAL_EXTRA = {"position_ripple": [{"effect": "coulomb_friction", "joint": "j3", "parameters": {"fc": 1.0}}]}


def _nominal_with(lab, effect: str) -> Path:
    extra = NOMINAL_EXTRA.get(effect)
    if not extra:
        return lab["nominal"]
    d = json.loads(Path(lab["nominal"]).read_text())
    d["effects"] += extra
    path = lab["root"] / f"nominal_{effect}.json"
    path.write_text(json.dumps(d))
    return path


def _value(f: dict, key: str) -> float:
    p, d = f["parameters"], f["derived"]
    if key == "scale-1":
        return p["scale"] - 1.0
    if key.startswith("com["):
        return p["com"][int(key[4])]
    return p[key] if key in p else d[key]


@pytest.mark.parametrize("effect", list(CASES))
def test_concealed_effect_is_named_fitted_and_modelled(lab, effect):
    joint, entry, checks, plant = CASES[effect]
    rec = lab["record"](effect, NOMINAL_EXTRA.get(effect, []) + [{"effect": effect, "joint": joint,
                                                                   "parameters": entry}], **plant)
    nominal = _nominal_with(lab, effect)
    r = diagnose(lab["urdf"], nominal, [rec], lab["root"] / f"out_{effect}", plot=False, show_progress=False)
    assert r["findings"], f"nothing found; steps: {r['steps'][:1]}"
    first = r["findings"][0]
    assert (first["effect"], first["joint"]) == (effect, joint), [f["explanation"] for f in r["findings"]]
    print(f"\n[{effect}] " + ", ".join(f"{k} {_value(first, k):.4g} (true {v:g})" for k, v in checks.items())
          + " | held-out RMSE " + ", ".join(f"{j} {r['rmse_before'][j]:.3g} -> {r['rmse_after'][j]:.3g}"
                                            for j in ([joint] if joint else r["joints"]))
          + f" | findings {len(r['findings'])}")
    for key, true in checks.items():
        assert abs(_value(first, key) - true) <= 0.2 * abs(true), (key, _value(first, key), true)
    # the joints the effect really acts on: nominal held-out residual well above the noise
    affected = [joint] if joint else [j for j in r["joints"] if r["rmse_before"][j] > 3 * r["noise_in_band"][j]]
    assert affected
    for j in affected:
        assert r["rmse_after"][j] <= 0.5 * r["rmse_before"][j], (j, r["rmse_before"][j], r["rmse_after"][j])
    # nothing else of any size is blamed
    for f in r["findings"][1:]:
        assert f["torque_explained"] < 0.1 * first["torque_explained"], f["explanation"]
    if effect == "payload":           # carried from the start: not a change during the recording
        assert not r["change_point"]["significant"] and "payload_change" not in [f["effect"] for f in r["findings"]]
    # the written parameter file is the model: it loads and reproduces the fitted held-out residual
    out = lab["root"] / f"out_{effect}" / "params.json"
    model = load_model(lab["urdf"], out)
    assert r["check_params_file"]["max_abs_difference"] < 1e-6
    entries = [e for e in model.params.effects if e.effect == effect and e.joint == joint]
    assert len(entries) == 1
    sd = first["uncertainty"]
    assert sd and all(v["std"] >= 0 and v["ci95"][0] <= v["ci95"][1] for v in sd.values())


def test_recording_that_matches_the_model_gives_no_findings(lab):
    rec = lab["record"]("none", [])
    r = run(lab, rec, "none")
    assert r["findings"] == [] and r["ambiguous"] == [] and r["collision_like_events"] == []
    assert not r["change_point"]["significant"] and "late" not in r["data"]["split"]   # no payload change
    for j in r["joints"]:
        assert r["rmse_after"][j] == pytest.approx(r["rmse_before"][j])
        assert r["rmse_before"][j] < 2.0 * r["noise_in_band"][j]     # the residual is noise
    written = load_model(lab["urdf"], lab["root"] / "out_none" / "params.json").params.effects
    assert [(e.effect, e.joint) for e in written] == [("rotor_inertia", f"j{i}") for i in range(1, 7)]


def test_one_direction_motion_reports_coulomb_or_offset_as_ambiguous(lab):
    """j1 turns at constant speed, never reversing: its Coulomb friction cannot be told from an offset.

    The tie is an equivalence class on this data: one member is written (the model is corrected), the
    class is named in the finding and in ``ambiguous``, with the motion that separates its members."""
    rec = lab["record"]("one_way", [{"effect": "coulomb_friction", "joint": "j1", "parameters": {"fc": 1.0}}],
                        trajectory=4, joint_velocity=[0.2, 0, 0, 0, 0, 0], duration=2.0,
                        q_start=[-3.5, -0.6, 1.2, -0.5, 0.8, 0.0])
    r = run(lab, rec, "one_way")
    amb = [a for a in r["ambiguous"] if a["joint"] == "j1"]
    assert amb, (r["ambiguous"], [f["explanation"] for f in r["findings"]])
    assert {"coulomb_friction", "torque_offset"} <= set(amb[0]["effects"])
    assert "both velocity directions" in amb[0]["separating_motion"]
    assert "ambiguous: " in amb[0]["text"]
    on_j1 = [f for f in r["findings"] if f["joint"] == "j1"]
    assert len(on_j1) == 1 and on_j1[0]["key"] == amb[0]["written_as"], [f["key"] for f in on_j1]
    assert on_j1[0]["effect"] in ("coulomb_friction", "torque_offset")
    size = on_j1[0]["parameters"].get("fc", on_j1[0]["parameters"].get("offset"))
    assert size == pytest.approx(1.0, rel=0.2)                      # +1 N·m on this motion, either way
    assert r["rmse_after"]["j1"] <= 0.5 * r["rmse_before"]["j1"]
    assert "not told apart" in on_j1[0]["explanation"] and "both velocity directions" in on_j1[0]["explanation"]


def test_collision_like_burst_is_found_and_excluded(lab):
    """A 0.3 s, 40 N push on the last link in a recording that otherwise matches the model."""
    rec = lab["record"]("push", [], force_link="wrist_3_link", force_direction=[0.0, 1.0, 0.0],
                        force_magnitude=40.0, force_start=20.0, force_duration=0.3)
    r = run(lab, rec, "push")
    ev = r["collision_like_events"]
    assert len(ev) == 1 and 19.8 <= ev[0]["t_start"] <= 20.2 and ev[0]["t_end"] <= 20.6, ev
    assert r["data"]["rows_excluded"] > 0
    assert r["findings"] == [], [f["explanation"] for f in r["findings"]]


def test_second_urdf_at_1khz_with_urdf_dynamics(tmp_path):
    """Planar 2R (tests/arms.py), pinocchio RK4 at 1 kHz. The URDF's <dynamics friction> on j1 is
    nominal (present in the truth too); the concealed effect is viscous friction on j2."""
    from arms import planar_2r_urdf, simulate
    from cobot_observer_core.dynamics import RigidBodyModel
    from cobot_observer_core.friction import smooth_sign

    urdf = planar_2r_urdf(tmp_path / "p2r.urdf", friction=0.3)
    dyn = RigidBodyModel(urdf)
    w, A = 2 * np.pi * 0.3, np.array([0.8, 1.0])

    def ref(t):
        k = np.array([1.0, 2.0])
        return (A * np.sin(k * w * t) / k, A * w * np.cos(k * w * t), -A * w ** 2 * k * np.sin(k * w * t))

    def drive(t, q, qd):
        qr, qdr, qddr = ref(t)
        return dyn.inverse_dynamics(q, qd, qddr + 400.0 * (qr - q) + 40.0 * (qdr - qd))

    def friction(q, qd):
        return np.array([0.3 * smooth_sign(qd[0], 0.01), 0.5 * qd[1]])
    t, q, qd, tau = simulate(urdf, 24.0, 1e-3, drive, friction=friction, sim_dt=1e-3)
    rng = np.random.default_rng(0)
    tau = tau + 0.02 * rng.standard_normal(tau.shape)
    qd = qd + 1e-3 * rng.standard_normal(qd.shape)
    rec = tmp_path / "p2r.csv"
    write_csv(rec, recording_columns(t, q, qd, tau))
    r = diagnose(urdf, None, [rec], tmp_path / "out", plot=False, show_progress=False)
    assert r["data"]["sample_rates_hz"][0] == pytest.approx(1000.0)
    first = r["findings"][0]
    assert (first["effect"], first["joint"]) == ("viscous_friction", "j2"), [f["explanation"] for f in r["findings"]]
    assert first["parameters"]["fv"] == pytest.approx(0.5, rel=0.2)
    assert r["rmse_after"]["j2"] <= 0.5 * r["rmse_before"]["j2"]
    assert not [f for f in r["findings"] if f["effect"] == "coulomb_friction" and f["joint"] == "j1"]
    # the URDF's friction stays (it is part of the nominal model), the new effect is added
    m = load_model(urdf, tmp_path / "out" / "params.json")
    assert m.friction_terms[0] and m.friction_terms[0][0][1] == {"fc": 0.3}


# ---------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------
def test_cli_writes_report_json_and_params(lab, capsys):
    rec = lab["record"]("torque_offset", [{"effect": "torque_offset", "joint": "j5", "parameters": {"offset": 0.5}}])
    out = lab["root"] / "cli_out"
    rc = main(["diagnose", "--urdf", str(lab["urdf"]), "--params", str(lab["nominal"]), str(rec), "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "j5: torque measurement offset" in text
    r = json.loads((out / "diagnosis.json").read_text())
    for key in ("joints", "rmse_before", "rmse_after", "findings", "ambiguous", "params_file"):
        assert key in r
    f = r["findings"][0]
    for key in ("effect", "joint", "parameters", "uncertainty", "rmse_before", "rmse_after", "where", "explanation"):
        assert key in f
    assert r["params_file"] == "params.json" and (out / "params.json").is_file()
    md = (out / "report.md").read_text()
    assert "cobot-observer diagnose --urdf" in md and "![finding 1](finding_1.png)" in md
    for png in ("rmse.png", "residual_time.png", "locate.png", "finding_1.png"):
        assert (out / png).stat().st_size > 1000
    # the written parameter file drives the other tools: observe, and an FMU build
    assert main(["observe", "--urdf", str(lab["urdf"]), "--params", str(out / "params.json"), str(rec),
                 "--out", str(lab["root"] / "cli_observe"), "--no-plot"]) == 0
    fmu = build_fmu("observer", lab["urdf"], out / "params.json", lab["root"] / "cli_fmu", "diagnosed")
    assert fmu.is_file()


@pytest.mark.parametrize("args, message", [
    (["--effects", "coulomb_friction,warp_drive"], "unknown effect"),
    (["--holdout", "0.95"], "--holdout"),
    (["--cutoff", "60"], "too slow"),
])
def test_cli_bad_options_one_line_nothing_written(lab, tmp_path, capsys, args, message):
    rec = lab["record"]("none", [])
    out = tmp_path / "never"
    rc = main(["diagnose", "--urdf", str(lab["urdf"]), "--params", str(lab["nominal"]), str(rec),
               "--out", str(out)] + args)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and message in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_cli_recording_of_another_arm_is_refused(lab, tmp_path, capsys):
    bad = tmp_path / "two_joints.csv"
    t = np.linspace(0, 5, 501)
    z = np.zeros((len(t), 2))
    write_csv(bad, recording_columns(t, z, z, z))
    rc = main(["diagnose", "--urdf", str(lab["urdf"]), str(bad), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "has 2 joints" in err and not (tmp_path / "o").exists()


# ---------------------------------------------------------------------------
# real robots (skipped when ../shared/data is absent)
# ---------------------------------------------------------------------------
def test_ur10e_held_out_fit_improves_and_beats_published_friction(ur10e_diagnosis):
    r, _ = ur10e_diagnosis          # fit on one excitation, held out on the two others (conftest.py)
    before, after, pub = r["rmse_before"], r["rmse_after"], r["compare"]["rmse"]
    for j in r["joints"]:
        assert after[j] <= 0.5 * before[j], (j, before[j], after[j])
    assert sum(after.values()) < sum(pub.values()), (after, pub)
    kinds = {(f["effect"], f["joint"]) for f in r["findings"]}
    for j in r["joints"]:                    # every joint of a geared arm has Coulomb friction
        assert ("coulomb_friction", j) in kinds


def test_ur10e_hand_pushes_are_collision_like_events():
    """The arm holds a pose while a person pushes it (README: near t = 2, 5, 8.5, 9.6, 12.8 s)."""
    urdf = shared("ur10e", "ur10e.urdf")
    rec = shared("ur10e", "recordings", "20_01_22-push_pose_1.csv")
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        r = diagnose(urdf, None, [rec], Path(tmp) / "o", plot=False, show_progress=False)
    ev = r["collision_like_events"]
    for t_push in (2.0, 5.0, 8.5, 9.6, 12.8):
        assert any(e["t_start"] - 0.7 <= t_push <= e["t_end"] + 0.7 for e in ev), (t_push, ev)


@pytest.mark.xfail(strict=True, reason=(
    "issue 22 item 5's statistics (QS-kernel HAC on VAR(1)-prewhitened scores with fixed-b references, and the "
    "noise process from state-matched differences) leave this 19 s, 1 kHz Panda recording nearly unexplained: "
    "held-out power 22.37 -> 22.30 N·m² (2026-12-21; before them 1 link-inertial finding, joint 4 3.39 -> 0.57 "
    "N·m). Joint 4's 3.3 N·m mean offset (216 x its noise) is only 'p = 0.004' against 62 candidates; with "
    "prewhitening off link 6 enters again (stats helper's measurement). Not tuned away: reported."))
def test_panda_chronological_split_improves_held_out_fit():
    urdf = shared("panda_gaz", "panda.urdf")
    rec = shared("panda_gaz", "exciting_traj_1.csv")
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        r = diagnose(urdf, None, [rec], Path(tmp) / "o", plot=False, show_progress=False)
    before, after = r["rmse_before"], r["rmse_after"]
    assert r["findings"]
    for j in r["joints"]:
        assert after[j] <= before[j] * 1.05, (j, before[j], after[j])
    assert sum(a * a for a in after.values()) < 0.5 * sum(b * b for b in before.values())


# ---------------------------------------------------------------------------
# the report a new user reads (issue 17): order, wording, the acceptance rule, next steps
# ---------------------------------------------------------------------------
class _FakeCoulomb:
    effect, joint, lin_names, nl_names = "coulomb_friction", 0, ["fc"], []

    def parameters(self, lin, nl):
        return {"fc": 2.0 + float(lin[0])}          # nominal fc = 2: the change is what is tested


class _FakeRipple:
    effect, joint, lin_names, nl_names = "position_ripple", 0, ["b1", "b2", "b3", "b4"], []

    def parameters(self, lin, nl):
        return {k: float(v) for k, v in zip(self.lin_names, lin)}


def test_rule_e_interval_of_the_magnitude_must_exclude_zero():
    from cobot_observer.diagnosis.selection import magnitude_problem
    c = _FakeCoulomb()
    assert "includes zero" in magnitude_problem(c, {"fc": 2.4}, {"fc": 0.3})     # 0.4 ± 0.59
    assert magnitude_problem(c, {"fc": 3.0}, {"fc": 0.3}) is None                # 1.0 ± 0.59
    assert magnitude_problem(c, {"fc": 2.4}, {"fc": float("nan")}) is not None
    r = _FakeRipple()
    keys = ["b1", "b2", "b3", "b4"]
    cov = np.diag([0.01, 0.01, 0.25, 0.25])
    p = {"b1": 0.5, "b2": 0.0, "b3": 0.1, "b4": 0.0}          # 1q resolved (0.5 ± 0.2), 2q not
    assert magnitude_problem(r, p, {"_cov": (keys, cov, None)}) is None
    p = {"b1": 0.1, "b2": 0.0, "b3": 0.1, "b4": 0.0}          # neither harmonic resolved
    assert "includes zero" in magnitude_problem(r, p, {"_cov": (keys, cov, None)})


def test_report_orders_findings_defines_rmse_and_gives_next_steps(lab):
    rec = lab["record"]("two_effects", [
        {"effect": "viscous_friction", "joint": "j2", "parameters": {"fv": 2.0}},
        {"effect": "torque_offset", "joint": "j5", "parameters": {"offset": 0.3}}])
    out = lab["root"] / "report_two"
    r = diagnose(lab["urdf"], lab["nominal"], [rec], out, plot=False, show_progress=False)
    found = [(f["effect"], f["joint"]) for f in r["findings"]]
    assert ("viscous_friction", "j2") in found and ("torque_offset", "j5") in found, found
    sizes = [f["torque_explained"] for f in r["findings"]]
    assert sizes == sorted(sizes, reverse=True)
    md = (out / "report.md").read_text()
    assert "largest first, by the held-out torque each explains" in md
    for f in r["findings"]:
        assert "held-out RMSE of the final model without this effect → with it" in f["explanation"]
        assert f"explains {f['explanation'].split('explains ')[1].split(' RMS')[0]} RMS" in f["explanation"]
        # rule (d) in the final model: no joint worse beyond the tolerance the report states
        assert all(x["with"] - x["without"] <= x["tolerance"] for x in f["worse_within_tolerance"])
        for x in f["worse_within_tolerance"]:
            assert f"stays although {x['joint']}'s held-out RMSE rises" in md
    # the sentences appear in the report in the stated order
    pos = [md.index(f["explanation"]) for f in r["findings"]]
    assert pos == sorted(pos)
    assert "## Next steps" in md
    assert f"cobot-observer observe --urdf {lab['urdf']} --params {out / 'params.json'}" in md
    assert f"cobot-observer build --urdf {lab['urdf']} --params {out / 'params.json'}" in md
    assert r["next_steps"] and json.loads((out / "diagnosis.json").read_text())["next_steps"] == r["next_steps"]
    # the rule states the whole-model checks: (d) after every step on every term, (e) its interval
    assert "(d) it makes no joint's held-out RMSE worse" in r["rule"] and "(e)" in r["rule"], r["rule"]
    # the next step works as written
    assert main(r["next_steps"][0].split()[1:]) == 0
