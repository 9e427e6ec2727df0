import numpy as np
import pytest

from arms import planar_2r_analytic
from cobot_observer_core.dynamics import RigidBodyModel, reflected_inertia
from cobot_observer_core.errors import ModelError


def test_matches_analytic_two_link(planar2r):
    dyn = RigidBodyModel(planar2r)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, qd = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2)
        M, CTqd, G = planar_2r_analytic(q, qd)
        np.testing.assert_allclose(dyn.mass_matrix(q), M, atol=1e-12)
        np.testing.assert_allclose(dyn.coriolis_transpose(q, qd), CTqd, atol=1e-12)
        np.testing.assert_allclose(dyn.gravity(q), G, atol=1e-12)


def test_rotor_inertia_on_diagonal_only(planar2r):
    Ir = np.array([0.3, 0.1])
    a, b = RigidBodyModel(planar2r), RigidBodyModel(planar2r, rotor_inertia=Ir)
    q, qd = np.array([0.3, -0.7]), np.array([1.0, 2.0])
    np.testing.assert_allclose(b.mass_matrix(q) - a.mass_matrix(q), np.diag(Ir), atol=1e-14)
    np.testing.assert_allclose(b.coriolis_transpose(q, qd), a.coriolis_transpose(q, qd), atol=1e-14)


def test_momentum_derivative_identity(planar2r):
    """d/dt (M qd) = tau - (C qd + G) + C^T qd - G ... i.e. M_dot = C + C^T (eq. 6)."""
    dyn = RigidBodyModel(planar2r)
    q, qd = np.array([0.4, 1.1]), np.array([0.8, -1.3])
    eps = 1e-6
    Mdot = (dyn.mass_matrix(q + eps * qd) - dyn.mass_matrix(q - eps * qd)) / (2 * eps)
    import pinocchio as pin
    Cqd = pin.nonLinearEffects(dyn.model, dyn.data, q, qd) - dyn.gravity(q)
    np.testing.assert_allclose(Mdot @ qd, Cqd + dyn.coriolis_transpose(q, qd), atol=1e-7)


def test_eq21_reflected_inertia():
    assert reflected_inertia(0.01, 2e-5, 1e-5, 100.0, 4e-6, 50.0) == pytest.approx(0.01 + 3e-5 * 1e4 + 4e-6 * 2500)


def test_bad_urdf_gives_model_error(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(ModelError, match="cannot be parsed"):
        RigidBodyModel(bad)
    with pytest.raises(ModelError, match="not found"):
        RigidBodyModel(tmp_path / "missing.urdf")
    prism = tmp_path / "prism.urdf"
    prism.write_text("""<robot name="p"><link name="a"/><link name="b"><inertial><mass value="1"/>
      <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
      <joint name="s" type="prismatic"><parent link="a"/><child link="b"/><axis xyz="1 0 0"/>
      <limit lower="0" upper="1" velocity="1" effort="1"/></joint></robot>""")
    with pytest.raises(ModelError, match="only revolute") as err:
        RigidBodyModel(prism)
    # named by the joint and its URDF type, not pinocchio's class (JointModelPX)
    assert "joint 's' is a prismatic joint" in str(err.value) and "JointModel" not in str(err.value)
    cont = tmp_path / "cont.urdf"
    cont.write_text(prism.read_text().replace('type="prismatic"', 'type="continuous"'))
    with pytest.raises(ModelError, match="joint 's' is a continuous joint; only revolute"):
        RigidBodyModel(cont)


def test_plant_payload_matches_pinocchio_payload():
    from cobot_observer.build import model_files
    from cobot_observer_core import load_model
    from cobot_observer_core.params import params_from_dict
    from cobot_observer_core.plant import Plant
    urdf, _ = model_files("cobot6r")
    p = params_from_dict({"format": "cobot-observer-params", "version": 1, "effects": [
        {"effect": "payload", "joint": None, "parameters": {"mass": 1.5, "com": [0.02, -0.03, 0.08]}}]}, "t")
    m = load_model(urdf, p)
    plant = Plant(m, friction=False)
    q = np.array([0.3, -0.5, 0.9, 0.2, -0.4, 0.7])
    plant.arm.reset(q)
    np.testing.assert_allclose(plant.arm.mass_matrix(), m.dynamics.mass_matrix(q), atol=1e-12)
    np.testing.assert_allclose(plant.arm.gravity_forces(), m.dynamics.gravity(q), atol=1e-10)
    bare = load_model(urdf).dynamics.gravity(q)
    assert np.abs(m.dynamics.gravity(q) - bare).max() > 1.0   # the payload really changes G


def test_cobot6r_rotor_inertia_is_eq21_of_its_drivetrain():
    import json
    from cobot_observer.build import MODELS_DIR
    from cobot_observer_core.params import load_params
    parts = json.loads((MODELS_DIR / "cobot6r" / "drivetrain.json").read_text())["joints"]
    p = load_params(MODELS_DIR / "cobot6r" / "params.json")
    got = {e.joint: e.parameters["inertia"] for e in p.effects if e.effect == "rotor_inertia"}
    assert set(got) == set(parts) and len(got) == 6
    for joint, d in parts.items():
        assert got[joint] == pytest.approx(reflected_inertia(d["I_reducer"], d["I_motor"], d["I_belt1"],
                                                             d["i_m"], d["I_belt2"], d["i_b"]), rel=1e-9)
