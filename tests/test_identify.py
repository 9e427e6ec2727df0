"""Friction identification (issue 4): filter, fits, outputs, bad input, the plant proof, UR10e data.

Synthetic recordings are exact: tau = M qdd + C qd + G + tau_f(q, qd) of the project's
own model along the plant's ramp trajectory, on jittered time stamps. The plant proof runs
the ArmPlant FMU (bundled cobot6r, friction known) through fmpy. Real data: the UR10e
recordings of ../shared/data (skipped when absent).
"""
import json
import subprocess
import sys

import numpy as np
import pytest
from cobot_observer.identify import identify
from cobot_observer.identify.data import Settings, lowpass, zero_phase_lowpass
from cobot_observer.identify.plant import coefficient_errors
from cobot_observer.recording import recording_columns, write_csv
from cobot_observer_core import load_model
from cobot_observer_core.filters import lowpass_offline
from cobot_observer_core.params import Params, load_params, params_from_dict, save_params
from cobot_observer_core.plant import RAMPS, Trajectory
from conftest import shared

TRUE = {  # eq. 17 per direction for the two joints of the planar arm (plausible harmonic-drive values)
    "j1": {"a_pos": 2.0, "b_pos": -1.5, "c_pos": 2.0, "d_pos": 1.2, "e_pos": 0.25, "f_pos": -0.3,
           "g_pos": 0.1, "h_pos": 0.15, "a_neg": 1.8, "b_neg": 1.4, "c_neg": -1.9, "d_neg": 0.9,
           "e_neg": -0.2, "f_neg": -0.35, "g_neg": 0.05, "h_neg": 0.2},
    "j2": {"a_pos": 1.0, "b_pos": 0.4, "c_pos": 0.5, "d_pos": 2.0, "e_pos": 0.08, "f_pos": 0.1,
           "g_pos": -0.05, "h_pos": 0.04, "a_neg": 1.1, "b_neg": -0.45, "c_neg": -0.4, "d_neg": 1.5,
           "e_neg": 0.06, "f_neg": -0.09, "g_neg": 0.03, "h_neg": -0.05},
}
RAMPS2 = ((2.0, 1.0), (1.4, 0.5))     # (vmax, accel): two accelerations decouple q and qd


def _params(with_friction: bool, extra_effects=()) -> Params:
    """Rotor inertia (+ the true eq. 17 friction, with the URDF's <dynamics> friction zeroed)."""
    eff = [{"effect": "rotor_inertia", "joint": j, "parameters": {"inertia": 0.05}} for j in ("j1", "j2")]
    if with_friction:
        eff += [{"effect": "stribeck_fourier", "joint": j, "parameters": p} for j, p in TRUE.items()]
        eff += [{"effect": e, "joint": j, "parameters": {k: 0.0}}
                for j in TRUE for e, k in (("coulomb_friction", "fc"), ("viscous_friction", "fv"))]
    eff += list(extra_effects)
    return params_from_dict({"format": "cobot-observer-params", "version": 1, "effects": eff}, "test")


def synth(path, urdf, joint, vmax, accel, cycles=1, tau_ext=None, seed=0, kind=RAMPS, q_end=None,
          hold=(0.3, -0.4)):
    """An exact recording of the planar arm; ``tau_ext(t)`` adds a contact torque (n,)."""
    model = load_model(urdf, _params(True))
    q0 = np.array(hold, dtype=float)
    q0[joint] = -vmax ** 2 / accel / 2
    tr = Trajectory(kind, q0, np.array(q_end if q_end is not None else q0), 0.5, 4.0,
                    ramp_joint=joint, ramp_vmax=vmax, ramp_accel=accel, ramp_cycles=cycles)
    rng = np.random.default_rng(seed)
    T = tr.end_time() + 0.5
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.008, 0.012, int(T / 0.008)))])
    t = t[t <= T]
    X = [tr(tk) for tk in t]
    q, qd, qdd = (np.array([x[i] for x in X]) for i in range(3))
    tau = np.array([model.dynamics.inverse_dynamics(q[k], qd[k], qdd[k]) for k in range(len(t))])
    tau += model.friction_torque(q, qd)
    if tau_ext is not None:
        tau -= np.array([tau_ext(tk) for tk in t])   # M qdd + C qd + G + tau_f = tau + tau_ext
    write_csv(path, recording_columns(t, q, qd, tau))
    return path


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    from arms import planar_2r_urdf
    d = tmp_path_factory.mktemp("identify_arm")
    urdf = planar_2r_urdf(d / "planar2r.urdf", friction=0.7, damping=0.2)   # URDF friction: must be overridden
    nominal = d / "nominal.json"
    save_params(_params(False, [{"effect": "coulomb_friction", "joint": "j2", "parameters": {"fc": 0.33}}]),
                nominal)
    recs = [synth(d / f"ramp_j{j + 1}_{i}.csv", urdf, j, v, a, seed=10 * j + i)
            for j in (0, 1) for i, (v, a) in enumerate(RAMPS2)]
    return d, urdf, nominal, recs


@pytest.fixture(scope="module")
def fitted(arm):
    d, urdf, nominal, recs = arm
    out = d / "out"
    s = identify(urdf, nominal, recs, out, progress=False, quiet=True)
    return out, s


# ---------------------------------------------------------------------------
# filter
# ---------------------------------------------------------------------------
def test_vectorised_lowpass_equals_core_filter_on_jittered_stamps():
    rng = np.random.default_rng(1)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.002, 0.034, 5000))])
    t[3000:] += 40.0                                      # a long gap as well
    u = rng.standard_normal((len(t), 3)).cumsum(axis=0)
    for tau in (0.05, 0.5):
        ref = lowpass_offline(t, u, tau)
        np.testing.assert_allclose(lowpass(t, u, tau), ref, atol=1e-9 * np.abs(ref).max())


def test_zero_phase_filter_has_no_lag_on_real_time_stamps():
    rng = np.random.default_rng(2)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.002, 0.018, 3000))])
    w, tau = 2 * np.pi * 1.0, 0.05
    y = zero_phase_lowpass(t, np.sin(w * t), tau)
    mid = (t > 2) & (t < t[-1] - 2)
    # forward-backward first-order filter: gain 1/(1 + (w tau)^2), phase 0
    fit = np.linalg.lstsq(np.column_stack([np.sin(w * t[mid]), np.cos(w * t[mid])]), y[mid], rcond=None)[0]
    assert abs(np.arctan2(fit[1], fit[0])) < 1e-3
    assert abs(np.hypot(*fit) - 1 / (1 + (w * tau) ** 2)) < 2e-3
    causal = lowpass(t, np.sin(w * t), tau)
    fit_c = np.linalg.lstsq(np.column_stack([np.sin(w * t[mid]), np.cos(w * t[mid])]), causal[mid], rcond=None)[0]
    assert abs(np.arctan2(fit_c[1], fit_c[0]) + np.arctan(w * tau)) < 2e-3   # the causal one lags


# ---------------------------------------------------------------------------
# fits and outputs on exact synthetic data
# ---------------------------------------------------------------------------
def test_recovers_eq17_coefficients_from_exact_jittered_data(fitted):
    _, s = fitted
    for j in ("j1", "j2"):
        for d in ("pos", "neg"):
            true = {k: TRUE[j][f"{k}_{d}"] for k in "abcdefgh"}
            err = coefficient_errors(s["joints"][j][d]["stribeck_fourier"], true)
            assert max(err.values()) < 0.01, (j, d, err)
            assert s["joints"][j][d]["confounding"] < 0.99
    assert not s["warnings"], s["warnings"]


def test_outputs_are_a_loadable_parameter_file_table_and_summary(arm, fitted):
    _, urdf, _, _ = arm
    out, _ = fitted
    p = load_params(out / "friction.json")
    m = load_model(urdf, p)
    assert p.joints == ["j1", "j2"]
    np.testing.assert_allclose(m.rotor_inertia, [0.05, 0.05])            # kept from --params
    for j in ("j1", "j2"):
        e = p.find("stribeck_fourier", j)
        assert e is not None and set(e.parameters) == {f"{k}_{d}" for k in "abcdefgh" for d in ("pos", "neg")}
    # j1's URDF <dynamics friction damping> would add to eq. 17: overridden by zeros (j2 has none)
    assert p.find("coulomb_friction", "j1").parameters == {"fc": 0.0}
    assert p.find("viscous_friction", "j1").parameters == {"fv": 0.0}
    assert p.find("coulomb_friction", "j2") is None     # the input's fc = 0.33 was replaced
    truth = load_model(urdf, _params(True))
    rng = np.random.default_rng(3)
    q = rng.uniform(-1.5, 1.5, (400, 2))
    qd = rng.uniform(-1.8, 1.8, (400, 2))
    qd[np.abs(qd) < 0.2] = 0.5
    np.testing.assert_allclose(m.friction_torque(q, qd), truth.friction_torque(q, qd), atol=0.02)
    assert p.extra["identification"]["active_model"] == "stribeck_fourier"
    rows = (out / "table.csv").read_text().splitlines()
    assert rows[0].split(",") == ["joint", *"abcdefgh", "RMSE", "fc", "fv", "RMSE_coulomb_viscous", "samples"]
    assert [r.split(",")[0] for r in rows[1:]] == ["j1(+)", "j1(-)", "j2(+)", "j2(-)"]
    summ = json.loads((out / "summary.json").read_text())
    for model in ("stribeck_fourier", "coulomb_viscous"):
        for j in ("j1", "j2"):
            assert set(summ["rmse"][model][j]) == {"pos", "neg"}
    for j in ("j1", "j2"):   # the paper's model explains exact eq. 17 data, the baseline cannot
        for d in ("pos", "neg"):
            assert summ["rmse"]["stribeck_fourier"][j][d] < 0.02 * summ["rmse"]["coulomb_viscous"][j][d]
    for f in ("friction_j1.png", "friction_j2.png", "friction_velocity.png", "report.md"):
        assert (out / f).stat().st_size > 1000


def test_coulomb_viscous_model_option_and_residual_method(arm, tmp_path):
    _, urdf, nominal, recs = arm
    s = identify(urdf, nominal, recs, tmp_path / "cv", settings=Settings(method="residual"),
                 active="coulomb_viscous", progress=False, quiet=True, plot=False)
    p = load_params(tmp_path / "cv" / "friction.json")
    assert p.find("stribeck_fourier", "j1") is None
    assert set(p.find("coulomb_friction", "j1").parameters) == {"fc_pos", "fc_neg"}
    assert set(p.find("viscous_friction", "j1").parameters) == {"fv_pos", "fv_neg"}
    load_model(urdf, p)
    for j in ("j1", "j2"):     # the observer-residual route recovers eq. 17 as well
        for d in ("pos", "neg"):
            true = {k: TRUE[j][f"{k}_{d}"] for k in "abcdefgh"}
            err = coefficient_errors(s["joints"][j][d]["stribeck_fourier"], true)
            assert max(err.values()) < 0.05, (j, d, err)


def test_observe_accepts_the_identified_file(arm, fitted, tmp_path):
    _, urdf, _, recs = arm
    out, _ = fitted
    from cobot_observer.cli import main
    assert main(["observe", "--urdf", str(urdf), "--params", str(out / "friction.json"), str(recs[0]),
                 "--out", str(tmp_path / "obs"), "--no-plot"]) == 0
    r = np.loadtxt(tmp_path / "obs" / "residual.csv", delimiter=",", skiprows=1)[:, 1:3]
    assert np.abs(r).max() < 0.1      # friction compensated on exact data (uncompensated: ~4 N·m)


# ---------------------------------------------------------------------------
# bad input: warnings per joint, errors, nothing half-written
# ---------------------------------------------------------------------------
def test_joint_that_never_moves_is_not_identified_and_keeps_its_prior(arm, tmp_path, capsys):
    _, urdf, nominal, recs = arm
    s = identify(urdf, nominal, recs[:2], tmp_path / "o", progress=False, plot=False)  # only j1 ramps
    assert s["identified"] == ["j1"] and s["not_identified"] == ["j2"]
    assert any("never moves" in w for w in s["warnings"]["j2"])
    assert "j2: never moves" in capsys.readouterr().err
    p = load_params(tmp_path / "o" / "friction.json")
    assert p.find("stribeck_fourier", "j2") is None
    assert p.find("coulomb_friction", "j2").parameters == {"fc": 0.33}     # as in the input file
    assert "j2" not in s["rmse"]["stribeck_fourier"]


def test_one_direction_only_is_not_identified(arm, tmp_path):
    _, urdf, nominal, _ = arm
    one = synth(tmp_path / "p2p.csv", urdf, 0, 1.0, 1.0, kind=1, q_end=(2.5, -0.4))  # j1 0.3 -> 2.5 once
    with pytest.raises(Exception) as exc:
        identify(urdf, nominal, [one], tmp_path / "o", progress=False, quiet=True)
    assert "no joint could be identified" in str(exc.value)
    assert "usable samples in the - direction" in str(exc.value)
    assert not (tmp_path / "o").exists()


def test_too_few_reversals_and_one_acceleration_are_flagged(arm, tmp_path):
    _, urdf, nominal, _ = arm
    single = synth(tmp_path / "one.csv", urdf, 0, 2.0, 1.0)         # one + and one - sweep, one accel
    s = identify(urdf, nominal, [single], tmp_path / "o", progress=False, quiet=True, plot=False)
    w = " ".join(s["warnings"]["j1"])
    assert "too few velocity reversals: 1 sweep(s) in the + direction" in w
    assert "too few velocity reversals: 1 sweep(s) in the - direction" in w
    assert "velocity and angle dependence are confounded" in w
    assert s["joints"]["j1"]["pos"]["confounding"] >= 0.99


def test_contact_burst_is_reported_excluded_and_the_fit_survives(arm, tmp_path, capsys):
    _, urdf, nominal, recs = arm
    t0, t1 = 1.2, 1.6                                 # first + sweep of j1, accelerating (0.5-2.5 s)

    def bump(t):
        return np.array([6.0 * np.sin(np.pi * (t - t0) / (t1 - t0)), 0.0]) if t0 <= t <= t1 else np.zeros(2)
    hit = synth(tmp_path / "contact.csv", urdf, 0, *RAMPS2[0], tau_ext=bump, seed=0)
    s = identify(urdf, nominal, [hit] + recs[1:2], tmp_path / "o", progress=False, plot=False)
    b = s["joints"]["j1"]["bursts"]
    assert len(b) == 1 and b[0]["recording"].endswith("contact.csv")
    assert t0 - 0.1 <= b[0]["start"] and b[0]["end"] <= t1 + 0.1 and b[0]["peak"] > 3.0
    assert not b[0]["at_acceleration_jump"]
    assert any("contact in the recording?" in w for w in s["warnings"]["j1"])
    assert "j1: 1 residual burst(s)" in capsys.readouterr().err
    for d in ("pos", "neg"):
        true = {k: TRUE["j1"][f"{k}_{d}"] for k in "abcdefgh"}
        assert max(coefficient_errors(s["joints"]["j1"][d]["stribeck_fourier"], true).values()) < 0.02


def test_cli_errors_are_one_line_and_write_nothing(arm, tmp_path, capsys):
    from cobot_observer.cli import main
    _, urdf, nominal, recs = arm
    still = tmp_path / "still.csv"
    t = np.linspace(0, 5, 501)
    write_csv(still, recording_columns(t, np.zeros((501, 2)), np.zeros((501, 2)), np.ones((501, 2))))
    cases = [
        ([str(still)], "no joint could be identified"),
        ([], "needs at least one RECORDING"),
        ([str(tmp_path / "missing.csv")], "file not found"),
        ([str(recs[0]), "--filter-tau", "-1"], "--filter-tau must be >= 0"),
    ]
    for extra, msg in cases:
        out = tmp_path / "o"
        code = main(["identify", "--urdf", str(urdf), "--params", str(nominal), "--out", str(out),
                     "--no-plot", *extra])
        err = capsys.readouterr().err
        assert code == 2, (extra, err)
        errors = [ln for ln in err.splitlines() if "cobot-observer: error:" in ln]   # (tmp paths say "errors")
        assert len(errors) == 1 and msg in errors[0], err
        assert not out.exists()
    p = subprocess.run([sys.executable, "-m", "cobot_observer.cli", "identify", "--out", str(tmp_path / "o")],
                       capture_output=True,
                       text=True, check=False)
    assert p.returncode == 2 and p.stderr.strip() == "cobot-observer: error: identify needs --urdf " \
        "(or --plant-proof)"


# ---------------------------------------------------------------------------
# the plant proof (ArmPlant FMU, cobot6r, friction known): joints 2, 3, 4, shorter ramps
# ---------------------------------------------------------------------------
CI_JOINTS = (1, 2, 3)     # 0-based: j2 (gravity-loaded), j3 (strongest angle part), j4 (wrist)


@pytest.fixture(scope="module")
def proof(tmp_path_factory):
    from cobot_observer.identify.proof import run_proof
    out = tmp_path_factory.mktemp("plant_proof")
    return out, run_proof(out / "proof", joints=CI_JOINTS, short=True, progress=False,
                          work_dir=out / "work")


def test_plant_noise_free_coefficients_within_10_percent(proof):
    _, r = proof
    for j, c in r["coefficients_noise_free"].items():
        for d, v in c.items():
            assert max(v["errors"].values()) <= 0.10, (j, d, v["errors"])
    assert r["passed"]["coefficients"]


def test_plant_noisy_friction_curve_within_5_percent(proof):
    _, r = proof
    assert r["noise"]["noise_tau"] > 0 and r["noise"]["noise_qd"] > 0
    for j, c in r["curve_noisy"].items():
        assert c["relative"] <= 0.05, (j, c)


def test_plant_paper_model_beats_coulomb_viscous_where_angle_dependence_exists(proof):
    _, r = proof
    checked = 0
    for tag in ("noise_free", "noisy"):
        for j, red in r["rmse_reduction"][tag].items():
            for d in ("pos", "neg"):
                if r["curve_noisy"][j]["position_share"][d] >= r["position_share_threshold"]:
                    assert red[d] >= 0.40, (tag, j, d, red[d])
                    checked += 1
    assert checked >= 8          # j2 and j3, both directions, both runs (j4 has < 10 %: not checked)


def test_plant_identified_compensation_cuts_collision_free_residual_5x(proof):
    _, r = proof
    for tag in ("noise_free", "noisy"):
        for j, v in r["residual_peaks"][tag].items():
            assert v["uncompensated"] > 0.5 and v["ratio"] >= 5.0, (tag, j, v)
    assert (proof[0] / "proof" / "README.md").read_text().count("| met |") == 4


def test_identified_file_builds_the_fmus_and_drives_the_plant(proof, tmp_path):
    from cobot_observer.build import build_fmu, model_files
    from cobot_observer.identify.plant import run_plant
    out, _ = proof
    urdf, _ = model_files("cobot6r")
    ident = out / "proof" / "noisy" / "friction.json"
    build_fmu("observer", urdf, ident, tmp_path, "ident")
    plant = build_fmu("plant", urdf, ident, tmp_path, "ident")
    run = run_plant(plant, {"trajectory": 3, "ramp_joint": 3, "ramp_vmax": 1.0, "ramp_accel": 2.0,
                            "q_start": [0, 0, -0.25, 0, 0, 0]}, 0.3)
    tf = run.signals["tau_f"][1:, 2]          # the plant applies the identified friction (its truth now);
    m = load_model(urdf, ident)              # tau_f is that of the last 1 ms internal step
    f = m.friction_torque(run.signals["q_true"], run.signals["qd_true"])[1:, 2]
    np.testing.assert_allclose(tf, f, atol=0.02)
    assert np.abs(tf).max() > 1.0


# ---------------------------------------------------------------------------
# real data: UR10e (Mamedov & Mikhel 2020), skipped without ../shared/data
# ---------------------------------------------------------------------------
DOC = __import__("pathlib").Path(__file__).resolve().parents[1] / "docs" / "ur10e_identification"


def _ur(*names):
    return [shared("ur10e", "recordings", n) for n in names]


def test_ur10e_single_joint_recordings(tmp_path):
    urdf = shared("ur10e", "ur10e.urdf")
    recs = _ur(*(f"20_01_22-joint_{i}.csv" for i in range(1, 7)))
    from cobot_observer.recording import read_recording
    dt = np.diff(read_recording(recs[0]).time)
    assert np.ptp(dt) > 1e-3                               # jittered stamps (10-12 ms), used as they are
    s = identify(urdf, DOC / "rotor_inertia.json", recs, tmp_path / "o", progress=False, quiet=True,
                 plot=False, reference=DOC / "published_model.json")
    assert len(s["identified"]) == 6
    confounded = 0
    for j in s["identified"]:
        for d in ("pos", "neg"):
            b = s["joints"][j][d]
            assert b["rmse"]["stribeck_fourier"] < b["rmse"]["coulomb_viscous"] <= b["rmse"]["reference"] * 1.0001
            if b["confounding"] >= 0.99:
                confounded += 1
                assert any("confounded" in w and w.startswith("+" if d == "pos" else "-")
                           for w in s["warnings"][j])
    assert confounded >= 4      # one sinusoid per joint: angle and velocity cannot be told apart
    load_model(urdf, tmp_path / "o" / "friction.json")


def test_ur10e_with_excitation_generalises_to_held_out_recordings(tmp_path):
    urdf = shared("ur10e", "ur10e.urdf")
    recs = _ur(*(f"20_01_22-joint_{i}.csv" for i in range(1, 7)), "20_02_05-20sec_12harm.csv",
               "20_02_12-50sec_12harm.csv")
    held = _ur("20_01_31-unload.csv", "20_02_19_14harm50sec.csv")
    s = identify(urdf, DOC / "rotor_inertia.json", recs, tmp_path / "o", progress=False, quiet=True,
                 plot=False, reference=DOC / "published_model.json", validate=held)
    for j in s["identified"]:
        for d in ("pos", "neg"):
            assert s["joints"][j][d]["confounding"] < 0.9
    for rec, v in s["validation"].items():
        for j in s["identified"]:
            none, ident, ref = (v[k]["rms"][j] for k in ("no compensation", "identified", "reference"))
            assert ident <= 0.35 * none, (rec, j, ident, none)       # >= 65 % lower residual RMS
            assert ident <= 1.05 * ref, (rec, j, ident, ref)          # as good as the published model
