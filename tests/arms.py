"""Small test arms (URDF text) and a reference simulator (pinocchio ABA + RK4)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

G0 = 9.81

#: One entry of every registered effect on the UR10e's joints (parameter-file form).
EVERY_EFFECT = [
    {"effect": "coulomb_friction", "joint": "shoulder_pan_joint", "parameters": {"fc": 2.0}},
    {"effect": "viscous_friction", "joint": "shoulder_lift_joint", "parameters": {"fv": 2.0}},
    {"effect": "stribeck_friction", "joint": "shoulder_lift_joint",
     "parameters": {"fs_minus_fc": 1.0, "vs": 0.1}},
    {"effect": "position_ripple", "joint": "wrist_3_joint",
     "parameters": {"b1": .1, "b2": .2, "b3": .3, "b4": .4}},
    {"effect": "stribeck_fourier", "joint": "elbow_joint", "parameters": {
        f"{k}{s}": v for s in ("_pos", "_neg") for k, v in zip("abcdefgh", [1, .5, .3, 10, .1, .2, .1, .05])}},
    {"effect": "rotor_inertia", "joint": "elbow_joint", "parameters": {"inertia": 0.2}},
    {"effect": "payload", "joint": None, "parameters": {"mass": 2.0, "com": [0, 0, 0.05]}},
    {"effect": "link_inertial", "joint": "elbow_joint", "parameters": {"mass": 4.3, "com": [0.0, 0.01, 0.3]}},
    {"effect": "torque_offset", "joint": "wrist_1_joint", "parameters": {"offset": 0.5}},
    {"effect": "torque_scale", "joint": "wrist_2_joint", "parameters": {"scale": 1.1}},
    {"effect": "time_delay", "joint": None, "parameters": {"delay": 0.003}},
    # sensing errors (sensing.py): the observer's numpy step corrects them (Effect.compiled False); a
    # negative delay is the measured motion lagging the torque
    {"effect": "time_delay", "joint": "wrist_3_joint", "parameters": {"delay": -0.002}},
    {"effect": "joint_offset", "joint": "shoulder_lift_joint", "parameters": {"offset": 0.01}},
    {"effect": "joint_compliance", "joint": "elbow_joint", "parameters": {"stiffness": 5000.0}},
    {"effect": "torque_lag", "joint": None, "parameters": {"time_constant": 0.005}},
    # friction of the joint torque and of time: the observer's numpy step only (Effect.compiled False)
    {"effect": "load_dependent_friction", "joint": "elbow_joint", "parameters": {"mu": 0.03}},
    {"effect": "friction_drift", "joint": "wrist_1_joint",
     "parameters": {"fc_start": 1.5, "fc_end": 0.5, "time_constant": 1.0}},
    # a payload put down during the recording (half of the 2 kg payload above): the numpy step only
    {"effect": "payload_change", "joint": None, "parameters": {"mass": -1.0, "com": [0, 0, 0.05], "time": 1.5}},
    # plant-only: load_model accepts it, the observer (and its compiled kernel) never evaluates it
    {"effect": "lugre_friction", "joint": "wrist_2_joint",
     "parameters": {"fc": 1.0, "fs": 1.4, "vs": 0.05, "sigma0": 7000.0, "sigma1": 50.0, "fv": 0.5}},
    # plant-only as well: motor/gear cogging at 50 periods per joint turn
    {"effect": "cogging_torque", "joint": "wrist_3_joint", "parameters": {"amplitude": 0.3, "periods": 50.0, "phase": 0.0}},
]


def _link(name, m, lc, I):
    return f"""
  <link name="{name}">
    <inertial><origin xyz="{lc} 0 0"/><mass value="{m}"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="{I}" iyz="0" izz="{I}"/></inertial>
  </link>"""


def planar_2r_urdf(path: Path, m1=2.0, l1=0.5, lc1=0.25, I1=0.04, m2=1.5, lc2=0.2, I2=0.02,
                   friction=0.0, damping=0.0) -> Path:
    """Planar 2R in the x-z plane, axes along y, gravity along -z."""
    text = f"""<?xml version="1.0"?>
<robot name="planar2r">
  <link name="base"/>{_link("link1", m1, lc1, I1)}{_link("link2", m2, lc2, I2)}
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-6.3" upper="6.3" velocity="5" effort="200"/>
    <dynamics friction="{friction}" damping="{damping}"/></joint>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/>
    <origin xyz="{l1} 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-6.3" upper="6.3" velocity="5" effort="200"/></joint>
  <joint name="tip_joint" type="fixed"><parent link="link2"/><child link="tip"/>
    <origin xyz="0.4 0 0"/></joint>
</robot>"""
    Path(path).write_text(text)
    return Path(path)


def planar_2r_analytic(q, qd, m1=2.0, l1=0.5, lc1=0.25, I1=0.04, m2=1.5, lc2=0.2, I2=0.02, g=G0):
    """Textbook M, C^T qd, G of the arm above (angle from +x towards -z)."""
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    M = np.array([[m1 * lc1 ** 2 + I1 + m2 * (l1 ** 2 + lc2 ** 2 + 2 * l1 * lc2 * c2) + I2,
                   m2 * (lc2 ** 2 + l1 * lc2 * c2) + I2],
                  [m2 * (lc2 ** 2 + l1 * lc2 * c2) + I2, m2 * lc2 ** 2 + I2]])
    h = -m2 * l1 * lc2 * s2
    CTqd = np.array([0.0, h * qd[0] * (qd[0] + qd[1])])
    Gv = np.array([-(m1 * lc1 + m2 * l1) * g * np.cos(q[0]) - m2 * lc2 * g * np.cos(q[0] + q[1]),
                   -m2 * lc2 * g * np.cos(q[0] + q[1])])
    return M, CTqd, Gv


def pendulum_urdf(path: Path, m=1.0, lc=0.3, I=0.01) -> Path:
    text = f"""<?xml version="1.0"?>
<robot name="pendulum">
  <link name="base"/>{_link("arm", m, lc, I)}
  <joint name="hinge" type="revolute"><parent link="base"/><child link="arm"/>
    <axis xyz="0 1 0"/><limit lower="-6.3" upper="6.3" velocity="10" effort="100"/></joint>
</robot>"""
    Path(path).write_text(text)
    return Path(path)


def simulate(urdf: Path, t_end: float, sample_dt: float, tau_drive, tau_ext=None, friction=None,
             rotor_inertia=None, q0=None, sim_dt=1e-4):
    """RK4 of M qdd + C qd + G + tau_f = tau + tau_ext; returns samples (t, q, qd, tau)."""
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    n = model.nv
    Ir = np.zeros(n) if rotor_inertia is None else np.asarray(rotor_inertia, float)

    def acc(t, q, qd):
        tau = tau_drive(t, q, qd)
        f = tau.copy()
        if tau_ext is not None:
            f += tau_ext(t, q, qd)
        if friction is not None:
            f -= friction(q, qd)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T + np.diag(Ir)
        nle = pin.nonLinearEffects(model, data, q, qd)
        return np.linalg.solve(M, f - nle), tau

    q = np.zeros(n) if q0 is None else np.array(q0, float)
    qd = np.zeros(n)
    steps = int(round(sample_dt / sim_dt))
    N = int(round(t_end / sample_dt)) + 1
    T, Q, QD, TAU = [], [], [], []
    t = 0.0
    for k in range(N):
        T.append(t); Q.append(q.copy()); QD.append(qd.copy()); TAU.append(tau_drive(t, q, qd))
        for _ in range(steps):
            h = sim_dt
            a1, _ = acc(t, q, qd)
            a2, _ = acc(t + h / 2, q + h / 2 * qd, qd + h / 2 * a1)
            a3, _ = acc(t + h / 2, q + h / 2 * (qd + h / 2 * a1), qd + h / 2 * a2)
            a4, _ = acc(t + h, q + h * (qd + h / 2 * a2), qd + h * a3)
            q = q + h * (qd + h / 6 * (a1 + a2 + a3))
            qd = qd + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
            t += h
        t = (k + 1) * sample_dt
    return np.array(T), np.array(Q), np.array(QD), np.array(TAU)
