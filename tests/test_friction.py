import numpy as np
import pytest

from cobot_observer_core import effects as fx
from cobot_observer_core import friction as fr


def test_eq17_equals_eq14_16_on_each_branch():
    rng = np.random.default_rng(0)
    q = rng.uniform(-3, 3, 500)
    qd = rng.uniform(0.02, 2.0, 500)
    fc, fs, vs, fv = 1.3, 2.1, 0.3, 0.8
    B = (0.2, -0.4, 0.15, 0.05)
    for s in (+1, -1):
        v = s * qd
        ref = fr.stribeck_fourier_eq16(q, v, fc, fs, vs, fv, *B)
        eq17 = fr.stribeck_fourier_eq17(q, v, a=fv, b=s * fc, c=s * (fs - fc), d=1 / vs ** 2,
                                        e=B[0], f=B[1], g=B[2], h=B[3])
        np.testing.assert_allclose(eq17, ref, rtol=1e-12, atol=1e-12)


def test_effect_blend_is_continuous_and_exact_outside_band():
    spec = fx.EFFECTS["stribeck_fourier"]
    p = {f"{k}_pos": v for k, v in zip("abcdefgh", [1.0, 0.5, 0.3, 4.0, 0.1, 0.2, 0.0, 0.1])}
    p.update({f"{k}_neg": v for k, v in zip("abcdefgh", [1.2, -0.6, -0.2, 3.0, 0.0, 0.3, 0.1, 0.0])})
    band = 0.01
    q = 0.7
    qd = np.linspace(-0.05, 0.05, 20001)
    tau = spec.torque(q, qd, p, band)
    assert np.max(np.abs(np.diff(tau))) < 1e-3          # no jump at zero
    out = np.abs(qd) >= band
    pos = fr.stribeck_fourier_eq17(q, qd, *[p[k + "_pos"] for k in "abcdefgh"])
    neg = fr.stribeck_fourier_eq17(q, qd, *[p[k + "_neg"] for k in "abcdefgh"])
    expect = np.where(qd > 0, pos, neg)
    np.testing.assert_allclose(tau[out], expect[out], rtol=1e-12)


def test_coulomb_viscous_and_symmetric_params():
    qd = np.array([-1.0, -0.005, 0.0, 0.005, 1.0])
    got = fx.EFFECTS["coulomb_friction"].torque(0.0, qd, {"fc": 2.0}, 0.01) \
        + fx.EFFECTS["viscous_friction"].torque(0.0, qd, {"fv": 0.5}, 0.01)
    np.testing.assert_allclose(got, fr.coulomb_viscous(qd, 2.0, 0.5, 0.01))
    # inside the zero-velocity band both branches fade to 0 at rest, viscous included:
    # (fc + fv |qd|) * qd/band at |qd| = band/2 -> 0.5 * (2 + 0.5 * 0.005)
    np.testing.assert_allclose(got, [-2.5, -1.00125, 0.0, 1.00125, 2.5])


def test_regressor_reproduces_linear_part():
    spec = fx.EFFECTS["stribeck_fourier"]
    rng = np.random.default_rng(3)
    q = rng.uniform(-3, 3, (300, 1))
    qd = rng.uniform(-1, 1, (300, 1))
    p = {f"{k}{s}": rng.normal() for k in "abcefgh" for s in ("_pos", "_neg")}
    p["d_pos"], p["d_neg"] = 2.0, 3.0
    ctx = fx.RegressorContext(q=q, qd=qd)
    cols = spec.regressor(ctx, 0, p)
    assert "d_pos" not in cols and len(cols) == 14
    lin = sum(p[k] * c for k, c in cols.items())
    np.testing.assert_allclose(lin, spec.torque(q[:, 0], qd[:, 0], p), atol=1e-12)


@pytest.mark.parametrize("name", sorted(fx.EFFECTS))
def test_every_effect_validates_its_defaults(name):
    spec = fx.EFFECTS[name]
    vals = dict(spec.default)
    if name == "payload":
        vals = {"mass": 1.0, "com": [0, 0, 0.05]}
    if name == "link_inertial":          # no neutral value: it replaces a link's inertial
        vals = {"mass": 1.0, "com": [0, 0, 0.05], "inertia": [0.01, 0, 0, 0.01, 0, 0.01]}
    assert spec.validate(vals, "test")


def test_compiled_arm_friction_equals_effect_by_effect(ur10e_urdf):
    from cobot_observer_core import load_model
    from cobot_observer_core.params import params_from_dict
    rng = np.random.default_rng(5)
    names = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint"]
    effects = [
        {"effect": "coulomb_friction", "joint": names[0], "parameters": {"fc_pos": 2.0, "fc_neg": 1.5}},
        {"effect": "viscous_friction", "joint": names[0], "parameters": {"fv": 0.7}},
        {"effect": "stribeck_friction", "joint": names[0], "parameters": {"fs_minus_fc": 0.8, "vs": 0.05}},
        {"effect": "position_ripple", "joint": names[1], "parameters": {"b1": .2, "b2": -.1, "b3": .3, "b4": .05}},
        {"effect": "stribeck_fourier", "joint": names[1], "parameters": {
            f"{k}{s}": rng.normal() for k in "abcefgh" for s in ("_pos", "_neg")} | {"d_pos": 3.0, "d_neg": 1.0}},
        {"effect": "stribeck_friction", "joint": names[1], "parameters": {"fs_minus_fc": 0.4, "vs": 0.2}},
    ]
    m = load_model(ur10e_urdf, params_from_dict({"format": "cobot-observer-params", "version": 1,
                                                 "effects": effects}, "t"))
    q = rng.uniform(-3, 3, (400, 6))
    qd = rng.normal(size=(400, 6)) * 0.2
    np.testing.assert_allclose(m.friction_torque(q, qd), m.friction_torque_by_effect(q, qd), atol=1e-12)
    np.testing.assert_allclose(m.friction_torque(q[7], qd[7]), m.friction_torque_by_effect(q[7], qd[7]),
                               atol=1e-12)
    assert np.abs(m.friction_torque(q, qd)[:, :2]).max() > 0.5
