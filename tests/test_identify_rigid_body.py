"""``identify --rigid-body``: every link's inertial, friction and rotor inertia at once (issue 22, item 3).

The ArmPlant's truth: the upper arm 12 % heavier with its COM 3 cm out, the forearm 15 % lighter with its COM
4 cm in, Coulomb friction on j2 and viscous friction on j3; identified against the nominal cobot6r. The motion
identifies base parameters, not single masses: the test compares the base parameters the tool reports with
the same combinations of the truth.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from cobot_observer.cli import main
from cobot_observer_core import inertials as li
from cobot_observer_core import load_model
from test_diagnose import lab  # noqa: F401  (the module-scoped plant-recording fixture)

UPPER = {"mass": 8.058 * 1.12, "com": [-0.2125 + 0.03, 0.0, 0.11336]}
FORE = {"mass": 2.846 * 0.85, "com": [-0.2422 + 0.04, 0.0, 0.0265]}
TRUTH = [{"effect": "link_inertial", "joint": "j2", "parameters": UPPER},
         {"effect": "link_inertial", "joint": "j3", "parameters": FORE},
         {"effect": "coulomb_friction", "joint": "j2", "parameters": {"fc": 1.0}},
         {"effect": "viscous_friction", "joint": "j3", "parameters": {"fv": 0.5}}]


def test_rigid_body_identification_finds_the_base_parameters_and_friction(lab, tmp_path, capsys):
    from cobot_observer.diagnosis.library import Context
    from cobot_observer.diagnosis.rigid_body import ArmInertials
    from cobot_observer.diagnosis.signals import Options, make_dataset
    from cobot_observer.recording import read_recording

    rec = lab["record"]("rigid_body_ident", TRUTH)
    out = tmp_path / "rb"
    rc = main(["identify", "--rigid-body", "--urdf", str(lab["urdf"]), "--params", str(lab["nominal"]), str(rec),
               "--out", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "base parameters:" in text and "held-out RMSE" in text
    s = json.loads((out / "summary.json").read_text())
    print("\n[rigid body] " + (out / "report.md").read_text().split("## Links")[0][-1500:])
    fx = s["joint_effects"]
    assert fx["j2"]["coulomb_friction"]["fc"] == pytest.approx(1.0, rel=0.2)
    assert fx["j3"]["viscous_friction"]["fv"] == pytest.approx(0.5, rel=0.2)
    for j in ("j2", "j3"):                      # the loaded joints come down to a few times the noise
        before, after = s["rmse_held_out"]["nominal"][j], s["rmse_held_out"]["identified"][j]
        assert after <= 0.1 * before, (j, before, after)
    # the base parameters: the truth's change through the tool's own base-parameter map
    ds = make_dataset([read_recording(rec, 6)], [], 6, Options())
    arm = ArmInertials("link_inertial", None, Context(ds, load_model(lab["urdf"], lab["nominal"])))
    bp = arm.base_parameters()
    pi_true = arm.pi0.copy()
    for k, (j, p) in enumerate((("j2", UPPER), ("j3", FORE))):
        i = [x.joint_name for x in arm.links].index(j)
        I = li.urdf_link_inertial(lab["urdf"], j).inertia
        pi_true[10 * i:10 * i + 10] = li.dynamic_params(p["mass"], p["com"], I)
    db_true = bp["A"] @ (pi_true - arm.pi0)
    first_moment = np.array([bp["names"][k].startswith("m·c") for k in bp["independent"]])
    big = np.flatnonzero(first_moment & (np.abs(db_true) > 0.02))   # the first moments the changes move (kg·m)
    assert len(big) >= 2
    found = {b["expression"]: b for b in s["base_parameter_changes"]["resolved"]}
    for i in big:
        name = bp["names"][bp["independent"][i]]
        match = [b for e, b in found.items() if e.startswith(name)]
        assert match, (name, list(found))
        assert match[0]["change"] == pytest.approx(db_true[i], rel=0.15), (name, match[0], db_true[i])
    # the written parameter file is a model every tool loads
    m = load_model(lab["urdf"], out / "params.json")
    assert 1 in m.link_inertials and 2 in m.link_inertials
