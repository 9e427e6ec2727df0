"""Atomic outputs: stage everything in a temporary folder, move it in only on success."""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np


@contextmanager
def staged_output(out_dir: str | Path) -> Iterator[Path]:
    """Yield a staging folder; on success its files replace those in ``out_dir``.

    On any exception nothing in ``out_dir`` is created or changed.
    """
    out_dir = Path(out_dir)
    check_output_dir(out_dir)         # the commands check this before computing; library callers here
    parent = out_dir.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".partial", dir=parent))
    try:
        yield stage
        out_dir.mkdir(parents=True, exist_ok=True)
        for src in sorted(stage.rglob("*")):
            rel = src.relative_to(stage)
            dst = out_dir / rel
            if src.is_dir():
                dst.mkdir(parents=True, exist_ok=True)
            else:
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(src, dst)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if np.isfinite(x) else None
    return x


def write_json(path: Path, obj) -> None:
    Path(path).write_text(json.dumps(_jsonable(obj), indent=2) + "\n")


def _writable_ancestor(path: Path) -> tuple[Path, bool]:
    """The nearest existing ancestor of ``path`` and whether new entries can be created in it."""
    p = path.absolute()
    while not p.exists():
        p = p.parent
    return p, p.is_dir() and os.access(p, os.W_OK | os.X_OK)


def check_output_dir(out_dir: str | Path, flag: str = "--out") -> None:
    """Raise :class:`UserError` unless ``out_dir`` is (or can become) a writable folder.

    Called before a command computes anything: an existing file in the way, a file
    among its parents or a folder without write permission is one clear error.
    """
    from .errors import UserError

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UserError(f"{flag} {out} exists and is a file, not a folder; give a folder path "
                        "(or remove the file)")
    base, ok = _writable_ancestor(out)
    if not base.is_dir():
        raise UserError(f"{flag} {out}: {base} is a file, so no folder can be made below it")
    if not ok or (out.is_dir() and not os.access(out, os.W_OK | os.X_OK)):
        raise UserError(f"{flag} {out}: no permission to write in {out if out.is_dir() else base}")


def check_output_file(path: str | Path, flag: str = "--out") -> None:
    """Raise :class:`UserError` unless ``path`` can be written as a file."""
    from .errors import UserError

    out = Path(path)
    if out.is_dir():
        raise UserError(f"{flag} {out} is a folder; give the path of the file to write")
    base, ok = _writable_ancestor(out.parent)
    if not base.is_dir():
        raise UserError(f"{flag} {out}: {base} is a file, so {out} cannot be made below it")
    if not ok or (out.exists() and not os.access(out, os.W_OK)):
        raise UserError(f"{flag} {out}: no permission to write it")
