"""Run ``fmpy simulate`` (the CLI, in a fresh process) and read its result.

Known host defect, measured and documented in docs/interop.md ("Exit aborts"): a Python process
that ran a pythonfmu 0.7 FMU can abort *after* the simulation, while its C libraries are being torn
down (glibc: "free(): corrupted ..." at exit). Cause (valgrind): pythonfmu's library destructor
``finalizePythonInterpreter`` resets its static ``std::shared_ptr<PyState>`` after the C++ static
destructors already freed its control block, and so decrements a counter inside freed heap memory;
when that chunk sits in one of malloc's bin lists, the list is corrupt and a later ``free`` aborts.

The runner starts fmpy with ``GLIBC_TUNABLES=glibc.malloc.tcache_count=65535`` (:func:`exit_safe_env`):
the freed chunk then stays in the thread cache, where the stray decrement hits the unused ``key``
field. It still reports an abort separately (``exit_abort``) instead of hiding it or failing a
complete, correct run; callers check completeness themselves.
"""
from __future__ import annotations

import csv
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .environment import exit_safe_env

HEAP_MESSAGES = ("free(): corrupted", "corrupted double-linked list", "corrupted size vs. prev_size",
                 "malloc(): ", "double free or corruption")


@dataclass
class FmpyRun:
    returncode: int
    stderr: str
    columns: dict[str, np.ndarray] | None
    exit_abort: bool          # died from SIGABRT at exit with a heap message, result written

    @property
    def ok(self) -> bool:
        return self.columns is not None and (self.returncode == 0 or self.exit_abort)


def read_fmpy_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        rows = list(csv.reader(f))
    head = rows[0]
    data = np.array([[1.0 if x == "True" else 0.0 if x == "False" else float(x) for x in r] for r in rows[1:]])
    return {h: data[:, i] for i, h in enumerate(head)}


def simulate_cli(fmu: Path, out: Path, args: list[str], timeout: float = 600,
                 exit_safe: bool = True) -> FmpyRun:
    """``python -m fmpy simulate FMU ARGS --output-file OUT`` in a fresh process (``exit_safe``: with
    :func:`exit_safe_env`)."""
    cp = subprocess.run([sys.executable, "-m", "fmpy", "simulate", str(fmu), *args, "--output-file", str(out)],
                        capture_output=True, text=True, timeout=timeout,
                        env=exit_safe_env() if exit_safe else None)
    cols = read_fmpy_csv(out) if out.is_file() and out.stat().st_size > 0 else None
    aborted = cp.returncode in (-signal.SIGABRT, 128 + signal.SIGABRT)
    heap = any(m in cp.stderr for m in HEAP_MESSAGES)
    return FmpyRun(cp.returncode, cp.stderr, cols, bool(aborted and heap and cols is not None))
