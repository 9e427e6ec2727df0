"""DNV's libcosim (``libcosimpy``, in this process): run an FMU, an SSP or a plant/observer pair."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .runs import HostError, HostRun, _check_system, _check_times


def _libcosim():
    try:
        import libcosimpy  # noqa: F401
    except ImportError:
        raise HostError("libcosim is not installed: pip install libcosimpy") from None
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimManipulator import CosimManipulator
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave
    log_output_level(CosimLogLevel.ERROR)
    return CosimExecution, CosimLocalSlave, CosimManipulator, CosimObserver, CosimVariableType


def nanoseconds(x: float, what: str = "step") -> int:
    """libcosim's time unit; refuses a value that is not a whole number of ns."""
    ns = int(round(x * 1e9))
    if ns <= 0 or abs(ns - x * 1e9) > 1e-3:
        raise HostError(f"libcosim needs the {what} as a whole, positive number of nanoseconds; got {x} s")
    return ns


def run_libcosim(system: str | Path, stop_time: float, step: float,
                 inputs: tuple[np.ndarray, dict[str, np.ndarray]] | None = None,
                 parameters: dict[str, dict] | None = None,
                 pair: tuple[str | Path, str | Path] | None = None) -> HostRun:
    """Simulate an FMU, an SSP, or (``pair``=(plant, observer)) a plant + observer system with libcosim.

    Runs in this process. Values are read after every step (time k*h);
    ``inputs`` (FMU only) are set through an override manipulator before the step
    that should see them, so ``doStep(t_k)`` processes sample k. ``parameters``:
    {instance: {name: value}} as initial values (FMU and pair).
    """
    Exe, Slave, Manip, Obs, VT = _libcosim()
    h = nanoseconds(step)
    n_steps = _check_times(stop_time, step)
    nanoseconds(stop_time, "stop time")
    system = Path(system).resolve() if system else None
    t0 = time.perf_counter()
    slaves: dict[str, int] = {}
    if pair is not None:
        ex = Exe.from_step_size(h)
        for inst, fmu in zip(("plant", "observer"), pair):
            _check_system(Path(fmu))
            idx = ex.add_local_slave(Slave(fmu_path=str(Path(fmu).resolve()), instance_name=inst))
            if idx < 0:
                raise HostError(f"libcosim could not load {fmu}")
            slaves[inst] = idx
        kind = "pair"
    else:
        kind = _check_system(system)
        if kind == "ssp":
            try:
                ex = Exe.from_ssp_file(str(system), step_size=h)
            except AssertionError as exc:
                raise HostError(f"libcosim could not load {system}: {exc}") from None
            for info in ex.slave_infos():
                slaves[info.name.decode()] = info.index
        else:
            ex = Exe.from_step_size(h)
            idx = ex.add_local_slave(Slave(fmu_path=str(system), instance_name="instance"))
            if idx < 0:
                raise HostError(f"libcosim could not load {system}")
            slaves["instance"] = idx
    variables = {inst: {v.name.decode(): v for v in ex.slave_variables(i)} for inst, i in slaves.items()}
    if pair is not None:
        pv, ov = variables["plant"], variables["observer"]
        n = sum(1 for k in pv if k.startswith("q[") and pv[k].causality == 2)
        for base in ("q", "qd", "tau"):
            for i in range(1, n + 1):
                rc = ex.connect_real_variables(slaves["plant"], pv[f"{base}[{i}]"].reference,
                                               slaves["observer"], ov[f"{base}[{i}]"].reference)
                if rc != 0:       # the C status (0 = success), unlike the other wrappers' bools
                    raise HostError(f"libcosim could not connect plant.{base}[{i}] -> observer.{base}[{i}]")
    for inst, params in (parameters or {}).items():
        if inst not in slaves:
            raise HostError(f"no instance '{inst}' (have {sorted(slaves)})")
        _initial_values(ex, slaves[inst], variables[inst], params, VT)
    observer = Obs.create_last_value()
    ex.add_observer(observer)
    manip = None
    if inputs is not None:
        if kind != "fmu":
            raise HostError("inputs from a recording need a single FMU")
        manip = Manip.create_override()
        ex.add_manipulator(manip)
        t_in, cols = inputs
        in_vrs = [variables["instance"][k].reference for k in cols]
        in_data = np.column_stack(list(cols.values()))
    logged = {}
    for inst, vs in variables.items():
        reals = [v for v in vs.values() if v.causality == 2 and v.type == VT.REAL.value]
        bools = [v for v in vs.values() if v.causality == 2 and v.type == VT.BOOLEAN.value]
        logged[inst] = (reals, bools)
    rows: list[list[float]] = []
    for k in range(n_steps):
        if manip is not None:
            j = min(int(np.searchsorted(t_in, k * step - 0.25 * step)), len(t_in) - 1)
            manip.slave_real_values(slaves["instance"], in_vrs, in_data[j].tolist())
        if not ex.step(1):
            from libcosimpy._internal import get_last_error_message
            raise HostError(f"libcosim step {k} (t={k * step:g} s) failed: {get_last_error_message()}")
        row = [(k + 1) * step]
        for inst, (reals, bools) in logged.items():
            if reals:
                row += observer.last_real_values(slaves[inst], [v.reference for v in reals])
            if bools:
                values = observer.last_boolean_values(slaves[inst], [v.reference for v in bools])
                row += [float(b) for b in values]
        rows.append(row)
    status_time = ex.status().current_time
    seconds = time.perf_counter() - t0
    if status_time != n_steps * h:
        raise HostError(f"libcosim stopped at {status_time} ns, expected {n_steps * h} ns")
    data = np.array(rows)
    cols_out: dict[str, np.ndarray] = {"time": data[:, 0]}
    c = 1
    for inst, (reals, bools) in logged.items():
        for v in reals + bools:
            name = v.name.decode()
            cols_out[name if kind == "fmu" else f"{inst}.{name}"] = data[:, c]
            c += 1
    del observer, manip, ex
    return HostRun("libcosim", str(system or pair), 0, seconds, cols_out)


def _initial_values(ex, idx: int, variables: dict, params: dict, VT) -> None:
    for key, value in params.items():
        count = sum(1 for k in variables if k.startswith(key + "["))
        items = ([(f"{key}[{i + 1}]", x) for i, x in enumerate(value)] if isinstance(value, list)
                 else [(f"{key}[{i + 1}]", value) for i in range(count)]
                 if key not in variables and f"{key}[1]" in variables else [(key, value)])
        for name, x in items:
            v = variables.get(name)
            if v is None:
                raise HostError(f"no variable '{name}'")
            if v.type == VT.REAL.value:
                ok = ex.real_initial_value(idx, v.reference, float(x))
            elif v.type == VT.BOOLEAN.value:
                ok = ex.boolean_initial_value(idx, v.reference, bool(x))
            elif v.type == VT.INTEGER.value:
                ok = ex.integer_initial_value(idx, v.reference, int(x))
            else:
                ok = ex.string_initial_value(idx, v.reference, str(x))
            if not ok:
                raise HostError(f"libcosim refused the initial value {name} = {x!r}")
