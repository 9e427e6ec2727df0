"""A thin host around ``fmpy.fmi2.FMU2Slave``: named, typed access to one FMU instance."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


def _capturing_callbacks(logger):
    from ctypes import byref
    from fmpy import calloc, free
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
    from fmpy.logging import addLoggerProxy
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(cb))
    return cb


class FmuError(RuntimeError):
    """An FMU call failed (its log says why)."""


class FmuInstance:
    """One co-simulation instance; variables addressed by name ("q[1]") or array base ("q")."""

    def __init__(self, fmu_path: str | Path, instance_name: str, log: list | None = None):
        self.path = str(fmu_path)
        self.md = read_model_description(self.path)
        self.unzip_dir = extract(self.path)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.log = log if log is not None else []

        def logger(component, instanceName, status, category, message):
            self.log.append((instance_name, int(status), (category or b"").decode(errors="replace"),
                             (message or b"").decode(errors="replace")))

        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip_dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        self._callbacks = _capturing_callbacks(logger)   # keep a reference while alive
        self.fmu.instantiate(loggingOn=True, callbacks=self._callbacks)
        self.name = instance_name
        self.fatal = False      # set when a call returned fmi2Fatal

    def vr(self, name: str) -> int:
        try:
            return self.vars[name].valueReference
        except KeyError:
            raise FmuError(f"{Path(self.path).name}: no variable '{name}'") from None

    def array_vrs(self, base: str) -> list[int]:
        out, i = [], 1
        while f"{base}[{i}]" in self.vars:
            out.append(self.vars[f"{base}[{i}]"].valueReference)
            i += 1
        if not out:
            raise FmuError(f"{Path(self.path).name}: no variables '{base}[i]'")
        return out

    def set(self, name: str, value) -> None:
        """Set a parameter or input by name; arrays (lists) fill base[1..n]."""
        if isinstance(value, (list, tuple, np.ndarray)):
            vrs = self.array_vrs(name)
            if len(vrs) != len(value):
                raise FmuError(f"'{name}' has {len(vrs)} elements in the FMU, got {len(value)} values")
            names = [f"{name}[{i + 1}]" for i in range(len(vrs))]
            for nm, v in zip(names, value):
                self.set(nm, v)
            return
        v = self.vars.get(name)
        if v is None and f"{name}[1]" in self.vars:     # a scalar for every element
            self.set(name, [value] * len(self.array_vrs(name)))
            return
        if v is None:
            raise FmuError(f"{Path(self.path).name}: no variable '{name}'")
        if v.type == "Real":
            self.fmu.setReal([v.valueReference], [float(value)])
        elif v.type == "Boolean":
            self.fmu.setBoolean([v.valueReference], [bool(value)])
        elif v.type == "Integer":
            self.fmu.setInteger([v.valueReference], [int(value)])
        elif v.type == "String":
            self.fmu.setString([v.valueReference], [str(value)])
        else:
            raise FmuError(f"unsupported variable type {v.type} for '{name}'")

    def initialize(self, start: float, stop: float, parameters: dict) -> None:
        self.fmu.setupExperiment(startTime=start, stopTime=stop)
        self.fmu.enterInitializationMode()
        for k, v in parameters.items():
            self.set(k, v)
        try:
            self.fmu.exitInitializationMode()
        except Exception as exc:
            self.fatal = getattr(exc, "status", None) == 4
            msgs = "; ".join(m for *_, m in self.log[-3:])
            raise FmuError(f"{self.name}: initialisation failed ({exc}) {msgs}") from None

    def close(self) -> None:
        # after fmi2Fatal pythonfmu has torn down its Python objects: terminating or freeing
        # the instance again would free them twice (a later segfault); just drop it
        if not self.fatal:
            try:
                self.fmu.terminate()
            except Exception:
                pass
            try:
                self.fmu.freeInstance()
            except Exception:
                pass
        shutil.rmtree(self.unzip_dir, ignore_errors=True)


class ValueBlock:
    """Preallocated fmi2Get/Set buffers for a fixed set of value references (the master's hot loop).

    fmpy's getReal/setReal build two ctypes arrays and a list per call; a co-simulation step makes
    several such calls, so the buffers are made once and exposed as numpy views.
    """

    def __init__(self, inst: FmuInstance, vrs: list[int], kind: str = "Real"):
        from fmpy.fmi2 import fmi2Boolean, fmi2Integer, fmi2Real, fmi2ValueReference
        ctype = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}[kind]
        self.n = len(vrs)
        self._vr = (fmi2ValueReference * self.n)(*vrs)
        self._buf = (ctype * self.n)()
        self.values = np.ctypeslib.as_array(self._buf)       # a view on the buffer
        fmu = inst.fmu
        self._component = fmu.component
        self._get = getattr(fmu, f"fmi2Get{kind}")
        self._set = getattr(fmu, f"fmi2Set{kind}")

    def get(self) -> np.ndarray:
        self._get(self._component, self._vr, self.n, self._buf)
        return self.values

    def set(self, values) -> None:
        self.values[:] = values
        self._set(self._component, self._vr, self.n, self._buf)
