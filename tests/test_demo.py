"""The README's main job: build, co-simulate, fmpy simulate and offline agree."""
import json
import subprocess

import numpy as np

from cobot_observer.cli import main


def test_demo_end_to_end(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--build", str(tmp_path / "build")]) == 0
    printed = capsys.readouterr().out
    d = json.loads((tmp_path / "demo" / "demo.json").read_text())
    assert d["cosim"]["detected"] and d["cosim"]["false_alarms"] == 0
    assert d["agreement"]["offline_vs_fmpy_simulate_max_abs"] < 1e-9
    assert d["agreement"]["offline_vs_cosim_max_abs"] < 1e-9
    for f in ("residual_three_ways.png", "cosim/residual_observer.png", "observe/residual.png",
              "recording.csv", "observer_params.json"):
        assert (tmp_path / "demo" / f).is_file()
    assert len(d["fmus"]) == 2
    # the fmpy simulate command is printed with its parameters, and rerunning it reproduces the result
    cmd = d["fmpy_simulate_command"]
    assert cmd in printed and "fmpy simulate" in cmd and "friction_compensation false" in cmd
    rerun = tmp_path / "rerun.csv"
    cp = subprocess.run(cmd.replace(str(tmp_path / "demo" / "fmpy_simulate.csv"), str(rerun)), shell=True,
                        capture_output=True, text=True, timeout=600)
    assert cp.returncode == 0, cp.stderr[-2000:]
    a = np.genfromtxt(rerun, delimiter=",", names=True)
    b = np.genfromtxt(tmp_path / "demo" / "fmpy_simulate.csv", delimiter=",", names=True)
    assert a.dtype.names == b.dtype.names and all(np.array_equal(a[n], b[n], equal_nan=True) for n in a.dtype.names)
