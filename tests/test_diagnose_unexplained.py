"""What stays unexplained, and statistics you can trust when the truth is outside the vocabulary.

Plant-generated (ArmPlant FMU, noise on: tau 0.05 N·m, qd 1e-3 rad/s, q 1e-5 rad), 40 s of
the Fourier excitation of tests/test_diagnose.py at 100 Hz, diagnosed against the nominal
cobot6r (its rotor inertias, no friction) with the default options:

* cogging at 50 periods per joint turn on j3 (``cogging_torque``, plant-only: no candidate of
  the vocabulary can express it) must end in ``unexplained``;
* a recording that matches the model must give nothing, and say so;
* a forearm 15 % heavier than in the URDF (the plant is built from a modified URDF, the
  diagnosis uses the nominal one), four noise seeds: the same accepted set in every seed,
  reported uncertainties consistent with the spread over the seeds, no non-dissipative
  friction, no effect that makes any joint's held-out fit worse.
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import norm
from cobot_observer.build import build_fmu, model_files
from cobot_observer.diagnosis import diagnose
from cobot_observer.diagnosis.acceptance import MIN_DISSIPATION
from cobot_observer.diagnosis.signals import Options, make_dataset
from cobot_observer.diagnosis.unexplained import ABOVE_NOISE
from plant_runs import sample_plant
from cobot_observer.recording import recording_columns, write_csv

NOISE = {"noise_tau": 0.05, "noise_q": 1e-5, "noise_qd": 1e-3}
FOURIER = {"trajectory": 2, "q_start": [0.0, -0.6, 1.2, -0.5, 0.8, 0.0],
           "fourier_amplitude": [1.0, 0.6, 0.8, 1.2, 1.2, 1.5], "fourier_frequency": 0.2,
           "fourier_harmonics": 6, "fourier_seed": 3, "duration": 1000.0, "seed": 1, **NOISE}
T_END, STEP = 40.0, 0.01
SEEDS = (1, 2, 3, 4)
ALPHA = 0.01                      # the selection's default significance level
#: "as good as it gets" and its variants: claims that nothing more can be explained
GOOD_AS_IT_GETS = re.compile(r"as good as (it|can) (gets?|be)|cannot be improved|nothing (more|else) to (explain|gain)",
                             re.IGNORECASE)


def heavier_link_urdf(urdf: Path, link: str, factor: float, out: Path) -> Path:
    """The URDF with one link's mass x factor (its centre of mass and inertia tensor as in the URDF)."""
    txt = urdf.read_text()
    i = txt.index(f'<link name="{link}">')
    k = txt.index("</link>", i)
    blk = re.sub(r'<mass value="([-0-9.eE+]+)"/>', lambda m: f'<mass value="{float(m.group(1)) * factor:.10g}"/>',
                 txt[i:k])
    out.write_text(txt[:i] + blk + txt[k:])
    return out


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Nominal cobot6r model (rotor inertia, no friction), a cached recording + diagnosis factory."""
    root = tmp_path_factory.mktemp("unexplained")
    urdf, params = model_files("cobot6r")
    d = json.loads(Path(params).read_text())
    d["effects"] = [e for e in d["effects"] if e["effect"] == "rotor_inertia"]
    nominal = root / "nominal.json"
    nominal.write_text(json.dumps(d))
    heavy = heavier_link_urdf(Path(urdf), "forearm_link", 1.15, root / "heavy_forearm.urdf")
    cache: dict[str, dict] = {}

    def run(name: str, extra: list[dict], plant_urdf: Path = Path(urdf), fmu_name: str | None = None,
            **plant) -> dict:
        if name in cache:
            return cache[name]
        true = json.loads(nominal.read_text())
        true["effects"] += extra
        tp = root / f"true_{name}.json"
        tp.write_text(json.dumps(true))
        fmu = build_fmu("plant", plant_urdf, tp, root / "fmus", fmu_name or f"true_{name}", reuse=True)
        a = sample_plant(fmu, T_END, STEP, dict(FOURIER, **plant))
        N = len(a)
        rec = root / f"rec_{name}.csv"
        write_csv(rec, recording_columns(np.arange(N) * STEP, a[:, :6], a[:, 6:12], a[:, 12:]))
        out = root / f"out_{name}"
        r = diagnose(urdf, nominal, [rec], out, plot=False, show_progress=False)
        r["report_md"] = (out / "report.md").read_text()
        r["recording"] = rec
        cache[name] = r
        return r

    def heavy_runs() -> list[dict]:
        return [run(f"heavy_s{s}", [], heavy, fmu_name="heavy_forearm", seed=s) for s in SEEDS]

    def restricted(r: dict, effects: tuple[str, ...], name: str) -> dict:
        """The same recording diagnosed with only some candidate effects (a rule seen at work)."""
        return diagnose(urdf, nominal, [r["recording"]], root / f"out_{name}", plot=False, show_progress=False,
                        opt=Options(effects=effects))

    return {"run": run, "heavy": heavy_runs, "restricted": restricted, "nominal": nominal}


COGGING = {"effect": "cogging_torque", "joint": "j3", "parameters": {"amplitude": 0.5, "periods": 50.0, "phase": 0.3}}


# ---------------------------------------------------------------------------
# (i) outside every vocabulary: cogging at 50 periods per turn
# ---------------------------------------------------------------------------
def test_cogging_outside_the_vocabulary_ends_in_unexplained(lab):
    r = lab["run"]("cogging", [COGGING])
    u = r["unexplained"]["j3"]
    print(f"\n[cogging] j3 held-out RMSE {u['rmse']:.3g} N·m, fraction {u['fraction']:.2f}, "
          f"{u['ratio_to_noise']:.1f} x noise; structure: {[c['text'] for c in u['structure']]}\n  {r['summary']}")
    # no finding is claimed on that joint (nor an arm-wide one that explains a tenth of it)
    assert not [f for f in r["findings"] if f["joint"] == "j3"], [f["explanation"] for f in r["findings"]]
    for f in r["findings"]:
        if f["joint"] is None:
            assert f["rmse_before"]["j3"] ** 2 - f["rmse_after"]["j3"] ** 2 < 0.1 * u["rmse"] ** 2
    assert u["fraction"] >= 0.5 and u["above_noise"] is True
    top = u["structure"][0]
    assert top["pattern"] == "periodic" and top["joint_angle"] == "j3", u["structure"]
    assert abs(top["periods_per_turn"] - 50) <= 1 and top["p_bonferroni"] < ALPHA
    assert top["measure"]["amplitude"] == pytest.approx(0.5, rel=0.3)        # the filtered sine's size
    # only the cogging joint is well above the noise: the coupling into j1, j2 is not blamed
    assert [j for j, x in r["unexplained"].items() if x["above_noise"]] == ["j3"]
    # the summary sentence says how much is unexplained on j3 and what it looks like
    s = r["summary"]
    assert re.search(r"j3: \d+% of the residual power unexplained, [0-9.]+ N·m held-out RMSE", s), s
    assert re.search(r"periodic in j3 angle with (49|50|51) periods per turn", s), s
    assert not GOOD_AS_IT_GETS.search(s) and not GOOD_AS_IT_GETS.search(r["report_md"])
    assert s in r["report_md"] and "## What stays unexplained" in r["report_md"]


# ---------------------------------------------------------------------------
# (ii) noise only
# ---------------------------------------------------------------------------
def test_noise_only_recording_no_finding_nothing_above_noise(lab):
    r = lab["run"]("none", [])
    assert r["findings"] == [] and r["ambiguous"] == []
    for j, u in r["unexplained"].items():
        assert u["above_noise"] is False, (j, u["rmse"], u["noise"])
        assert u["ratio_to_noise"] < ABOVE_NOISE
        assert u["structure"] == [], (j, u["structure"])       # no pattern in noise passes the test
        assert u["where"] == {"regions": [], "windows": []}
    s = r["summary"]
    assert "every joint's held-out residual is at the noise level" in s and "nothing is left to explain" in s, s
    assert s in r["report_md"]



def _nominal_context(lab):
    """(model, options, data set, Context) of the nominal model on the noise-only plant run."""
    from cobot_observer.diagnosis.library import Context
    from cobot_observer.recording import read_recording
    from cobot_observer_core import load_model
    r = lab["run"]("none", [])
    urdf, _ = model_files("cobot6r")
    model = load_model(urdf, lab["nominal"])
    opt = Options()
    ds = make_dataset([read_recording(r["recording"], model.n)], [], model.n, opt)
    return model, opt, ds, Context(ds, model)

def test_each_structure_pattern_is_found_on_a_known_residual(lab):
    """The structure tests on the noise-only recording's residual plus one known pattern per joint:
    each is listed first, with its own words; the untouched joint gets none.

    j2's pattern grows with the model torque (load-dependent friction). Where the data cannot tell that
    growth from growth with |qd| (the tool says so: ``not_told_apart``), either name is right; only
    what the data tells apart is asserted."""
    from cobot_observer.diagnosis.pipeline import selector_lag
    from cobot_observer.diagnosis.unexplained import unexplained
    model, opt, ds, ctx = _nominal_context(lab)
    e, t = ctx.e.copy(), ds.t
    e[:, 0] += 0.2 * np.sin(7 * ds.q[:, 0] + 0.4)                                  # 7 periods per turn of j1
    tau = ctx.tau_model
    e[:, 1] += 0.4 * np.abs(tau[:, 1]) / np.abs(tau[:, 1]).max() * np.sign(ds.qd[:, 1])   # load-dependent
    e[:, 3] += 0.6 * (t - t.min()) / np.ptp(t) - 0.45                              # a drift, ~zero-mean held out
    e[:, 4] += 0.3 * np.exp(-(ds.qd[:, 4] / 0.05) ** 2)                             # a bump at reversals
    e[:, 5] += 0.15                                                                 # an offset
    u = unexplained(ds, model.joint_names, e, np.zeros_like(e), selector_lag(ds, opt), ctx.G,
                    {j: 1.0 for j in model.joint_names}, tau)
    top = {j: (x["structure"][0]["pattern"], x["structure"][0]["variable"]) if x["structure"] else None
           for j, x in u.items()}
    print("\n[known residual patterns] " + "; ".join(f"{j}: {[c['text'] for c in x['structure']]}" for j, x in u.items()))
    j2 = u["j2"]["structure"][0]
    if "|tau|" in j2.get("not_told_apart", []):        # named with another variable it cannot be told from
        top["j2"] = ("grows_with", "|tau|")
    assert top == {"j1": ("periodic", "q[j1]"), "j2": ("grows_with", "|tau|"), "j3": None,
                   "j4": ("trend", "t"), "j5": ("at_reversals", "|qd|"), "j6": ("offset", "1")}, top
    assert u["j1"]["structure"][0]["periods_per_turn"] == 7
    assert u["j3"]["above_noise"] is False
    assert all(c["p_bonferroni"] < ALPHA for x in u.values() for c in x["structure"])


def test_periodic_patterns_carry_their_caveats(lab):
    """Issue 27 (6): on the Fourier excitation (periodic, 5 s) a pattern of one joint's residual that
    is periodic in another joint's angle is said to possibly be an artefact of the excitation; one in
    the joint's own angle is not; a peak at the top of the 1..100 search is said to be at its edge."""
    from cobot_observer.diagnosis.pipeline import selector_lag
    from cobot_observer.diagnosis.unexplained import (MAX_PERIODS, motion_is_periodic, periodic_caveats,
                                                       short_text, unexplained)
    model, opt, ds, ctx = _nominal_context(lab)
    moving = [k for k in range(model.n) if np.ptp(ds.q[ds.test_rows, k]) >= 0.2]
    assert motion_is_periodic(ds, ds.test_rows, moving)
    e = ctx.e.copy()
    e[:, 0] += 0.2 * np.sin(7 * ds.q[:, 0] + 0.4)             # j1, in its own angle
    e[:, 2] += 0.3 * np.sin(3 * ds.q[:, 0] + 1.0)             # j3, in j1's angle
    u = unexplained(ds, model.joint_names, e, np.zeros_like(e), selector_lag(ds, opt), ctx.G,
                    {j: 1.0 for j in model.joint_names}, ctx.tau_model)
    own, cross = u["j1"]["structure"][0], u["j3"]["structure"][0]
    assert (own["variable"], own["periods_per_turn"], own["caveats"]) == ("q[j1]", 7, []), own
    assert (cross["variable"], cross["periods_per_turn"]) == ("q[j1]", 3), cross
    assert len(cross["caveats"]) == 1, cross
    assert "can be an artefact of the excitation" in cross["text"], cross["text"]
    assert "possibly an artefact of the periodic excitation" in short_text(cross)
    # the edge of the search range (the periodogram's top periods), on the pattern's own numbers
    for m, edge in ((MAX_PERIODS, True), (MAX_PERIODS - 1, True), (MAX_PERIODS - 2, False), (50, False)):
        c = {"periods_per_turn": m, "tried": MAX_PERIODS, "joint_angle": "j3"}
        said = periodic_caveats(c, "j3", periodic_motion=True)
        assert bool(said) == edge, (m, said)
        assert all("at the edge of the search range (1..100" in x for x in said), (m, said)
    # a motion that does not repeat (a chirp, a slow drift) is not periodic
    t = np.arange(0, 30, 0.01)

    class Seq:
        def __init__(self, q):
            self.q, self.segments, self.seg_id = q, [0], np.zeros(len(q), dtype=int)
    rows = np.ones(len(t), dtype=bool)
    chirp = np.column_stack([np.sin(2 * np.pi * (0.05 * t + 0.01 * t ** 2)),
                             np.sin(2 * np.pi * 0.02 * t ** 2)])
    assert not motion_is_periodic(Seq(chirp), rows, [0, 1])
    assert not motion_is_periodic(Seq(np.column_stack([t / 10, np.sqrt(t)])), rows, [0, 1])


# ---------------------------------------------------------------------------
# (iii) a heavier forearm, four noise seeds
# ---------------------------------------------------------------------------
def _accepted(r: dict) -> list[tuple[str, str | None]]:
    return sorted((f["effect"], f["joint"] or "arm") for f in r["findings"])


def test_heavier_forearm_same_accepted_set_for_every_noise_seed(lab):
    runs = lab["heavy"]()
    sets = [_accepted(r) for r in runs]
    print("\n[heavy forearm] accepted: " + " | ".join(", ".join(f"{e}:{j}" for e, j in s) for s in sets))
    assert sets[0], "nothing accepted"
    assert all(s == sets[0] for s in sets), sets
    # the joints it cannot explain are said to be above noise, with a number; never "as good as it gets"
    for r in runs:
        assert not GOOD_AS_IT_GETS.search(r["summary"]) and not GOOD_AS_IT_GETS.search(r["report_md"])
        for j, u in r["unexplained"].items():
            if u["above_noise"]:
                assert f"{j}: " in r["summary"]


def test_heavier_forearm_reported_sigma_agrees_with_the_seed_spread(lab):
    """Per parameter of every finding: the spread over 4 seeds is at most 2 x the median reported
    sigma (not overconfident), the median sigma at most 25 x the spread (not uselessly wide), and
    each seed's value agrees with the other seeds' mean within the reported sigmas (family-wise 5 %).
    (With ``link_inertial`` in the vocabulary the heavier forearm is one finding, forearm_link's mass.)"""
    runs = lab["heavy"]()
    assert all(_accepted(r) == _accepted(runs[0]) for r in runs)
    n_checks = sum(len(f["uncertainty"]) for f in runs[0]["findings"]) * len(runs)
    z = float(norm.isf(0.025 / max(n_checks, 1)))
    rows = []
    for f0 in runs[0]["findings"]:
        fs = [next(f for f in r["findings"] if f["key"] == f0["key"]) for r in runs]
        for key in f0["uncertainty"]:
            def val(f):
                p = f["parameters"]
                if "[" in key:
                    b, i = key[:-1].split("[")
                    return float(p[b][int(i)])
                return float(p[key])
            x = np.array([val(f) for f in fs])
            sd = np.array([f["uncertainty"][key]["std"] for f in fs])
            spread = float(np.std(x, ddof=1))
            rows.append((f0["key"], key, spread, float(np.median(sd))))
            assert spread <= 2.0 * np.median(sd), (f0["key"], key, x, sd)
            # each seed against the mean of the others: the difference has variance sd_i^2 + mean(sd^2)/3
            # (not sd_i^2); z is Bonferroni over every (parameter, seed) check of this test (5 % in all)
            for i in range(len(x)):
                others = np.delete(x, i)
                bound = z * math.sqrt(sd[i] ** 2 + np.mean(np.delete(sd, i) ** 2) / len(others))
                assert abs(x[i] - others.mean()) <= bound + 1e-12, (f0["key"], key, x, sd)
            assert np.median(sd) <= 25.0 * max(spread, 1e-12), (f0["key"], key, x, sd)
    print("\n[heavy forearm] parameter: seed spread vs median reported sigma (ratio sigma/spread)\n  "
          + "\n  ".join(f"{k} {p}: {s:.3g} vs {m:.3g} ({m / s:.1f})" for k, p, s, m in rows))
    assert rows


def _rejections(r: dict, candidate_prefix: str) -> list[dict]:
    return [x for st in r["steps"] for x in st["rejected"] if x["candidate"].startswith(candidate_prefix)]


def test_heavier_forearm_no_non_dissipative_friction(lab):
    """No friction finding whose joint's total friction does not dissipate. The heavier forearm's
    gravity torque fits a position ripple on j2 (a joint without friction): with ripple, scale and
    rotor inertia as the only candidates, the ripple is rejected as not dissipative."""
    runs = lab["heavy"]() + [lab["run"]("cogging", [COGGING])]
    for r in runs:
        for f in r["findings"]:
            if "dissipation" in f:
                d = f["dissipation"]
                assert d["mean_power"] > 0 and d["dissipated_share"] >= MIN_DISSIPATION, f["explanation"]
        assert not [f for f in r["findings"] if f["effect"] == "position_ripple"], r["summary"]
    r = lab["restricted"](runs[0], ("position_ripple", "torque_scale", "rotor_inertia"), "heavy_ripple")
    assert not [f for f in r["findings"] if f["effect"] == "position_ripple"], r["summary"]
    rej = _rejections(r, "position_ripple:j2")
    assert rej and rej[0]["reason"].startswith("not dissipative"), r["steps"][:2]


def test_heavier_forearm_no_accepted_effect_worsens_any_joint(lab):
    """Whatever is accepted leaves no joint worse beyond its tolerance (the practical floor of rule (a)),
    judged in the final model: rule (d) counts a rise as harm when it is both that large and significant
    (HAC DM), so a significant rise smaller than a joint's floor (a payload moving a wrist at the noise level
    by 0.002 N·m) is reported with its p value, not a veto (issue 22: 0.075 -> 0.077 N·m refused a lag). Arm-wide effects are checked on every joint: with payload, scale and rotor
    inertia as the only candidates (no link inertial to name the truth), a payload may stay only as part of
    a model in which it worsens no joint (the whole-model rule (d), not the greedy step's)."""
    runs = lab["heavy"]()
    r = lab["restricted"](runs[0], ("payload", "torque_scale", "rotor_inertia"), "heavy_payload")
    for r in runs + [r]:
        for f in r["findings"]:
            for x in f["worse_within_tolerance"]:
                assert x["with"] - x["without"] <= x["tolerance"], (f["key"], x)
        for j in r["joints"]:   # the written model is nowhere worse than the nominal one by a practical amount
            floor = max(0.02, r["noise_in_band"][j])          # rule (a)'s floor at the default options
            assert r["rmse_after"][j] <= r["rmse_before"][j] + floor, (j, r["rmse_before"][j], r["rmse_after"][j])


# ---------------------------------------------------------------------------
# (iv) the words
# ---------------------------------------------------------------------------
def test_no_module_claims_the_model_is_as_good_as_it_gets():
    root = Path(__file__).resolve().parents[1] / "harness"
    hits = [str(p) for p in root.rglob("*.py") if GOOD_AS_IT_GETS.search(p.read_text(encoding="utf-8"))]
    assert hits == []


def test_plant_applies_cogging_with_its_friction(tmp_path):
    """The plant's joint torque losses carry the registry's cogging law (and nothing without friction)."""
    from cobot_observer_core import load_model
    from cobot_observer_core.effects import EFFECTS
    from cobot_observer_core.plant import Plant
    urdf, params = model_files("cobot6r")
    d = json.loads(Path(params).read_text())
    d["effects"] = [e for e in d["effects"] if e["effect"] == "rotor_inertia"] + [COGGING]
    p = tmp_path / "cog.json"
    p.write_text(json.dumps(d))
    model = load_model(urdf, p)
    assert not any(model.friction_terms)                  # not in the observer's friction
    q = np.array([0.1, -0.5, 0.77, 0.0, 0.3, 0.0])
    qd = np.full(6, 0.2)
    got = Plant(model).arm.friction(q, qd)
    want = np.zeros(6)
    want[2] = EFFECTS["cogging_torque"].position_torque(q[2], COGGING["parameters"])
    np.testing.assert_allclose(got, want, atol=1e-12)
    assert abs(want[2]) > 0.1
    assert Plant(model, friction=False).arm.friction is None
