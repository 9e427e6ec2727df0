"""Recording CSV: ``time,q[1..n],qd[1..n],tau[1..n]`` (SI units), optional ``q_d[1..n],qd_d[1..n]``
(the controller's commanded position and velocity: they tell the observer where a joint is
at rest), other extra columns ignored.

Reading validates everything a tool relies on and raises :class:`RecordingError`
with one message naming the problem: missing file, empty file, missing columns,
wrong joint count, malformed rows, NaN/Inf, non-monotonic or duplicate time.
"""
from __future__ import annotations

import csv
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MAX_BYTES = 2 * 1024 ** 3   # refuse larger files (they would not fit the in-memory tools)
_COL = re.compile(r"^(q|qd|tau)\[(\d+)\]$")


class RecordingError(ValueError):
    """A recording that cannot be used."""


@dataclass
class Recording:
    path: str
    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return self.q.shape[1]

    def __len__(self) -> int:
        return len(self.time)

    @property
    def command(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(q_d, qd_d), each (N, n), when the recording has every q_d[i] and qd_d[i] column."""
        n = self.n
        names = [f"{k}[{i}]" for k in ("q_d", "qd_d") for i in range(1, n + 1)]
        have = [c in self.extra for c in names]
        if not any(have):
            return None
        if not all(have):
            missing = [c for c, h in zip(names, have) if not h]
            raise RecordingError(f"recording {self.path}: has command columns but not {', '.join(missing)} "
                                 f"(q_d[1..{n}] and qd_d[1..{n}] go together)")
        block = np.column_stack([self.extra[c] for c in names])
        if not np.all(np.isfinite(block)):
            raise RecordingError(f"recording {self.path}: q_d/qd_d columns have NaN/Inf values")
        return block[:, :n], block[:, n:]

    def slice(self, mask) -> "Recording":
        return Recording(self.path, self.time[mask], self.q[mask], self.qd[mask], self.tau[mask],
                         {k: v[mask] for k, v in self.extra.items()}, list(self.warnings))


def _joint_count(header: list[str], where: str) -> int:
    """The joint count n = the largest index of any q[i], qd[i], tau[i] column; every one of
    q[1..n], qd[1..n], tau[1..n] must be there (a missing one is named)."""
    idx: dict[str, set[int]] = {"q": set(), "qd": set(), "tau": set()}
    for h in header:
        m = _COL.match(h.strip())
        if m:
            idx[m.group(1)].add(int(m.group(2)))
    n = max((max(v) for v in idx.values() if v), default=0)
    if n == 0:
        raise RecordingError(f"{where}: no q[1..n], qd[1..n], tau[1..n] columns "
                             "(header must be time,q[1..n],qd[1..n],tau[1..n])")
    missing = [f"{k}[{i}]" for k in ("q", "qd", "tau") for i in range(1, n + 1) if i not in idx[k]]
    if missing:
        shown = ", ".join(missing[:6]) + (f" and {len(missing) - 6} more" if len(missing) > 6 else "")
        raise RecordingError(f"{where}: missing column{'s' if len(missing) > 1 else ''} {shown} "
                             f"(a {n}-joint recording needs the columns q[1..{n}], qd[1..{n}], tau[1..{n}])")
    return n


def read_recording(path: str | Path, n_joints: int | None = None) -> Recording:
    """Read and validate a recording; ``n_joints`` is the model's joint count."""
    path = Path(path)
    where = f"recording {path}"
    if not path.exists():
        raise RecordingError(f"{where}: file not found")
    if not path.is_file():
        raise RecordingError(f"{where}: not a regular file")
    size = path.stat().st_size
    if size == 0:
        raise RecordingError(f"{where}: file is empty")
    if size > MAX_BYTES:
        raise RecordingError(f"{where}: {size / 1024 ** 3:.1f} GiB is larger than the "
                             f"{MAX_BYTES / 1024 ** 3:.0f} GiB this tool reads; split the recording")
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None or not any(h.strip() for h in header):
                raise RecordingError(f"{where}: no header row")
            header = [h.strip() for h in header]
            if header[0] != "time":
                raise RecordingError(f"{where}: first column must be 'time', got {header[0]!r}")
            if len(set(header)) != len(header):
                dup = sorted({h for h in header if header.count(h) > 1})
                raise RecordingError(f"{where}: duplicate column(s) {dup}")
            n = _joint_count(header, where)
            if n_joints is not None and n != n_joints:
                raise RecordingError(f"{where}: has {n} joints (q[1..{n}]) but the model has {n_joints}")
            rows = []
            width = len(header)
            for lineno, row in enumerate(reader, start=2):
                if not row or (len(row) == 1 and not row[0].strip()):
                    continue
                if len(row) != width:
                    raise RecordingError(f"{where}: line {lineno} has {len(row)} fields, "
                                         f"the header has {width}")
                rows.append(row)
    except UnicodeDecodeError:
        raise RecordingError(f"{where}: not a UTF-8 text CSV") from None
    except csv.Error as exc:
        raise RecordingError(f"{where}: malformed CSV ({exc})") from None
    if len(rows) < 2:
        raise RecordingError(f"{where}: needs at least 2 data rows, has {len(rows)}")
    try:
        data = np.array(rows, dtype=float)
    except ValueError:
        for lineno, row in enumerate(rows, start=2):
            for name, v in zip(header, row):
                try:
                    float(v)
                except ValueError:
                    raise RecordingError(f"{where}: line {lineno}, column {name}: "
                                         f"{v!r} is not a number") from None
        raise
    col = {h: i for i, h in enumerate(header)}
    names = ["time"] + [f"{k}[{i}]" for k in ("q", "qd", "tau") for i in range(1, n + 1)]
    block = data[:, [col[c] for c in names]]
    bad = ~np.isfinite(block)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise RecordingError(f"{where}: line {r + 2}, column {names[c]} is {rows[r][col[names[c]]]!r} "
                             "(NaN/Inf are not allowed)")
    t = block[:, 0]
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0)) + 1
        kind = "duplicate" if dt[k - 1] == 0 else "non-monotonic"
        raise RecordingError(f"{where}: {kind} time stamp at line {k + 2} (t={t[k]} after t={t[k - 1]})")
    q, qd, tau = block[:, 1:n + 1], block[:, n + 1:2 * n + 1], block[:, 2 * n + 1:]
    extra = {h: data[:, i] for h, i in col.items() if h not in names}
    rec = Recording(str(path), t, q, qd, tau, extra)
    rec.command                                # complete and finite, or one clear error now
    rec.warnings = plausibility_warnings(rec)
    return rec


def observe_recording(model, rec: Recording):
    """The offline observer over a recording, with its command columns when it has them."""
    from cobot_observer_core import run_offline
    cmd = rec.command
    return run_offline(model, rec.time, rec.q, rec.qd, rec.tau,
                       **({} if cmd is None else {"q_d": cmd[0], "qd_d": cmd[1]}))


#: a run of identical samples at least this long (and this many rows) is "frozen"
FROZEN_SECONDS, FROZEN_ROWS = 0.1, 10
#: a time step this many times the median one is a gap
GAP_FACTOR = 5.0
#: [s] a median time step above this (slower than 10 Hz) is probably not seconds
MAX_PLAUSIBLE_STEP = 0.1
#: qd against dq/dt: joints moving faster than this [rad/s] on at least this many samples are compared;
#: a gain outside [1/VELOCITY_GAIN, VELOCITY_GAIN] or a correlation below VELOCITY_CORRELATION is wrong
MOVING_SPEED, MOVING_SAMPLES, VELOCITY_GAIN, VELOCITY_CORRELATION = 0.05, 20, 2.0, 0.5


def plausibility_warnings(rec: Recording) -> list[str]:
    """What makes a recording suspicious: degrees instead of radians, units of time or velocity,
    gaps, frozen samples."""
    return [m for _, m in plausibility_problems(rec)]


def _moving_average(x: np.ndarray, w: int) -> np.ndarray:
    """Column-wise mean over w consecutive rows ("valid" part)."""
    c = np.cumsum(np.vstack([np.zeros((1,) + x.shape[1:]), x]), axis=0)
    return (c[w:] - c[:-w]) / w


def velocity_gains(rec: Recording) -> dict[int, tuple[float, float]]:
    """Per moving joint (0-based), (gain, correlation) of qd against dq/dt: both signals smoothed
    alike over >= 20 ms, gain = median |qd| / median |dq/dt| over the samples where either exceeds
    MOVING_SPEED (a robust ratio: spikes from jumps in q do not move it)."""
    t = rec.time
    dt = np.diff(t)
    if len(t) < 3 * MOVING_SAMPLES:
        return {}
    w = max(1, int(round(0.02 / float(np.median(dt))))) if np.median(dt) > 0 else 1
    if len(t) - w < 3 * MOVING_SAMPLES:
        return {}
    ts, qs, qds = _moving_average(t[:, None], w)[:, 0], _moving_average(rec.q, w), _moving_average(rec.qd, w)
    v = np.gradient(qs, ts, axis=0)
    out = {}
    for j in range(rec.n):
        moving = (np.abs(qds[:, j]) > MOVING_SPEED) | (np.abs(v[:, j]) > MOVING_SPEED)
        if moving.sum() < MOVING_SAMPLES:
            continue
        a, b = qds[moving, j], v[moving, j]
        denominator = float(np.median(np.abs(b)))
        gain = float(np.median(np.abs(a))) / denominator if denominator > 0 else np.inf
        corr = float(np.corrcoef(a, b)[0, 1]) if np.std(a) > 0 and np.std(b) > 0 else 0.0
        out[j] = (gain, corr)
    return out


def _units_problem(rec: Recording, rate: float | None = None) -> str | None:
    """One message when the time or velocity units look wrong, else None."""
    dt = np.diff(rec.time)
    med = float(np.median(dt)) if len(dt) else 0.0
    if rate is not None and med > 0 and not (0.8 / rate <= med <= 1.25 / rate):
        return (f"{rec.path}: the median time step is {med:.4g} s, the stated rate {rate:g} Hz has "
                f"{1 / rate:.4g} s; is the time in milliseconds (or the rate wrong)? The format wants seconds")
    if med > MAX_PLAUSIBLE_STEP:
        return (f"{rec.path}: the median time step is {med:.4g} s ({1 / med:.3g} Hz); is the time in "
                "milliseconds? The format wants seconds")
    bad = {j: gc for j, gc in velocity_gains(rec).items()
           if not (1 / VELOCITY_GAIN <= gc[0] <= VELOCITY_GAIN and gc[1] >= VELOCITY_CORRELATION)}
    if not bad:
        return None
    j, (gain, corr) = max(bad.items(), key=lambda item: abs(np.log(max(item[1][0], 1e-300))))
    joints = ", ".join(f"qd[{k + 1}]" for k in sorted(bad))
    guesses = ((1000.0, "is the time in milliseconds?"), (180 / math.pi, "is qd in deg/s while q is in rad?"),
               (math.pi / 180, "is q in degrees while qd is in rad/s?"), (1e-3, "is the time in kiloseconds?"))
    why = next((g for f, g in guesses if 0.8 * f <= gain <= 1.25 * f and corr >= VELOCITY_CORRELATION),
               "is qd another signal (the motor side, another joint, a command)?")
    return (f"{rec.path}: {joints} do(es) not match the derivative of q (qd[{j + 1}] is {gain:.3g}x dq/dt, "
            f"correlation {corr:.2f}); {why} The format wants q in rad, qd in rad/s, time in s")


def plausibility_problems(rec: Recording, rate: float | None = None) -> list[tuple[str, str]]:
    """(kind, message) per problem; kind "degrees" is severe enough for the fitting tools to refuse
    the data (:func:`refuse_implausible`), "units" (time in ms, deg/s, qd not dq/dt; ``rate`` [Hz]:
    the rate the user states) is refused by ``observe --strict``, "gap" and "frozen" are warnings."""
    out = []
    qmax = float(np.max(np.abs(rec.q)))
    if qmax > 4 * math.pi:
        j = int(np.argmax(np.max(np.abs(rec.q), axis=0)))
        out.append(("degrees", f"{rec.path}: |q[{j + 1}]| reaches {qmax:.1f} rad, more than 2 turns "
                    "(4π rad); are the angles in degrees? The format wants radians"))
    qdmax = float(np.max(np.abs(rec.qd)))
    if qdmax > 30.0:
        out.append(("degrees", f"{rec.path}: |qd| reaches {qdmax:.1f} rad/s; is the velocity in deg/s? "
                    "The format wants rad/s"))
    dt = np.diff(rec.time)
    if len(dt) >= 2:
        med = float(np.median(dt))
        gaps = np.flatnonzero(dt > GAP_FACTOR * med)
        if len(gaps):
            k = int(gaps[np.argmax(dt[gaps])])
            out.append(("gap", f"{rec.path}: {len(gaps)} gap(s) in time longer than {GAP_FACTOR:g}x the median "
                        f"step {med:.3g} s, the longest {dt[k]:.3g} s after t={rec.time[k]:.6g} s"))
    x = np.hstack([rec.q, rec.qd, rec.tau])
    same = np.all(np.diff(x, axis=0) == 0, axis=1)       # row k+1 equals row k in every signal
    if same.any():
        # longest run of repeated rows
        edges = np.diff(np.concatenate([[0], same.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        lengths = ends - starts
        i = int(np.argmax(lengths))
        a, b = int(starts[i]), int(ends[i])
        span = float(rec.time[b] - rec.time[a])
        if lengths[i] >= FROZEN_ROWS and span >= FROZEN_SECONDS:
            out.append(("frozen", f"{rec.path}: q, qd and tau do not change for {lengths[i] + 1} samples "
                        f"({span:.3g} s from t={rec.time[a]:.6g} s); a frozen sensor or a logger "
                        "repeating its last value?"))
    units = _units_problem(rec, rate)
    if units:
        out.append(("units", units))
    return out


def refuse_implausible(recs: list[Recording], force: bool, tool: str) -> None:
    """The fitting tools (identify, diagnose, calibrate) refuse data that are probably not SI
    (angles beyond two turns, speeds beyond 30 rad/s) unless ``--force``."""
    if force:
        return
    for rec in recs:
        for kind, msg in plausibility_problems(rec):
            if kind == "degrees":
                raise RecordingError(f"{msg}; {tool} refuses such data (convert it, or pass --force to "
                                     "use it as it is)")


def warn(messages: list[str]) -> None:
    for m in messages:
        print(f"cobot-observer: warning: {m}", file=sys.stderr)


def write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    """Write named columns (time first) with full float precision."""
    names = list(columns)
    data = np.column_stack([np.asarray(columns[c], dtype=float) for c in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")


def recording_columns(t, q, qd, tau, q_d=None, qd_d=None) -> dict[str, np.ndarray]:
    cols = {"time": t}
    more = () if q_d is None else (("q_d", q_d), ("qd_d", qd_d))
    for k, x in (("q", q), ("qd", qd), ("tau", tau)) + more:
        for i in range(x.shape[1]):
            cols[f"{k}[{i + 1}]"] = x[:, i]
    return cols
