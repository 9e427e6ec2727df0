"""Selection that judges the model it writes (issue 22, items 1-3): several effects at once, equivalent
explanations, every link at once.

Plant-generated (ArmPlant FMU, noise on), diagnosed against the nominal model with the default options.
Each case states what a correct diagnosis must write: every effect (or its equivalence class) named with
its size, every loaded joint's held-out RMSE at least halved, nothing of size that is not there, and a
parameter file that reproduces the fit.
"""
from __future__ import annotations

import pytest
from test_diagnose import _value, lab, run  # noqa: F401  (lab is the module-scoped plant-recording fixture)

PAYLOAD = {"effect": "payload", "joint": None, "parameters": {"mass": 1.0, "com": [0.0, 0.0, 0.05]}}
OFFSET_J5 = {"effect": "torque_offset", "joint": "j5", "parameters": {"offset": 0.5}}
COULOMB_J2 = {"effect": "coulomb_friction", "joint": "j2", "parameters": {"fc": 1.0}}


def _loaded(r: dict) -> list[str]:
    """Joints whose nominal held-out residual is well above the noise (what the concealed effects load)."""
    return [j for j in r["joints"] if r["rmse_before"][j] > 3 * r["noise_in_band"][j]]


def _halved(r: dict) -> None:
    for j in _loaded(r):
        assert r["rmse_after"][j] <= 0.5 * r["rmse_before"][j], (j, r["rmse_before"][j], r["rmse_after"][j])


def test_interacting_effects_payload_wrist_offset_and_shoulder_coulomb(lab):
    """A payload, a wrist-2 torque offset and shoulder Coulomb friction at once (UR5-size arm): the payload
    loads the wrist whose residual is the not-yet-modelled offset. All three are written with their sizes;
    the payload may be written as itself or be named with the distal links it cannot be told from, but its
    mass is the payload's."""
    rec = lab["record"]("interact", [PAYLOAD, OFFSET_J5, COULOMB_J2])
    r = run(lab, rec, "interact")
    print("\n[interact] " + " | ".join(f["explanation"] for f in r["findings"]))
    keys = {f["key"]: f for f in r["findings"]}
    assert "torque_offset:j5" in keys and "coulomb_friction:j2" in keys, list(keys)
    assert _value(keys["torque_offset:j5"], "offset") == pytest.approx(0.5, rel=0.2)
    assert _value(keys["coulomb_friction:j2"], "fc") == pytest.approx(1.0, rel=0.2)
    assert "payload:arm" in keys, list(keys)
    assert keys["payload:arm"]["parameters"]["mass"] == pytest.approx(1.0, rel=0.2)
    _halved(r)
    # nothing else of size: each other finding explains < 10 % of the smallest true one
    true = ("payload:arm", "torque_offset:j5", "coulomb_friction:j2")
    smallest = min(keys[k]["torque_explained"] for k in true)
    assert all(f["torque_explained"] < 0.1 * smallest for k, f in keys.items() if k not in true), list(keys)
    assert r["check_params_file"]["max_abs_difference"] < 1e-6
    # a larger vocabulary never makes the answer worse than the effects alone
    small = run(lab, rec, "interact_small",
                opt=__import__("cobot_observer.diagnosis.signals", fromlist=["Options"]).Options(
                    effects=("payload", "torque_offset", "coulomb_friction")))
    for j in r["joints"]:
        assert r["rmse_after"][j] <= small["rmse_after"][j] + 0.1 * r["noise_in_band"][j] + 1e-3, (
            j, r["rmse_after"][j], small["rmse_after"][j])


def test_payload_at_the_flange_is_one_finding_with_its_class(lab):
    """A 1.2 kg mass at the flange is a payload, or equally a heavier last link: one finding, the payload,
    the class named; never nothing because of the tie."""
    rec = lab["record"]("flange", [{"effect": "payload", "joint": None,
                                    "parameters": {"mass": 1.2, "com": [0.0, 0.0, 0.0]}}])
    r = run(lab, rec, "flange")
    print("\n[flange] " + " | ".join(f["explanation"] for f in r["findings"]) + " || "
          + " | ".join(a["text"] for a in r["ambiguous"]))
    first = r["findings"][0]
    assert first["key"] == "payload:arm", [f["key"] for f in r["findings"]]
    assert first["parameters"]["mass"] == pytest.approx(1.2, rel=0.2)
    _halved(r)
    cls = [a for a in r["ambiguous"] if a["written_as"] == "payload:arm"]
    assert cls and "wrist_3_link" in cls[0]["text"], [a["text"] for a in r["ambiguous"]]
    assert "wrist_3_link" in first["explanation"] or "j6" in first["explanation"], first["explanation"]


def test_links_the_motion_cannot_separate_are_written_as_their_class(lab):
    """A heavier forearm with wrists 1 and 2 held still: the forearm and the wrist_1_link carry the same
    torque. The correction is written (one member, the data's combination), the class named, and no
    surrogate (a position ripple, a torque gain) is written instead; the loaded joints' RMSE halves."""
    frozen = {"fourier_amplitude": [1.0, 0.6, 0.8, 0.0, 0.0, 1.5]}
    rec = lab["record"]("forearm_frozen", [{"effect": "link_inertial", "joint": "j3", "parameters": {
        "mass": 2.846 * 1.3, "com": [-0.2422 - 0.03, 0.0, 0.0265]}}], **frozen)
    r = run(lab, rec, "forearm_frozen")
    print("\n[forearm frozen wrists] " + " | ".join(f["explanation"] for f in r["findings"]) + " || "
          + " | ".join(a["text"] for a in r["ambiguous"]))
    links = [f for f in r["findings"] if f["effect"] == "link_inertial"]
    assert links, [f["explanation"] for f in r["findings"]]
    assert not [f for f in r["findings"] if f["effect"] in ("position_ripple", "torque_scale")], \
        [f["explanation"] for f in r["findings"]]
    _halved(r)
    cls = [a for a in r["ambiguous"] if a["written_as"] == links[0]["key"]]
    assert cls and "forearm_link" in cls[0]["text"], [a["text"] for a in r["ambiguous"]]


def test_several_links_at_once_are_one_rigid_body_finding(lab):
    """Upper arm and forearm both off (mass and COM), all joints moving: the whole-arm rigid-body fit is
    the finding, its text states only what its intervals resolve, and every loaded joint's RMSE halves."""
    rec = lab["record"]("two_links", [
        {"effect": "link_inertial", "joint": "j2", "parameters": {"mass": 8.058 * 1.12, "com": [-0.2125 + 0.03, 0.0, 0.11336]}},
        {"effect": "link_inertial", "joint": "j3", "parameters": {"mass": 2.846 * 0.85, "com": [-0.2422 + 0.04, 0.0, 0.0265]}}])
    r = run(lab, rec, "two_links")
    print("\n[two links] " + " | ".join(f["explanation"] for f in r["findings"]))
    inertial = [f for f in r["findings"] if f["effect"] == "link_inertial"]
    assert inertial, [f["explanation"] for f in r["findings"]]
    _halved(r)
    assert not [f for f in r["findings"] if f["effect"] in ("position_ripple", "torque_scale", "payload")], \
        [f["explanation"] for f in r["findings"]]
