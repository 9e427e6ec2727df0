"""Build the native CollisionObserver FMU: ``CollisionObserver_<model>_native.fmu``.

The archive (FMI 2.0 co-simulation):

    modelDescription.xml          the pythonfmu FMU's variables (generate.observer_variables), with
                                  <SourceFiles> listing the compilation units
    binaries/<platform>/<id>.so   compiled here (cc/gcc; -O2, no FMA contraction, no fast-math)
    sources/                      every C file and header it is built from + buildDescription.xml
                                  (FMI 2.0.4 style), so an importer on another platform compiles it
    documentation/index.html      detection at rest and the blind zone (as the pythonfmu FMU's), and
                                  how to compile the sources
    resources/model/              the URDF and parameter file it was generated from (not read at run
                                  time: everything is in the generated C)

Nothing in it needs Python: the binary links only libc and libm.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import cobot_observer_core
from cobot_observer_core import ModelError, kernel, load_model
from cobot_observer_core.fmi import patch_model_description
from cobot_observer_core.params import Params, load_params, save_params

from ..build import _identifier, c_compiler, observer_documentation
from . import generate

C_DIR = Path(__file__).resolve().parent / "c"
CORE_C = [kernel.SOURCE, kernel.SOURCE.with_suffix(".h")]
#: compilation units, in the order given to the compiler and listed in <SourceFiles>
UNITS = ["fmi2_observer.c", "observer_kernel.c", "cobs_dynamics.c", "cobs_model.c"]
CFLAGS = ["-O2", "-std=c99", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math",
          "-fvisibility=hidden"]
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
DESCRIPTION = ("Generalised-momentum collision observer with Stribeck+Fourier friction and rotor-inertia "
               "compensation; inputs q, qd, tau; outputs residual r and flags (native C build: no Python "
               "needed)")


def fmi_headers_dir() -> Path:
    """The FMI 2.0 headers that ship with fmpy (``fmpy/c-code``)."""
    import fmpy
    d = Path(fmpy.__file__).parent / "c-code"
    if not all((d / h).is_file() for h in FMI_HEADERS):
        raise ModelError(f"the FMI 2.0 headers are missing from {d} (reinstall fmpy)")
    return d


def platform_folder() -> tuple[str, str]:
    """(FMI binaries folder, library suffix) of this machine."""
    if sys.platform.startswith("linux"):
        return "linux64", ".so"
    if sys.platform == "darwin":
        return "darwin64", ".dylib"
    if sys.platform == "win32":
        return "win64", ".dll"
    raise ModelError(f"no FMI platform folder for {sys.platform}")


def native_identifier(name: str, trivial: bool = False) -> str:
    return f"CollisionObserver{'Trivial' if trivial else ''}_{_identifier(name)}_native"


def build_description(identifier: str) -> str:
    files = "\n".join(f'      <SourceFile name="{u}"/>' for u in UNITS)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiBuildDescription fmiVersion="2.0">
  <BuildConfiguration modelIdentifier="{identifier}">
    <SourceFileSet language="C99">
{files}
    </SourceFileSet>
    <Library name="m"/>
  </BuildConfiguration>
</fmiBuildDescription>
"""


def model_description(identifier: str, guid: str, variables: generate.Variables) -> str:
    root = ET.Element("fmiModelDescription", {
        "fmiVersion": "2.0", "modelName": identifier, "guid": guid,
        "generationTool": f"cobot-observer {cobot_observer_core.__version__} (native C build)",
        "variableNamingConvention": "structured", "description": DESCRIPTION, "author": "cobot-observer"})
    cs = ET.SubElement(root, "CoSimulation", {
        "modelIdentifier": identifier, "needsExecutionTool": "false",
        "canHandleVariableCommunicationStepSize": "true", "canInterpolateInputs": "false",
        "maxOutputDerivativeOrder": "0", "canRunAsynchronuously": "false",
        "canBeInstantiatedOnlyOncePerProcess": "false", "canNotUseMemoryManagementFunctions": "true",
        "canGetAndSetFMUstate": "true", "canSerializeFMUstate": "true",
        "providesDirectionalDerivative": "false"})
    sf = ET.SubElement(cs, "SourceFiles")
    for u in UNITS:
        ET.SubElement(sf, "File", name=u)
    cats = ET.SubElement(root, "LogCategories")
    for status in ("Warning", "Discard", "Error", "Fatal"):
        ET.SubElement(cats, "Category", name=f"logStatus{status}",
                      description=f"Log messages with fmi2{status} status.")
    ET.SubElement(cats, "Category", name="logAll", description="Log all messages.")
    mv = ET.SubElement(root, "ModelVariables")
    for vr, v in enumerate(variables.info):
        attrs = {"name": v.name, "valueReference": str(vr)}
        if v.description:
            attrs["description"] = v.description
        attrs.update(causality=v.causality, variability=v.variability)
        sv = ET.SubElement(mv, "ScalarVariable", attrs)
        ET.SubElement(sv, {"real": "Real", "boolean": "Boolean", "integer": "Integer"}[v.kind])
    ET.SubElement(root, "ModelStructure")
    table = type("Table", (), {"info": variables.info})()
    deps = {i: [] for i, v in enumerate(variables.info) if v.causality == "output"}
    patch_model_description(root, table, deps)
    ET.indent(root, "\t")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def compile_sources(sources: Path, out: Path, trivial: bool = False) -> Path:
    """Compile ``sources/`` into the FMU's shared library ``out``; ModelError with the compiler's message."""
    cc = c_compiler()
    if cc is None:
        raise ModelError("the native observer FMU needs a C compiler (set CC, or install gcc)")
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [cc, *CFLAGS, *(["-DCOBS_TRIVIAL"] if trivial else []), "-I", str(sources), "-o", str(out),
           *(str(sources / u) for u in UNITS), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise ModelError(f"compiling the native observer FMU failed: {res.stderr.strip()[:2000]}")
    return out


def build_native_fmu(urdf: str | Path, params: str | Path | Params | None, out_dir: str | Path,
                     name: str | None = None, defaults: dict | None = None, trivial: bool = False,
                     reuse: bool = False) -> Path:
    """Build ``CollisionObserver_<name>_native.fmu`` into ``out_dir``; returns its path.

    ``trivial``: the benchmark's floor, ``CollisionObserverTrivial_<name>_native.fmu`` (the same
    interface and C layer, a doStep that does nothing). ``reuse``: keep builds in
    ``out_dir/<content hash>/`` and return an unchanged one.
    """
    urdf = Path(urdf)
    p = params if isinstance(params, Params) else (load_params(params) if params is not None else Params())
    model = load_model(urdf, p)
    if p.joints is None:
        p.joints = model.joint_names
    generate.check_native_model(model)
    name = _identifier(name or urdf.stem)
    identifier = native_identifier(name, trivial)
    digest = hashlib.sha256()
    digest.update(urdf.read_bytes())
    digest.update(json.dumps(p.to_dict(), sort_keys=True).encode())
    digest.update(json.dumps(defaults or {}, sort_keys=True).encode())
    digest.update(identifier.encode())
    core = Path(cobot_observer_core.__file__).parent
    for f in sorted(C_DIR.glob("*")) + sorted(core.glob("*.py")) + CORE_C + sorted(Path(__file__).parent.glob("*.py")):
        digest.update(f.read_bytes())
    guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, "cobot-observer-native:" + digest.hexdigest())) + "}"
    out_dir = Path(out_dir)
    if reuse:
        out_dir = out_dir / digest.hexdigest()[:10]
    dest = out_dir / f"{identifier}.fmu"
    folder, suffix = platform_folder()
    if reuse and dest.is_file():
        return dest
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="cobot_native_") as tmp:
        root = Path(tmp) / "fmu"
        src = root / "sources"
        src.mkdir(parents=True)
        for f in list(C_DIR.glob("*.c")) + list(C_DIR.glob("*.h")) + CORE_C:
            shutil.copy2(f, src / f.name)
        hdr = fmi_headers_dir()
        for h in FMI_HEADERS:
            shutil.copy2(hdr / h, src / h)
        variables = generate.generate(src, identifier, guid, urdf, p, model, defaults)
        (src / "buildDescription.xml").write_text(build_description(identifier))
        compile_sources(src, root / "binaries" / folder / f"{identifier}{suffix}", trivial)
        (root / "modelDescription.xml").write_text(model_description(identifier, guid, variables))
        mdir = root / "resources" / "model"
        mdir.mkdir(parents=True)
        shutil.copy2(urdf, mdir / "robot.urdf")
        save_params(p, mdir / "params.json")
        if defaults:
            (mdir / "defaults.json").write_text(json.dumps(defaults, indent=2))
        doc = root / "documentation"
        doc.mkdir()
        html = observer_documentation(model, identifier).replace(
            "</body>", NATIVE_DOC.format(identifier=identifier) + "</body>")
        (doc / "index.html").write_text(html)
        partial = out_dir / f".{identifier}.{os.getpid()}.partial.fmu"
        try:
            with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
                for f in sorted(root.rglob("*")):
                    if f.is_file():
                        z.write(f, f.relative_to(root).as_posix())
            partial.replace(dest)
        finally:
            partial.unlink(missing_ok=True)
    return dest


NATIVE_DOC = """<h2>Native build</h2>
<p>This FMU runs without Python: <code>binaries/</code> holds the observer compiled for this platform;
<code>sources/</code> holds every C file it is built from (listed in <code>modelDescription.xml</code>'s
<code>SourceFiles</code> and in <code>sources/buildDescription.xml</code>). To build it elsewhere:
<code>cc -O2 -std=c99 -fPIC -shared -ffp-contract=off -fvisibility=hidden -Isources -o
{identifier}.so sources/fmi2_observer.c sources/observer_kernel.c sources/cobs_dynamics.c
sources/cobs_model.c -lm</code> (MSVC: <code>cl /O2 /fp:precise /LD ...</code>), or let the importer do it
(fmpy: <code>fmpy compile</code>; OpenModelica and Simulink compile FMUs from sources, see the
project's docs/native_fmu.md).</p>
"""


def build_native(model: str | None = None, urdf: str | Path | None = None, params: str | Path | None = None,
                 out_dir: str | Path = "build", progress=None) -> list[Path]:
    """``cobot-observer build --native``: the native observer FMU of a bundled model, of a user URDF,
    or (neither) of every bundled model."""
    from ..build import model_jobs
    built = []
    for name, u, p in model_jobs(model, urdf, params):
        built.append(build_native_fmu(u, p, out_dir, name))
        if progress:
            progress(built[-1])
    return built


def compile_dynamics_library(urdf: str | Path, params, dest_dir: str | Path) -> Path:
    """The generated model terms alone as a shared library with visible symbols (``COBS_DYN``,
    ``cobs_kinematics``, ``cobs_terms``, ``cobs_point_jacobian``, ``cobs_force_estimate``): the tests
    compare them with pinocchio through ctypes."""
    urdf = Path(urdf)
    p = params if isinstance(params, Params) else (load_params(params) if params is not None else Params())
    model = load_model(urdf, p)
    dest = Path(dest_dir)
    dest.mkdir(parents=True, exist_ok=True)
    generate.generate(dest, "dynamics", "{0}", urdf, p, model)
    shutil.copy2(C_DIR / "cobs_native.h", dest / "cobs_native.h")
    tag = hashlib.sha256((dest / "cobs_model.c").read_bytes()).hexdigest()[:10]
    out = dest / f"cobs_dynamics_{tag}.so"         # a new name per model: dlopen caches by path
    cc = c_compiler()
    if cc is None:
        raise ModelError("no C compiler found (set CC, or install gcc)")
    cmd = [cc, *[f for f in CFLAGS if f != "-fvisibility=hidden"], "-I", str(dest), "-o", str(out),
           str(C_DIR / "cobs_dynamics.c"), str(dest / "cobs_model.c"), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise ModelError(f"compiling the model terms failed: {res.stderr.strip()[:2000]}")
    return out
