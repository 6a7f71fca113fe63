"""The FMU archive: its zip layout, the build descriptions of its sources, ``documentation/index.html``, the golden run.

An FMU of model ``<name>`` holds::

    modelDescription.xml                FMI 2: <SourceFiles> in each interface lists the C to compile
    binaries/linux64/<name>.so          (FMI 2)   or   binaries/x86_64-linux/<name>.so     (FMI 3)
    binaries/win64/<name>.dll           (FMI 2)   or   binaries/x86_64-windows/<name>.dll  (FMI 3), optional
    sources/                            the generated C, model_config.h and the FMI glue
    sources/buildDescription.xml        (FMI 3) the same list of C files
    documentation/index.html            the variable table, and how to rebuild the binary
    documentation/reference.csv         the golden run (when computed)

The binaries are built for a documented baseline ISA (:data:`fmus.codegen.BASELINE_ISA`), and the
sources compile on their own with any C99 compiler and the FMI headers of the importer (the
``binaries/`` folder deleted, ``fmpy compile`` or :func:`fmpy.build.build_platform_binary`,
OpenModelica and Dymola rebuild it from :data:`SOURCE_UNITS`).

The golden run is the *Python/CasADi* model, not the FMU (:func:`fmus.reference.simulate`: scipy
``solve_ivp``, DOP853, rtol 1e-11, atol 1e-12, with its event search for state events) over the
model's ``default_experiment`` with inputs and parameters at their start values (discrete models
iterated at their sample instants), so that an FMU run compared with it checks the generated C and
the glue against the symbolic model.
"""

from __future__ import annotations

import csv
import html
import io
import logging
import sys
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from fmus.model import FmuModel
from fmus.model_description import model_description_xml

__all__ = ["platform_folder", "golden_run", "reference_csv", "documentation_html", "write_fmu",
           "build_description_xml", "check_fmu", "SOURCE_UNITS", "PLATFORMS"]

log = logging.getLogger("fmus.package")

#: The translation units of the binary of each FMI version, relative to ``sources/`` (the generated
#: model is one unit, ``model_unit.c`` including ``model_casadi.c``; each glue unit includes ``fmu_core.c``).
SOURCE_UNITS = {2: ("model_unit.c", "fmi2_glue.c"), 3: ("model_unit.c", "fmi3_glue.c")}
#: The binary folders of the platforms an FMU can carry: ``{platform: {fmi_version: folder}}``.
PLATFORMS = {"linux": {2: "linux64", 3: "x86_64-linux"}, "win64": {2: "win64", 3: "x86_64-windows"}}
_SUFFIX = {"linux": ".so", "win64": ".dll"}


def platform_folder(fmi_version: int, platform: str = "linux") -> str:
    """``binaries/<folder>`` of ``platform``: ``linux64`` / ``x86_64-linux`` (host), ``win64`` / ``x86_64-windows``."""
    if platform == "linux" and sys.platform != "linux":
        raise RuntimeError(f"FMU builds are implemented for Linux x86_64, not {sys.platform}")
    if platform not in PLATFORMS:
        raise ValueError(f"platform must be one of {sorted(PLATFORMS)}, got {platform!r}")
    return PLATFORMS[platform][fmi_version]


def golden_run(model: FmuModel) -> tuple[list[str], np.ndarray]:
    """Reference run of the CasADi model: inputs/parameters at start values, default experiment grid.

    Returns the column names (``time`` then the outputs in value-reference order) and the rows.
    The run is :func:`fmus.reference.simulate`: continuous models through scipy ``solve_ivp``
    (DOP853, rtol 1e-11, atol 1e-12, state events located by its event search), discrete ones
    sample by sample.
    """
    from fmus.reference import simulate

    table = model.variable_table()
    t, xs, ys = simulate(model)
    cols, data = ["time"], [t]
    x_names = [s.name for s in model.states]
    y_names = [s.name for s in model.outputs]
    for v in (v for v in table if v.causality == "output"):
        cols.append(v.name)
        data.append(xs[:, x_names.index(v.name)] if v.kind == "state" else ys[:, y_names.index(v.name)])
    return cols, np.column_stack(data)


def reference_csv(model: FmuModel) -> str:
    """The text of the reference CSV: the :func:`golden_run`, one header row, floats written exactly (``repr``)."""
    cols, rows = golden_run(model)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(cols)
    for r in rows:
        writer.writerow([repr(float(x)) for x in r])
    return buf.getvalue()


def documentation_html(model: FmuModel, fmi_version: int, platforms: tuple[str, ...] = ("linux",),
                       isa: tuple[str, ...] = ()) -> str:
    """``documentation/index.html``: what the FMU is, what doStep (and Model Exchange) compute, its binaries and
    sources, its variables."""
    table = model.variable_table()
    esc = html.escape
    rows = "\n".join(
        f"<tr><td>{esc(v.name)}</td><td>{v.value_reference}</td><td>{v.causality}</td><td>{v.variability}</td>"
        f"<td>{esc(v.unit or '')}</td><td>{'' if v.start is None else v.start}</td><td>{esc(v.description)}</td></tr>"
        for v in table)
    kinds = "CS + ME" if model.has_model_exchange else "CS"
    semantics = "".join(f"<p>{esc(text)}</p>" for text in model.semantics())
    folders = ", ".join(f"<code>binaries/{PLATFORMS[p][fmi_version]}</code>" for p in platforms)
    listing = ("the <code>SourceFiles</code> of <code>modelDescription.xml</code>" if fmi_version == 2
               else "<code>sources/buildDescription.xml</code>")
    units = ", ".join(f"<code>{u}</code>" for u in SOURCE_UNITS[fmi_version])
    return (f"<html><head><title>{model.name}</title></head><body><h1>{model.name} (FMI {fmi_version}.0, "
            f"{kinds})</h1><p>{esc(model.description)}</p>"
            f"<p>Generated by pgk-cosim from a CasADi model. <code>reference.csv</code> holds a golden run "
            f"of the CasADi model.</p>{semantics}"
            f"<p>Binaries: {folders}, compiled for the baseline instruction set "
            f"<code>{esc(' '.join(isa) or 'of the compiler')}</code>. For another platform, rebuild the binary from "
            f"<code>sources/</code>: the translation units are {units} (listed in {listing}); they need a C99 "
            f"compiler, the FMI {fmi_version}.0 headers and the C math library (e.g. <code>fmpy compile</code>).</p>"
            f"<table border='1'><tr><th>name</th><th>vr</th><th>causality</th><th>variability</th>"
            f"<th>unit</th><th>start</th><th>description</th></tr>{rows}</table></body></html>\n")


def build_description_xml(model: FmuModel) -> str:
    """``sources/buildDescription.xml`` (FMI 3.0): one C99 source file set, the units of :data:`SOURCE_UNITS`."""
    root = ET.Element("fmiBuildDescription", {"fmiVersion": "3.0"})
    config = ET.SubElement(root, "BuildConfiguration", {"modelIdentifier": model.name})
    files = ET.SubElement(config, "SourceFileSet", {"language": "C99"})
    for unit in SOURCE_UNITS[3]:
        ET.SubElement(files, "SourceFile", {"name": unit})
    ET.SubElement(config, "Library", {"name": "m", "external": "true",
                                      "description": "the C math library (-lm where it is separate)"})
    tree = ET.ElementTree(root)
    ET.indent(tree, space="  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def write_fmu(path: Path, model: FmuModel, fmi_version: int, token: str, binaries: Mapping[str, Path],
              sources: Mapping[str, str], reference: Path | None = None, isa: tuple[str, ...] = ()) -> Path:
    """Zip the FMU of ``model`` to ``path`` (the caller writes it under a temporary name and renames it).

    Parameters
    ----------
    path : Path
        The ``.fmu`` to write.
    model : FmuModel
    fmi_version : {2, 3}
    token : str
        The ``guid`` / ``instantiationToken`` compiled into the binaries.
    binaries : mapping
        Platform (a key of :data:`PLATFORMS`) -> the compiled library (it holds the FMI 2.0 and the FMI 3.0
        functions), packed as ``binaries/<folder>/<name>.so`` or ``.dll``.
    sources : mapping
        File name -> C text, packed into ``sources/``.
    reference : Path, optional
        The reference CSV, packed as ``documentation/reference.csv``.
    isa : tuple of str
        The baseline instruction-set flags of the binaries (for the documentation).
    """
    path = Path(path)
    platforms = tuple(binaries)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("modelDescription.xml",
                    model_description_xml(model, fmi_version, token, source_files=SOURCE_UNITS[fmi_version]))
        for platform, library in binaries.items():
            zf.write(library, f"binaries/{platform_folder(fmi_version, platform)}/{model.name}{_SUFFIX[platform]}")
        for name, text in sources.items():
            zf.writestr(f"sources/{name}", text)
        if fmi_version == 3:
            zf.writestr("sources/buildDescription.xml", build_description_xml(model))
        zf.writestr("documentation/index.html", documentation_html(model, fmi_version, platforms, isa))
        if reference is not None:
            zf.write(reference, "documentation/reference.csv")
    return path


def check_fmu(path: str | Path) -> list[str]:
    """The problems :func:`fmpy.validation.validate_fmu` finds in the FMU at ``path`` (empty: valid).

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    ValueError
        ``path`` is not an FMU at all (not a zip archive): one line naming the file.
    """
    from fmpy.validation import validate_fmu

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such FMU file: {path}")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path} is not an FMU: not a zip archive")
    log.info("%s: validating with fmpy", path.name)
    try:
        return list(validate_fmu(str(path)))
    except (zipfile.BadZipFile, OSError, EOFError) as exc:   # a damaged archive that still looks like a zip
        raise ValueError(f"{path} is not a readable FMU: {exc}") from exc
