"""Build the CollisionObserver (and ArmPlant) FMUs with pythonfmu.

Each FMU carries its URDF and parameter file in ``resources/model/`` and its
own copy of the core package under a name unique to the build
(``cobot_<kind>_<model>_<hash>_core``), so a host can load several of this
project's FMUs, of different versions or models, in one process.

The observer FMU also carries its compiled step (``resources/kernel/<platform>/``,
core ``observer_kernel.c`` compiled here with the system C compiler). Without a
compiler the FMU is still built and runs the numpy observer (a warning says so).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import warnings
import zipfile
from pathlib import Path

import pythonfmu.builder  # noqa: F401  (import the installed pythonfmu, with its binaries, before any
#                           FMU has run in this process: an FMU's bundled copy has none)

import cobot_observer_core
import cobot_observer_slaves
from cobot_observer_core import ModelError, kernel, load_model
from cobot_observer_core.params import Params, load_params, save_params

REPO = Path(__file__).resolve().parents[1]
MODELS_DIR = REPO / "models"
SLAVES_DIR = Path(cobot_observer_slaves.__file__).parent
CORE_DIR = Path(cobot_observer_core.__file__).parent

KINDS = {
    "observer": ("CollisionObserver", ["numpy", "scipy", "pin"]),
    "plant": ("ArmPlant", ["numpy", "scipy", "pin", "dartpy"]),
}


def bundled_models() -> dict[str, tuple[Path, Path | None]]:
    """name -> (urdf, params) for every folder of models/ with a URDF."""
    out = {}
    if MODELS_DIR.is_dir():
        for d in sorted(MODELS_DIR.iterdir()):
            urdfs = sorted(d.glob("*.urdf")) if d.is_dir() else []
            if urdfs:
                params = d / "params.json"
                out[d.name] = (urdfs[0], params if params.is_file() else None)
    return out


def model_files(name: str) -> tuple[Path, Path | None]:
    models = bundled_models()
    if name not in models:
        raise ModelError(f"no bundled model '{name}' (bundled: {', '.join(models) or 'none'})")
    return models[name]


def c_compiler() -> str | None:
    """$CC, Python's configured compiler, cc or gcc: the first that exists."""
    for cand in (os.environ.get("CC"), (sysconfig.get_config_var("CC") or "").split(" ")[0], "cc", "gcc"):
        if cand and shutil.which(cand):
            return shutil.which(cand)
    return None


def compile_kernel(dest_dir: str | Path) -> Path:
    """Compile the observer's C step into ``dest_dir/<platform>/observer_kernel.so``.

    Raises ModelError (with the compiler's message) if there is no compiler or it fails;
    the library is checked by loading it (ABI and struct layout).
    """
    cc = c_compiler()
    if cc is None:
        raise ModelError("no C compiler found (set CC, or install gcc)")
    out = Path(dest_dir) / kernel.platform_tag() / kernel.LIBRARY_NAME
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [cc, *kernel.CFLAGS, "-o", str(out), str(kernel.SOURCE), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise ModelError(f"compiling {kernel.SOURCE.name} failed: {res.stderr.strip()[:2000]}")
    try:
        kernel.load_library(out)
    except OSError as exc:
        raise ModelError(f"the compiled kernel does not load: {exc}") from None
    return out


def _identifier(s: str) -> str:
    s = re.sub(r"\W", "_", s)
    return s if s and not s[0].isdigit() else f"m_{s}"


def build_fmu(kind: str, urdf: str | Path, params: str | Path | None, out_dir: str | Path,
              name: str | None = None, reuse: bool = False, defaults: dict | None = None) -> Path:
    """Build ``<ClassName>_<name>.fmu`` into ``out_dir``; returns its path.

    ``reuse``: keep builds in ``out_dir/<content hash>/`` and return an existing
    one whose URDF, parameter file and code are unchanged. ``defaults``: FMU
    parameter start values to bake in (a scenario-specific build, e.g. for SSP).
    """
    class_name, requirements = KINDS[kind]
    urdf = Path(urdf)
    p = load_params(params) if params is not None else Params()
    model = load_model(urdf, p)          # fail here, with a clear message, not inside the FMU
    if p.joints is None:
        p.joints = model.joint_names
    name = _identifier(name or urdf.stem)
    identifier = f"{class_name}_{name}"
    digest = hashlib.sha256()
    digest.update(urdf.read_bytes())
    digest.update(json.dumps(p.to_dict(), sort_keys=True).encode())
    digest.update(json.dumps(defaults or {}, sort_keys=True).encode())
    if kind == "observer":      # a build without a compiler must not be reused once there is one
        digest.update(str(c_compiler()).encode())
    core_files = [f for ext in ("py", "c", "h") for f in sorted(CORE_DIR.rglob(f"*.{ext}"))]
    for f in core_files + [SLAVES_DIR / f"{class_name}.py"]:
        digest.update(f.read_bytes())
    module = f"cobot_{kind}_{name}_{digest.hexdigest()[:10]}"
    out_dir = Path(out_dir)
    if reuse:
        out_dir = out_dir / digest.hexdigest()[:10]
        if _complete(out_dir / f"{identifier}.fmu", identifier):
            return out_dir / f"{identifier}.fmu"
    out_dir.mkdir(parents=True, exist_ok=True)
    dest = out_dir / f"{identifier}.fmu"

    from pythonfmu.builder import FmuBuilder

    if not FmuBuilder.has_binary():
        raise ModelError("the installed pythonfmu has no binary for this platform; reinstall pythonfmu")

    with tempfile.TemporaryDirectory(prefix="cobot_build_") as tmp:
        tmp = Path(tmp)
        script = tmp / f"{module}.py"
        shutil.copy2(SLAVES_DIR / f"{class_name}.py", script)
        core = tmp / f"{module}_core"
        shutil.copytree(CORE_DIR, core, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        (tmp / "core_package.txt").write_text(core.name + "\n")
        (tmp / "requirements.txt").write_text("\n".join(requirements) + "\n")
        mdir = tmp / "model"
        mdir.mkdir()
        shutil.copy2(urdf, mdir / "robot.urdf")
        save_params(p, mdir / "params.json")
        if defaults:
            (mdir / "defaults.json").write_text(json.dumps(defaults, indent=2))
        extra = []
        step = "numpy"
        if kind == "observer":
            try:
                compile_kernel(tmp / "kernel")
                extra.append(tmp / "kernel")
                step = "compiled"
            except ModelError as exc:
                warnings.warn(f"{identifier}: the observer runs its numpy step ({exc})", stacklevel=2)
        (mdir / "fmu.json").write_text(json.dumps({
            "model_identifier": identifier, "kind": kind, "model": name,
            "urdf": "robot.urdf", "params": "params.json", "observer_step": step,
            "core_version": cobot_observer_core.__version__}, indent=2))
        partial = out_dir / f".{identifier}.{os.getpid()}.partial.fmu"
        try:
            FmuBuilder.build_FMU(script, dest=partial,
                                 project_files=[core, tmp / "core_package.txt",
                                                tmp / "requirements.txt", mdir, *extra],
                                 canGetAndSetFMUstate=True, canSerializeFMUstate=True)
            if not _complete(partial, identifier):
                raise ModelError(f"building {identifier}: the FMU has no shared library for this platform")
            if kind == "observer":
                with zipfile.ZipFile(partial, "a") as z:
                    z.writestr("documentation/index.html", observer_documentation(model, identifier))
            partial.replace(dest)
        finally:
            for mod in [m for m in sys.modules if m == module or m.startswith(module + "_core")]:
                del sys.modules[mod]
            if str(tmp) in sys.path:
                sys.path.remove(str(tmp))
            partial.unlink(missing_ok=True)
    return dest


def observer_documentation(model, identifier: str) -> str:
    """The FMU's documentation/index.html: detection levels as external torque, detection at rest
    and the blind zone per joint, contact episodes."""
    from html import escape

    from cobot_observer_core import MomentumObserver
    from cobot_observer_core.flags import as_external_torque, blind_zone_at_rest
    obs = MomentumObserver(model)
    s = model.settings
    blind = blind_zone_at_rest(obs.thresholds, obs._margin)
    ext_th, ext_blind = as_external_torque(obs.thresholds, obs.K), as_external_torque(blind, obs.K)
    rows = "".join(f"<tr><td>{escape(j)}</td><td>{obs.thresholds[i]:.3f}</td><td>{obs._margin[i]:.3f}</td>"
                   f"<td>{blind[i]:.3f}</td><td>{obs.K[i]:g}</td><td>{ext_th[i]:.3f}</td>"
                   f"<td>{ext_blind[i]:.3f}</td></tr>"
                   for i, j in enumerate(model.joint_names))
    return f"""<!DOCTYPE html><html><head><meta charset="utf-8"><title>{escape(identifier)}</title></head><body>
<h1>{escape(identifier)}: detection levels, detection at rest</h1>
<p>The parameters <code>threshold</code>, <code>contact_threshold</code> and
<code>standstill_margin</code> are levels of the residual r. In steady state r = K &tau;<sub>ext</sub>
(eq. 13), so a level L of r is reached by an external joint torque of L / K: the columns
"/ K" below are the external torques a user has to compare with a contact.</p>
<p>Collision flags latch: once raised they stay raised while |r| is above the contact threshold and
{s.hold_time:g} s after (parameter hold_time), or until the input <code>acknowledge</code>; a flag
latched when the observer restarts (time went backwards) stays until acknowledged. The outputs
<code>contact_episode[i]</code> are not latched: an episode rises with the collision flag and ends
{s.contact_release_time:g} s (parameter contact_release_time) after |r| falls to its release level:
the contact threshold while the joint moves, the (widened) threshold while it holds a pose
(commanded to rest and not stalled with command inputs, resting without them), so that each touch of
a held pose is its own episode even where friction holds the residual up after the touch.</p>
<p>Fail-safe: <code>fault</code> and every collision flag are asserted before the first processed
sample, for a refused step, for bad inputs (NaN, Inf, absurd), for time that is not finite or does not
advance, and while q, qd and tau stay bit-identical for {s.stale_input_time:g} s or longer (parameter
stale_input_time, 0 = off).</p>
<p>With <code>command_inputs</code> true and <code>q_d</code>, <code>qd_d</code> connected, a joint's
threshold is widened only while it is commanded to rest, not stalled, and within
{s.standstill_command_tolerance:g} rad of its command. Without them, only after
{s.standstill_dwell:g} s at rest without drifting more than {s.standstill_position_tolerance:g} rad.
The widening never exceeds the model's static friction level.</p>
<p><b>Blind zone at rest</b> (no command inputs, after the dwell): a residual up to
threshold + widening is not flagged on a resting joint, i.e. an external torque up to
(threshold + widening) / K; a clamp that neither moves the joint by the position tolerance nor exceeds
this level goes unseen. With command inputs the same holds only for a clamp whose servo error stays
within the command tolerance.</p>
<table border="1"><tr><th>joint</th><th>threshold on r [N·m]</th><th>widening at rest on r [N·m]</th>
<th>blind zone at rest on r [N·m]</th><th>K</th><th>detection level: threshold / K, external torque [N·m]</th>
<th>blind zone at rest / K, external torque [N·m]</th></tr>{rows}</table>
</body></html>
"""


def _complete(fmu: Path, identifier: str) -> bool:
    """An FMU file with its modelDescription and this platform's shared library."""
    if not fmu.is_file():
        return False
    from pythonfmu.osutil import get_lib_extension, get_platform
    try:
        with zipfile.ZipFile(fmu) as z:
            names = set(z.namelist())
    except zipfile.BadZipFile:
        return False
    lib = f"binaries/{get_platform()}/{identifier}.{get_lib_extension()}"
    return "modelDescription.xml" in names and lib in names


def build(model: str | None = None, urdf: str | Path | None = None, params: str | Path | None = None,
          out_dir: str | Path = "build", kinds=("observer", "plant"), progress=None) -> list[Path]:
    """Build FMUs for a bundled model, for a user URDF, or (no arguments) for all bundled models."""
    built = []
    for name, u, p in model_jobs(model, urdf, params):
        for kind in kinds:
            if kind == "plant" and not (SLAVES_DIR / "ArmPlant.py").is_file():
                continue
            built.append(build_fmu(kind, u, p, out_dir, name))
            if progress:
                progress(built[-1])
    return built


def model_jobs(model: str | None = None, urdf: str | Path | None = None,
               params: str | Path | None = None) -> list[tuple[str, Path, Path | None]]:
    """(name, urdf, params) to build: a bundled model, a user URDF, or (neither) every bundled model."""
    if urdf is not None:
        jobs = [(Path(urdf).stem, Path(urdf), params)]
    elif model is not None:
        u, p = model_files(model)
        jobs = [(model, u, params if params is not None else p)]
    else:
        jobs = [(n, u, p) for n, (u, p) in bundled_models().items()]
        if not jobs:
            raise ModelError(f"no bundled models found in {MODELS_DIR}")
    return jobs
