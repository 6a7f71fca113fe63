"""SSP 1.0 export and import of systems made of FMU blocks (``SystemStructure.ssd`` + ``resources/*.fmu`` in a zip).

Export (:func:`export_ssp`) writes one ``ssd:Component`` per :class:`~cosim.runtime.blocks.FMUBlock`
(``source="resources/<file>.fmu"``), one ``ssd:Connector`` per scalar FMU input / output with
its unit, one ``ssd:Connection`` per scalar connection (vector ports are expanded into their
variables), the block's parameter values as an inline ``ssd:ParameterBindings`` /
``ssv:ParameterSet``, and the experiment as ``ssd:DefaultExperiment`` with the macro step in an
annotation (``type="org.pgk-cosim.experiment"``). Only FMU blocks can be exported: a Python or
ONNX block has no SSP representation and is refused with its name.

Import (:func:`import_ssp`) reads such a file (or any SSP 1.0 file whose components are FMUs,
connectors Real and parameters inline Real / Integer values), extracts the FMUs to a folder
and returns the :class:`~cosim.runtime.system.System` (scalar ports), the experiment and the folder.
"""

from __future__ import annotations

import ctypes.util
import os
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.runtime.blocks import FMUBlock
from cosim.runtime.system import System

__all__ = ["export_ssp", "import_ssp", "SSPExperiment", "NS", "engine_environment"]

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
_ANNOTATION = "org.pgk-cosim.experiment"
for _p, _u in NS.items():
    ET.register_namespace(_p, _u)


def engine_environment(env=None) -> dict:
    """The environment in which to run an independent SSP engine (Ecos, libcosim) in a subprocess.

    Ecos (ecospy) links oneTBB (``libtbb.so.12``). Where the system has none, the library of PyPI's
    ``tbb`` package in this environment's ``lib`` folder is put on the library path.
    """
    env = dict(os.environ if env is None else env)
    lib = os.path.join(sys.prefix, "lib")
    if ctypes.util.find_library("tbb") is None and os.path.isfile(os.path.join(lib, "libtbb.so.12")):
        env["LD_LIBRARY_PATH"] = os.pathsep.join(filter(None, [lib, env.get("LD_LIBRARY_PATH")]))
    return env


@dataclass(frozen=True)
class SSPExperiment:
    """``start_time``, ``stop_time`` and ``step_size`` (s) of an SSP file (``step_size`` None if absent)."""

    start_time: float = 0.0
    stop_time: float | None = None
    step_size: float | None = None


def _q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


def _base_unit_attributes(base) -> dict[str, str]:
    """``ssc:BaseUnit`` attributes (non-default exponents, factor, offset) of an fmpy BaseUnit."""
    attrs = {k: str(int(getattr(base, k))) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
             if int(getattr(base, k, 0) or 0) != 0}
    if float(getattr(base, "factor", 1.0) or 1.0) != 1.0:
        attrs["factor"] = repr(float(base.factor))
    if float(getattr(base, "offset", 0.0) or 0.0) != 0.0:
        attrs["offset"] = repr(float(base.offset))
    return attrs


def _scalar_names(block: FMUBlock, port: str) -> list[str]:
    return block.port_variables[port]


#: SSP 1.0 connector types of the port families it has
_SSP_TYPES = {"float": "Real", "String": "String", "Boolean": "Boolean",
              **{t: "Integer" for t in ("Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")}}


def _connector_type(block, port, n_variables: int) -> str:
    """The ``ssc`` element of a port's connectors; ports SSP 1.0 cannot express are refused by name."""
    if n_variables != port.size:
        raise ValueError(f"SSP 1.0 export: port {block.name}.{port.name} is an FMI 3 array of {port.size} values; "
                         "SSP 1.0 connectors are scalars")
    element = _SSP_TYPES.get(port.family)
    if element is None:
        raise ValueError(f"SSP 1.0 export: port {block.name}.{port.name} has type {port.type}, which this export "
                         "does not write (Real, Integer types, Boolean and String are supported)")
    return element


def export_ssp(system: System, path, *, name: str = "system", start_time: float = 0.0,
               stop_time: float | None = None, step_size: float | None = None,
               parameter_set: str = "initialValues") -> Path:
    """Write ``system`` as an SSP 1.0 archive.

    Parameters
    ----------
    system : cosim.runtime.system.System
        Every block must be an :class:`~cosim.runtime.blocks.FMUBlock` (co-simulation).
    path : path-like
        The ``.ssp`` file to write.
    name : str
        System name.
    start_time, stop_time, step_size : float
        Default experiment (s).
    parameter_set : str
        Name of the parameter sets (one per component, the same name everywhere, so that an
        engine that applies parameter sets by name, such as Ecos or libcosim, applies them all).

    Returns
    -------
    pathlib.Path
    """
    system.check()
    bad = [f"{b.name} ({type(b).__name__})" for b in system.blocks.values() if not isinstance(b, FMUBlock)]
    if bad:
        raise ValueError(f"SSP export needs FMU blocks only; these blocks have no SSP form: {bad}")
    if step_size is not None and not step_size > 0:
        raise ValueError(f"step_size must be > 0 s, got {step_size!r}")
    path = Path(path)
    root = ET.Element(_q("ssd", "SystemStructureDescription"), {"version": "1.0", "name": name})
    sysel = ET.SubElement(root, _q("ssd", "System"), {"name": name})
    elements = ET.SubElement(sysel, _q("ssd", "Elements"))
    resources = {}
    units = set()
    unit_defs = {}
    by_path = {}
    for b in system.blocks.values():
        key = b.path.resolve()
        if key not in by_path:
            fname = b.path.name if b.path.name not in resources else f"{b.name}_{b.path.name}"
            by_path[key] = fname
            resources[fname] = b.path
        fname = by_path[key]
        for ud in b.model_description.unitDefinitions:
            unit_defs.setdefault(ud.name, ud.baseUnit)
        comp = ET.SubElement(elements, _q("ssd", "Component"),
                             {"name": b.name, "type": "application/x-fmu-sharedlibrary", "source": f"resources/{fname}"})
        conns = ET.SubElement(comp, _q("ssd", "Connectors"))
        for kind, ports in (("input", b.inputs), ("output", b.outputs)):
            for port in ports:
                names = _scalar_names(b, port.name)
                unit = port.unit if isinstance(port.unit, tuple) else (port.unit,) * port.size
                element = _connector_type(b, port, len(names))
                for var, u in zip(names, unit):
                    c = ET.SubElement(conns, _q("ssd", "Connector"), {"name": var, "kind": kind})
                    ET.SubElement(c, _q("ssc", element), {"unit": u} if u and element == "Real" else {})
                    if u and element == "Real":
                        units.add(u)
        if b.parameters:
            pb = ET.SubElement(comp, _q("ssd", "ParameterBindings"))
            binding = ET.SubElement(pb, _q("ssd", "ParameterBinding"))
            values = ET.SubElement(binding, _q("ssd", "ParameterValues"))
            pset = ET.SubElement(values, _q("ssv", "ParameterSet"), {"version": "1.0", "name": parameter_set})
            params = ET.SubElement(pset, _q("ssv", "Parameters"))
            for key, val in b.parameters.items():
                p = ET.SubElement(params, _q("ssv", "Parameter"), {"name": key})
                if isinstance(val, str):
                    ET.SubElement(p, _q("ssv", "String"), {"value": val})
                elif np.ndim(val) or isinstance(val, (bytes, bytearray)):
                    raise ValueError(f"SSP 1.0 export: parameter {key!r} of block {b.name!r} is an array or binary "
                                     f"value, which SSP 1.0 parameter sets cannot hold")
                elif key in b.boolean_parameters:
                    ET.SubElement(p, _q("ssv", "Boolean"), {"value": "true" if val else "false"})
                elif key in b.integer_parameters:
                    ET.SubElement(p, _q("ssv", "Integer"), {"value": str(int(val))})
                else:
                    ET.SubElement(p, _q("ssv", "Real"), {"value": repr(float(val))})
    # the schema wants at least one Connection inside Connections
    connections = ET.SubElement(sysel, _q("ssd", "Connections")) if system.connections else None
    blocks = system.blocks
    for src, dst in system.connections:
        (sb, sp), (db, dp) = src.split("."), dst.split(".")
        for a, z in zip(_scalar_names(blocks[sb], sp), _scalar_names(blocks[db], dp)):
            ET.SubElement(connections, _q("ssd", "Connection"),
                          {"startElement": sb, "startConnector": a, "endElement": db, "endConnector": z})
    defined = sorted(u for u in units if unit_defs.get(u) is not None)
    if defined:
        # SSP wants each unit with its SI base-unit exponents: taken from the FMUs' own UnitDefinitions
        ue = ET.SubElement(root, _q("ssd", "Units"))
        for u in defined:
            ET.SubElement(ET.SubElement(ue, _q("ssc", "Unit"), {"name": u}), _q("ssc", "BaseUnit"),
                          _base_unit_attributes(unit_defs[u]))
    exp_attrs = {"startTime": repr(float(start_time))}
    if stop_time is not None:
        exp_attrs["stopTime"] = repr(float(stop_time))
    exp = ET.SubElement(root, _q("ssd", "DefaultExperiment"), exp_attrs)
    if step_size is not None:
        ann = ET.SubElement(ET.SubElement(exp, _q("ssd", "Annotations")), _q("ssc", "Annotation"), {"type": _ANNOTATION})
        ET.SubElement(ann, "Experiment", {"stepSize": repr(float(step_size))})
    xml = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", xml)
        for fname, src in resources.items():
            zf.write(src, f"resources/{fname}")
    return path


def import_ssp(path, *, extract_to=None) -> tuple[System, SSPExperiment, Path]:
    """Read an SSP 1.0 archive into a :class:`~cosim.runtime.system.System` of FMU blocks.

    Parameters
    ----------
    path : path-like
        The ``.ssp`` file.
    extract_to : path-like, optional
        Folder for the FMUs (default: a new temporary folder, returned so the caller can
        remove it).

    Returns
    -------
    system : cosim.runtime.system.System
        One :class:`~cosim.runtime.blocks.FMUBlock` per component, named like it, with scalar ports.
    experiment : SSPExperiment
    folder : pathlib.Path
        Where the FMUs were extracted.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"SSP file {str(path)!r} does not exist")
    try:
        zf = zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        raise ValueError(f"{str(path)!r} is not an SSP archive (not a zip file)") from None
    with zf:
        if "SystemStructure.ssd" not in zf.namelist():
            raise ValueError(f"{str(path)!r} has no SystemStructure.ssd")
        created = extract_to is None
        folder = Path(tempfile.mkdtemp(prefix="cosim_ssp_")) if created else Path(extract_to)
        folder.mkdir(parents=True, exist_ok=True)
        try:
            system, experiment = _read_ssd(path, zf, folder)
        except BaseException:
            if created:
                shutil.rmtree(folder, ignore_errors=True)
            raise
    return system, experiment, folder


def _read_ssd(path: Path, zf: zipfile.ZipFile, folder: Path) -> tuple[System, SSPExperiment]:
    root = ET.fromstring(zf.read("SystemStructure.ssd"))
    sysel = root.find("ssd:System", NS)
    if sysel is None:
        raise ValueError(f"{str(path)!r}: SystemStructure.ssd has no ssd:System element")
    blocks = []
    for comp in sysel.findall("ssd:Elements/ssd:Component", NS):
        cname, source = comp.get("name"), comp.get("source")
        ctype = comp.get("type", "application/x-fmu-sharedlibrary")
        if ctype != "application/x-fmu-sharedlibrary" or not source:
            raise ValueError(f"{str(path)!r}: component {cname!r} has type {ctype!r}; only FMU components are supported")
        if source not in zf.namelist():
            raise ValueError(f"{str(path)!r}: component {cname!r} refers to {source!r}, which is not in the archive")
        target = folder / source
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(zf.read(source))
        params = {}
        for binding in comp.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            unsupported = [a for a in ("source", "prefix") if binding.get(a)]
            if unsupported or binding.find("ssd:ParameterMapping", NS) is not None:
                what = ", ".join(f"{a}={binding.get(a)!r}" for a in unsupported) or "a ParameterMapping"
                raise ValueError(f"{str(path)!r}: component {cname!r} binds parameters through {what}; only inline "
                                 "ssv:ParameterSet values are supported")
        for p in comp.findall("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/"
                              "ssv:ParameterSet/ssv:Parameters/ssv:Parameter", NS):
            real, integer, boolean = (p.find(f"ssv:{t}", NS) for t in ("Real", "Integer", "Boolean"))
            if real is not None:
                params[p.get("name")] = float(real.get("value"))
            elif integer is not None:
                params[p.get("name")] = int(integer.get("value"))
            elif boolean is not None:
                params[p.get("name")] = boolean.get("value") in ("true", "1")
            else:
                raise ValueError(f"{str(path)!r}: parameter {p.get('name')!r} of {cname!r} is not Real, Integer "
                                 "or Boolean")
        blocks.append(FMUBlock(target, cname, parameters=params))
    system = System(blocks)
    for c in sysel.findall("ssd:Connections/ssd:Connection", NS):
        system.connect(f"{c.get('startElement')}.{c.get('startConnector')}",
                       f"{c.get('endElement')}.{c.get('endConnector')}")
    exp = root.find("ssd:DefaultExperiment", NS)
    experiment = SSPExperiment()
    if exp is not None:
        step = None
        for ann in exp.findall("ssd:Annotations/ssc:Annotation", NS):
            if ann.get("type") == _ANNOTATION:
                e = ann.find("Experiment")
                if e is not None and e.get("stepSize"):
                    step = float(e.get("stepSize"))
        stop = exp.get("stopTime")
        experiment = SSPExperiment(float(exp.get("startTime", 0.0)), None if stop is None else float(stop), step)
    system.check()
    return system, experiment

