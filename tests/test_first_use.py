"""What a new user trips over (issue 17): the command line's help, its errors, implausible data.

Each test here fails on the behaviour the issue reported: a slow ``--help`` with RST markup and
options without help, an ``--out`` that names a file (an internal error after all the
computation), a missing column reported as a count mismatch, data in degrees accepted silently.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from cobot_observer.cli import make_parser
from cobot_observer.recording import (plausibility_problems, read_recording, recording_columns,
                                      write_csv)
from test_cli import _rec, _run

HEAVY = ("numpy", "scipy", "matplotlib", "pinocchio", "fmpy", "dartpy", "tqdm", "dask")


def _one_error(code, err, needle):
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("cobot-observer: error:"), err
    assert needle in lines[0], err


# ---------------------------------------------------------------------------------------------
# point 6: --help fast (lazy imports), plain text, every option explained
# ---------------------------------------------------------------------------------------------
def test_help_imports_nothing_heavy_and_is_fast():
    code = ("import sys, time; t = time.perf_counter()\n"
            "from cobot_observer.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            f"print('HEAVY', sorted(m for m in {HEAVY!r} if m in sys.modules))")
    cp = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert cp.returncode == 0, cp.stderr
    assert "HEAVY []" in cp.stdout, cp.stdout.splitlines()[-1]
    exe = os.path.join(os.path.dirname(sys.executable), "cobot-observer")
    if not os.path.exists(exe):
        pytest.skip("console script not installed next to the interpreter")
    best = float("inf")
    for _ in range(3):                      # best of three: the machine may be busy
        t0 = time.perf_counter()
        subprocess.run([exe, "--help"], capture_output=True, check=True, timeout=60)
        best = min(best, time.perf_counter() - t0)
    assert best < 1.0, f"cobot-observer --help took {best:.2f} s"


@pytest.mark.parametrize("argv, needle", [
    (["diagnose", "--urdf", "URDF", "REC", "--out", "OUT", "--holdout", "2"], "--holdout must be in"),
    (["diagnose", "--urdf", "missing.urdf", "REC", "--out", "OUT"], "URDF missing.urdf: file not found"),
    (["observe", "--urdf", "URDF", "missing.csv", "--out", "OUT"], "recording missing.csv: file not found"),
    (["calibrate", "--urdf", "URDF", "REC", "missing.csv", "--out", "OUT.json"],
     "recording missing.csv: file not found"),
])
def test_bad_arguments_and_missing_files_are_refused_before_the_numerical_imports(tmp_path, planar2r, argv,
                                                                                 needle):
    """Issue 27 (8): these took 1.5-1.8 s of imports before the one-line message (now ~0.1 s)."""
    rec = _rec(tmp_path / "r.csv")
    argv = [{"URDF": str(planar2r), "REC": str(rec), "OUT": str(tmp_path / "o"),
             "OUT.json": str(tmp_path / "o.json")}.get(x, x) for x in argv]
    code = ("import sys\nfrom cobot_observer.cli import main\n"
            f"rc = main({argv!r})\n"
            # numpy (0.15 s) may load, nothing heavier
            f"print('RC', rc, 'HEAVY', sorted(m for m in {HEAVY[1:]!r} if m in sys.modules))")
    cp = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                        cwd=tmp_path)
    assert "RC 2 HEAVY []" in cp.stdout, (cp.stdout, cp.stderr)
    _one_error(2, cp.stderr, needle)
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.json").exists()


def _parsers(ap, path=()):
    yield path, ap
    for act in ap._actions:
        if isinstance(act, argparse._SubParsersAction):
            for name, sp in act.choices.items():
                yield from _parsers(sp, path + (name,))


def test_every_option_has_help_and_all_text_is_plain():
    missing, markup = [], []
    for path, p in _parsers(make_parser()):
        texts = [p.description or ""]
        if path:
            assert p.description, f"cobot-observer {' '.join(path)} has no description"
        for act in p._actions:
            if isinstance(act, (argparse._HelpAction, argparse._SubParsersAction)):
                texts += [c.help or "" for c in getattr(act, "_choices_actions", [])]
                continue
            if not act.help:
                missing.append(f"{' '.join(path)} {'/'.join(act.option_strings) or act.dest}")
            texts.append(act.help or "")
        markup += [f"{' '.join(path)}: {t!r}" for t in texts if "``" in t or ":func:" in t or ":class:" in t]
    assert not missing, f"options without help: {missing}"
    assert not markup, markup


# ---------------------------------------------------------------------------------------------
# point 4: user errors are one line, exit 2, before the computation
# ---------------------------------------------------------------------------------------------
def test_out_that_is_a_file_is_refused_before_any_computation(tmp_path, planar2r, capsys, monkeypatch):
    import importlib
    obs = importlib.import_module("cobot_observer.detection.observe")
    monkeypatch.setattr(obs, "observe", lambda *a, **k: pytest.fail("computed before checking --out"))
    rec = _rec(tmp_path / "r.csv")
    taken = tmp_path / "taken"
    taken.write_text("not a folder")
    code, _, err = _run(capsys, "observe", "--urdf", planar2r, rec, "--out", taken)
    _one_error(code, err, "exists and is a file")
    assert taken.read_text() == "not a folder"
    code, _, err = _run(capsys, "observe", "--urdf", planar2r, rec, "--out", taken / "sub")
    _one_error(code, err, "is a file")


def test_out_that_is_a_file_whole_run(tmp_path, planar2r, capsys):
    """Without stubs: the real command used to end in 'internal error: FileExistsError', exit 3."""
    rec = _rec(tmp_path / "r.csv")
    taken = tmp_path / "taken"
    taken.write_text("x")
    code, _, err = _run(capsys, "observe", "--urdf", planar2r, rec, "--out", taken, "--no-plot")
    _one_error(code, err, "--out")
    assert "internal error" not in err


def test_unwritable_out_folder_is_refused(tmp_path, planar2r, capsys, monkeypatch):
    import cobot_observer.outputs as outputs
    locked = tmp_path / "locked"
    locked.mkdir()
    real = os.access
    # as root every folder is writable: emulate a folder without write permission
    monkeypatch.setattr(outputs.os, "access",
                        lambda p, mode, *a, **k: False if str(p) == str(locked) else real(p, mode, *a, **k))
    rec = _rec(tmp_path / "r.csv")
    code, _, err = _run(capsys, "observe", "--urdf", planar2r, rec, "--out", locked / "o")
    _one_error(code, err, "no permission")
    code, _, err = _run(capsys, "calibrate", "--urdf", planar2r, rec, "--out", locked / "c.json")
    _one_error(code, err, "no permission")


def test_missing_column_is_named(tmp_path, planar2r, capsys):
    rec = _rec(tmp_path / "r.csv", n=2)
    lines = rec.read_text().splitlines()
    head = lines[0].split(",")
    drop = head.index("tau[2]")
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(",".join(x for i, x in enumerate(ln.split(",")) if i != drop) for ln in lines))
    code, _, err = _run(capsys, "observe", "--urdf", planar2r, bad, "--out", tmp_path / "o")
    _one_error(code, err, "missing column tau[2]")
    assert not (tmp_path / "o").exists()


def test_missing_tau6_of_six_joints_is_named(tmp_path):
    rec = _rec(tmp_path / "r6.csv", n=6)
    lines = rec.read_text().splitlines()
    drop = lines[0].split(",").index("tau[6]")
    bad = tmp_path / "bad6.csv"
    bad.write_text("\n".join(",".join(x for i, x in enumerate(ln.split(",")) if i != drop) for ln in lines))
    with pytest.raises(Exception, match=r"missing column tau\[6\]"):
        read_recording(bad)


# ---------------------------------------------------------------------------------------------
# point 3 (data): plausibility warnings, and the fitting tools refuse degrees unless --force
# ---------------------------------------------------------------------------------------------
def test_plausibility_finds_degrees_gaps_and_frozen_samples(tmp_path):
    good = read_recording(_rec(tmp_path / "g.csv"))
    assert plausibility_problems(good) == []
    deg = read_recording(_rec(tmp_path / "d.csv", scale=100.0))
    found = [m for k, m in plausibility_problems(deg) if k == "degrees"]
    assert found
    assert re.search(r"reaches \d+\.\d rad, more than 2 turns", found[0]), found   # a number with its unit
    N, n = 400, 2
    t = np.arange(N) * 0.01
    t[200:] += 0.5                                           # a 0.5 s hole
    q = 0.3 * np.sin(np.outer(t, [1, 2]))
    qd = 0.3 * np.array([1, 2]) * np.cos(np.outer(t, [1, 2]))   # dq/dt (else a "units" problem)
    tau = np.sin(np.outer(t, [3, 4]))
    q[50:80], qd[50:80], tau[50:80] = q[50], qd[50], tau[50]  # 0.3 s of the same row
    write_csv(tmp_path / "gf.csv", recording_columns(t, q, qd, tau))
    kinds = dict(plausibility_problems(read_recording(tmp_path / "gf.csv")))
    assert set(kinds) == {"gap", "frozen"}, kinds
    assert "0.51 s" in kinds["gap"] and "30 samples" in kinds["frozen"]


def _moving(path, t, q, qd):
    write_csv(path, recording_columns(t, q, qd, np.zeros_like(q)))
    return read_recording(path)


def test_units_of_time_and_velocity_are_checked_against_dq_dt(tmp_path):
    """Issue 23, Build 6: qd against dq/dt (smoothed alike), the time step against 10 Hz or the
    stated rate: time in ms, qd in deg/s, qd from another signal each get one "units" problem."""
    t = np.arange(3000) * 1e-3 + np.random.default_rng(0).uniform(0, 2e-4, 3000)   # 1 kHz, jittered
    w = np.array([1.0, 2.0])
    q, qd = 0.1 * np.sin(np.outer(t, w)), 0.1 * w * np.cos(np.outer(t, w))
    qd_noisy = qd + np.random.default_rng(1).normal(0, 0.002, qd.shape)
    assert plausibility_problems(_moving(tmp_path / "ok.csv", t, q, qd_noisy)) == []
    cases = {"ms": (1000 * t, q, qd, "milliseconds"),
             "degs": (t, q, np.degrees(qd), "deg/s"),
             "other": (t, q, qd[:, ::-1] * [1, -1], "another signal"),
             "qdeg": (t, np.degrees(q), qd, "q in degrees")}
    for name, (tt, qq, vv, needle) in cases.items():
        probs = dict(plausibility_problems(_moving(tmp_path / f"{name}.csv", tt, qq, vv)))
        assert "units" in probs and needle in probs["units"], (name, probs)
    # the stated rate: a 1 kHz recording said to be 100 Hz
    probs = dict(plausibility_problems(read_recording(tmp_path / "ok.csv"), rate=100.0))
    assert "100 Hz" in probs["units"]
    assert plausibility_problems(read_recording(tmp_path / "ok.csv"), rate=1000.0) == []


def test_observe_warns_once_about_units_and_strict_refuses(tmp_path, planar2r, capsys):
    t = np.arange(2000) * 2e-3
    w = np.array([1.0, 2.0])
    q, qd = 0.2 * np.sin(np.outer(t, w)), 0.2 * w * np.cos(np.outer(t, w))
    write_csv(tmp_path / "ms.csv", recording_columns(1000 * t, q, qd, np.zeros_like(q)))
    code, out, err = _run(capsys, "observe", "--urdf", planar2r, tmp_path / "ms.csv", "--out", tmp_path / "o",
                          "--no-plot")
    warnings = [ln for ln in err.splitlines() if "warning" in ln]
    assert code == 0 and len(warnings) == 1 and "milliseconds" in warnings[0], err
    code, _, err = _run(capsys, "observe", "--urdf", planar2r, tmp_path / "ms.csv", "--out", tmp_path / "s",
                        "--no-plot", "--strict")
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "milliseconds" in lines[0] and "--strict" in lines[0], err
    assert not (tmp_path / "s").exists()


def test_a_ur10e_push_recording_in_milliseconds_is_flagged(tmp_path):
    """The issue's case: the push recording with time in ms passed observe silently."""
    from conftest import shared
    src = shared("ur10e", "recordings", "20_01_22-push_pose_1.csv")
    rec = read_recording(src)
    write_csv(tmp_path / "ms.csv", recording_columns(1000 * rec.time, rec.q, rec.qd, rec.tau))
    assert [k for k, _ in plausibility_problems(rec)] == []
    assert "units" in dict(plausibility_problems(read_recording(tmp_path / "ms.csv")))


@pytest.mark.parametrize("tool", ["identify", "diagnose", "calibrate"])
def test_fitting_tools_refuse_degrees_unless_forced(tmp_path, planar2r, capsys, tool):
    rec = _rec(tmp_path / "deg.csv", scale=100.0, N=2000)     # |q| up to 30: degrees
    out = tmp_path / ("o.json" if tool == "calibrate" else "o")
    code, _, err = _run(capsys, tool, "--urdf", planar2r, rec, "--out", out)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("cobot-observer: error:"), err
    assert "degrees" in lines[0] and "--force" in lines[0], err
    assert not out.exists()
    # --force: the refusal is gone (the tool may still find the data useless, but not for this reason)
    code, _, err = _run(capsys, tool, "--urdf", planar2r, rec, "--out", out, "--force")
    assert "refuses such data" not in err


def test_diagnosis_report_and_json_carry_data_warnings(tmp_path, planar2r):
    from cobot_observer.diagnosis import diagnose
    N = 3000
    t = np.arange(N) * 0.01
    q = 0.8 * np.sin(np.outer(t, [0.7, 1.1]))
    qd = 0.8 * np.array([0.7, 1.1]) * np.cos(np.outer(t, [0.7, 1.1]))
    tau = 0.01 * np.random.default_rng(0).standard_normal((N, 2))
    q[1000:1040], qd[1000:1040], tau[1000:1040] = q[1000], qd[1000], tau[1000]
    write_csv(tmp_path / "r.csv", recording_columns(t, q, qd, tau))
    r = diagnose(planar2r, None, [tmp_path / "r.csv"], tmp_path / "d", plot=False, show_progress=False)
    assert any("do not change" in w for w in r["data_warnings"])
    assert json.loads((tmp_path / "d" / "diagnosis.json").read_text())["data_warnings"] == r["data_warnings"]
    assert "data warning" in (tmp_path / "d" / "report.md").read_text()


# ---------------------------------------------------------------------------------------------
# point 5: an FMU whose host Python lacks a dependency says so at fmi2Error
# ---------------------------------------------------------------------------------------------
def _fake_missing(tmp_path, module):
    d = tmp_path / "fake"
    d.mkdir(exist_ok=True)
    (d / f"{module}.py").write_text(f"raise ImportError('No module named {module} (test)', name={module!r})\n")
    return dict(os.environ, PYTHONPATH=str(d))


def test_observer_fmu_logs_a_missing_import_at_error_level(tmp_path):
    from cobot_observer.build import build_fmu, model_files
    urdf, params = model_files("cobot6r")
    fmu = build_fmu("observer", urdf, params, tmp_path / "fmu", "cobot6r")
    cp = subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(fmu), "--stop-time", "0.01",
                         "--output-interval", "0.001", "--debug-logging"], capture_output=True, text=True,
                        timeout=300, env=_fake_missing(tmp_path, "pinocchio"), cwd=tmp_path)
    text = cp.stdout + cp.stderr
    errors = [ln for ln in text.splitlines() if ln.startswith("[ERROR]")]
    assert errors and "CollisionObserver cannot start" in errors[0] and "cannot import pinocchio" in errors[0], text
    assert cp.returncode != 0 and "Failed to instantiate" not in text


def test_plant_slave_logs_a_missing_import_and_refuses_to_run(tmp_path):
    code = ("import sys; sys.path.insert(0, sys.argv[1])\n"
            "import ArmPlant as m\n"
            "s = m.ArmPlant(instance_name='p', resources='.')\n"
            "print('LOG', s.log_queue[0].status.name, s.log_queue[0].msg)\n"
            "try:\n    s.exit_initialization_mode()\nexcept ImportError as e:\n    print('RAISED', e)\n")
    from cobot_observer.build import SLAVES_DIR
    cp = subprocess.run([sys.executable, "-c", code, str(SLAVES_DIR)], capture_output=True, text=True,
                        timeout=120, env=_fake_missing(tmp_path, "dartpy"), cwd=tmp_path)
    assert "LOG error ArmPlant cannot start" in cp.stdout and "cannot import dartpy" in cp.stdout, cp.stderr
    assert "RAISED ArmPlant cannot start" in cp.stdout, cp.stdout + cp.stderr


# ---------------------------------------------------------------------------------------------
# point 2: observe says when the model is the untuned default; its plot shows the effective thresholds
# ---------------------------------------------------------------------------------------------
def test_observe_on_an_untuned_model_says_so_and_names_the_next_commands(tmp_path, planar2r, capsys):
    rec = _rec(tmp_path / "r.csv")
    code, out, err = _run(capsys, "observe", "--urdf", planar2r, rec, "--out", tmp_path / "o", "--no-plot")
    assert code == 0, err
    notes = [ln for ln in out.splitlines() if ln.startswith("note:")]
    assert len(notes) == 1, out
    for word in ("no friction effects", "default 7 N·m thresholds", "cobot-observer identify",
                 "cobot-observer diagnose", "cobot-observer calibrate"):
        assert word in notes[0], notes[0]
    # a tuned model (the bundled cobot6r: friction and per-joint thresholds) gets no such line
    from cobot_observer.build import model_files
    urdf, params = model_files("cobot6r")
    rec6 = _rec(tmp_path / "r6.csv", n=6)
    code, out, err = _run(capsys, "observe", "--urdf", urdf, "--params", params, rec6, "--out", tmp_path / "o6",
                          "--no-plot")
    assert code == 0 and "note:" not in out, out + err


def test_residual_plot_draws_the_effective_thresholds_and_flagged_spans():
    from matplotlib.collections import PolyCollection

    from cobot_observer.build import model_files
    from cobot_observer.plots import plt, residual_figure
    from cobot_observer_core import load_model, run_offline
    urdf, params = model_files("cobot6r")
    model = load_model(urdf, params)
    dt, N = 0.002, 2000
    t = np.arange(N) * dt
    q = np.tile([0.0, -0.6, 1.2, -0.5, 0.8, 0.0], (N, 1))
    move = t > 2.0                                     # at rest for 2 s (widened), then moving
    q[move, 0] += 0.5 * (t[move] - 2.0) ** 2
    qd = np.zeros_like(q)
    qd[move, 0] = t[move] - 2.0
    tau = np.array([model.dynamics.gravity(x) for x in q])
    tau[(t > 1.0) & (t < 1.3), 1] += 40.0              # a push while at rest: flagged
    res = run_offline(model, t, q, qd, tau)
    assert res.collision[:, 1].any() and np.ptp(res.threshold[:, 0]) > 0.1
    fig = residual_figure(model, res)
    try:
        for i, ax in enumerate(fig.axes[:model.n]):
            lines = [ln.get_ydata() for ln in ax.get_lines()]
            assert any(np.array_equal(y, res.threshold[:, i]) for y in lines), f"joint {i + 1}: no effective threshold"
            assert any(np.array_equal(y, -res.threshold[:, i]) for y in lines)
        shaded = [c for c in fig.axes[1].collections if isinstance(c, PolyCollection)]
        assert shaded, "flagged span of joint 2 not shaded"
        assert not [c for c in fig.axes[5].collections if isinstance(c, PolyCollection)] or res.collision[:, 5].any()
    finally:
        plt.close(fig)


# ---------------------------------------------------------------------------------------------
# point 7: the demo plot tells the three runs apart and does not blow round-off up
# ---------------------------------------------------------------------------------------------
def test_agreement_plot_distinguishes_runs_and_keeps_round_off_small():
    from cobot_observer.plots import agreement_figure, plt
    t = np.linspace(0, 1, 200)
    base = np.column_stack([np.sin(6 * t), 1e-4 * np.cos(3 * t)])
    runs = {"a": base + 3e-14, "b": base - 2e-14, "ref": base}
    fig = agreement_figure(t, runs, ("truth", base), ["j1", "j2"], "test", min_range=1e-9)
    try:
        left, right = fig.axes[0::2][:2], fig.axes[1::2][:2]
        styles = [(ln.get_linestyle(), ln.get_color(), ln.get_linewidth()) for ln in left[0].get_lines()[:3]]
        assert len({s[0] for s in styles}) == 3 and len({s[1] for s in styles}) == 3, styles
        for dx in right:
            lo, hi = dx.get_ylim()
            assert hi - lo >= 2e-9, (lo, hi)          # 3e-14 round-off stays a flat line near 0
        lo, hi = left[1].get_ylim()
        assert hi - lo >= 2.0                          # a 1e-4 N·m signal is not blown up to full height
    finally:
        plt.close(fig)
