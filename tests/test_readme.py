"""The README's "Fresh machine" section, run as written, so that it cannot drift from what works.

The fenced ``bash`` blocks of the section are parsed, not copied: the system packages must be the
ones ``.ci/run`` installs, the main job's command line is run (its ``.venv/bin/...`` programs are
this test's environment; creating a venv and installing are checked, not redone: that is what
``.ci/run`` does), the test command is run with ``--collect-only``, the demo's printed lines and the
``fmpy simulate`` line the README gives must be what the demo prints.
"""
from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent


def section(title: str) -> str:
    text = (REPO / "README.md").read_text(encoding="utf-8")
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## )", text, re.S | re.M)
    assert m, f"README has no section '## {title}'"
    return m.group(1)


def blocks(text: str, lang: str) -> list[str]:
    """The fenced blocks whose opening fence names ``lang`` ("" = no language)."""
    out, cur, open_lang = [], None, None
    for line in text.splitlines():
        if line.startswith("```"):
            if cur is None:
                cur, open_lang = [], line[3:].strip()
            else:
                if open_lang == lang:
                    out.append("\n".join(cur).strip())
                cur = None
        elif cur is not None:
            cur.append(line)
    return out


FRESH = section("Fresh machine")
SHELL = blocks(FRESH, "bash")


def _commands(block: str) -> list[list[str]]:
    """A shell line split at ``&&`` into argument lists."""
    return [shlex.split(part) for part in block.split("&&")]


def _block_with(word: str) -> str:
    found = [b for b in SHELL if word in b]
    assert found, f"no bash block with {word!r} in the README's Fresh machine section"
    return found[0]


def _local(argv: list[str]) -> list[str]:
    """``.venv/bin/x`` -> this environment's x (the README is written for the repository root)."""
    return [str(VENV_BIN / Path(a).name) if a.startswith(".venv/bin/") else a for a in argv]


def test_system_packages_are_the_ones_ci_installs():
    cmds = _commands(_block_with("apt-get install"))
    assert cmds[0] == ["apt-get", "update"], cmds          # unattended: fresh package lists, no prompt
    apt = next(c for c in cmds if "install" in c)
    assert "-y" in apt, apt
    listed = {a for a in apt[apt.index("install") + 1:] if not a.startswith("-")}
    ci = (REPO / ".ci" / "run").read_text()
    needed = set(re.findall(r"need\+=\(([^)]*)\)", ci))
    ci_packages = {p for group in needed for p in group.split()}
    assert ci_packages and ci_packages <= listed, (ci_packages, listed)
    assert {"python3-venv", "gcc", "libc6-dev", "libtbb12"} <= listed
    assert "../shared/data" in FRESH and "tests/conftest.py" in FRESH


def test_install_commands_are_valid_here():
    venv, pip, *_ = _commands(_block_with("pip install"))
    assert venv[:3] == ["python3", "-m", "venv"]
    assert subprocess.run([sys.executable, "-m", "venv", "--help"], capture_output=True).returncode == 0
    assert pip[0] == ".venv/bin/pip" and pip[1] == "install", pip
    # the tested versions: the same constraints file .ci/run installs with
    assert pip[2:4] == ["-c", "constraints.txt"] and (REPO / "constraints.txt").is_file(), pip
    assert "-c constraints.txt" in (REPO / ".ci" / "run").read_text()
    pins = [ln for ln in (REPO / "constraints.txt").read_text().splitlines() if ln and not ln.startswith("#")]
    assert pins and all(re.fullmatch(r"[A-Za-z0-9_.\-]+==[^\s]+", ln) for ln in pins), pins[:5]
    assert pip[4] == "-e", pip
    extra = re.fullmatch(r"\.\[(\w+)\]", pip[5])
    assert extra, pip
    pyproject = (REPO / "pyproject.toml").read_text()
    assert re.search(rf"^{extra.group(1)} = \[", pyproject, re.M), f"no [{extra.group(1)}] extra in pyproject.toml"


def test_test_command_collects(tmp_path):
    (cmd,) = _commands(_block_with("pytest"))
    assert cmd[:3] == [".venv/bin/python", "-m", "pytest"], cmd
    cp = subprocess.run(_local(cmd) + ["--collect-only", "-p", "no:cacheprovider"], cwd=REPO,
                        capture_output=True, text=True, timeout=600)
    assert cp.returncode == 0, cp.stdout[-3000:] + cp.stderr[-3000:]
    assert re.search(r"^\d+ tests? collected", cp.stdout.splitlines()[-1]), cp.stdout[-500:]
    assert "error" not in cp.stdout.splitlines()[-1].lower()


def _normalise(line: str, where: Path) -> str:
    """The demo's paths (run in ``where``) and this venv written as the README writes them."""
    return (line.replace(str(VENV_BIN / "fmpy"), ".venv/bin/fmpy").replace(f"{where}/", "")
            .replace(str(where), "."))


def test_main_job_runs_as_written_and_prints_what_the_readme_says(tmp_path):
    cmds = _commands(_block_with("cobot-observer demo"))
    demo = [c for c in cmds if c and c[0].endswith("cobot-observer")]
    assert len(demo) == 1 and demo[0][1] == "demo", cmds
    cp = subprocess.run(_local(demo[0]), cwd=tmp_path, capture_output=True, text=True, timeout=1200)
    assert cp.returncode == 0, cp.stderr[-3000:]
    out = demo[0][demo[0].index("--out") + 1]
    assert (tmp_path / out / "residual_three_ways.png").is_file()
    printed = cp.stdout.splitlines()
    # every line of the README's "prints, e.g." block starts a printed line (numbers may differ)
    example = [b for b in blocks(FRESH, "") if "co-simulation:" in b]
    assert example, "no 'prints, e.g.' block"
    for line in example[0].splitlines():
        head = re.split(r"[=0-9]", line, maxsplit=1)[0]
        assert any(p.startswith(head) for p in printed), (head, printed)
    # the fmpy simulate line the README gives is the one the demo ran
    cmd = json.loads((tmp_path / out / "demo.json").read_text())["fmpy_simulate_command"]
    readme_line = _block_with("fmpy simulate")
    assert _normalise(cmd, tmp_path) == readme_line, (_normalise(cmd, tmp_path), readme_line)


@pytest.mark.parametrize("title", ["Fresh machine"])
def test_section_has_the_blocks_the_tests_read(title):
    assert len(SHELL) >= 4, SHELL
