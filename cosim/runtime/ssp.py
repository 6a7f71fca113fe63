"""SSP 1.0 export and import of systems made of FMU blocks (``SystemStructure.ssd`` + ``resources/*.fmu`` in a zip).

Export (:func:`export_ssp`) writes one ``ssd:Component`` per :class:`~cosim.runtime.blocks.FMUBlock`
(``source="resources/<file>.fmu"``), one ``ssd:Connector`` per scalar FMU input / output with
its unit, one ``ssd:Connection`` per scalar connection (vector ports are expanded into their
variables), the block's parameter values as an inline ``ssd:ParameterBindings`` /
``ssv:ParameterSet``, and the experiment as ``ssd:DefaultExperiment`` with the macro step in an
annotation (``type="org.pgk-cosim.experiment"``). Only FMU blocks can be exported: a Python or
ONNX block has no SSP representation and is refused with its name.

Import (:func:`import_ssp`) reads such a file (or any SSP 1.0 file whose components are FMUs and
whose parameters are inline values), extracts the ``SystemStructure.ssd`` and the FMUs to a folder
and returns the :class:`~cosim.runtime.system.System` (scalar ports), the experiment and the folder.
An archive is untrusted input: unsafe member names, links, device entries and archives over the
documented limits (:data:`MAX_MEMBERS`, :data:`MAX_BYTES`, :data:`MAX_XML_BYTES`) are refused
before anything is written, members are streamed to disk, and the XML is parsed by ``defusedxml``.
:func:`fmu_only` takes the part of a system that SSP can hold. Running a file in this master, Ecos or
libcosim is :func:`cosim.runtime.engines.run_ssp`.
"""

from __future__ import annotations

import ctypes.util
import os
import shutil
import stat
import sys
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

import defusedxml.ElementTree as DefusedET
import numpy as np
from defusedxml import DefusedXmlException

from cosim.runtime.blocks import FMUBlock
from cosim.runtime.system import System

__all__ = ["export_ssp", "import_ssp", "SSPExperiment", "NS", "MAX_MEMBERS", "MAX_BYTES", "MAX_XML_BYTES",
           "fmu_only", "read_ssd_root", "engine_environment", "DEFAULT_PARAMETER_SET"]

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
_ANNOTATION = "org.pgk-cosim.experiment"
#: The name :func:`export_ssp` gives every component's parameter set.
DEFAULT_PARAMETER_SET = "initialValues"
for _p, _u in NS.items():
    ET.register_namespace(_p, _u)


def engine_environment(env=None) -> dict:
    """The environment for a subprocess that runs a plain ``import ecospy`` (kept for such scripts).

    Ecos (ecospy) links oneTBB (``libtbb.so.12``). Where the system has none, the library of PyPI's
    ``tbb`` package in this environment's ``lib`` folder is put on the library path. Code that can
    call :func:`cosim.runtime.engines.import_ecospy` instead needs no library path at all.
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


def fmu_only(system: System) -> tuple[System, list[str], list[tuple[str, str]]]:
    """The part of ``system`` that SSP can hold: its FMU blocks and the connections between them.

    Returns
    -------
    part : cosim.runtime.system.System
        The FMU blocks (the same objects) and the connections whose two ends are FMU blocks. An
        FMU input that a left-out block fed is unconnected in ``part``: it keeps its start value.
    left_out : list of str
        ``"name (BlockType)"`` of every other block.
    dropped : list of (str, str)
        The connections that had a left-out block at one end.
    """
    keep = {n: b for n, b in system.blocks.items() if isinstance(b, FMUBlock)}
    left_out = [f"{n} ({type(b).__name__})" for n, b in system.blocks.items() if n not in keep]
    kept, dropped = [], []
    for src, dst in system.connections:
        (kept if src.split(".")[0] in keep and dst.split(".")[0] in keep else dropped).append((src, dst))
    return System(keep.values(), kept), left_out, dropped


def export_ssp(system: System, path, *, name: str = "system", start_time: float = 0.0,
               stop_time: float | None = None, step_size: float | None = None,
               parameter_set: str = DEFAULT_PARAMETER_SET) -> Path:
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
    if path.is_dir():
        raise ValueError(f"SSP export: {str(path)!r} is a folder; give the .ssp file to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    # all or nothing: the archive is written beside its target and renamed into place
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as fh, zipfile.ZipFile(fh, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("SystemStructure.ssd", xml)
            for fname, src in resources.items():
                zf.write(src, f"resources/{fname}")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


# -- import -----------------------------------------------------------------------------------------
#: Limits of :func:`import_ssp` (each one a keyword argument that overrides it): at most ``MAX_MEMBERS``
#: archive members, at most ``MAX_BYTES`` uncompressed bytes in all (declared by the archive, and
#: counted again while reading), at most ``MAX_XML_BYTES`` for each XML file parsed in memory (the
#: ``SystemStructure.ssd`` and each FMU's ``modelDescription.xml``). The FMUs inside are zip archives
#: too and are held to the same limits.
MAX_MEMBERS = 1000
MAX_BYTES = 1 << 30
MAX_XML_BYTES = 64 << 20
_CHUNK = 1 << 20  # bytes read and written at a time: the memory an extraction needs, whatever the member size
_SSD = "SystemStructure.ssd"


def import_ssp(path, *, extract_to=None, max_members: int = MAX_MEMBERS, max_bytes: int = MAX_BYTES,
               max_xml_bytes: int = MAX_XML_BYTES) -> tuple[System, SSPExperiment, Path]:
    """Read an SSP 1.0 archive into a :class:`~cosim.runtime.system.System` of FMU blocks.

    The archive is untrusted input. Before anything is written, it is refused (``ValueError``
    naming the member and the reason) when a member name is absolute, holds a ``..``
    component, a backslash or a drive letter, or is repeated; when a member is a symbolic link
    or a device, FIFO or socket entry; when it has more than ``max_members`` members or its
    members declare more than ``max_bytes`` uncompressed bytes in all. The same checks apply to
    each FMU inside (an FMU is a zip archive too) and to the ``source`` of each component. Members
    are streamed to disk in 1 MiB chunks, counting the bytes actually read against the declared
    size and the limit, so memory stays bounded whatever the archive holds. The
    ``SystemStructure.ssd`` and each FMU's ``modelDescription.xml`` (at most ``max_xml_bytes``
    each) are parsed with ``defusedxml``: a DTD, an entity declaration or an external reference
    is refused.

    Parameters
    ----------
    path : path-like
        The ``.ssp`` file.
    extract_to : path-like, optional
        Folder for the FMUs (default: a new temporary folder, returned so the caller can
        remove it). Nothing is written outside it.
    max_members, max_bytes, max_xml_bytes : int
        Limits (count, bytes); the defaults are :data:`MAX_MEMBERS`, :data:`MAX_BYTES` and
        :data:`MAX_XML_BYTES`.

    Returns
    -------
    system : cosim.runtime.system.System
        One :class:`~cosim.runtime.blocks.FMUBlock` per component, named like it, with scalar ports.
    experiment : SSPExperiment
    folder : pathlib.Path
        Where the ``SystemStructure.ssd`` and the FMUs were extracted: an unpacked SSP that other
        engines can load.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"SSP file {str(path)!r} does not exist")
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as exc:
        raise ValueError(f"{str(path)!r} is not an SSP archive (not a zip file: {exc})") from None
    with zf:
        limits = _Limits(max_members, max_bytes, max_xml_bytes)
        infos = _checked_members(zf, str(path), limits)
        if _SSD not in infos:
            raise ValueError(f"{str(path)!r} has no {_SSD}")
        ssd = _read_xml(zf, infos[_SSD], str(path), max_xml_bytes)
        root = _parse_xml(ssd, f"{path}:{_SSD}")
        created = extract_to is None
        folder = Path(tempfile.mkdtemp(prefix="cosim_ssp_")) if created else Path(extract_to)
        if folder.exists() and not folder.is_dir():
            raise ValueError(f"extract_to {str(folder)!r} is a file, not a folder")
        try:
            folder.mkdir(parents=True, exist_ok=True)
            system, experiment = _read_ssd(path, root, zf, infos, folder, limits)
            _write_inside(folder, _SSD, [ssd])
        except BaseException:
            if created:
                shutil.rmtree(folder, ignore_errors=True)
            raise
    return system, experiment, folder


@dataclass
class _Limits:
    """What an import may still read: members per archive, uncompressed bytes left (all archives), bytes per XML file."""

    members: int
    bytes_left: int
    xml_bytes: int


def _unsafe_name(name: str) -> str | None:
    """Why a member name (or a component's ``source``) may not become a path inside the target folder, or None."""
    if not name or "\x00" in name:
        return "is empty or holds a NUL byte"
    if "\\" in name:
        return "holds a backslash (a Windows path separator)"
    if name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        return "is an absolute path"
    if ".." in name.split("/"):
        return "has a '..' component"
    return None


def _unsafe_kind(info: zipfile.ZipInfo) -> str | None:
    """Why a member's file type (the Unix mode in its external attributes) is refused, or None."""
    mode = stat.S_IFMT(info.external_attr >> 16)
    if mode in (0, stat.S_IFREG, stat.S_IFDIR):
        return None
    return "is a symbolic link" if mode == stat.S_IFLNK else "is a device, FIFO or socket entry"


def _checked_members(zf: zipfile.ZipFile, label: str, limits: _Limits) -> dict[str, zipfile.ZipInfo]:
    """The members of ``zf`` by name, once every one has passed the checks of :func:`import_ssp`."""
    infos = zf.infolist()
    if len(infos) > limits.members:
        raise ValueError(f"{label!r} has {len(infos)} members; at most {limits.members} are accepted")
    by_name: dict[str, zipfile.ZipInfo] = {}
    declared = 0
    for info in infos:
        reason = _unsafe_name(info.filename) or _unsafe_kind(info)
        if reason is None and info.filename in by_name:
            reason = "appears more than once"
        if reason is not None:
            raise ValueError(f"{label!r}: member {info.filename!r} {reason}; the archive is refused")
        by_name[info.filename] = info
        declared += info.file_size
    if declared > limits.bytes_left:
        raise ValueError(f"{label!r}: its members declare {declared} uncompressed bytes; at most "
                         f"{limits.bytes_left} are accepted")
    return by_name


def _chunks(zf: zipfile.ZipFile, info: zipfile.ZipInfo, label: str, limits: _Limits):
    """The bytes of one member, ``_CHUNK`` at a time, refused as soon as more is read than declared or allowed."""
    read = 0
    try:
        with zf.open(info) as fh:
            while chunk := fh.read(_CHUNK):
                read += len(chunk)
                if read > info.file_size or read > limits.bytes_left:
                    raise ValueError(f"{label!r}: member {info.filename!r} holds more than its declared "
                                     f"{info.file_size} bytes or the {limits.bytes_left} bytes left to the import")
                yield chunk
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, NotImplementedError) as exc:
        raise ValueError(f"{label!r}: member {info.filename!r} cannot be read: {exc}") from None
    if read != info.file_size:
        raise ValueError(f"{label!r}: member {info.filename!r} holds {read} bytes, not its declared {info.file_size}")
    limits.bytes_left -= read


def _read_xml(zf, info, label: str, max_xml_bytes: int) -> bytes:
    """The bytes of an XML member, which is parsed in memory: at most ``max_xml_bytes``."""
    if info.file_size > max_xml_bytes:
        raise ValueError(f"{label!r}: {info.filename} declares {info.file_size} bytes; at most {max_xml_bytes} "
                         "are accepted")
    return b"".join(_chunks(zf, info, label, _Limits(0, max_xml_bytes, max_xml_bytes)))


def _parse_xml(data: bytes, label: str):
    """The element tree of ``data``; a DTD, an entity or an external reference is refused (``defusedxml``)."""
    try:
        return DefusedET.fromstring(data, forbid_dtd=True, forbid_entities=True, forbid_external=True)
    except DefusedXmlException as exc:
        raise ValueError(f"{label}: refused XML ({type(exc).__name__}: {exc}); an SSD needs no DTD or entities") from None
    except ET.ParseError as exc:
        raise ValueError(f"{label}: not well-formed XML: {exc}") from None
    except LookupError as exc:  # the XML declaration names an encoding Python does not know
        raise ValueError(f"{label}: {exc}") from None


def _write_inside(folder: Path, name: str, chunks) -> Path:
    """Write ``chunks`` to ``folder/name`` through a temporary file renamed into place, never outside ``folder``.

    An existing file, or a symbolic link, at the target is replaced, not followed; a symbolic
    link among the parent folders that leads out of ``folder`` is refused.
    """
    base = folder.resolve()
    target = base / name
    parent = base
    for part in Path(name).parent.parts:  # one folder at a time, so that no folder is made through a link
        parent = parent / part
        if parent.is_symlink():
            raise ValueError(f"{name!r} would be written through the symbolic link {parent}; refused")
        if parent.exists() and not parent.is_dir():
            raise ValueError(f"{name!r} needs the folder {parent}, which is a file")
        parent.mkdir(exist_ok=True)
    if target.is_dir() and not target.is_symlink():
        raise ValueError(f"{name!r} would replace the folder {target}")
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".ssp_", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as fh:
            for chunk in chunks:
                fh.write(chunk)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def _extract_fmu(zf, info, label: str, folder: Path, limits: _Limits) -> Path:
    """Extract one FMU member into ``folder``, then check the FMU (a zip archive) like the SSP itself."""
    if info.is_dir():
        raise ValueError(f"{label!r}: {info.filename!r} is a folder, not an FMU")
    target = _write_inside(folder, info.filename, _chunks(zf, info, label, limits))
    inner_label = f"{label}:{info.filename}"
    try:
        with zipfile.ZipFile(target) as inner:
            members = _checked_members(inner, inner_label, limits)
            if "modelDescription.xml" not in members:
                raise ValueError(f"{label!r}: {info.filename!r} is not an FMU (no modelDescription.xml)")
            # parsed here by defusedxml first: the FMU loader parses it again, with fewer safeguards
            md = _read_xml(inner, members["modelDescription.xml"], inner_label, limits.xml_bytes)
            _parse_xml(md, f"{inner_label}:modelDescription.xml")
    except zipfile.BadZipFile as exc:
        raise ValueError(f"{label!r}: {info.filename!r} is not an FMU (not a zip file: {exc})") from None
    # the FMU is unpacked again when it is loaded: its contents count against what the import may write
    limits.bytes_left -= sum(m.file_size for m in members.values())
    return target


def _number(el, attr: str, what: str, kind=float):
    text = el.get(attr)
    try:
        return kind(text)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: {attr}={text!r} is not a valid {kind.__name__}") from None


def _read_ssd(path: Path, root, zf: zipfile.ZipFile, infos: dict, folder: Path,
              limits: _Limits) -> tuple[System, SSPExperiment]:
    label = str(path)
    if root.tag != _q("ssd", "SystemStructureDescription"):
        raise ValueError(f"{label!r}: {_SSD} is not an SSP 1.0 SystemStructureDescription (root {root.tag!r})")
    sysel = root.find("ssd:System", NS)
    if sysel is None:
        raise ValueError(f"{label!r}: {_SSD} has no ssd:System element")
    blocks, extracted = [], {}
    for comp in sysel.findall("ssd:Elements/ssd:Component", NS):
        cname, source = comp.get("name"), comp.get("source")
        ctype = comp.get("type", "application/x-fmu-sharedlibrary")
        if ctype != "application/x-fmu-sharedlibrary" or not source:
            raise ValueError(f"{label!r}: component {cname!r} has type {ctype!r}; only FMU components are supported")
        reason = _unsafe_name(source) or (f"is a URI ({source.split(':')[0]}:)" if ":" in source else None)
        if reason is not None:
            raise ValueError(f"{label!r}: component {cname!r} has source {source!r}, which {reason}")
        if source not in infos:
            raise ValueError(f"{label!r}: component {cname!r} refers to {source!r}, which is not in the archive")
        if source not in extracted:
            extracted[source] = _extract_fmu(zf, infos[source], label, folder, limits)
        params = {}
        for binding in comp.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            unsupported = [a for a in ("source", "prefix") if binding.get(a)]
            if unsupported or binding.find("ssd:ParameterMapping", NS) is not None:
                what = ", ".join(f"{a}={binding.get(a)!r}" for a in unsupported) or "a ParameterMapping"
                raise ValueError(f"{label!r}: component {cname!r} binds parameters through {what}; only inline "
                                 "ssv:ParameterSet values are supported")
        for p in comp.findall("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/"
                              "ssv:ParameterSet/ssv:Parameters/ssv:Parameter", NS):
            pname = p.get("name")
            what = f"{label!r}: parameter {pname!r} of {cname!r}"
            real, integer, boolean, string = (p.find(f"ssv:{t}", NS) for t in ("Real", "Integer", "Boolean", "String"))
            if real is not None:
                params[pname] = _number(real, "value", what)
            elif integer is not None:
                params[pname] = _number(integer, "value", what, int)
            elif boolean is not None:
                params[pname] = boolean.get("value") in ("true", "1")
            elif string is not None:
                params[pname] = string.get("value", "")
            else:
                raise ValueError(f"{what} is not Real, Integer, Boolean or String")
        blocks.append(FMUBlock(extracted[source], cname, parameters=params))
    system = System(blocks)
    for c in sysel.findall("ssd:Connections/ssd:Connection", NS):
        system.connect(f"{c.get('startElement')}.{c.get('startConnector')}",
                       f"{c.get('endElement')}.{c.get('endConnector')}")
    exp = root.find("ssd:DefaultExperiment", NS)
    experiment = SSPExperiment()
    if exp is not None:
        what = f"{label!r}: ssd:DefaultExperiment"
        step = None
        for ann in exp.findall("ssd:Annotations/ssc:Annotation", NS):
            if ann.get("type") == _ANNOTATION:
                e = ann.find("Experiment")
                if e is not None and e.get("stepSize"):
                    step = _number(e, "stepSize", what)
        stop = None if exp.get("stopTime") is None else _number(exp, "stopTime", what)
        start = 0.0 if exp.get("startTime") is None else _number(exp, "startTime", what)
        experiment = SSPExperiment(start, stop, step)
    system.check()
    return system, experiment


def read_ssd_root(folder):
    """The parsed ``SystemStructure.ssd`` of a folder written by :func:`import_ssp` (parsed by ``defusedxml``)."""
    path = Path(folder) / _SSD
    size = path.stat().st_size
    if size > MAX_XML_BYTES:
        raise ValueError(f"{str(path)!r} has {size} bytes; at most {MAX_XML_BYTES} are accepted")
    return _parse_xml(path.read_bytes(), str(path))
