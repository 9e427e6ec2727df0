"""The commands a subcommand prints run as printed from the user's shell (issue 27, Build 2):
``cobot-observer`` by name only when PATH finds this very program, else by the path it was started by."""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from cobot_observer.invocation import program, shell_name, venv_tool
from test_cli import _rec

VENV_BIN = Path(sys.executable).parent
EXE = VENV_BIN / "cobot-observer"
BARE_PATH = "/usr/local/bin:/usr/bin:/bin"          # a shell without the venv on PATH

needs_script = pytest.mark.skipif(not EXE.is_file(),
                                  reason="console script not installed next to the interpreter")


def test_program_is_the_name_only_when_path_finds_this_program(monkeypatch, tmp_path):
    monkeypatch.setattr(sys, "argv", [str(EXE)])
    monkeypatch.setenv("PATH", f"{VENV_BIN}{os.pathsep}{BARE_PATH}")
    assert program() == "cobot-observer" and venv_tool("fmpy") == "fmpy"
    monkeypatch.setenv("PATH", BARE_PATH)
    monkeypatch.chdir(tmp_path)
    assert program() == shlex.quote(str(EXE))                        # outside the cwd: absolute
    monkeypatch.chdir(VENV_BIN.parent.parent)
    # as .venv/bin/cobot-observer is typed there
    assert program() == shlex.quote(str(EXE.relative_to(VENV_BIN.parent.parent)))
    # another cobot-observer first on PATH is not this one: the path, not the name
    other = tmp_path / "bin"
    other.mkdir()
    (other / "cobot-observer").write_text("#!/bin/sh\nexit 9\n")
    (other / "cobot-observer").chmod(0o755)
    monkeypatch.setenv("PATH", f"{other}{os.pathsep}{VENV_BIN}")
    assert program() != "cobot-observer" and program().endswith("bin/cobot-observer")
    # in a folder, a bare file name would be looked up on PATH: ./name
    assert shell_name("nothing-on-path-xyz", "tool") == "./tool"


@needs_script
@pytest.mark.parametrize("path", [BARE_PATH, f"{VENV_BIN}{os.pathsep}{BARE_PATH}"],
                         ids=["no-venv", "venv-on-path"])
def test_observe_next_hint_runs_as_printed(tmp_path, planar2r, path):
    """observe on an untuned model names the next commands; each runs from the same shell."""
    rec = _rec(tmp_path / "r.csv")
    env = dict(os.environ, PATH=path)
    cmd = f"{shlex.quote(str(EXE))} observe --urdf {shlex.quote(str(planar2r))} r.csv --out o --no-plot"
    cp = subprocess.run(["bash", "-c", cmd], cwd=tmp_path, env=env, capture_output=True, text=True,
                        timeout=120)
    assert cp.returncode == 0, cp.stderr
    line = next(ln for ln in cp.stdout.splitlines() if "next: " in ln)
    progs = re.findall(r"(\S+) (identify|diagnose|calibrate) \(", line.split("next: ", 1)[1])
    assert [p[1] for p in progs] == ["identify", "diagnose", "calibrate"], line
    expected = "cobot-observer" if str(VENV_BIN) in path else str(EXE)
    assert {p[0] for p in progs} == {expected}, line
    for prog, sub in progs:
        run = subprocess.run(["bash", "-c", f"{prog} {sub} --help"], cwd=tmp_path, env=env,
                             capture_output=True, text=True, timeout=60)
        assert run.returncode == 0 and "usage:" in run.stdout, (prog, sub, run.stderr)
    assert rec.is_file()


def test_diagnose_next_steps_name_the_program_as_the_shell_reaches_it(monkeypatch, tmp_path):
    from cobot_observer.diagnosis.report import next_step_commands
    result = {"out": "out dir", "urdf": "arm.urdf", "data": {"validate": [], "fit": ["rec.csv"]}}
    monkeypatch.setattr(sys, "argv", [str(EXE)])
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PATH", BARE_PATH)
    cmds = next_step_commands(result)
    assert all(shlex.split(c)[0] == str(EXE) for c in cmds), cmds
    assert shlex.split(cmds[0])[1:] == ["observe", "--urdf", "arm.urdf", "--params", "out dir/params.json",
                                        "rec.csv", "--out", "out dir/observe"]
    monkeypatch.setenv("PATH", f"{VENV_BIN}{os.pathsep}{BARE_PATH}")
    assert all(c.startswith("cobot-observer ") for c in next_step_commands(result))
