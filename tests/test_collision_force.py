"""Issue 6: reaction modes, force estimation, isolation, the Table 3 sweep (quick)."""
import numpy as np
import pytest

from cobot_observer.build import build_fmu, model_files
from cobot_observer.detection.collision_force import Run, plan, run_sweep, write_outputs
from cobot_observer.cosim import ObserverSpec, run_cosim
from cobot_observer_core import load_model


@pytest.fixture(scope="module")
def cobot(tmp_path_factory):
    out = tmp_path_factory.mktemp("cf_fmus")
    urdf, params = model_files("cobot6r")
    return (build_fmu("plant", urdf, params, out, "cobot6r"),
            build_fmu("observer", urdf, params, out, "cobot6r"), load_model(urdf, params))


def _impact(cobot, mode, speed=250, direction="vertical+"):
    plant, observer, model = cobot
    pp = plan(Run(speed, 7.0, True, direction, 0), model)
    pp.update(reaction_mode=mode, obstacle_mass=0.0, noise_tau=0.0, noise_qd=0.0, noise_q=0.0)
    return run_cosim(plant, pp, [ObserverSpec("o", observer, {"threshold": 7.0})], 0.001, 1.0,
                     connect_stop=True)


def test_reaction_modes_stop_or_limit_force(cobot):
    """Against a fixed obstacle (clamped hand): without reaction the force keeps growing."""
    none = _impact(cobot, 0)
    t = none.time
    assert none.plant["contact_force"][-1] > 500.0          # keeps pushing into the clamp
    for mode in (1, 2, 3, 4):
        res = _impact(cobot, mode)
        det = np.flatnonzero(res.observers["o"]["collision"])
        assert det.size, f"mode {mode}: not detected"
        F, v = res.plant["contact_force"], res.plant["tcp_speed"]
        late = t > t[det[0]] + 0.4
        assert F.max() < 0.5 * none.plant["contact_force"].max(), f"mode {mode}"
        if mode in (1, 2):        # stop (cat 0-like hold / cat 1-like controlled stop): the arm is still
            assert v[late].max() < 0.01, f"mode {mode}: TCP still moving {v[late].max()}"
            assert F[late].max() < 1.05 * F[t <= t[det[0]] + 0.4].max()   # force no longer grows
        if mode == 3:             # reflex retract: moves back out of contact
            assert F[late].max() < 1.0
        if mode == 4:             # floating: pushed back by the obstacle, force decays
            assert F[late][-1] < 0.3 * F.max()


def test_force_estimate_static_push_within_10_percent(cobot):
    plant, observer, model = cobot
    F_true = np.array([8.0, -12.0, 15.0])
    res = run_cosim(plant, {"trajectory": 0, "q_start": [0.5, -0.2, 0.8, -0.3, 0.6, 0.2],
                            "friction": False, "force_link": "tool0", "force_point": [0, 0, 0],
                            "force_direction": list(F_true / np.linalg.norm(F_true)),
                            "force_magnitude": float(np.linalg.norm(F_true)),
                            "force_start": 0.5, "force_duration": 10.0, "noise_tau": 0.05, "seed": 2},
                    [ObserverSpec("o", observer, {"friction_compensation": False, "K": 1.0,
                                                  "contact_threshold": 0.3})],
                    0.001, 1.5)
    F_est = res.observers["o"]["F_est"][-200:].mean(axis=0)
    assert np.linalg.norm(F_est - F_true) <= 0.10 * np.linalg.norm(F_true), F_est
    assert np.abs(res.observers["o"]["F_est"][:400]).max() < 1.0        # ~0 before the push
    # isolation: a force at the TCP loads the wrist, so the most distal joint in contact is far out
    link = res.observers["o"]["contact_link"][-1]
    assert link >= 5


def test_quick_sweep_outputs(tmp_path):
    rows = run_sweep(quick=True, workers=2, progress=False)
    assert len(rows) == 16
    s = write_outputs(tmp_path, rows)
    head = (tmp_path / "forces.csv").read_text().splitlines()[0].split(",")
    assert head[:8] == ["speed_mm_s", "threshold", "compensation", "direction", "repetition",
                        "peak_force_N", "detected", "detection_delay"]
    assert (tmp_path / "force_vs_speed.png").stat().st_size > 5000
    assert "Table 3" in (tmp_path / "table3.md").read_text()
    # physics sanity the sweep must show: faster impacts hit harder at the same threshold
    comp7 = {(r["direction"], r["speed_mm_s"]): r["peak_force_N"] for r in rows
             if r["compensation"] and r["threshold"] == 7.0}
    for d in ("vertical+", "lateral-"):
        assert comp7[(d, 350)] > comp7[(d, 100)]
    assert all(r["detected"] for r in rows if r["threshold"] == 7.0)
    assert s["runs"] == 16
