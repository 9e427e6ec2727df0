"""Loading a URDF into DART for :class:`~.dart_arm.DartArm`: validation, geometry stripped,
DART's C++ warnings captured, fixed root and zero default inertia.

* ``prepare_urdf`` drops ``<visual>``/``<collision>`` (the plant needs no
  geometry, and unresolvable mesh URIs make DartLoader fail) and rejects
  movable joints that are not revolute.
* ``load_skeleton`` parses with ``dartpy.utils.DartLoader`` using a FIXED root
  joint and a *zero* default inertia for links without ``<inertial>`` (DART's
  default is 1 kg with identity inertia, which would change the dynamics).
"""
from __future__ import annotations

import os
import re
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import dartpy as dart
import numpy as np

__all__ = ["capture_stderr_fd", "load_skeleton", "prepare_urdf", "vec3"]

_REVOLUTE_TYPES = ("revolute", "continuous")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


@contextmanager
def capture_stderr_fd() -> Iterator[list[str]]:
    """Redirect OS-level stderr (DART's C++ warnings) into a list of lines."""
    out: list[str] = []
    try:
        fd = 2
        saved = os.dup(fd)
    except OSError:  # no usable stderr: nothing to capture
        yield out
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        try:
            os.dup2(tmp.fileno(), fd)
            yield out
        finally:
            os.dup2(saved, fd)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read().decode("utf-8", errors="replace")
            out.extend(_ANSI.sub("", line).strip() for line in text.splitlines() if line.strip())


def prepare_urdf(urdf_text: bytes | str, source: str) -> tuple[str, list[str]]:
    """Validate the URDF; return (text without geometry, movable joint names).

    ``<visual>``/``<collision>`` elements are dropped (the plant needs no
    geometry, and unresolvable mesh URIs make DartLoader fail).  Raises
    ValueError for unparseable XML or movable joints that are not revolute.
    """
    try:
        root = ET.fromstring(urdf_text)
    except ET.ParseError as exc:
        raise ValueError(f"URDF {source!r} is not valid XML: {exc}") from exc
    if root.tag != "robot":
        raise ValueError(f"URDF {source!r}: root element is <{root.tag}>, expected <robot>")
    for link in root.findall("link"):
        for geom in link.findall("visual") + link.findall("collision"):
            link.remove(geom)
    movable: list[str] = []
    bad: list[str] = []
    for joint in root.findall("joint"):  # direct children only (not <transmission>)
        name = joint.get("name", "?")
        jtype = joint.get("type")
        if jtype == "fixed":
            continue
        if jtype in _REVOLUTE_TYPES:
            if joint.find("mimic") is not None:
                bad.append(f"{name} (mimic)")
            movable.append(name)
        else:
            bad.append(f"{name} ({jtype})")
    if bad:
        raise ValueError(
            f"URDF {source!r}: only revolute/continuous (non-mimic) movable joints are "
            f"supported; offending joints: {', '.join(bad)}"
        )
    if not movable:
        raise ValueError(f"URDF {source!r} has no revolute joints")
    return ET.tostring(root, encoding="unicode"), movable


def vec3(x: np.ndarray | list[float] | tuple[float, ...], what: str) -> np.ndarray:
    """Return ``x`` as a finite float64 array of shape (3,)."""
    a = np.array(x, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be 3 finite numbers, got {x!r}")
    return a


def load_skeleton(text: str, path: Path) -> dart.dynamics.Skeleton:
    """Parse URDF text with DartLoader (fixed root, zero default inertia)."""
    zero = dart.dynamics.Inertia()
    loader = dart.utils.DartLoader()
    with capture_stderr_fd() as log:
        zero.setMass(0.0)
        zero.setMoment(np.zeros((3, 3)))  # DART warns; intended
        loader.setOptions(
            dart.utils.DartLoaderOptions(
                defaultRootJointType=dart.utils.DartLoaderRootJointType.FIXED,
                defaultInertia=zero,
            )
        )
        base = dart.common.Uri(str(path.resolve()))
        skel = loader.parseSkeletonString(text, base)
    if skel is None:
        useful = [ln for ln in log if "Inertia" not in ln and "zero mass" not in ln]
        msg = " | ".join(useful[-6:]) or "unknown DART error"
        raise ValueError(f"DART could not parse URDF {str(path)!r}: {msg}")
    return skel
