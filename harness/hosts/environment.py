"""What a native host needs to run this project's FMUs: libpython preloaded, the venv's bin first
on PATH, optionally the pyinit shim, the glibc malloc tunable; and a host run in a fresh process."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

from .runs import CACHE, HostError


SHIM_SOURCE = r"""
/* cobot-observer pyinit shim: initialise Python before any pythonfmu FMU loads.
 * pythonfmu then sees Py_IsInitialized() and never runs Py_Finalize from its
 * library destructor at process exit (where it crashes once extension modules
 * with C++ statics, e.g. scipy.interpolate, are loaded). */
#include <Python.h>
__attribute__((constructor)) static void cobot_observer_pyinit(void) {
    if (!Py_IsInitialized()) {
        Py_InitializeEx(0);      /* 0: leave the host's signal handlers alone */
        PyEval_SaveThread();     /* release the GIL; FMU calls take it with PyGILState_Ensure */
    }
}
"""


def env_bin_dir() -> Path:
    """The folder holding this environment's ``python`` (venv ``bin``; ``Scripts`` on Windows)."""
    return Path(sys.executable).resolve().parent if os.name == "nt" else Path(sys.prefix) / "bin"


def libpython_path() -> Path:
    """The shared libpython of the running interpreter (what a native host must preload)."""
    if os.name == "nt":
        dll = Path(sys.base_prefix) / f"python{sys.version_info.major}{sys.version_info.minor}.dll"
        return dll
    cfg = sysconfig.get_config_var
    names = [cfg("INSTSONAME"), cfg("LDLIBRARY"),
             f"libpython{sys.version_info.major}.{sys.version_info.minor}.so.1.0"]
    dirs = [cfg("LIBDIR"), str(Path(cfg("LIBDIR") or "") / (cfg("MULTIARCH") or "")),
            str(Path(sys.base_prefix) / "lib")]
    for d in dirs:
        for n in names:
            if d and n and n.endswith((".so", ".so.1.0", ".dylib")) and (Path(d) / n).is_file():
                return Path(d) / n
    raise HostError(f"no shared libpython found for {sys.executable} (looked for {names} in {dirs}); "
                    "native hosts need a Python built with --enable-shared "
                    f"(Debian: apt-get install libpython{sys.version_info.major}.{sys.version_info.minor})")


def pyinit_shim(cache: Path = CACHE, compiler: str | None = None) -> Path | None:
    """Build (once) the pyinit shim for this interpreter; None where no C compiler or Python.h."""
    if os.name == "nt":
        return None
    cc = compiler or os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    include = Path(sysconfig.get_paths()["include"])
    if not cc or not (include / "Python.h").is_file():
        return None
    import hashlib
    lib = libpython_path()
    key = hashlib.sha256(f"{lib}\n{cc}\n{SHIM_SOURCE}".encode()).hexdigest()[:10]
    out = Path(cache) / f"pyinit-{sys.implementation.cache_tag}-{key}" / "libpyinit.so"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    src = out.with_suffix(".c")
    src.write_text(SHIM_SOURCE)
    tmp = out.with_name(f".libpyinit.{os.getpid()}.so")
    cp = subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", str(tmp), str(src), f"-I{include}",
                         str(lib), f"-Wl,-rpath,{lib.parent}"], capture_output=True, text=True)
    if cp.returncode != 0:
        tmp.unlink(missing_ok=True)
        return None
    tmp.replace(out)
    return out


#: glibc malloc tunable that makes the exit-time writes into freed memory (pythonfmu's
#: finalizePythonInterpreter, scipy._uarray's teardown; docs/interop.md) land in tcache chunks,
#: where they are harmless. 65535: glibc's maximum tcache count.
EXIT_SAFE_TUNABLE = "glibc.malloc.tcache_count=65535"


def exit_safe_env(base: dict | None = None) -> dict[str, str]:
    """``base`` (default os.environ) with :data:`EXIT_SAFE_TUNABLE` added to GLIBC_TUNABLES on
    Linux (a tcache_count the user set stays)."""
    env = dict(os.environ if base is None else base)
    if not sys.platform.startswith("linux"):
        return env
    tunables = env.get("GLIBC_TUNABLES", "")
    if "glibc.malloc.tcache_count" not in tunables:
        env["GLIBC_TUNABLES"] = f"{tunables}:{EXIT_SAFE_TUNABLE}" if tunables else EXIT_SAFE_TUNABLE
    return env


def native_env(base: dict | None = None, shim: bool = True, tunable: bool = True) -> dict[str, str]:
    """``base`` (default os.environ) plus what a native host needs to run this project's FMUs."""
    env = dict(os.environ if base is None else base)
    if tunable:
        env = exit_safe_env(env)
    first = [str(env_bin_dir())]
    if os.name == "nt":   # the FMU's DLL imports python3.dll: the base installation must be on PATH too
        first.append(str(Path(sys.base_prefix)))
    path = [p for p in env.get("PATH", "").split(os.pathsep) if p and p not in first]
    env["PATH"] = os.pathsep.join(first + path)
    env.pop("PYTHONHOME", None)          # would override the prefix found through PATH
    if sys.platform.startswith("linux"):
        pre = pyinit_shim() if shim else None
        preload = [str(pre or libpython_path())]
        rest = [p for p in env.get("LD_PRELOAD", "").split() if p not in preload]
        env["LD_PRELOAD"] = " ".join(preload + rest)
    elif sys.platform == "darwin":
        env["DYLD_INSERT_LIBRARIES"] = str(libpython_path())
    return env


def env_changes(shim: bool = True, tunable: bool = True) -> dict[str, str]:
    """The variables a native host needs (PATH; on Linux LD_PRELOAD and GLIBC_TUNABLES), as
    :func:`native_env` sets them."""
    env = native_env(shim=shim, tunable=tunable)
    keys = ["PATH", "LD_PRELOAD", "DYLD_INSERT_LIBRARIES", "GLIBC_TUNABLES"]
    return {k: env[k] for k in keys if k in env}


def shell_lines(changes: dict[str, str], shell: str = "sh") -> list[str]:
    """The changes as shell statements (sh: export, powershell: $env:, cmd: set)."""
    def q(v: str) -> str:
        return "'" + v.replace("'", "'\"'\"'") + "'"
    if shell == "powershell":
        return [f'$env:{k} = "{v}"' for k, v in changes.items()]
    if shell == "cmd":
        return [f"set {k}={v}" for k, v in changes.items()]
    return [f"export {k}={q(v)}" for k, v in changes.items()]


# -- the same run in a fresh process (what tests and `hosts run` use) ------------------------

def run_host_subprocess(host: str, system: str | Path, stop_time: float, step: float, out_dir: str | Path,
                        recording: str | Path | None = None, shim: bool = True,
                        timeout: float = 900.0) -> subprocess.CompletedProcess:
    """``cobot-observer hosts run HOST SYSTEM`` in a new Python process (isolates host crashes)."""
    # main() called as the console script calls it
    main = "import sys; from cobot_observer.cli import main; sys.exit(main(sys.argv[1:]))"
    cmd = [sys.executable, "-c", main, "hosts", "run", host, str(system),
           "--stop-time", repr(float(stop_time)), "--step", repr(float(step)), "--out", str(out_dir)]
    if recording is not None:
        cmd += ["--input", str(recording)]
    if not shim:
        cmd.append("--no-shim")
    # a Python host (libcosim runs in this process): the same exit-time writes, the same tunable
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL,
                          env=exit_safe_env())
