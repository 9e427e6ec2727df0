"""Robustness: sensor faults the observer must survive, and bad input to every CLI command.

Faults (planar 2R arm, pinocchio RK4 reference data from tests/arms.py, a 6/-4 N·m contact
from 2.0 to 2.5 s, thresholds 2 N·m): sensor noise bursts, dropped samples (held values
and missing rows), a stuck encoder and torque-sensor offset drift. Each test states what
the observer does (docs/interop.md, "Sensor faults", prints the table with ``-s``):
it never raises, its residual stays finite, a fault smaller than the contact leaves the
contact detected, and a fault larger than the threshold raises the alarm (fail-safe).

CLI: every command that reads a file gets missing/corrupt/empty/huge files and, for
recordings, wrong column counts, NaN rows, non-monotonic and duplicate time, degrees:
one ``cobot-observer: error:`` line, exit 2 (degrees: a warning), no output folder.
A hypothesis test throws random recordings and parameter files at ``cli.main``.
"""
from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from arms import planar_2r_urdf, simulate
from cobot_observer.cli import main, make_parser
from cobot_observer.recording import recording_columns, write_csv
from cobot_observer_core import load_model, run_offline
from cobot_observer_core.params import params_from_dict
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

DT = 0.002
T_END = 3.0
CONTACT = (2.0, 2.5)
TAU_C = np.array([6.0, -4.0])
TH = 2.0

# ---------------------------------------------------------------------------------------------
# faults


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    urdf = planar_2r_urdf(tmp_path_factory.mktemp("arm") / "p.urdf")
    model = load_model(urdf, params_from_dict({"format": "cobot-observer-params", "version": 1, "observer": {
        "K_r": 25.0, "K": 0.95, "filter_tau": 0.0, "thresholds": TH, "standstill_margin": 0.0}}, "test"))
    dyn = model.dynamics
    A, W, PH, Q0 = np.array([0.6, 0.8]), np.array([1.5, 2.0]), np.array([0.0, 0.5]), np.array([-0.8, 0.6])
    wn = 20.0

    def drive(t, q, qd):          # computed-torque tracking of a smooth reference (<= 1.6 rad/s)
        q_ref = Q0 + A * np.sin(W * t + PH)
        qd_ref = A * W * np.cos(W * t + PH)
        qdd_ref = -A * W ** 2 * np.sin(W * t + PH)
        return dyn.inverse_dynamics(q, qd, qdd_ref + 2 * wn * (qd_ref - qd) + wn ** 2 * (q_ref - q))

    def ext(t, q, qd):
        return TAU_C if CONTACT[0] - 1e-9 <= t < CONTACT[1] - 1e-9 else np.zeros(2)

    t, q, qd, tau = simulate(urdf, T_END, DT, drive, ext, q0=Q0 + A * np.sin(PH), sim_dt=5e-4)
    return model, t, q, qd, tau


def window(t, a, b):
    return (t >= a - 1e-9) & (t < b - 1e-9)


def outcome(model, t, q, qd, tau, fault_windows=()) -> dict:
    """What the observer did: false alarms outside contact, detection delay, peak |r|."""
    res = run_offline(model, t, q, qd, tau)
    assert np.all(np.isfinite(res.r))
    contact = window(t, *CONTACT)
    # the residual settles within 5/K_r after the contact ends (not a false alarm). False alarms
    # count threshold crossings, not the latched flag, which holds a raised flag for hold_time
    # (flags.py; tested in tests/test_detection_safety.py)
    outside = ~window(t, CONTACT[0], CONTACT[1] + 0.2)
    crossing = (np.abs(res.r) > res.threshold).any(axis=1)
    onset = np.flatnonzero(res.collision_any & contact)
    return {"res": res, "false_alarm_samples": int(np.count_nonzero(crossing & outside)),
            "detected": bool(onset.size), "delay": float(t[onset[0]] - CONTACT[0]) if onset.size else None,
            "max_r_outside": float(np.abs(res.r[outside]).max()),
            "max_r_in_fault": max((float(np.abs(res.r[window(t, a, b)]).max()) for a, b in fault_windows),
                                  default=0.0)}


def report(name: str, o: dict) -> None:
    print(f"\n[{name}] false-alarm samples {o['false_alarm_samples']}, detected {o['detected']} "
          f"(delay {o['delay'] if o['delay'] is None else round(o['delay'] * 1e3, 1)} ms), "
          f"max|r| outside contact {o['max_r_outside']:.3f} N·m, max|r| in the fault windows "
          f"{o['max_r_in_fault']:.3f} N·m (threshold {TH})")


@pytest.fixture(scope="module")
def clean(arm):
    o = outcome(*arm)
    report("clean", o)
    assert o["false_alarm_samples"] == 0 and o["detected"] and o["delay"] < 0.02
    assert o["max_r_outside"] < 0.05          # model-exact data: the residual is ~0 without contact
    return o


@pytest.mark.parametrize("sigma_tau,sigma_qd,expect_alarm", [(0.5, 0.01, False), (2.0, 0.1, True)])
def test_sensor_noise_burst(arm, clean, sigma_tau, sigma_qd, expect_alarm):
    """Torque noise passes the observer's first-order filter (1/K_r); velocity noise enters
    through p = M(q) qd, amplified by K_r M. Small bursts stay below the threshold and the
    contact (during a burst) is still detected; large ones alarm (fail-safe)."""
    model, t, q, qd, tau = arm
    rng = np.random.default_rng(5)
    bursts = [(1.0, 1.3), (2.0, 2.3)]
    tau_n, qd_n = tau.copy(), qd.copy()
    for a, b in bursts:
        w = window(t, a, b)
        tau_n[w] += rng.normal(0.0, sigma_tau, (w.sum(), 2))
        qd_n[w] += rng.normal(0.0, sigma_qd, (w.sum(), 2))
    o = outcome(model, t, q, qd_n, tau_n, bursts[:1])
    report(f"noise burst sigma_tau={sigma_tau} N·m, sigma_qd={sigma_qd} rad/s", o)
    assert o["detected"] and o["delay"] <= clean["delay"] + 0.01
    assert (o["false_alarm_samples"] > 0) == expect_alarm
    assert (o["max_r_in_fault"] > TH) == expect_alarm
    assert o["max_r_in_fault"] > 5 * clean["max_r_outside"]          # the burst is seen


@pytest.mark.parametrize("hold,expect_alarm", [(0.01, False), (0.06, False), (0.3, True)])
def test_dropped_samples_repeated_values(arm, clean, hold, expect_alarm):
    """The interface repeats the last sample for ``hold`` s (time runs on): the observer sees
    a momentum that does not change while the arm accelerates, and a momentum jump when the
    data resumes; |r| grows with the hold. Short holds stay below the threshold, long ones
    during motion alarm (fail-safe); a hold inside the contact leaves it detected."""
    model, t, q, qd, tau = arm
    q2, qd2, tau2 = q.copy(), qd.copy(), tau.copy()
    for a in (1.0, 2.1):
        w = np.flatnonzero(window(t, a, a + hold))
        for x in (q2, qd2, tau2):
            x[w] = x[w[0] - 1]
    o = outcome(model, t, q2, qd2, tau2, [(1.0, 1.0 + hold + 0.1)])
    report(f"held samples for {hold * 1e3:.0f} ms", o)
    assert o["detected"] and o["delay"] <= clean["delay"] + 0.01
    assert (o["false_alarm_samples"] > 0) == expect_alarm
    assert (o["max_r_in_fault"] > TH) == expect_alarm
    assert o["max_r_in_fault"] > 5 * clean["max_r_outside"]


def test_dropped_samples_missing_rows_are_exact(arm, clean):
    """Rows missing from the recording (a gap in time): variable steps are exact, so the
    residual after the gap equals the one without the gap up to the integration error."""
    model, t, q, qd, tau = arm
    keep = ~(window(t, 1.0, 1.08) | window(t, 2.1, 2.16))
    o = outcome(model, t[keep], q[keep], qd[keep], tau[keep])
    report("missing rows (80 ms and 60 ms gaps)", o)
    assert o["false_alarm_samples"] == 0 and o["detected"]
    after = window(t[keep], 1.2, CONTACT[0])
    assert np.abs(o["res"].r[after] - clean["res"].r[keep][after]).max() < 0.1


@pytest.mark.parametrize("velocity_too,duration,expect_alarm",
                         [(False, 0.1, False), (False, 0.3, False), (True, 0.02, True)])
def test_stuck_encoder(arm, clean, velocity_too, duration, expect_alarm):
    """Joint 2's encoder freezes while the joint moves at ~1.5 rad/s. Angle only (velocity
    from another sensor): the model evaluates M, C, G at a stale angle, |r| grows slowly
    and stays below the threshold for 0.3 s. Angle and velocity (velocity derived from the
    angle: 0): the momentum K_r M qd vanishes at once and the alarm is raised (fail-safe)
    within the first samples. After recovery the residual is ~0 again within 10/K_r."""
    model, t, q, qd, tau = arm
    q2, qd2 = q.copy(), qd.copy()
    w = np.flatnonzero(window(t, 1.2, 1.2 + duration))
    q2[w, 1] = q2[w[0] - 1, 1]
    if velocity_too:
        qd2[w, 1] = 0.0
    o = outcome(model, t, q2, qd2, tau, [(1.2, 1.2 + duration + 0.1)])
    report(f"stuck encoder joint 2 ({'angle and velocity' if velocity_too else 'angle'}) "
           f"for {duration * 1e3:.0f} ms", o)
    assert o["detected"] and o["delay"] <= clean["delay"] + 0.01
    assert (o["false_alarm_samples"] > 0) == expect_alarm
    assert (o["max_r_in_fault"] > TH) == expect_alarm
    if expect_alarm:
        first = np.flatnonzero(o["res"].collision_any & window(t, 1.2, 2.0))[0]
        assert t[first] - 1.2 < 0.01
    later = window(t, 1.2 + duration + 0.4, CONTACT[0])
    assert np.abs(o["res"].r[later]).max() < 0.01


@pytest.mark.parametrize("drift,expect_alarm", [(1.0, False), (3.0, True)])
def test_torque_offset_drift(arm, clean, drift, expect_alarm):
    """The torque sensor of joint 1 drifts from 0 to ``drift`` N·m over the 3 s: with
    M qdd + C qd + G = tau + tau_ext the residual reads r -> -K * offset (eq. 13), the
    first-order response to a ramp. The drift eats the margin: below the threshold the
    contact is detected and no alarm; above it, alarms (fail-safe). An identified constant
    offset belongs in the parameter file (effect torque_offset)."""
    model, t, q, qd, tau = arm
    tau2 = tau.copy()
    slope = drift / T_END
    tau2[:, 0] += slope * t
    o = outcome(model, t, q, qd, tau2, [(0.0, CONTACT[0])])
    report(f"torque offset drift 0 -> {drift} N·m", o)
    K, K_r = 0.95, 25.0
    expect = -K * slope * (t - (1 - np.exp(-K_r * t)) / K_r)
    before = window(t, 0.0, CONTACT[0])
    np.testing.assert_allclose(o["res"].r[before, 0], expect[before], atol=0.05)
    assert o["detected"]
    assert (o["false_alarm_samples"] > 0) == expect_alarm


# ---------------------------------------------------------------------------------------------
# the CLI: bad input to every command that reads a file

HUGE_RECORDING = 3 * 1024 ** 3      # sparse file: the recording reader refuses > 2 GiB
HUGE_CONFIG = 256 * 1024 ** 2       # sparse: no parameter/scenario/spec file is this large


def run_cli(argv) -> tuple[int, str]:
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:      # argparse usage errors
            rc = exc.code
    return rc, err.getvalue()


def _sparse(path: Path, head: bytes, size: int) -> Path:
    with open(path, "wb") as f:
        f.write(head)
        f.truncate(size)
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A good 2-joint recording and every bad variant, bad parameter/URDF/JSON files."""
    d = tmp_path_factory.mktemp("bad")
    urdf = planar_2r_urdf(d / "p.urdf")
    t = np.arange(400) * 0.005
    q = np.column_stack([0.5 * np.sin(t), np.cos(t)])
    qd = np.column_stack([0.5 * np.cos(t), -np.sin(t)])
    tau = np.column_stack([np.sin(2 * t), np.cos(3 * t)])
    good = d / "good.csv"
    write_csv(good, recording_columns(t, q, qd, tau))
    lines = good.read_text().splitlines()
    head, rows = lines[0], [r.split(",") for r in lines[1:]]

    def rec(name, text=None, data=None):
        p = d / f"{name}.csv"
        if data is not None:
            p.write_bytes(data)
        else:
            p.write_text(text)
        return p

    def edited(fn):
        r = [list(x) for x in rows]
        fn(r)
        return "\n".join([head] + [",".join(x) for x in r]) + "\n"

    def swap(r):
        r[5][0], r[6][0] = r[6][0], r[5][0]

    def dup(r):
        r[6][0] = r[5][0]

    def nan(r):
        r[7][2] = "nan"

    deg = d / "degrees.csv"
    write_csv(deg, recording_columns(t, np.degrees(q) * 10, np.degrees(qd) * 10, tau))
    recordings = {
        "missing": (d / "nope.csv", ("not found", "no such file")),
        "empty": (rec("empty", ""), "empty"),
        "corrupt": (rec("corrupt", data=b"\x00\xff\x13\x89PNG garbage"), "UTF-8"),
        "header_only": (rec("header_only", head + "\n"), "data rows"),
        "wrong_column_count": (rec("cols", "time,q[1],q[2],qd[1],tau[1],tau[2]\n" + "0,1,1,1,1,1\n" * 5),
                               "columns"),
        "short_row": (rec("short", "\n".join([head] + [",".join(x) for x in rows[:9]]
                                             + [",".join(rows[9][:-1])])), "fields"),
        "nan_row": (rec("nan", edited(nan)), "NaN"),
        "non_monotonic_time": (rec("nonmono", edited(swap)), "non-monotonic"),
        "duplicate_time": (rec("dup", edited(dup)), "duplicate"),
        "huge": (_sparse(d / "huge.csv", (head + "\n").encode(), HUGE_RECORDING), "larger than"),
    }
    jsons = {
        "missing": (d / "nope.json", ("not found", "no such file")),
        "empty": (d / "empty.json", "malformed"),
        "corrupt": (d / "corrupt.json", "UTF-8"),
        "malformed": (d / "malformed.json", "malformed"),
        "huge": (_sparse(d / "huge.json", b'{"format": "x", "version": 1}', HUGE_CONFIG), "larger than"),
    }
    (d / "empty.json").write_text("")
    (d / "corrupt.json").write_bytes(b"\x00\xff garbage")
    (d / "malformed.json").write_text('{"format": ')
    urdfs = {
        "missing": (d / "nope.urdf", ("not found", "no such file")),
        "empty": ((d / "empty.urdf"), "cannot be parsed"),
        "corrupt": ((d / "corrupt.urdf"), "cannot be parsed"),
        "no_joints": ((d / "nj.urdf"), "no movable joints"),
    }
    (d / "empty.urdf").write_text("")
    (d / "corrupt.urdf").write_bytes(b"\x00\xff<robot")
    (d / "nj.urdf").write_text('<robot name="x"><link name="a"/></robot>')
    # a results CSV (collision-force --from-csv) is no recording: refuse far below 2 GiB
    results = dict(recordings, huge=(_sparse(d / "huge_results.csv", (head + "\n").encode(), HUGE_CONFIG),
                                     "larger than"))
    # a recording-shaped file is no forces table: the error names the table and what it lacks
    results = {k: (v[0], v[1] if k in ("missing", "empty", "corrupt", "huge", "nan_row") else "forces table")
               for k, v in results.items()}
    return {"dir": d, "urdf": urdf, "good": good, "degrees": deg, "recordings": recordings, "json": jsons,
            "urdfs": urdfs, "results": results}


# how each command takes each kind of input: kind -> argv(path, out); every command with a
# file argument must appear here (test_every_file_reading_command_is_covered)
def command_table(f) -> dict[str, dict]:
    u, g = f["urdf"], f["good"]
    return {
        "build": {"urdf": lambda p, o: ["build", "--urdf", p, "--out", o],
                  "params": lambda p, o: ["build", "--urdf", u, "--params", p, "--out", o]},
        "observe": {"recording": lambda p, o: ["observe", "--urdf", u, p, "--out", o, "--no-plot"],
                    "urdf": lambda p, o: ["observe", "--urdf", p, g, "--out", o, "--no-plot"],
                    "params": lambda p, o: ["observe", "--urdf", u, "--params", p, g, "--out", o,
                                            "--no-plot"]},
        "identify": {"recording": lambda p, o: ["identify", p, "--urdf", u, "--out", o, "--no-plot"],
                     "params": lambda p, o: ["identify", g, "--urdf", u, "--params", p, "--out", o,
                                             "--no-plot"]},
        "calibrate": {"recording": lambda p, o: ["calibrate", "--urdf", u, p, "--out", f"{o}.json"],
                      "params": lambda p, o: ["calibrate", "--urdf", u, "--params", p, g,
                                              "--out", f"{o}.json"]},
        "diagnose": {"recording": lambda p, o: ["diagnose", "--urdf", u, p, "--out", o, "--no-plot"],
                     "params": lambda p, o: ["diagnose", "--urdf", u, "--params", p, g, "--out", o,
                                             "--no-plot"]},
        "score": {"recording": lambda p, o: ["score", "--urdf", u, p, "--labels", "label", "--out", o, "--no-plot"],
                  "params": lambda p, o: ["score", "--urdf", u, "--params", p, g, "--labels", "label", "--out", o,
                                          "--no-plot"]},
        "cosim": {"json": lambda p, o: ["cosim", p, "--out", o, "--no-plot"]},
        "campaign": {"json": lambda p, o: ["campaign", p, "--out", o]},
        "collision-force": {"csv": lambda p, o: ["collision-force", "--from-csv", p, "--out", o]},
        "hosts": {"json": lambda p, o: ["hosts", "compare", p, "--out", o],
                  "recording6": lambda p, o: ["hosts", "run", "libcosim", f["observer_fmu"], "--input", p,
                                              "--out", o],
                  "fmu": lambda p, o: ["hosts", "run", "libcosim", p, "--step", "0.001",
                                       "--stop-time", "0.01", "--out", o]},
    }


NO_FILE_INPUT = {"bench", "demo", "study-prefilter"}   # only --out (and flags)
FILE_DESTS = {"urdf", "params", "recording", "recordings", "scenario", "spec", "from_csv", "system", "input"}

# bugs found in files this helper does not own; strict: remove an entry when it is fixed
KNOWN_BUGS = {
}


def _cases():
    out = []
    recs = ["missing", "empty", "corrupt", "header_only", "wrong_column_count", "short_row", "nan_row",
            "non_monotonic_time", "duplicate_time", "huge"]
    table = {"build": ["urdf", "params"], "observe": ["recording", "urdf", "params"],
             "identify": ["recording", "params"], "calibrate": ["recording", "params"],
             "diagnose": ["recording", "params"], "score": ["recording", "params"], "cosim": ["json"],
             "campaign": ["json"], "collision-force": ["csv"], "hosts": ["json", "recording6", "fmu"]}
    for cmd, kinds in table.items():
        for kind in kinds:
            names = {"recording": recs, "recording6": recs, "csv": recs,
                     "params": ["missing", "empty", "corrupt", "malformed", "huge"],
                     "json": ["missing", "empty", "corrupt", "malformed", "huge"],
                     "urdf": ["missing", "empty", "corrupt", "no_joints"],
                     "fmu": ["missing", "empty", "corrupt"]}[kind]
            for name in names:
                marks = ([pytest.mark.xfail(strict=True, reason=KNOWN_BUGS[(cmd, kind, name)])]
                         if (cmd, kind, name) in KNOWN_BUGS else [])
                out.append(pytest.param(cmd, kind, name, marks=marks, id=f"{cmd}-{kind}-{name}"))
    return out


@pytest.fixture(scope="module")
def observer_fmu(tmp_path_factory):
    from cobot_observer.build import build_fmu, model_files
    u, p = model_files("cobot6r")
    return build_fmu("observer", u, p, tmp_path_factory.mktemp("fmu"), "cobot6r")


def _input_file(files, kind, name):
    if kind in ("recording", "recording6"):
        return files["recordings"][name]
    if kind == "csv":
        return files["results"][name]
    if kind in ("params", "json"):
        return files["json"][name]
    if kind == "urdf":
        return files["urdfs"][name]
    d = files["dir"]
    return {"missing": (d / "nope.fmu", ("not found", "no such file")),
            "empty": (d / "empty.csv", "not a zip"),
            "corrupt": (d / "corrupt.csv", "not a zip")}[name]


@pytest.mark.parametrize("cmd,kind,name", _cases())
def test_bad_input_gives_one_error_line_exit_2_and_no_outputs(files, observer_fmu, tmp_path, cmd, kind, name):
    files = dict(files, observer_fmu=observer_fmu)
    path, needle = _input_file(files, kind, name)
    if kind == "fmu" and name != "missing":
        path = path.with_suffix(".fmu")
        path.write_bytes(b"" if name == "empty" else b"\x00\xff garbage")
    out = tmp_path / "out"
    rc, err = run_cli(command_table(files)[cmd][kind](path, out))
    lines = [x for x in err.splitlines() if x.startswith("cobot-observer: error:")]   # (progress bars aside)
    assert rc == 2, err
    assert "Traceback" not in err and "internal error" not in err and len(lines) == 1, err
    if kind != "recording6" or name in ("missing", "empty", "corrupt", "huge"):
        needles = needle if isinstance(needle, tuple) else (needle,)   # (2-joint files at a 6-joint
        assert any(n.lower() in lines[0].lower() for n in needles), lines[0]   # FMU fail the joint count)
    assert not out.exists() and not Path(f"{out}.json").exists()
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]


@pytest.mark.parametrize("cmd", ["observe", "calibrate"])
def test_degrees_instead_of_radians_warns(files, tmp_path, cmd):
    u = files["urdf"]
    argv = {"observe": ["observe", "--urdf", u, files["degrees"], "--out", tmp_path / "o", "--no-plot"],
            "calibrate": ["calibrate", "--urdf", u, files["degrees"], "--out", tmp_path / "o.json"]}[cmd]
    rc, err = run_cli(argv)
    assert rc in (0, 2) and "Traceback" not in err
    # observe warns; calibrate (like identify and diagnose) refuses such data unless --force
    assert ("warning:" in err if cmd == "observe" else "error:" in err and "--force" in err) and "degrees" in err


def test_every_file_reading_command_is_covered(files):
    """A new command that reads files must be added to command_table (or NO_FILE_INPUT)."""
    ap = make_parser()
    sub = next(a for a in ap._actions if a.__class__.__name__ == "_SubParsersAction")
    table = command_table(dict(files, observer_fmu=Path("x.fmu")))
    for name, p in sub.choices.items():
        dests = {a.dest for a in p._actions}
        for a in p._actions:
            if a.__class__.__name__ == "_SubParsersAction":
                for sp in a.choices.values():
                    dests |= {b.dest for b in sp._actions}
        if dests & FILE_DESTS:
            assert name in table, \
                f"command {name!r} reads {sorted(dests & FILE_DESTS)}: add it to command_table"
        else:
            assert name in NO_FILE_INPUT or name in table, f"command {name!r}: add it to NO_FILE_INPUT"


# ---------------------------------------------------------------------------------------------
# property-based: random recordings and parameter files never crash the CLI

CELL = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr),
                 st.integers(-10 ** 6, 10 ** 6).map(str),
                 st.sampled_from(["", "nan", "inf", "-inf", "x", "1e400", "0x1F", " ", "True"]))
GOOD_HEADER = ["time", "q[1]", "q[2]", "qd[1]", "qd[2]", "tau[1]", "tau[2]"]
HEADERS = st.one_of(
    st.just(GOOD_HEADER), st.just(GOOD_HEADER), st.just(GOOD_HEADER + ["note"]),
    st.permutations(GOOD_HEADER),
    st.lists(st.sampled_from(["time", "q[1]", "q[2]", "q[3]", "qd[1]", "qd[2]", "tau[1]", "tau[2]", "extra",
                              "", "q[0]", "tau[x]"]), min_size=0, max_size=9))


@st.composite
def recordings(draw):
    """Mostly well-formed (to reach the observer), with every kind of damage mixed in."""
    header = draw(HEADERS)
    width = len(header)
    n_rows = draw(st.integers(0, 40))
    style = draw(st.sampled_from(["clean", "clean", "clean", "damaged", "garbage"]))
    rows = []
    t = 0.0
    for k in range(n_rows):
        t += draw(st.sampled_from([0.001, 0.002, 0.01, 0.01, 0.0, -0.001])) if style != "clean" else 0.01
        vals = [repr(t)] + [repr(draw(st.floats(-3, 3) | st.floats(-400, 400))) for _ in range(width - 1)]
        if style == "damaged" and draw(st.integers(0, 4)) == 0:
            j = draw(st.integers(0, max(width - 1, 0)))
            if vals:
                vals[min(j, len(vals) - 1)] = draw(CELL)
            if draw(st.booleans()):
                vals = vals[: draw(st.integers(0, len(vals)))]
        if style == "garbage":
            vals = draw(st.lists(CELL, min_size=0, max_size=width + 1))
        rows.append(vals)
    sep = draw(st.sampled_from([",", ",", ",", ";", "\t"]))
    return "\n".join([sep.join(header)] + [sep.join(r) for r in rows])


JSONISH = st.recursive(st.one_of(st.none(), st.booleans(), st.floats(allow_nan=False), st.integers(-5, 5),
                                 st.text(max_size=6)),
                       lambda c: st.one_of(st.lists(c, max_size=3), st.dictionaries(st.text(max_size=8), c,
                                                                                     max_size=3)),
                       max_leaves=8)
SANE = {"K_r": st.floats(1, 100), "K": st.floats(0.1, 1.0), "filter_tau": st.floats(0, 0.05),
        "thresholds": st.floats(0.5, 20) | st.lists(st.floats(0.5, 20), min_size=2, max_size=2),
        "friction_compensation": st.booleans(), "standstill_margin": st.just("auto") | st.floats(0, 2)}


@st.composite
def param_files(draw):
    obs = {}
    for key in draw(st.lists(st.sampled_from(sorted(SANE) + ["zero_velocity_band", "friction_velocity",
                                                              "contact_thresholds", "bogus"]),
                             max_size=4, unique=True)):
        sane = key in SANE and draw(st.integers(0, 3)) > 0
        obs[key] = draw(SANE[key]) if sane else draw(st.one_of(st.floats(-10, 100), JSONISH,
                                                                  st.lists(st.floats(-1, 50), max_size=3)))
    ok_head = draw(st.integers(0, 9)) > 0
    doc = {"format": "cobot-observer-params" if ok_head else draw(st.sampled_from(["nope", "", 3])),
           "version": 1 if ok_head else draw(st.sampled_from([2, "1", None])), "observer": obs}
    if draw(st.booleans()):
        doc["effects"] = draw(st.lists(st.fixed_dictionaries({
            "effect": st.sampled_from(["coulomb_friction", "viscous_friction", "stribeck_friction", "nope"]),
            "joint": st.sampled_from(["j1", "j2", "j9", None]),
            "parameters": st.dictionaries(st.sampled_from(["fc", "fv", "fs_minus_fc", "vs", "x"]),
                                          st.floats(-5, 5), max_size=3)}), max_size=3))
    text = json.dumps(doc)
    if draw(st.integers(0, 9)) == 0:
        text = text[: draw(st.integers(0, len(text)))]        # truncated file
    return text


@settings(max_examples=80, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(rec=recordings(), params=st.one_of(st.none(), param_files()),
       cmd=st.sampled_from(["observe", "calibrate"]))
def test_random_recordings_and_parameter_files_never_crash_the_cli(files, tmp_path_factory, rec, params, cmd):
    d = tmp_path_factory.mktemp("prop")
    r = d / "rec.csv"
    r.write_text(rec)
    out = d / "out" if cmd == "observe" else d / "out.json"
    argv = [cmd, "--urdf", files["urdf"], r, "--out", out] + (["--no-plot"] if cmd == "observe" else [])
    if params is not None:
        (d / "p.json").write_text(params)
        argv[3:3] = ["--params", d / "p.json"]
    rc, err = run_cli(argv)
    assert rc in (0, 2), err
    assert "Traceback" not in err and "internal error" not in err
    assert (rc == 0) == (out / "residual.csv" if cmd == "observe" else out).is_file()
    assert rc == 0 or not out.exists()
