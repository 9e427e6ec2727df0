"""Statistics that coloured noise cannot fool (issue 22, Build 5 and the "colored noise only" test of 6).

One ArmPlant run of the nominal cobot6r (its rotor inertias, no friction; 40 s of the Fourier
excitation of tests/test_diagnose.py at 100 Hz, plant noise on) is the motion of every recording
here; each seed adds AR(1) torque noise (std 0.5 N·m, correlation time 0.02-3 s) to its torque
columns, so every recording is exactly the nominal model plus coloured noise. Asserted:

* the fixed-b reference of the HAC tests has its nominal size where it is meant to be exact, and
  the HAC tests keep theirs on AR(1) scores (a fast Monte Carlo of the test functions);
* the load-dependent friction candidate's regressor holds no measured torque (two noise seeds
  give the same column), and the parameter file's load-dependent friction, evaluated as the
  observer does (on the measured torque), reproduces the fit;
* 20 seeds (correlation time 0.02-3 s): no finding in >= 19, rule (b) rejects at most twice its
  nominal rate over every candidate of the first step, and no joint is called "above the noise";
* the parameter file written on coloured noise still lets the offline observer flag a 4 N·m
  contact that the nominal model flags.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import signal, stats as sps
from cobot_observer.build import build_fmu, model_files
from cobot_observer.diagnosis import diagnose
from cobot_observer.diagnosis import stats as hs
from cobot_observer.diagnosis.library import Context, build_library
from cobot_observer.diagnosis.selection import Selector
from cobot_observer.diagnosis.signals import Options, make_dataset
from cobot_observer.diagnosis.unexplained import ABOVE_NOISE
from cobot_observer.recording import read_recording, recording_columns, write_csv
from cobot_observer_core import load_model, run_offline
from plant_runs import sample_plant

NOISE = {"noise_tau": 0.05, "noise_q": 1e-5, "noise_qd": 1e-3}
FOURIER = {"trajectory": 2, "q_start": [0.0, -0.6, 1.2, -0.5, 0.8, 0.0],
           "fourier_amplitude": [1.0, 0.6, 0.8, 1.2, 1.2, 1.5], "fourier_frequency": 0.2,
           "fourier_harmonics": 6, "fourier_seed": 3, "duration": 1000.0, "seed": 1, **NOISE}
T_END, STEP = 40.0, 0.01
SIGMA = 0.5                                     # [N·m] std of the AR(1) torque noise
CORR_TIMES = (0.02, 0.1, 0.3, 1.0, 3.0)         # [s]
SEEDS = range(20)                               # seed s: correlation time CORR_TIMES[s % 5]
#: the cheap part of the vocabulary (the arm-wide candidates cost most of a diagnosis' time and are
#: tested on coloured noise by the full diagnoses below)
EFFECTS = ("coulomb_friction", "viscous_friction", "stribeck_friction", "position_ripple", "rotor_inertia",
           "torque_offset", "torque_scale", "load_dependent_friction", "friction_drift")


def ar1(n: int, m: int, tc: float, rng) -> np.ndarray:
    """(n, m) AR(1) noise of std SIGMA and correlation time tc at the recording's step."""
    phi = math.exp(-STEP / tc)
    u = rng.standard_normal((n + 2000, m)) * SIGMA * math.sqrt(1 - phi * phi)
    return signal.lfilter([1.0], [1.0, -phi], u, axis=0)[2000:]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    root = tmp_path_factory.mktemp("colored")
    urdf, params = model_files("cobot6r")
    d = json.loads(Path(params).read_text())
    d["effects"] = [e for e in d["effects"] if e["effect"] == "rotor_inertia"]
    nominal = root / "nominal.json"
    nominal.write_text(json.dumps(d))
    fmu = build_fmu("plant", urdf, nominal, root / "fmus", "nominal", reuse=True)
    a = sample_plant(fmu, T_END, STEP, FOURIER)
    t = np.arange(len(a)) * STEP
    model = load_model(urdf, nominal)

    def recording(name: str, tau: np.ndarray) -> Path:
        path = root / f"{name}.csv"
        write_csv(path, recording_columns(t, a[:, :6], a[:, 6:12], tau))
        return path

    def seed_recording(s: int) -> tuple[Path, float]:
        tc = CORR_TIMES[s % len(CORR_TIMES)]
        return recording(f"colored_s{s}", a[:, 12:] + ar1(len(a), 6, tc, np.random.default_rng(100 + s))), tc

    def context(path: Path) -> Context:
        return Context(make_dataset([read_recording(path, model.n)], [], model.n, Options()), model)

    return {"root": root, "urdf": urdf, "nominal": nominal, "model": model, "a": a, "t": t,
            "recording": recording, "seed_recording": seed_recording, "context": context}


# ---------------------------------------------------------------------------------------------
# the statistics themselves (fast Monte Carlo)
# ---------------------------------------------------------------------------------------------
def test_fixed_b_reference_has_its_nominal_size():
    """t = mean / HAC std of i.i.d. series with the QS kernel at a fixed bandwidth b: the fixed-b
    reference (Kiefer & Vogelsang 2005, Satterthwaite moments) rejects at its nominal rate where the
    module doc says it is exact (b <= 0.2); the normal reference does not (at b = 0.2)."""
    rng = np.random.default_rng(5)
    T, R = 300, 3000
    Y = rng.standard_normal((R, T))
    for b in (0.05, 0.2):
        lr = hs.LongRun(np.zeros((1, 1)), b, *hs.fixed_b(b))
        t = np.array([y.mean() / math.sqrt(hs.kernel_lrv(y - y.mean(), b * T)[0, 0] / T ** 2) for y in Y])
        p = np.array([2 * lr.t_sf(abs(x)) for x in t])
        p_normal = 2 * sps.norm.sf(np.abs(t))
        rates = {lvl: float(np.mean(p < lvl)) for lvl in (0.05, 0.01)}
        print(f"\n[fixed-b] b {b}: rejects {rates[0.05]:.3f} at 5 %, {rates[0.01]:.4f} at 1 % "
              f"(normal reference: {np.mean(p_normal < 0.05):.3f} at 5 %)")
        for lvl, rate in rates.items():           # 4.5 binomial standard errors
            assert abs(rate - lvl) <= 4.5 * math.sqrt(lvl * (1 - lvl) / R), (b, lvl, rate)
        if b == 0.2:
            assert np.mean(p_normal < 0.05) > 0.08          # why fixed-b: small-b inference over-rejects


def _scores_mc(tc: float, R: int, rng) -> np.ndarray:
    """Two-sided p values of the HAC t test of b = 0 in y = b x + n, n filtered AR(1) noise of
    correlation time tc at 100 Hz, x a slow regressor (a 0.2 Hz Fourier motion's velocity, its sign,
    a constant), 13.4 s of rows (the held-out length of a 40 s recording)."""
    sos = signal.butter(4, 10.0, fs=100.0, output="sos")
    T = 1340
    tt = np.arange(T) * 0.01
    v = sum(np.cos(2 * np.pi * 0.2 * k * tt + k) / k for k in range(1, 7))
    X = [v, np.tanh(v / 0.05), np.ones(T)]
    hac = hs.Hac(block=5, min_bandwidth=20.0)
    phi = math.exp(-0.01 / tc)
    p = []
    for _ in range(R):
        n = signal.lfilter([1.0], [1.0, -phi], rng.standard_normal(T + 3000))[3000:] * math.sqrt(1 - phi * phi)
        n = signal.sosfiltfilt(sos, n + 0.1 * rng.standard_normal(T))
        for x in X:
            b = float(x @ n / (x @ x))
            lr = hs.long_run(x * (n - b * x), hac)
            p.append(2 * lr.t_sf(abs(b) / math.sqrt(lr.omega[0, 0] / (x @ x) ** 2)))
    return np.array(p)


def test_kernel_hac_keeps_its_size_on_ar1_scores():
    """The kernel part alone (prewhitened QS, Andrews' bandwidth, fixed-b) on AR(1) noise up to 1 s
    correlation time: at most twice the nominal rate at 5 % and 1 %. (At 3 s, 13 s of rows cannot
    tell a drift from structure; there the noise process's part of every test, estimated on the
    whole recording, keeps rule (b) honest: test_colored_noise_gives_no_finding... below.)"""
    rng = np.random.default_rng(9)
    for tc in (0.02, 0.3, 1.0):
        p = _scores_mc(tc, 250, rng)
        r5, r1 = float(np.mean(p < 0.05)), float(np.mean(p < 0.01))
        print(f"\n[kernel HAC] correlation time {tc} s: rejects {r5:.3f} at 5 %, {r1:.3f} at 1 % ({len(p)} tests)")
        assert r5 <= 0.10 and r1 <= 0.02, (tc, r5, r1)


# ---------------------------------------------------------------------------------------------
# load-dependent friction: no measured torque in its regressor; the written law reproduces the fit
# ---------------------------------------------------------------------------------------------
def test_load_friction_regressor_holds_no_measured_torque(lab):
    """Two recordings that differ only in their torque noise give the same load-dependent friction
    column (it is made of the modelled torque); a column of the measured torque does not."""
    rng = np.random.default_rng(3)
    a = lab["a"]
    ctxs = [lab["context"](lab["recording"](f"ldf_{k}", a[:, 12:] + ar1(len(a), 6, 1.0, rng))) for k in range(2)]
    cols = []
    for ctx in ctxs:
        cand = next(c for c in build_library(ctx, ("load_dependent_friction",), 0.05) if c.joint == 5)
        cols.append(cand.design(np.array([0.2]))[0][:, 5])
    assert np.max(np.abs(cols[0] - cols[1])) <= 1e-12 * np.max(np.abs(cols[0]))
    measured = [np.abs(ctx.ds.tau[:, 5]) for ctx in ctxs]
    assert np.std(measured[0] - measured[1]) > 0.1            # the measured torque carries its noise


def test_written_load_friction_law_reproduces_the_fit(lab):
    """A recording whose j2 torque carries load-dependent friction (mu = 0.05, the registry's law
    solved for the plant's torque) and coloured noise (0.1 N·m, 0.3 s): the diagnosis names it on the
    modelled torque; the parameter file reloaded reproduces the fit exactly, and its law evaluated on
    the measured torque (as the observer does) is within the stated tolerance of it."""
    from cobot_observer_core import effects as fx
    a = lab["a"]
    tau = a[:, 12:].copy()
    tau[:, 1] += fx.EFFECTS["load_dependent_friction"].torque_of_rest(
        a[:, 7], {"mu": 0.05}, tau[:, 1], lab["model"].settings.zero_velocity_band)
    tau += 0.2 * ar1(len(a), 6, 0.3, np.random.default_rng(4))
    rec = lab["recording"]("ldf_true", tau)
    r = diagnose(lab["urdf"], lab["nominal"], [rec], lab["root"] / "out_ldf", plot=False, show_progress=False,
                 opt=Options(effects=("load_dependent_friction", "coulomb_friction", "viscous_friction")))
    f = next(x for x in r["findings"] if x["key"] == "load_dependent_friction:j2")
    chk = r["check_params_file"]
    law = chk["observer_law"]
    print(f"\n[written law] mu {f['parameters']['mu']:.4f} (true 0.05); held-out RMSE j2 fit "
          f"{r['rmse_after']['j2']:.4g}, file {chk['rmse_after_from_params_file']['j2']:.4g}, observer's law "
          f"{law['rmse_after_measured_torque']['j2']:.4g} N·m (tolerance {law['tolerance']['j2']:.3g})")
    assert abs(f["parameters"]["mu"] - 0.05) <= 0.1 * 0.05
    assert chk["max_abs_difference"] <= 1e-9
    assert law["within_tolerance"]
    assert law["tolerance"]["j2"] == pytest.approx(f["parameters"]["mu"] * r["rmse_after"]["j2"] + 1e-9)
    assert law["tolerance"]["j1"] == pytest.approx(1e-9)          # no load-dependent friction there


# ---------------------------------------------------------------------------------------------
# 20 seeds of nominal model + AR(1) noise
# ---------------------------------------------------------------------------------------------
class _Logged(Selector):
    """The selection, keeping every trial it scores (for rule (b)'s rejection rate)."""

    def score(self, cand, fit, pred_cur, w, J):
        tr = super().score(cand, fit, pred_cur, w, J)
        self.scored.append(tr)
        return tr


@pytest.fixture(scope="module")
def seeds(lab):
    """Per seed: (correlation time, selection, its first-step trials, held-out RMSE / noise per joint,
    noise summary). Every seed has its own data set, residual, noise estimate and selection; the
    candidates (whose columns are functions of the motion and the model only, the same in every seed:
    test_load_friction_regressor_holds_no_measured_torque) are built once, so their columns are too."""
    out = []
    opt = Options(effects=EFFECTS)
    lib = None
    for s in SEEDS:
        path, tc = lab["seed_recording"](s)
        ctx = lab["context"](path)
        lib = lib or build_library(ctx, opt.effects, opt.max_delay)
        sel = _Logged(ctx, lib, opt)
        sel.scored = []
        res = sel.run()
        first = [tr for tr in sel.scored if not np.any(tr.pred_before)]
        ds = ctx.ds
        rmse = np.sqrt(np.mean(ctx.e[ds.test_rows] ** 2, axis=0))       # nothing accepted: the nominal residual
        out.append((tc, res, first, rmse / ds.noise, ds.noise_process.summary(ctx.names)))
    return out


def test_colored_noise_gives_no_finding_and_is_not_called_physics(seeds):
    """Nominal model + AR(1) noise (0.02-3 s): no finding (nor ambiguity) in >= 19 of 20 seeds; rule (b)
    (the encompassing test) rejects at most twice its nominal rate over every first-step candidate;
    no joint is "above the noise" (unexplained.ABOVE_NOISE), and the noise of the slow seeds is said
    not to be white."""
    clean = [not res.accepted and not res.ambiguous for _, res, _, _, _ in seeds]
    print(f"\n[colored noise] seeds without a finding: {sum(clean)} of {len(seeds)}")
    for tc in CORR_TIMES:
        group = [x for x in seeds if x[0] == tc]
        p = np.array([tr.p for _, _, trials, _, _ in group for tr in trials])
        ratio = np.concatenate([x[3] for x in group])
        print(f"  correlation time {tc:g} s: rule (b) rejects {np.mean(p < 0.05):.3f} at 5 %, {np.mean(p < 0.01):.3f} "
              f"at 1 % ({len(p)} candidates); held-out RMSE / noise {ratio.min():.2f}-{ratio.max():.2f}")
    assert sum(clean) >= 19
    p = np.array([tr.p for _, _, trials, _, _ in seeds for tr in trials])
    assert len(p) >= 20 * 30
    for level in (0.05, 0.01):
        assert np.mean(p < level) <= 2 * level, (level, np.mean(p < level))
    for tc, _, _, ratio, noise in seeds:
        assert np.all(ratio < ABOVE_NOISE), (tc, ratio)
        if tc >= 0.3:                                  # a drift of the sensor is not white, and is said so
            assert not all(x["white"] for x in noise["joints"].values()), noise["statement"]
            assert noise["statement"].startswith("The torque noise is not white"), noise["statement"]


# ---------------------------------------------------------------------------------------------
# the parameter file written on coloured noise, in the observer
# ---------------------------------------------------------------------------------------------
CONTACT = (20.0, 20.5, 4, 4.0)            # [s] start, end, joint index (j5), torque [N·m]


def test_params_written_on_colored_noise_do_not_hide_a_contact(lab):
    """The whole diagnosis (default options, full vocabulary) on a nominal recording with AR(1) noise
    of 1 s correlation time: nothing found, nothing above the noise, the summary says the noise is not
    white; the parameter file it writes reproduces the fit, and the offline observer with it flags a
    4 N·m contact on j5 (the motor holding against it: its measured torque 4 N·m higher for 0.5 s) as
    the nominal model does, with the same residual there."""
    path, tc = lab["seed_recording"](3)
    assert tc == 1.0
    out = lab["root"] / "out_contact"
    r = diagnose(lab["urdf"], lab["nominal"], [path], out, plot=False, show_progress=False)
    print(f"\n[colored noise, full diagnosis] findings {[f['key'] for f in r['findings']]}; {r['summary']}")
    assert r["findings"] == [] and r["ambiguous"] == []
    assert not any(u["above_noise"] for u in r["unexplained"].values())
    assert "The torque noise is not white" in r["summary"] and "physics outside the vocabulary" not in r["summary"]
    assert r["check_params_file"]["max_abs_difference"] <= 1e-9
    rec = read_recording(path, 6)
    t0, t1, j, size = CONTACT
    win = (rec.time >= t0) & (rec.time <= t1)
    tau = rec.tau.copy()
    tau[win, j] += size
    peak = {}
    for name, params in (("nominal", lab["nominal"]), ("diagnosed", out / "params.json")):
        res = run_offline(load_model(lab["urdf"], params), rec.time, rec.q, rec.qd, tau)
        assert res.collision[win, j].any(), name                      # flagged
        peak[name] = float(np.max(np.abs(res.r[win, j])))
    print(f"  contact on j5: |r| peak nominal {peak['nominal']:.3g}, diagnosed {peak['diagnosed']:.3g} N·m")
    assert peak["diagnosed"] >= 0.9 * peak["nominal"]
