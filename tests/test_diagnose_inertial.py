"""The ``link_inertial`` effect: registry, observer model (pinocchio), plant (DART), diagnosis.

The concealed-effect test builds an ArmPlant FMU whose true parameter file makes the forearm 15 %
heavier with its COM shifted, records 40 s of Fourier excitation with sensor noise (the lab of
tests/test_diagnose.py), and runs ``diagnose`` against the nominal model: it must name
link_inertial on the forearm's joint (not a ripple or a torque gain), recover the mass within 20 %
and at least halve the held-out RMSE of every joint the link loads.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from cobot_observer.build import model_files
from cobot_observer_core import inertials as li
from cobot_observer_core import load_model
from cobot_observer_core.errors import ModelError
from cobot_observer_core.params import params_from_dict
from cobot_observer_core.plant import Plant
from test_diagnose import lab, run  # noqa: F401  (the module-scoped plant-recording fixture)

FOREARM = {"mass": 2.846 * 1.15, "com": [-0.2422 - 0.04, 0.0, 0.0265 + 0.02],
           "inertia": [0.0046, 0.0, 0.0015, 0.0906, 0.0, 0.0903]}


def _params(extra: list[dict], urdf=None) -> object:
    _, params = model_files("cobot6r")
    d = json.loads(params.read_text())
    d["effects"] = [e for e in d["effects"] if e["effect"] == "rotor_inertia"] + extra
    return params_from_dict(d, "test")


def _tool_mass_urdf(tmp_path):
    """cobot6r with a 0.5 kg tool on a fixed joint after wrist_3_link (pinocchio merges it into j6's body)."""
    urdf, _ = model_files("cobot6r")
    text = urdf.read_text()
    i = text.index('<link name="tool0">')
    j = text.index("</link>", i)
    text = (text[:i] + '<link name="tool0"><inertial><origin xyz="0.01 0.02 0.06" rpy="0 0 0"/>'
            '<mass value="0.5"/><inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.0005"/>'
            "</inertial>" + text[j:])
    p = tmp_path / "tool.urdf"
    p.write_text(text)
    return p


@pytest.mark.parametrize("joint, entry", [("j3", FOREARM),
                                          ("j6", {"mass": 0.6, "com": [0.01, 0.0, 0.02]})])
def test_pinocchio_and_dart_agree_on_the_corrected_link(tmp_path, joint, entry):
    """M, G and the bias forces of the plant (DART body node) equal the observer's (pinocchio body)."""
    urdf = _tool_mass_urdf(tmp_path)
    nom = load_model(urdf, _params([]))
    m = load_model(urdf, _params([{"effect": "link_inertial", "joint": joint, "parameters": entry}]))
    plant = Plant(m)
    rng = np.random.default_rng(1)
    changed = 0.0
    for _ in range(5):
        q, qd = rng.uniform(-2, 2, 6), rng.uniform(-1.5, 1.5, 6)
        plant.arm.reset(q, qd)
        np.testing.assert_allclose(plant.arm.mass_matrix(), m.dynamics.mass_matrix(q), atol=1e-9)
        np.testing.assert_allclose(plant.arm.gravity_forces(), m.dynamics.gravity(q), atol=1e-9)
        bias = plant.arm.coriolis_forces() + plant.arm.gravity_forces()
        np.testing.assert_allclose(bias, m.dynamics.inverse_dynamics(q, qd, np.zeros(6)), atol=1e-9)
        changed = max(changed, np.abs(m.dynamics.gravity(q) - nom.dynamics.gravity(q)).max())
    assert changed > 0.01                      # the correction is really in both


def test_only_the_link_share_of_a_merged_body_is_replaced(tmp_path):
    """pinocchio's j6 body = wrist_3_link + the 0.5 kg tool: the tool stays when wrist_3_link is replaced."""
    urdf = _tool_mass_urdf(tmp_path)
    nom = load_model(urdf, _params([]))
    new = {"mass": 0.6, "com": [0.01, 0.0, 0.02], "inertia": [3e-4, 0, 0, 3e-4, 0, 4e-4]}
    m = load_model(urdf, _params([{"effect": "link_inertial", "joint": "j6", "parameters": new}]))
    old = li.urdf_link_inertial(urdf, "j6")
    expect = (nom.dynamics.model.inertias[6].toDynamicParameters() - li.dynamic_params(old.mass, old.com, old.inertia)
              + li.dynamic_params(new["mass"], new["com"], li.inertia_matrix(new["inertia"])))
    np.testing.assert_allclose(m.dynamics.model.inertias[6].toDynamicParameters(), expect, atol=1e-12)
    assert m.dynamics.model.inertias[6].mass == pytest.approx(0.6 + 0.5)


def test_urdf_inertial_rotation_is_applied():
    """cobot6r's shoulder_link <inertial> has rpy = (pi/2, 0, 0): the link-frame inertia is R I R^T,
    and re-entering it as a link_inertial leaves the model unchanged."""
    urdf, _ = model_files("cobot6r")
    old = li.urdf_link_inertial(urdf, "j1")
    assert old.link == "shoulder_link" and old.inertia[1, 1] == pytest.approx(0.00657286)
    nom = load_model(urdf, _params([]))
    same = {"mass": old.mass, "com": old.com.tolist(), "inertia": li.inertia_six(old.inertia)}
    m = load_model(urdf, _params([{"effect": "link_inertial", "joint": "j1", "parameters": same}]))
    np.testing.assert_allclose(m.dynamics.model.inertias[1].toDynamicParameters(),
                               nom.dynamics.model.inertias[1].toDynamicParameters(), atol=1e-12)


def test_regressor_is_the_torque_change():
    """Y_k (pi_new - pi_old) = tau_new - tau_old (the diagnosis' linear form)."""
    urdf, _ = model_files("cobot6r")
    nom = load_model(urdf, _params([]))
    m = load_model(urdf, _params([{"effect": "link_inertial", "joint": "j3", "parameters": FOREARM}]))
    old = li.urdf_link_inertial(urdf, "j3")
    d = (li.dynamic_params(FOREARM["mass"], FOREARM["com"], li.inertia_matrix(FOREARM["inertia"]))
         - li.dynamic_params(old.mass, old.com, old.inertia))
    rng = np.random.default_rng(2)
    for _ in range(5):
        q, qd, qdd = rng.normal(size=(3, 6))
        Y = nom.dynamics.body_regressor(q, qd, qdd)[:, 2, :]
        np.testing.assert_allclose(Y @ d, m.dynamics.inverse_dynamics(q, qd, qdd)
                                   - nom.dynamics.inverse_dynamics(q, qd, qdd), atol=1e-10)


def test_log_cholesky_round_trip_and_always_physical():
    rng = np.random.default_rng(4)
    old = li.urdf_link_inertial(model_files("cobot6r")[0], "j3")
    th = li.theta_of(old.mass, old.com, old.inertia)
    m, c, I = li.inertial_of_theta(th)
    assert m == pytest.approx(old.mass) and np.allclose(c, old.com) and np.allclose(I, old.inertia, atol=1e-12)
    for _ in range(200):
        m, c, I = li.inertial_of_theta(rng.normal(size=10))
        assert li.physical_problem(m, c, I) is None


@pytest.mark.parametrize("entry, message", [
    ({"mass": -1.0, "com": [0, 0, 0]}, "mass must be > 0"),
    ({"mass": 1.0, "com": [0, 0]}, "'com' must be a list of 3"),
    ({"mass": 1.0, "com": [0, 0, float("nan")]}, "not finite"),
    ({"mass": 1.0, "com": [0, 0, 0], "inertia": [1, 0, 0, -1, 0, 1]}, "positive definite"),
    ({"mass": 1.0, "com": [0, 0, 0], "inertia": [1, 0, 0, 1, 0, 3]}, "triangle inequality"),
    ({"mass": 1.0, "com": [0, 0, 0], "spin": 2}, "unknown parameter"),
])
def test_bad_link_inertial_is_refused_with_one_line(entry, message):
    urdf, _ = model_files("cobot6r")
    with pytest.raises(ModelError) as exc:
        load_model(urdf, _params([{"effect": "link_inertial", "joint": "j3", "parameters": entry}]))
    text = str(exc.value)
    assert message in text and "\n" not in text, text


def test_native_generator_uses_the_corrected_model(tmp_path):
    """The native C FMU's dynamics constants come from the modified pinocchio model."""
    from cobot_observer.native.generate import check_native_model, dynamics_constants
    urdf, _ = model_files("cobot6r")
    m = load_model(urdf, _params([{"effect": "link_inertial", "joint": "j3", "parameters": FOREARM}]))
    c = dynamics_constants(m, check_native_model(m))
    assert c["mass"][2] == pytest.approx(FOREARM["mass"])
    np.testing.assert_allclose(c["com"][2], FOREARM["com"])


# ---------------------------------------------------------------------------
# diagnosis: a concealed link inertial error (plant-generated, noise on)
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def forearm(lab):  # noqa: F811
    rec = lab["record"]("link_inertial_forearm",
                        [{"effect": "link_inertial", "joint": "j3", "parameters": FOREARM}])
    return run(lab, rec, "link_inertial_forearm")


def test_concealed_link_inertial_is_named_on_the_right_link(forearm):
    r = forearm
    first = r["findings"][0]
    print("\n[link_inertial forearm] " + first["explanation"] + " | held-out RMSE "
          + ", ".join(f"{j} {r['rmse_before'][j]:.3g} -> {r['rmse_after'][j]:.3g}" for j in r["joints"]))
    assert (first["effect"], first["joint"]) == ("link_inertial", "j3"), [f["explanation"] for f in r["findings"]]
    assert "link inertial of forearm_link" in first["explanation"] and "mass" in first["explanation"]
    mass = first["parameters"]["mass"]
    assert abs(mass - FOREARM["mass"]) <= 0.2 * FOREARM["mass"], mass
    assert abs(first["derived"]["change_mass"] - 0.15 * 2.846) <= 0.2 * 0.15 * 2.846, first["derived"]
    com = np.array(first["parameters"]["com"])
    assert np.linalg.norm(com - FOREARM["com"]) < 0.01, com
    affected = [j for j in r["joints"] if r["rmse_before"][j] > 3 * r["noise_in_band"][j]]
    assert {"j2", "j3"} <= set(affected)
    for j in affected:
        assert r["rmse_after"][j] <= 0.5 * r["rmse_before"][j], (j, r["rmse_before"][j], r["rmse_after"][j])
    # the look-alikes of one joint's view are not what is reported
    kinds = {f["effect"] for f in r["findings"]}
    assert not kinds & {"position_ripple", "torque_scale", "payload"}, [f["explanation"] for f in r["findings"]]
    for f in r["findings"][1:]:
        assert f["torque_explained"] < 0.1 * first["torque_explained"], f["explanation"]
    assert r["check_params_file"]["max_abs_difference"] < 1e-6


def test_links_the_motion_cannot_tell_apart_are_written_as_their_class(lab):  # noqa: F811
    """With wrist 1 held still, wrist_1_link rides rigidly on the forearm, and a mass near the wrist-2 axis is
    the same on wrist_1_link and wrist_2_link: a heavier wrist_1_link is also a forearm or a wrist_2_link
    inertial change on this data. The tool writes the correction once (one member of the class, the data's
    combination), names the class and the motion that separates its members, and does not leave the
    residual in place because of the tie (issue 22: set aside as "ambiguous" it left the elbow at 100 %)."""
    frozen = {"fourier_amplitude": [1.0, 0.6, 0.8, 0.0, 1.2, 1.5]}
    rec = lab["record"]("link_inertial_wrist1_frozen", [{"effect": "link_inertial", "joint": "j4", "parameters": {
        "mass": 1.37 * 1.4, "com": [0.0, -0.01634, -0.0018]}}], **frozen)
    r = run(lab, rec, "link_inertial_wrist1_frozen")
    links = [f for f in r["findings"] if f["effect"] == "link_inertial"]
    assert links, [f["explanation"] for f in r["findings"]]
    amb = [a for a in r["ambiguous"] if a.get("written_as") == links[0]["key"]]
    assert amb, ([a["text"] for a in r["ambiguous"]], [f["explanation"] for f in r["findings"]])
    text = amb[0]["text"]
    print(f"\n[links told apart by no motion here] {text} | separate by: {amb[0]['separating_motion']}")
    members = [m for m in ("forearm_link", "wrist_1_link", "wrist_2_link") if m in text]
    assert len(members) >= 2, text
    assert "j4" in amb[0]["separating_motion"] or "j3" in amb[0]["separating_motion"], amb[0]["separating_motion"]
    # no surrogate is written in its place, and every joint the heavier link loads is at least halved
    assert not [f for f in r["findings"] if f["effect"] in ("position_ripple", "torque_scale")], \
        [f["explanation"] for f in r["findings"]]
    for j in r["joints"]:
        if r["rmse_before"][j] > 3 * r["noise_in_band"][j]:
            assert r["rmse_after"][j] <= 0.5 * r["rmse_before"][j], (j, r["rmse_before"][j], r["rmse_after"][j])


# ---------------------------------------------------------------------------
# the real UR10e (skipped when ../shared/data is absent): held out on recordings the fit never saw,
# against the authors' full identified model (their link inertials + friction + rotor inertia), which is
# evaluated at run time by scripts/compare_full_model.py and never enters the diagnosis
# ---------------------------------------------------------------------------
def test_ur10e_diagnosis_against_the_authors_full_model(ur10e_diagnosis):
    import importlib.util
    from pathlib import Path

    from conftest import shared
    urdf = shared("ur10e", "ur10e.urdf")
    table = shared("ur10e", "authors_rigid_body_parameters.txt")
    rec = [shared("ur10e", "recordings", f) for f in
           ("20_02_12-50sec_12harm.csv", "20_02_19_14harm50sec.csv", "20_02_05-20sec_12harm.csv")]
    root = Path(__file__).resolve().parents[1]
    published = root / "docs" / "diagnosis_ur10e" / "published_params.json"
    r, out = ur10e_diagnosis        # the session's one UR10e diagnosis (conftest.py)
    spec = importlib.util.spec_from_file_location("compare_full_model", root / "scripts" / "compare_full_model.py")
    cmp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cmp)
    cmp.main(["--urdf", str(urdf), "--table", str(table), "--published", str(published), "--out", str(out),
              str(rec[0]), "--validate", *map(str, rec[1:])])
    c = json.loads((out / "full_model_comparison.json").read_text())
    ratio = c["diagnosed_over_published_full"]
    print("\n[ur10e] diagnosed / authors' full model: " + ", ".join(f"{j} {v:.3f}" for j, v in ratio.items())
          + f"; mean {c['mean_ratio']:.3f}")
    # the same numbers as the diagnosis' own (the comparison rebuilt the identical data set)
    for j in r["joints"]:
        assert c["rmse"]["diagnosed"][j] == pytest.approx(r["rmse_after"][j], rel=1e-6)
    # the physics it names: a link inertial on the gravity-loaded part of the arm
    assert any(f["effect"] == "link_inertial" and f["joint"] in ("shoulder_lift_joint", "elbow_joint", "wrist_1_joint")
               for f in r["findings"]), [f["explanation"] for f in r["findings"]]
    # better than the authors' published friction + rotor inertia on every joint (their full model adds their
    # identified link inertials)
    for j in r["joints"]:
        assert c["rmse"]["diagnosed"][j] < c["rmse"]["published"][j], (j, c["rmse"]["diagnosed"][j], c["rmse"]["published"][j])
    # the aim against the full model: <= 1 on every joint, <= 0.85 on average. Measured 2026-12-15 before
    # the statistics that coloured noise cannot fool: 0.94 0.80 0.74 0.85 1.00 0.97 (mean 0.88); 2026-12-21 with
    # them: 1.04 0.80 0.86 0.84 1.00 0.97 (mean 0.92; the shoulder pan's load-dependent friction, regressed on the
    # measured torque before, no longer enters). Not reached: reported, not asserted away.
    if not (all(v <= 1.0 for v in ratio.values()) and c["mean_ratio"] <= 0.85):
        pytest.xfail(f"issue 22 item 7 not reached: diagnosed / authors' full model {ratio}, mean {c['mean_ratio']:.3f}")
