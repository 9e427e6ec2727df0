"""Several effects concealed at once (issue 12, item 4): each is found on its own joint, nothing else of size.

The plant carries three effects of different kinds on three joints; ``diagnose`` runs against the nominal
model. A torque offset must stay an offset (not a position ripple), each effect's parameter must come back
within 20 % and every affected joint's held-out RMSE must at least halve.
"""
from __future__ import annotations

import pytest
from test_diagnose import _value, lab, run  # noqa: F401  (lab is a fixture)

# (effect, joint, true entry, checks)
COMBOS = {
    "friction_offset": [
        ("torque_offset", "j5", {"offset": 0.5}, {"offset": 0.5}),
        ("coulomb_friction", "j3", {"fc": 1.0}, {"fc": 1.0}),
        ("viscous_friction", "j2", {"fv": 2.0}, {"fv": 2.0})],
    "gravity_joint_offset": [
        ("torque_offset", "j2", {"offset": 0.5}, {"offset": 0.5}),
        ("payload", None, {"mass": 1.5, "com": [0.0, 0.0, 0.05]}, {"mass": 1.5}),
        ("rotor_inertia", "j4", {"inertia": 0.1924875 + 0.3}, {"change_inertia": 0.3})],
    "offset_viscous_stribeck": [
        ("torque_offset", "j3", {"offset": 0.4}, {"offset": 0.4}),
        ("viscous_friction", "j4", {"fv": 1.0}, {"fv": 1.0}),
        ("stribeck_friction", "j1", {"fs_minus_fc": 1.0, "vs": 0.1}, {"fs_minus_fc": 1.0})],
    "load_drift_offset": [
        ("load_dependent_friction", "j2", {"mu": 0.05}, {"mu": 0.05}),
        ("friction_drift", "j3", {"fc_start": 2.0, "fc_end": 0.5, "time_constant": 15.0},
         {"fc_start": 2.0, "fc_end": 0.5, "time_constant": 15.0}),
        ("torque_offset", "j5", {"offset": 0.5}, {"offset": 0.5})],
}


@pytest.mark.parametrize("combo", list(COMBOS))
def test_three_effects_at_once_each_found_on_its_joint(lab, combo):
    THREE = COMBOS[combo]
    rec = lab["record"](combo, [{"effect": e, "joint": j, "parameters": p} for e, j, p, _ in THREE])
    r = run(lab, rec, combo)
    found = {(f["effect"], f["joint"]): f for f in r["findings"]}
    print("\n[three] " + "; ".join(f["explanation"] for f in r["findings"]))
    for effect, joint, _, checks in THREE:
        assert (effect, joint) in found, ([f["key"] for f in r["findings"]], r["ambiguous"])
        for key, true in checks.items():
            v = _value(found[(effect, joint)], key)
            assert abs(v - true) <= 0.2 * abs(true), (effect, key, v, true)
        for jj in ([joint] if joint else []):
            assert r["rmse_after"][jj] <= 0.5 * r["rmse_before"][jj], (jj, r["rmse_before"][jj],
                                                                       r["rmse_after"][jj])
    # no extra finding of practical size: each other finding explains < 10 % of the smallest true one
    smallest = min(found[(e, j)]["torque_explained"] for e, j, _, _ in THREE)
    for key, f in found.items():
        if key not in {(e, j) for e, j, _, _ in THREE}:
            assert f["torque_explained"] < 0.1 * smallest, f["explanation"]
    true_keys = {(e, j) for e, j, _, _ in THREE}
    assert not [f for f in r["findings"] if f["effect"] == "position_ripple" and (f["effect"], f["joint"])
                not in true_keys], "an offset named a ripple"
