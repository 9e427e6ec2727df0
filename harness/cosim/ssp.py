"""SSP 1.0 export of a scenario: the FMUs, their connections and parameters in one .ssp file.

The FMUs inside are built for the scenario (its parameters baked in as start
values), and the same values are listed as ParameterBindings, so importers
that apply bindings and those that only use start values simulate the same system.
"""
from __future__ import annotations

import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement, tostring

from fmpy import read_model_description

NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues"}


def _q(prefix: str, tag: str) -> str:
    return f"{prefix}:{tag}"


def _connectors(parent, md, connected_inputs: set[str]):
    """Outputs, and the inputs that are connected (an unconnected input stays at its start)."""
    conns = SubElement(parent, _q("ssd", "Connectors"))
    for v in md.modelVariables:
        if v.causality == "output" or (v.causality == "input" and v.name in connected_inputs):
            c = SubElement(conns, _q("ssd", "Connector"), name=v.name, kind=v.causality)
            t = SubElement(c, _q("ssc", v.type))
            if v.type == "Real" and v.unit:
                t.set("unit", v.unit)


def _bindings(parent, name: str, params: dict, md) -> None:
    if not params:
        return
    types = {v.name: v.type for v in md.modelVariables}
    pbs = SubElement(parent, _q("ssd", "ParameterBindings"))
    pb = SubElement(pbs, _q("ssd", "ParameterBinding"))
    pv = SubElement(pb, _q("ssd", "ParameterValues"))
    ps = SubElement(pv, _q("ssv", "ParameterSet"), version="1.0", name=name)
    plist = SubElement(ps, _q("ssv", "Parameters"))
    for key, value in params.items():
        items = [(f"{key}[{i + 1}]", x) for i, x in enumerate(value)] if isinstance(value, list) else [(key, value)]
        if not isinstance(value, list) and key not in types and f"{key}[1]" in types:
            n = sum(1 for k in types if k.startswith(f"{key}["))
            items = [(f"{key}[{i + 1}]", value) for i in range(n)]
        for nm, x in items:
            typ = types.get(nm, "Real")
            p = SubElement(plist, _q("ssv", "Parameter"), name=nm)
            val = str(x).lower() if typ == "Boolean" else str(x)
            SubElement(p, _q("ssv", typ), value=val)


def write_ssp(path: Path, name: str, plant_fmu: Path, plant_params: dict,
              observers: list[tuple[str, Path, dict]], step: float, stop_time: float,
              connect_stop: bool = False) -> Path:
    """Write ``path`` (.ssp): plant -> every observer (q, qd, tau), optional collision -> stop."""
    pmd = read_model_description(str(plant_fmu))
    root = Element(_q("ssd", "SystemStructureDescription"), {
        "xmlns:ssd": NS["ssd"], "xmlns:ssc": NS["ssc"], "xmlns:ssv": NS["ssv"],
        "version": "1.0", "name": name})
    system = SubElement(root, _q("ssd", "System"), name=name)
    elements = SubElement(system, _q("ssd", "Elements"))
    n = sum(1 for v in pmd.modelVariables if v.name.startswith("q[") and v.causality == "output")
    connections = []
    for oname, _, _ in observers:
        for base in ("q", "qd", "tau"):
            for i in range(1, n + 1):
                connections.append(("plant", f"{base}[{i}]", oname, f"{base}[{i}]"))
    if connect_stop and observers:
        first = observers[0][0]
        connections.append((first, "collision", "plant", "stop"))
        for i in range(1, n + 1):
            connections.append((first, f"r[{i}]", "plant", f"r[{i}]"))

    def inputs_of(element):
        return {bc for _, _, b, bc in connections if b == element}

    # every component gets its own file: two observers may come from same-named FMUs
    comp = SubElement(elements, _q("ssd", "Component"), name="plant",
                      type="application/x-fmu-sharedlibrary", source="resources/plant.fmu")
    _connectors(comp, pmd, inputs_of("plant"))
    _bindings(comp, "plant", plant_params, pmd)
    fmus = {"plant.fmu": plant_fmu}
    for oname, ofmu, oparams in observers:
        omd = read_model_description(str(ofmu))
        c = SubElement(elements, _q("ssd", "Component"), name=oname,
                       type="application/x-fmu-sharedlibrary", source=f"resources/{oname}.fmu")
        _connectors(c, omd, inputs_of(oname))
        _bindings(c, oname, oparams, omd)
        fmus[f"{oname}.fmu"] = ofmu
    cs = SubElement(system, _q("ssd", "Connections"))
    for a, ac, b, bc in connections:
        SubElement(cs, _q("ssd", "Connection"), startElement=a, startConnector=ac,
                   endElement=b, endConnector=bc)
    SubElement(root, _q("ssd", "DefaultExperiment"), startTime="0", stopTime=repr(float(stop_time)))
    ann = SubElement(root, _q("ssd", "Annotations"))
    a = SubElement(ann, _q("ssc", "Annotation"), type="org.cobot-observer.cosim")
    SubElement(a, "CommunicationStep", value=repr(float(step)))
    xml = b'<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="utf-8")
    path = Path(path)
    tmp = Path(tempfile.mkdtemp(prefix="ssp_"))
    try:
        target = tmp / path.name
        with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", xml)
            for fname, f in fmus.items():
                z.write(f, f"resources/{fname}")
        shutil.move(str(target), path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path
