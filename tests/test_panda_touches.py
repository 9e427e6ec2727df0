"""Real touches on a Panda holding a pose (issue 25 item 4): ``calibrate --tune --touch-free`` on the
touch-free parts only, then ``score`` against the glove's labels and the robot's own estimate
``tau_ext_vendor`` (at its lowest level free of false events on the scored recordings, chosen with
their labels: the vendor's best case). Skipped when ``../shared/data/panda_touches`` is absent.

The numbers of docs/panda_touches/ (``python -m cobot_observer.studies.panda_touches``); asserted here
is what the data tell apart: at least as many touches found as the vendor's estimator, no later
median delay, and on the poses tuned on (touch-free parts) no false event. Tuned on two recordings
and scored on the other two (pose transfer) it still finds as many touches, but the issue's
standard (at most 1 false event in 12 recordings, no later median delay) is not met: the strict
xfail says so until it is.
"""
from __future__ import annotations

import json

import pytest

from cobot_observer.build import REPO
from cobot_observer.cli.main import main as cli

DATA = REPO.parent / "shared" / "data"
ROOT = DATA / "panda_touches"
RECS = ("link2_f4.csv", "link4_d5.csv", "link5_c6.csv", "link7_a5.csv")
pytestmark = pytest.mark.skipif(not all((ROOT / r).is_file() for r in RECS),
                                reason="panda_touches data absent")


def _tune_and_score(tmp, tune_on, score_on) -> dict:
    urdf, events = str(DATA / "panda_gaz" / "panda.urdf"), str(ROOT / "events.json")
    p = tmp / "tuned.json"
    assert cli(["calibrate", "--urdf", urdf, *[str(ROOT / r) for r in tune_on], "--tune",
                "--touch-free", events, "--out", str(p)]) == 0
    assert cli(["score", "--urdf", urdf, "--params", str(p), *[str(ROOT / r) for r in score_on], "--labels",
                events, "--compare", "tau_ext_vendor", "--out", str(tmp / "score"), "--no-plot"]) == 0
    return json.loads((tmp / "score" / "score.json").read_text())


def _check_vs_vendor(s: dict) -> None:
    ob, vd = s["episodes"]["pooled"], s["compare"]["pooled"]
    assert ob["touches"] == vd["touches"] == len(s["episodes"]["per_touch"])
    assert ob["found"] >= vd["found"] and vd["false_events"] == 0
    assert ob["median_delay_s"] <= vd["median_delay_s"]


def test_tuned_on_touch_free_parts_beats_the_vendor_estimator(tmp_path, capsys):
    s = _tune_and_score(tmp_path, RECS, RECS)
    out = capsys.readouterr().out
    _check_vs_vendor(s)
    assert s["episodes"]["pooled"]["touches"] == 61 and s["episodes"]["pooled"]["false_events"] == 0
    # the tool prints the comparison itself
    assert "contact episodes vs tau_ext_vendor: " in out and "at least as good on all three" in out
    assert "NOT at least" not in out


@pytest.fixture(scope="module")
def transfer(tmp_path_factory):
    """Tuned on link5_c6 and link7_a5 (touch-free parts), scored on link2_f4 and link4_d5."""
    return _tune_and_score(tmp_path_factory.mktemp("transfer"), RECS[2:], RECS[:2])


def test_pose_transfer_finds_as_many_touches_as_the_vendor(transfer):
    ob, vd = transfer["episodes"]["pooled"], transfer["compare"]["pooled"]
    assert ob["touches"] == vd["touches"] == 31 and ob["found"] >= vd["found"] and vd["false_events"] == 0


@pytest.mark.xfail(strict=True, reason="pose transfer: false events, and a later median delay than the "
                                       "vendor's, on poses not tuned on (docs/panda_touches; the issue: <= 1 in 12)")
def test_pose_transfer_meets_the_issue_standard(transfer):
    _check_vs_vendor(transfer)
    assert transfer["episodes"]["pooled"]["false_events"] * 12 / 2 <= 1
