"""Scoring detections against labelled touches (harness/detection/score.py, ``score``; issue 25 item 3).

Synthetic flags on jittered time stamps with the outcome known by construction (found, covered, early
rise, false events), the comparison column's lowest level free of false events against a brute-force
search over levels, and the subcommand end to end: bad input gives one error line and writes nothing.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from cobot_observer.cli.main import main as cli
from cobot_observer.detection.score import (label_intervals, lowest_clean_level, read_events_file,
                                            score_flags)
from cobot_observer.recording import recording_columns, write_csv


def _time(seconds: float, rate: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    h = 1.0 / rate
    return np.cumsum(np.full(int(seconds * rate), h) + rng.uniform(-0.3 * h, 0.3 * h, int(seconds * rate)))


def _flag(t, *spans):
    f = np.zeros(len(t), bool)
    for a, b in spans:
        f |= (t >= a) & (t <= b)
    return f


@pytest.mark.parametrize("rate", [100.0, 1000.0])
def test_found_covered_early_and_false_events(rate):
    t = _time(10.0, rate, 1)
    touches = np.array([[1.0, 1.3], [3.0, 3.3], [5.0, 5.3], [7.0, 7.3]])
    j0 = _flag(t, (1.05, 1.4))            # found, delay 0.05
    j1 = _flag(t, (2.95, 3.2),            # rises 0.05 s before the label (early 0.1): found, delay -0.05
               (4.5, 5.6),                # rises outside every window, still up at touch 3: false + covered
               (8.5, 8.6))                # a false event
    # touch 4 (7.0-7.3): nothing -> missed
    s = score_flags(t, np.column_stack([j0, j1]), touches)
    assert (s.touches, s.found, s.covered) == (4, 2, 1)
    h = 1.0 / rate
    assert abs(s.delays[0] - 0.05) <= 1.3 * h and abs(s.delays[1] + 0.05) <= 1.3 * h
    assert [round(e["start"], 1) for e in s.false_events] == [4.5, 8.5]
    assert s.events == 4
    # with no early allowance the rise at 2.95 is outside the window: a false event, touch 2 covered
    s0 = score_flags(t, np.column_stack([j0, j1]), touches, early=0.0)
    assert (s0.found, s0.covered, len(s0.false_events)) == (1, 2, 3)


def test_label_column_and_events_file(tmp_path):
    t = _time(3.0, 1000.0, 2)
    label = _flag(t, (0.5, 0.8), (2.0, 2.1)).astype(float)
    iv = label_intervals(t, label)
    assert iv.shape == (2, 2) and np.all(np.abs(iv - [[0.5, 0.8], [2.0, 2.1]]) < 2e-3)
    p = tmp_path / "events.json"
    p.write_text(json.dumps({"files": {"a.csv": {"intervals": [[2.0, 2.1, 1], [0.5, 0.8, 1]]}}}))
    assert np.array_equal(read_events_file(p)["a.csv"], [[0.5, 0.8], [2.0, 2.1]])      # sorted


def test_lowest_clean_level_is_the_brute_force_level():
    """For random signals: no false event at any level at or above it, one when the sample at the
    level itself is flagged (brute force over every sample value)."""
    rng = np.random.default_rng(3)
    for trial in range(20):
        t = _time(4.0, 200.0, 10 + trial)
        x = np.abs(np.cumsum(rng.normal(0, 0.05, (len(t), 2)), axis=0)) + rng.normal(0, 0.02, (len(t), 2))
        touches = np.sort(rng.uniform(0.2, 3.5, (3, 1)), axis=0) + [[0.0, 0.2]]
        c = lowest_clean_level(t, x, touches)
        m = np.abs(x).max(axis=1)
        assert not score_flags(t, m > c, touches).false_events
        levels = np.unique(m)
        dirty = [v for v in levels if score_flags(t, m >= v, touches).false_events]
        assert c == (max(dirty) if dirty else 0.0)         # the highest sample value still raising one
        assert not any(score_flags(t, m > v, touches).false_events for v in levels[levels >= c])


def _recording(tmp_path, label_col=True):
    t = _time(4.0, 500.0, 4)
    n = 6
    q, qd = np.zeros((len(t), n)), np.zeros((len(t), n))
    tau = np.zeros((len(t), n))
    cols = recording_columns(t, q, qd, tau)
    if label_col:
        cols["label"] = _flag(t, (1.0, 1.2)).astype(float)
    path = tmp_path / "rec.csv"
    write_csv(path, cols)
    return path


def test_bad_input_one_error_line_nothing_written(tmp_path, capsys):
    from cobot_observer.build import REPO
    urdf = REPO / "models" / "cobot6r" / "cobot6r.urdf"
    rec = _recording(tmp_path, label_col=False)
    cases = [
        (["--labels", "label"], "no label column 'label'"),
        (["--labels", str(tmp_path / "none.json")], "events file"),
        (["--labels", "label", "--late", "-1"], "--late must be a time >= 0 s"),
    ]
    for i, (args, msg) in enumerate(cases):
        out = tmp_path / f"o{i}"
        capsys.readouterr()
        rc = cli(["score", "--urdf", str(urdf), str(rec), *args, "--out", str(out)])
        err = [x for x in capsys.readouterr().err.strip().splitlines() if ": warning:" not in x]
        assert rc != 0 and len(err) == 1 and msg in err[0], (args, err)
        assert not out.exists()
