"""How the user's shell reaches this project's programs, for the commands a subcommand prints.

A printed hint must run as printed: ``cobot-observer observe ...`` only when the shell's PATH finds
this very program (an activated venv, an installed script), else the path it was started by
(``.venv/bin/cobot-observer ...`` from a shell without the venv on PATH).
"""
from __future__ import annotations

import os
import shlex
import shutil
import sys
from pathlib import Path

NAME = "cobot-observer"


def shell_name(name: str, executable: str | Path) -> str:
    """``name`` when PATH resolves it to ``executable``, else ``executable`` (relative to the
    current folder when inside it), quoted for a POSIX shell."""
    found = shutil.which(name)
    try:
        if found and os.path.samefile(found, executable):
            return name
    except OSError:
        pass
    path = Path(executable)
    if path.is_absolute():
        try:
            path = path.relative_to(Path.cwd())
        except ValueError:
            pass
    text = str(path)
    if os.sep not in text:            # a relative path in the current folder must not be read as a name
        text = os.path.join(".", text)
    return shlex.quote(text)


def program() -> str:
    """The ``cobot-observer`` command as this shell reaches it: the console script that runs now
    (``sys.argv[0]``), else the venv's one next to this Python, else ``python -m cobot_observer.cli``."""
    for candidate in (sys.argv[0] if sys.argv else "", Path(sys.executable).with_name(NAME)):
        if candidate and Path(candidate).name == NAME and Path(candidate).is_file():
            return shell_name(NAME, candidate)
    return f"{shlex.quote(sys.executable)} -m cobot_observer.cli"


def venv_tool(name: str) -> str:
    """A console script installed next to this Python (``fmpy``) as this shell reaches it."""
    return shell_name(name, Path(sys.executable).with_name(name))
