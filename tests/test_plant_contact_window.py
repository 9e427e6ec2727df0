"""The ArmPlant's contact window follows the master's communication points (docs/interop.md).

A master that computes time in integer nanoseconds (libcosim) passes ``currentCommunicationPoint``
= k h exactly but ``h`` as a difference of doubles (0.0009999999999998899, 0.001000000000000112,
...). The plant takes its time from the communication point and compares the window's edges with
a tolerance, so a force window whose edges fall exactly on communication points switches at the
same step under both clocks, and the run matches fmpy's (which passes h = 0.001 every step).
"""
from __future__ import annotations

import numpy as np
import pytest
from cobot_observer.build import build_fmu, model_files
from test_fmu_lifecycle import Instance

H, STEPS = 1e-3, 1200
# edges at 1.05 s and 1.15 s, on communication points; beyond ~1 s the sum of libcosim's step sizes
# and that of fmpy's fall on different sides of such edges (a plant that summed h switched one step apart)
PLANT = {"friction": False, "trajectory": 1, "t_start": 0.0, "duration": 1.2,
         "force_link": "wrist_1_link", "force_direction": [0.0, 0.0, 1.0], "force_magnitude": 30.0,
         "force_start": 1.05, "force_duration": 0.1}


@pytest.fixture(scope="module")
def plant(tmp_path_factory):
    urdf, params = model_files("cobot6r")
    return build_fmu("plant", urdf, params, tmp_path_factory.mktemp("plant"), "cobot6r")


def _clock(kind: str):
    """(t_k, h_k) of each step as fmpy and as libcosim pass them."""
    if kind == "fmpy":
        return [(k * H, H) for k in range(STEPS)]
    ns = [k * 1_000_000 for k in range(STEPS + 1)]          # libcosim: integer nanoseconds
    t = [x * 1e-9 for x in ns]
    return [(t[k], t[k + 1] - t[k]) for k in range(STEPS)]


def _run(fmu, kind: str):
    inst = Instance(fmu, kind)
    params = dict(PLANT, q_start=[0.0, -0.3, 0.6, 0.0, 0.5, 0.0], q_end=[0.5, -0.5, 1.0, 0.3, -0.2, 0.6])
    inst.init(params)
    f = inst.fmu
    vq, vext = inst.vrs("q"), inst.vrs("tau_ext")
    q, ext = [], []
    for t, h in _clock(kind):
        f.doStep(t, h)
        q.append(f.getReal(vq))
        ext.append(f.getReal(vext))
    inst.close()
    return np.array(q), np.array(ext)


def test_libcosim_clock_switches_the_contact_at_the_same_step_as_fmpy(plant):
    hs = {h for _, h in _clock("libcosim")}
    assert len(hs) > 1 and any(h != H for h in hs)           # the clock really differs in the last bits
    q_a, ext_a = _run(plant, "fmpy")
    q_b, ext_b = _run(plant, "libcosim")
    on_a, on_b = np.abs(ext_a).max(axis=1) > 1e-6, np.abs(ext_b).max(axis=1) > 1e-6
    np.testing.assert_array_equal(on_a, on_b)
    # the row after doStep(t_k) is the state at t_k + h: the force acts over [1.05, 1.15)
    assert np.flatnonzero(on_a)[0] == 1049 and np.flatnonzero(on_a)[-1] == 1148
    np.testing.assert_allclose(q_b, q_a, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ext_b, ext_a, rtol=0, atol=1e-6)
