"""Load-dependent and drifting friction: the registry's laws, the observer and the plant agree, and
``diagnose`` names each one concealed in an ArmPlant recording (noise on).

As tests/test_diagnose.py: the plant's true parameter file is the nominal one (rotor inertia, no
friction) plus the concealed effect; the tool must name it first on the right joint, recover its
parameters within 20 % and at least halve that joint's held-out RMSE. The drift recording is long
(four time constants) and its held-out part is its *later* part: the fitted law is extrapolated there.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cobot_observer.build import build_fmu, model_files
from cobot_observer.cli import main
from cobot_observer.diagnosis import diagnose
from cobot_observer.diagnosis.signals import Options
from plant_runs import sample_plant
from cobot_observer.recording import read_recording, recording_columns, write_csv
from cobot_observer_core import MomentumObserver, ModelError, kernel, load_model, run_offline
from cobot_observer_core import effects as fx
from cobot_observer_core import friction as fr

NOISE = {"noise_tau": 0.05, "noise_q": 1e-5, "noise_qd": 1e-3}
CLEAN = {"noise_tau": 0.0, "noise_q": 0.0, "noise_qd": 0.0}
FOURIER = {"trajectory": 2, "q_start": [0.0, -0.6, 1.2, -0.5, 0.8, 0.0],
           "fourier_amplitude": [1.0, 0.6, 0.8, 1.2, 1.2, 1.5], "fourier_frequency": 0.2,
           "fourier_harmonics": 6, "fourier_seed": 3, "duration": 1000.0, "seed": 1}
STEP = 0.01
LOAD = {"effect": "load_dependent_friction", "joint": "j2", "parameters": {"mu": 0.05}}
DRIFT = {"effect": "friction_drift", "joint": "j3",
         "parameters": {"fc_start": 2.0, "fc_end": 0.5, "time_constant": 30.0}}
DRIFT_T = 120.0            # [s] four time constants
NEW = ("load_dependent_friction", "friction_drift")


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Nominal cobot6r model (rotor inertia, no friction) and a cached plant-recording factory."""
    root = tmp_path_factory.mktemp("friction_effects")
    urdf, params = model_files("cobot6r")
    d = json.loads(Path(params).read_text())
    d["effects"] = [e for e in d["effects"] if e["effect"] == "rotor_inertia"]
    nominal = root / "nominal.json"
    nominal.write_text(json.dumps(d))
    cache: dict[str, tuple[Path, Path, np.ndarray]] = {}

    def record(name: str, extra: list[dict], t_end: float, noise: dict):
        """(recording, true parameter file, the plant's friction torque output (N, 6))."""
        if name in cache:
            return cache[name]
        true = json.loads(nominal.read_text())
        true["effects"] += extra
        tp = root / f"true_{name}.json"
        tp.write_text(json.dumps(true))
        fmu = build_fmu("plant", urdf, tp, root / "fmus", f"true_{name}", reuse=True)
        a = sample_plant(fmu, t_end, STEP, dict(FOURIER, **noise), outputs=("q", "qd", "tau", "tau_f"))
        N = len(a)
        path = root / f"rec_{name}.csv"
        write_csv(path, recording_columns(np.arange(N) * STEP, a[:, :6], a[:, 6:12], a[:, 12:18]))
        cache[name] = (path, tp, a[:, 18:])
        return cache[name]

    return {"urdf": urdf, "nominal": nominal, "record": record, "root": root}


def _diagnose(lab, rec, name, **opt):
    return diagnose(lab["urdf"], lab["nominal"], [rec], lab["root"] / f"out_{name}", plot=False,
                    show_progress=False, opt=Options(**opt) if opt else None)


def _check_named_first(r, effect, joint):
    assert r["findings"], f"nothing found; steps: {r['steps'][:1]}"
    first = r["findings"][0]
    assert (first["effect"], first["joint"]) == (effect, joint), [f["explanation"] for f in r["findings"]]
    assert r["rmse_after"][joint] <= 0.5 * r["rmse_before"][joint], (r["rmse_before"][joint],
                                                                    r["rmse_after"][joint])
    for f in r["findings"][1:]:                 # nothing else of any size is blamed
        assert f["torque_explained"] < 0.1 * first["torque_explained"], f["explanation"]
    assert r["check_params_file"]["max_abs_difference"] < 1e-6     # the written file is the model
    return first


# ---------------------------------------------------------------------------------------------
# the concealed-effect tests
# ---------------------------------------------------------------------------------------------
def test_concealed_load_dependent_friction_is_named_fitted_and_modelled(lab):
    rec, _, _ = lab["record"]("load", [LOAD], 40.0, NOISE)
    r = _diagnose(lab, rec, "load")
    first = _check_named_first(r, "load_dependent_friction", "j2")
    mu, true = first["parameters"]["mu"], LOAD["parameters"]["mu"]
    print(f"\n[load_dependent_friction] mu {mu:.5g} (true {true:g}, std {first['uncertainty']['mu']['std']:.2g})"
          f" | held-out RMSE j2 {r['rmse_before']['j2']:.3g} -> {r['rmse_after']['j2']:.3g} N·m")
    assert abs(mu - true) <= 0.2 * true
    # errors in variables: the regressor takes the noisy measured torque in; with the filtered torque
    # the bias is far inside the 20 %: within 3 % here (0.05 N·m sensor noise on ~25 N·m torques)
    assert abs(mu - true) <= 0.03 * true
    assert "load-dependent" in first["explanation"]
    assert r["rmse_before"]["j2"] > 1.0                       # the issue's ~1.2 N·m residual
    # without the new candidates the vocabulary names look-alikes (Coulomb + viscous) and leaves much more
    from cobot_observer.diagnosis.library import VOCABULARY
    old = _diagnose(lab, rec, "load_old", effects=tuple(e for e in VOCABULARY if e not in NEW))
    print(f"  without the new candidates: {[f['key'] for f in old['findings']]}, held-out RMSE j2 "
          f"{old['rmse_after']['j2']:.3g} N·m")
    assert old["rmse_after"]["j2"] > 3 * r["rmse_after"]["j2"]


def test_concealed_friction_drift_is_named_and_extrapolated_on_later_held_out_time(lab):
    rec, _, _ = lab["record"]("drift", [DRIFT], DRIFT_T, NOISE)
    r = _diagnose(lab, rec, "drift")
    first = _check_named_first(r, "friction_drift", "j3")
    p, true = first["parameters"], DRIFT["parameters"]
    print(f"\n[friction_drift] " + ", ".join(f"{k} {p[k]:.4g} (true {v:g})" for k, v in true.items())
          + f" | held-out RMSE j3 {r['rmse_before']['j3']:.3g} -> {r['rmse_after']['j3']:.3g} N·m")
    for k, v in true.items():
        assert abs(p[k] - v) <= 0.2 * abs(v), (k, p[k], v)
    # the held-out rows are the recording's last part: the law is extrapolated in time there
    ds_split = r["data"]["split"]
    assert ds_split.startswith("chronological")
    spec = fx.EFFECTS["friction_drift"]
    t_held = np.linspace((1 - Options().holdout) * DRIFT_T, DRIFT_T, 50)
    assert np.max(np.abs(spec.level(t_held, p) - spec.level(t_held, true))) < 0.05 * true["fc_end"] + 0.02
    # a constant Coulomb level fitted on the earlier part does not carry over to the later part
    const = _diagnose(lab, rec, "drift_const", effects=("coulomb_friction",))
    print(f"  constant Coulomb only: held-out RMSE j3 {const['rmse_after']['j3']:.3g} N·m")
    assert r["rmse_after"]["j3"] < 0.25 * const["rmse_after"]["j3"]


# ---------------------------------------------------------------------------------------------
# registry, observer, plant
# ---------------------------------------------------------------------------------------------
def test_registry_torque_equals_regressor_times_parameters():
    rng = np.random.default_rng(3)
    N, n, band = 500, 3, 0.01
    qd = rng.normal(size=(N, n)) * 0.05            # many samples inside the zero-velocity band
    tau = rng.normal(size=(N, n)) * 20
    t = np.linspace(0.0, 90.0, N)
    ctx = fx.RegressorContext(q=np.zeros((N, n)), qd=qd, band=band, tau_meas=tau, t=t)
    load = fx.EFFECTS["load_dependent_friction"]
    cols = load.regressor(ctx, 1, {"mu": 0.04})
    np.testing.assert_allclose(0.04 * cols["mu"], load.torque(qd[:, 1], {"mu": 0.04}, tau=tau[:, 1], band=band),
                               atol=1e-12)
    np.testing.assert_allclose(cols["mu"], np.abs(tau[:, 1]) * fr.smooth_sign(qd[:, 1], band), atol=1e-12)
    drift = fx.EFFECTS["friction_drift"]
    v = {"fc_start": 1.7, "fc_end": 0.4, "time_constant": 25.0}
    cols = drift.regressor(ctx, 2, v)
    assert set(cols) == {"fc_start", "fc_end"}                 # time_constant is nonlinear
    lin = v["fc_start"] * cols["fc_start"] + v["fc_end"] * cols["fc_end"]
    np.testing.assert_allclose(lin, drift.torque(qd[:, 2], v, t=t, band=band), atol=1e-12)
    # continuous through qd = 0 and zero at rest, like every friction law (friction.branch_weights)
    wp, wn = fr.branch_weights(qd[:, 2], band)
    np.testing.assert_allclose(drift.torque(qd[:, 2], v, t=t, band=band), drift.level(t, v) * (wp - wn), atol=1e-12)
    assert drift.torque(0.0, v, t=3.0, band=band) == 0.0 and load.torque(0.0, {"mu": 1}, tau=5.0) == 0.0


@pytest.mark.parametrize("entry, message", [
    ({"effect": "load_dependent_friction", "joint": "j2", "parameters": {"mu": -0.01}}, "0 <= mu < 1"),
    ({"effect": "load_dependent_friction", "joint": "j2", "parameters": {"mu": 1.0}}, "0 <= mu < 1"),
    ({"effect": "friction_drift", "joint": "j3",
      "parameters": {"fc_start": 1.0, "fc_end": 0.5, "time_constant": 0.0}}, "time_constant > 0"),
    ({"effect": "friction_drift", "joint": "j3",
      "parameters": {"fc_start": 1.0, "fc_end": 0.5, "time_constant": -5.0}}, "time_constant > 0"),
])
def test_bad_parameters_are_refused_with_one_line(lab, tmp_path, capsys, entry, message):
    d = json.loads(lab["nominal"].read_text())
    d["effects"].append(entry)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(d))
    with pytest.raises(ModelError, match=message) as exc:
        load_model(lab["urdf"], bad)
    assert "\n" not in str(exc.value)
    out = tmp_path / "fmu"
    rc = main(["build", "--kind", "observer", "--urdf", str(lab["urdf"]), "--params", str(bad), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and len(err) == 1 and message in err[0], err
    assert not out.exists() or not any(out.iterdir())


def test_plant_applies_the_registry_laws_and_the_observer_carrying_them_has_no_residual(lab):
    """Noise-free plant with both effects: its friction output is the registry's law of its drive torque
    (= the measured torque) and of simulation time; the observer with the plant's file explains it."""
    rec, true_file, tau_f = lab["record"]("clean_both", [LOAD, DRIFT], 12.0, CLEAN)
    R = read_recording(rec, 6)
    t, q, qd, tau = R.time, R.q, R.qd, R.tau
    truth = load_model(lab["urdf"], true_file)
    law = truth.signal_friction_torque(t, qd, tau)
    moving = np.abs(qd) > 0.05                              # away from the zero-velocity fade
    for j in (1, 2):
        # the plant's friction output is the last control step's (1 ms before the sample): held drive torque
        err = np.abs(tau_f[moving[:, j], j] - law[moving[:, j], j])
        assert err.max() < 0.02 * np.abs(law[:, j]).max(), (j, err.max())
        assert np.abs(law[moving[:, j], j]).min() > 0.3      # the effects are really there
    nominal = load_model(lab["urdf"], lab["nominal"])
    r_true = run_offline(truth, t, q, qd, tau).r
    r_nom = run_offline(nominal, t, q, qd, tau).r
    late = t > 2.0
    for j in (1, 2):
        big, small = np.sqrt(np.mean(r_nom[late, j] ** 2)), np.sqrt(np.mean(r_true[late, j] ** 2))
        print(f"\n[observer vs plant] j{j + 1}: residual RMS without the effect {big:.3g}, with it {small:.3g} N·m")
        assert big > 0.3 and small < 0.05 * big
    # the numpy step runs it (the kernel does not evaluate these effects), equal to the offline path
    obs = MomentumObserver(truth)
    why = kernel.unsupported(obs)
    assert why and "load_dependent_friction" in why
    stream = np.array([obs.step(t[k], q[k], qd[k], tau[k]).copy() for k in range(len(t))])
    assert np.abs(stream - r_true).max() < 1e-10
    # t counts from the recording's first sample: the same recording later on the clock, same residual
    np.testing.assert_allclose(run_offline(truth, t + 500.0, q, qd, tau).r, r_true, atol=1e-9)


def test_drift_time_restarts_at_each_recordings_start(lab, tmp_path):
    """Two recordings (the second one taken 300 s later on the clock): friction_drift's t starts at 0 in
    each, in the diagnosis' regressor as in the observer."""
    from cobot_observer.diagnosis.library import Context, build_library
    from cobot_observer.diagnosis.signals import make_dataset
    rec, _, _ = lab["record"]("clean_both", [LOAD, DRIFT], 12.0, CLEAN)
    R = read_recording(rec, 6)
    later = tmp_path / "later.csv"
    write_csv(later, recording_columns(R.time + 300.0, R.q, R.qd, R.tau))
    ds = make_dataset([read_recording(rec, 6), read_recording(later, 6)], [], 6, Options())
    ctx = Context(ds, load_model(lab["urdf"], lab["nominal"]))
    drift = next(c for c in build_library(ctx, ("friction_drift",), 0.05) if c.joint_name == "j3")
    _, cols = drift.design(np.array([30.0]))
    t0, t1 = (np.round(ds.t[ds.seg_id == i], 6) for i in (0, 1))
    assert t0[0] == t1[0] < 1.0                                  # both counted from their own start
    common, i0, i1 = np.intersect1d(t0, t1, return_indices=True)
    a, b = cols[ds.seg_id == 0][i0, 2, :], cols[ds.seg_id == 1][i1, 2, :]
    assert len(common) > 0.9 * len(t0) and np.abs(a).max() > 0.5
    np.testing.assert_allclose(a, b, atol=1e-6)
