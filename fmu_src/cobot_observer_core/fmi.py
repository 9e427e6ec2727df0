"""Support for the pythonfmu slaves: array-backed variables, units, a valid modelDescription.

pythonfmu dispatches every get/set to one Python getter/setter per variable
and writes no units, no InitialUnknowns and continuous Booleans, which
``fmpy validate`` rejects. A :class:`VariableTable` keeps all values in numpy
arrays indexed by value reference, so a bulk get/set is one fancy-index, and
:func:`patch_model_description` completes the XML pythonfmu produces.
"""
from __future__ import annotations

import hashlib
import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

UNITS = {  # name -> SI base unit exponents (kg, m, s, rad)
    "rad": {"rad": 1}, "rad/s": {"rad": 1, "s": -1}, "N.m": {"kg": 1, "m": 2, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2}, "m": {"m": 1}, "m/s": {"m": 1, "s": -1}, "s": {"s": 1},
    "1/s": {"s": -1}, "kg": {"kg": 1}, "kg.m2": {"kg": 1, "m": 2}, "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1}, "rad/s2": {"rad": 1, "s": -2}, "1/s2": {"s": -2},
    "N.m.s": {"kg": 1, "m": 2, "s": -1}, "N2.m2/s": {"kg": 2, "m": 4, "s": -5},
}


@dataclass
class VarInfo:
    name: str
    kind: str           # "real" | "boolean" | "integer" | "string"
    causality: str
    variability: str
    unit: str | None
    start: object
    description: str


class VariableTable:
    """Registers variables with a pythonfmu slave and stores their values in arrays."""

    def __init__(self, slave):
        self.slave = slave
        self.info: list[VarInfo] = []
        self.reals = np.zeros(0)
        self.bools = np.zeros(0, dtype=bool)
        self.ints = np.zeros(0, dtype=np.int64)
        self.strings: dict[int, str] = {}
        self._indices: dict[tuple, np.ndarray] = {}

    def add(self, name, kind, causality, variability, unit=None, start=None, description=""):
        from pythonfmu.enums import Fmi2Causality, Fmi2Variability
        from pythonfmu.variables import Boolean, Integer, Real, String

        cls = {"real": Real, "boolean": Boolean, "integer": Integer, "string": String}[kind]
        kw = dict(causality=Fmi2Causality[causality], variability=Fmi2Variability[variability],
                  description=description or None)
        var = cls(name, **kw)
        self.slave.register_variable(var, nested=False)
        vr = var.value_reference
        assert vr == len(self.info)
        self.info.append(VarInfo(name, kind, causality, variability, unit, start, description))
        self.reals = np.append(self.reals, float(start) if kind == "real" and start is not None else 0.0)
        self.bools = np.append(self.bools, bool(start) if kind == "boolean" and start else False)
        self.ints = np.append(self.ints, int(start) if kind == "integer" and start is not None else 0)
        if kind == "string":
            self.strings[vr] = "" if start is None else str(start)
        return vr

    def add_array(self, base, n, kind, causality, variability, unit=None, start=None, description=""):
        """Variables base[1..n] with consecutive value references; returns the slice."""
        starts = start if isinstance(start, (list, tuple, np.ndarray)) else [start] * n
        first = None
        for i in range(n):
            vr = self.add(f"{base}[{i + 1}]", kind, causality, variability, unit, starts[i],
                          f"{description} ({i + 1})" if description else "")
            first = vr if first is None else first
        return slice(first, first + n)

    def apply_defaults(self, defaults: dict, where: str = "defaults") -> None:
        """Override start values by name; a list fills base[1..n] (scenario-specific builds)."""
        names = {v.name: i for i, v in enumerate(self.info)}
        for key, value in defaults.items():
            items = ([(f"{key}[{i + 1}]", x) for i, x in enumerate(value)]
                     if isinstance(value, list) else
                     [(f"{key}[{i + 1}]", value) for i in range(self._count(key))]
                     if key not in names and f"{key}[1]" in names else [(key, value)])
            for name, x in items:
                if name not in names:
                    raise ValueError(f"{where}: no variable '{name}'")
                i = names[name]
                info = self.info[i]
                if info.causality not in ("parameter", "input"):
                    raise ValueError(f"{where}: '{name}' is not a parameter or input")
                info.start = x
                if info.kind == "real":
                    self.reals[i] = float(x)
                elif info.kind == "boolean":
                    self.bools[i] = bool(x)
                elif info.kind == "integer":
                    self.ints[i] = int(x)
                else:
                    self.strings[i] = str(x)

    def _count(self, base: str) -> int:
        k = 0
        while any(v.name == f"{base}[{k + 1}]" for v in self.info):
            k += 1
        return k

    def indices(self, vrs) -> np.ndarray:
        """Value references as an index array, cached: masters repeat the same request each step."""
        key = tuple(vrs)
        idx = self._indices.get(key)
        if idx is None:
            idx = np.array(key, dtype=np.intp)
            if idx.size and (idx.min() < 0 or idx.max() >= len(self.info)):
                raise IndexError(f"value reference out of range 0..{len(self.info) - 1}: {list(key)}")
            if len(self._indices) >= 64:      # bounded: a master asking ever new sets must not grow us
                self._indices.clear()
            self._indices[key] = idx
        return idx

    def vr(self, name: str) -> int:
        for i, v in enumerate(self.info):
            if v.name == name:
                return i
        raise KeyError(name)

    def state(self) -> dict:
        return {"reals": self.reals.tolist(), "bools": self.bools.tolist(),
                "ints": self.ints.tolist(), "strings": dict(self.strings)}

    def set_state(self, s: dict) -> None:
        # in place: views of these arrays (inputs, compiled-kernel outputs) stay valid
        self.reals[:] = np.asarray(s["reals"], dtype=float)
        self.bools[:] = np.asarray(s["bools"], dtype=bool)
        self.ints[:] = np.asarray(s["ints"], dtype=np.int64)
        self.strings = {int(k): v for k, v in s["strings"].items()}


def patch_model_description(root: ET.Element, table: VariableTable,
                            output_dependencies: dict[int, list[int]] | None = None) -> ET.Element:
    """Add units, discrete Booleans, start values and ModelStructure to pythonfmu's XML."""
    used = sorted({v.unit for v in table.info if v.unit})
    if used:
        ud = ET.Element("UnitDefinitions")
        for u in used:
            ue = ET.SubElement(ud, "Unit", name=u)
            ET.SubElement(ue, "BaseUnit", {k: str(e) for k, e in UNITS[u].items()})
        pos = list(root).index(root.find("CoSimulation")) + 1
        root.insert(pos, ud)
    mv = root.find("ModelVariables")
    for sv, info in zip(mv.findall("ScalarVariable"), table.info):
        typ = sv[0]
        if info.kind == "real" and info.unit:
            typ.set("unit", info.unit)
        if info.causality in ("input", "parameter") or info.variability == "constant":
            if info.kind == "boolean":
                typ.set("start", "true" if info.start else "false")
            elif info.kind == "real":
                typ.set("start", f"{float(info.start or 0.0):.16g}")
            elif info.kind == "integer":
                typ.set("start", str(int(info.start or 0)))
        else:
            typ.attrib.pop("start", None)
        if info.causality == "parameter" and info.variability in ("fixed", "tunable"):
            sv.set("initial", "exact")
    ms = root.find("ModelStructure")
    for child in list(ms):
        ms.remove(child)
    outs = [i for i, v in enumerate(table.info) if v.causality == "output"]
    if outs:
        on = ET.SubElement(ms, "Outputs")
        for i in outs:
            attrs = {"index": str(i + 1)}
            if output_dependencies is not None and i in output_dependencies:
                attrs["dependencies"] = " ".join(str(d + 1) for d in output_dependencies[i])
            ET.SubElement(on, "Unknown", attrs)
        iu = ET.SubElement(ms, "InitialUnknowns")
        for i in outs:
            ET.SubElement(iu, "Unknown", {"index": str(i + 1)})
    return root


def state_to_bytes(state) -> bytes:
    """A serialized FMU state: its JSON and a SHA-256 checksum of it."""
    body = json.dumps(state, sort_keys=True)
    return json.dumps({"state": body, "sha256": hashlib.sha256(body.encode()).hexdigest()}).encode()


def state_from_bytes(data) -> dict:
    """The state of :func:`state_to_bytes`'s bytes, or ``{"invalid": why}`` for bytes that are not
    one (corrupted, foreign): the slave's set_state refuses it (an exception here is fmi2Fatal)."""
    try:
        outer = json.loads(bytes(data).decode("utf-8"))
        body = outer["state"]
        if hashlib.sha256(body.encode()).hexdigest() != outer["sha256"]:
            return {"invalid": "checksum mismatch (corrupted bytes)"}
        state = json.loads(body)
    except Exception as exc:               # anything else: not bytes of a state of this kind
        return {"invalid": f"not a serialized state of this FMU ({type(exc).__name__})"}
    return state if isinstance(state, dict) else {"invalid": "not a serialized state of this FMU"}


def delegate_to_impl(cls):
    """Give a pythonfmu slave class the FMI callbacks of its ``self.impl`` object.

    The slave scripts stay declarations (pythonfmu's loader needs the literal
    ``class X(Fmi2Slave):`` line); all behaviour lives in the impl, which owns
    a :class:`VariableTable` (bulk get/set without per-variable dispatch).
    """
    def exit_initialization_mode(self):
        self.impl.exit_initialization_mode()

    def do_step(self, current_time, step_size):
        # pythonfmu turns an exception into fmi2Fatal (the master must abort every instance):
        # an unexpected error becomes a logged fmi2Discard of this step instead
        try:
            return bool(self.impl.do_step(current_time, step_size))
        except Exception as exc:
            from pythonfmu.enums import Fmi2Status
            self.log(f"t={current_time}: doStep failed: {type(exc).__name__}: {exc}", Fmi2Status.error)
            return False

    def get_real(self, vrs):
        t = self.impl.table
        return t.reals[t.indices(vrs)].tolist()

    def set_real(self, vrs, values):
        setter = getattr(self.impl, "set_real", None)
        if setter is not None:
            setter(vrs, values)
        else:
            t = self.impl.table
            t.reals[t.indices(vrs)] = values

    def get_boolean(self, vrs):
        t = self.impl.table
        return t.bools[t.indices(vrs)].tolist()

    def set_boolean(self, vrs, values):
        setter = getattr(self.impl, "set_boolean", None)
        if setter is not None:
            setter(vrs, values)
        else:
            t = self.impl.table
            t.bools[t.indices(vrs)] = values

    def get_integer(self, vrs):
        t = self.impl.table
        return t.ints[t.indices(vrs)].tolist()

    def set_integer(self, vrs, values):
        setter = getattr(self.impl, "set_integer", None)
        if setter is not None:
            setter(vrs, values)
        else:
            t = self.impl.table
            t.ints[t.indices(vrs)] = values

    def get_string(self, vrs):
        return [self.impl.table.strings[vr] for vr in vrs]

    def set_string(self, vrs, values):
        for vr, v in zip(vrs, values):
            self.impl.table.strings[vr] = str(v)

    def _get_fmu_state(self):
        return self.impl.get_state()

    def _set_fmu_state(self, state):
        self.impl.set_state(state)

    def terminate(self):
        hook = getattr(self.impl, "terminate", None)
        if hook is not None:
            hook()

    # pythonfmu calls these two on the class (static methods): serialized states carry a checksum
    cls._fmu_state_to_bytes = staticmethod(state_to_bytes)
    cls._fmu_state_from_bytes = staticmethod(state_from_bytes)

    base_to_xml = cls.to_xml

    def to_xml(self, model_options=dict()):
        return self.impl.to_xml(base_to_xml(self, model_options))

    for f in (exit_initialization_mode, do_step, get_real, set_real, get_boolean, set_boolean,
              get_integer, set_integer, get_string, set_string, _get_fmu_state, _set_fmu_state, terminate,
              to_xml):
        setattr(cls, f.__name__, f)
    return cls
