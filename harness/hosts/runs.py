"""What every host run shares: the host error, a run's result, checks of the FMU/SSP and of the
times, a recording as FMU inputs, and a probe FMU for exit checks."""
from __future__ import annotations

import signal
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..build import REPO
from ..errors import UserError


HOSTS = ("ecos", "libcosim")
CACHE = REPO / "build" / "hosts"


class HostError(UserError):
    """A host is missing, misconfigured or failed (one line, CLI exit 2)."""


# -- results --------------------------------------------------------------------------------

@dataclass
class HostRun:
    host: str
    system: str
    returncode: int
    seconds: float
    columns: dict[str, np.ndarray]            # "time" + "var" (FMU) or "instance.var" (SSP/pair)
    command: list[str] = field(default_factory=list)
    stderr: str = ""
    exit_signal: str | None = None            # e.g. "SIGSEGV": the host died (at exit, or earlier)

    @property
    def time(self) -> np.ndarray:
        return self.columns["time"]

    def array(self, base: str, n: int, prefix: str = "") -> np.ndarray:
        return np.column_stack([self.columns[f"{prefix}{base}[{i + 1}]"] for i in range(n)])


def _signal_name(rc: int) -> str | None:
    if rc < 0:
        try:
            return signal.Signals(-rc).name
        except ValueError:
            return f"signal {-rc}"
    if rc > 128 and rc - 128 in {s.value for s in signal.Signals}:
        return signal.Signals(rc - 128).name
    return None


def _model_variables(fmu: Path) -> list:
    from fmpy import read_model_description
    return read_model_description(str(fmu)).modelVariables


def platform_folder() -> str:
    return {"win32": "win64", "darwin": "darwin64"}.get(sys.platform, "linux64")


def _check_fmu_zip(z: zipfile.ZipFile, where: str) -> None:
    """A native host segfaults on an FMU without a binary for this platform: say so first."""
    import re
    names = z.namelist()
    md = z.read("modelDescription.xml").decode(errors="replace") if "modelDescription.xml" in names else ""
    m = re.search(r'<CoSimulation[^>]*modelIdentifier="([^"]+)"', md)
    if not m:
        raise HostError(f"{where}: no co-simulation modelDescription.xml (not an FMI 2 co-simulation FMU)")
    ext = {"win64": ".dll", "darwin64": ".dylib"}.get(platform_folder(), ".so")
    lib = f"binaries/{platform_folder()}/{m.group(1)}{ext}"
    if lib not in z.namelist():
        raise HostError(f"{where}: has no {lib}; the FMU is incomplete, rebuild it")


def _check_system(path: Path) -> str:
    """'fmu' or 'ssp' after checking the archive (and every FMU inside an SSP)."""
    import io
    path = Path(path)
    if not path.is_file():
        raise HostError(f"{path}: not found")
    if path.suffix not in (".fmu", ".ssp"):
        raise HostError(f"{path}: expected an .fmu or .ssp file")
    if not zipfile.is_zipfile(path):
        raise HostError(f"{path}: not a zip archive (corrupt FMU/SSP)")
    with zipfile.ZipFile(path) as z:
        if path.suffix == ".fmu":
            _check_fmu_zip(z, str(path))
        else:
            if "SystemStructure.ssd" not in z.namelist():
                raise HostError(f"{path}: no SystemStructure.ssd (not an SSP)")
            for name in z.namelist():
                if name.endswith(".fmu"):
                    with zipfile.ZipFile(io.BytesIO(z.read(name))) as inner:
                        _check_fmu_zip(inner, f"{path}!{name}")
    return path.suffix[1:]


def _check_times(stop_time: float, step: float) -> int:
    if not (np.isfinite(step) and step > 0):
        raise HostError(f"communication step must be > 0, got {step}")
    if not (np.isfinite(stop_time) and stop_time >= step):
        raise HostError(f"stop time must be >= the step ({step}), got {stop_time}")
    n = int(round(stop_time / step))
    if abs(n * step - stop_time) > 1e-9 * max(1.0, stop_time):
        raise HostError(f"stop time {stop_time} is not a whole number of steps of {step}")
    return n


def recording_inputs(recording, names=("q", "qd", "tau")) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(time, {"q[1]": column, ...}) of a :class:`Recording` for an observer FMU's inputs."""
    cols = {}
    for base in names:
        x = getattr(recording, base)
        for i in range(x.shape[1]):
            cols[f"{base}[{i + 1}]"] = x[:, i]
    return recording.time, cols


def probe_fmu(module: str, cache: Path = CACHE) -> Path:
    """A minimal pythonfmu FMU that imports ``module`` (to see what a host's embedded Python
    can import, and whether the module makes the host die at exit)."""
    import re
    import tempfile
    if not re.fullmatch(r"[A-Za-z_][\w.]*", module):
        raise HostError(f"not a module name: {module!r}")
    name = "Probe_" + re.sub(r"\W", "_", module)
    out = Path(cache) / "probes" / f"{name}.fmu"
    if out.is_file():
        return out
    from pythonfmu.builder import FmuBuilder
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="cobot_probe_") as tmp:
        script = Path(tmp) / f"{name}.py"
        script.write_text(PROBE_SOURCE.format(module=module, name=name))
        FmuBuilder.build_FMU(script, dest=tmp)
        Path(tmp, f"{name}.fmu").replace(out)
    return out


PROBE_SOURCE = """from pythonfmu import Fmi2Causality, Fmi2Slave, Real
import {module}  # noqa: F401


class {name}(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.y = 0.0
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y = current_time
        return True
"""
