"""The touch pipeline of docs/panda_touches on plant-generated touches at rest (issue 25 item 4).

The plant (DART, cobot6r) is ``models/cobot6r/plant_stick_slip.json`` (LuGre stick-slip, which the
observer's ``params.json`` does not model) carrying a 1 kg payload the observer does not know of: a
static model error that depends on the pose, as on the real Panda. It holds each of three poses
while a hand touches the forearm three times (half-sine 50 N pushes of 0.3 s, 0.6 s apart, after a
1.4 s touch-free start). ``calibrate --tune --touch-free`` on the touch-free parts, then ``score``:

* poses seen (tuned on the touch-free parts of both recordings, scored on both): every touch found,
  no false event, median delay < 0.1 s;
* pose transfer (tuned on poses 0 and 2, scored on pose 1): pose 1's static offset lies above the
  thresholds learned on the others, so its flag is up from the start: a false event (a strict xfail,
  the same gap as on the Panda).
"""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("dartpy")

from cobot_observer.build import REPO  # noqa: E402
from cobot_observer.cli.main import main as cli  # noqa: E402
from cobot_observer.recording import recording_columns, write_csv  # noqa: E402
from cobot_observer_core import load_model  # noqa: E402
from cobot_observer_core.params import load_params, params_from_dict  # noqa: E402
from cobot_observer_core.plant import Plant  # noqa: E402
from test_contact_episodes import URDF, _hold_pose  # noqa: E402

POSES = (np.array([0.0, -1.2, 1.4, -0.2, 1.57, 0.0]), np.array([0.6, -0.7, 0.9, -0.6, 1.2, 0.4]),
         np.array([-0.5, -1.6, 1.9, 0.3, 1.9, -0.3]))
TOUCHES = [(1.8 + 0.9 * i, 0.3) for i in range(3)]      # (start, duration) [s] of the plant run
SETTLE = 0.3                                           # [s] the plant settles into its pose first
T_END = 4.5


def _force(t: float) -> float:
    for a, d in TOUCHES:
        if a <= t < a + d:
            return 50.0 * np.sin(np.pi * (t - a) / d)
    return 0.0


@pytest.fixture(scope="module")
def plant_touches(tmp_path_factory):
    d = load_params(REPO / "models" / "cobot6r" / "plant_stick_slip.json").to_dict()
    payload = {"effect": "payload", "joint": None, "parameters": {"mass": 1.0, "com": [0, 0, 0.05]}}
    d["effects"].append(payload)
    truth = load_model(URDF, params_from_dict(d, "truth"))
    nominal = load_model(URDF, REPO / "models" / "cobot6r" / "params.json")
    out = tmp_path_factory.mktemp("plant_touches")
    events = {}
    for i, q0 in enumerate(POSES):
        probe = Plant(nominal, friction=False)
        probe.reset_state(q0)
        J = probe.arm.point_jacobian("forearm_link", np.array([0.0, 0.0, 0.2]))[:, 1]
        t, q, qd, tau, *_ = _hold_pose(truth, _force, 10 + i, T_END, "forearm_link", [0.0, 0.0, 0.2],
                                       J / np.linalg.norm(J), q0=q0)
        keep = t >= SETTLE - 1e-9          # the observer starts on a held pose
        write_csv(out / f"pose{i}.csv", recording_columns(t[keep] - SETTLE, q[keep], qd[keep], tau[keep]))
        events[f"pose{i}.csv"] = {"intervals": [[a - SETTLE, a + dd - SETTLE] for a, dd in TOUCHES]}
    (out / "events.json").write_text(json.dumps({"files": events}))
    return out


def _tune_and_score(root, tune_on, score_on, tmp) -> dict:
    ev = str(root / "events.json")
    p = tmp / "tuned.json"
    nominal = str(REPO / "models" / "cobot6r" / "params.json")
    assert cli(["calibrate", "--urdf", str(URDF), "--params", nominal,
                *[str(root / f) for f in tune_on], "--tune", "--touch-free", ev, "--out", str(p)]) == 0
    assert cli(["score", "--urdf", str(URDF), "--params", str(p), *[str(root / f) for f in score_on],
                "--labels", ev, "--out", str(tmp / "score"), "--no-plot"]) == 0
    return json.loads((tmp / "score" / "score.json").read_text())["episodes"]["pooled"]


def test_poses_seen_every_touch_found_no_false_event(plant_touches, tmp_path):
    s = _tune_and_score(plant_touches, ["pose0.csv", "pose1.csv"], ["pose0.csv", "pose1.csv"], tmp_path)
    assert (s["touches"], s["found"], s["false_events"]) == (6, 6, 0)
    assert s["median_delay_s"] < 0.1


@pytest.fixture(scope="module")
def transfer(plant_touches, tmp_path_factory):
    return _tune_and_score(plant_touches, ["pose0.csv", "pose2.csv"], ["pose1.csv"],
                           tmp_path_factory.mktemp("t"))


@pytest.mark.xfail(strict=True, reason="pose transfer: the unseen pose's static offset (unmodelled payload) "
                                       "is above the thresholds learned on the others (docs/panda_touches)")
def test_pose_transfer_no_false_event(transfer):
    assert transfer["touches"] == 3 and transfer["false_events"] == 0
