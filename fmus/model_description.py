"""``modelDescription.xml`` for FMI 2.0 and FMI 3.0 (CS + ME), generated from one :class:`~fmus.model.FmuModel`.

Both versions come from the same :class:`~fmus.variables.VariableTable` and the same
:class:`~fmus.model.ModelStructure` (dependencies from the CasADi sparsity, so direct feedthrough
is declared exactly where an output depends on an input). The document is built as an
:mod:`xml.etree.ElementTree` tree, so quoting and nesting are the XML library's, not ours.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence

from fmus.model import FmuModel

__all__ = ["model_description_xml", "model_description_tree", "LOG_CATEGORIES", "GENERATION_TOOL"]

GENERATION_TOOL = "pgk-cosim fmus"

LOG_CATEGORIES = (
    ("logStatusError", "errors: bad input, out-of-range parameters, calls in the wrong state, invalid states"),
    ("logStatusDiscard", "doStep discarded: the DOPRI5 solver could not meet its tolerance, or a step exceeded "
                         "its sample or event budget"),
    ("logStatusWarning", "warnings"),
    ("logCalls", "trace of the FMI calls"),
)

# The capability flags both interfaces declare; FMI 3 renamed them.
_CAPABILITIES = {
    2: dict(canGetAndSetFMUstate="true", canSerializeFMUstate="true", providesDirectionalDerivative="true"),
    3: dict(canGetAndSetFMUState="true", canSerializeFMUState="true", providesDirectionalDerivatives="true"),
}


def _num(x) -> str:
    if isinstance(x, int):
        return str(x)
    return repr(float(x))


def _element(parent: ET.Element | None, tag: str, **attrs) -> ET.Element:
    """A child of ``parent`` (a root when None) with the attributes that are set (None and "" are left out)."""
    kept = {k: str(v) for k, v in attrs.items() if v is not None and v != ""}
    return ET.Element(tag, kept) if parent is None else ET.SubElement(parent, tag, kept)


def model_description_tree(model: FmuModel, fmi_version: int, token: str,
                           source_files: Sequence[str] = ()) -> ET.ElementTree:
    """The ``modelDescription.xml`` of ``model`` for FMI ``fmi_version`` as an ElementTree.

    Parameters
    ----------
    model : FmuModel
        The model.
    fmi_version : {2, 3}
        FMI major version.
    token : str
        The FMI 2 ``guid`` / FMI 3 ``instantiationToken`` (also compiled into the binary).
    source_files : sequence of str
        FMI 2: the C files under ``sources/`` that compile into the binary, declared as ``<SourceFiles>``
        of each interface so that an importer can rebuild it (FMI 3 lists them in
        ``sources/buildDescription.xml`` instead, :func:`fmus.package.build_description_xml`).
    """
    if fmi_version not in (2, 3):
        raise ValueError(f"fmi_version must be 2 or 3, got {fmi_version!r}")
    table = model.variable_table()
    structure = model.structure()
    t0, t1, h = model.default_experiment
    ident = model.name
    caps = _CAPABILITIES[fmi_version]
    if fmi_version == 2:
        root = _element(None, "fmiModelDescription", fmiVersion="2.0", modelName=model.name, guid=token,
                        description=model.description, generationTool=GENERATION_TOOL,
                        variableNamingConvention="flat", numberOfEventIndicators=str(model.n_events))
        interfaces = [_element(root, "ModelExchange", modelIdentifier=ident, **caps)] if model.has_model_exchange \
            else []
        interfaces.append(_element(root, "CoSimulation", modelIdentifier=ident,
                                   canHandleVariableCommunicationStepSize="true", **caps))
        for interface in interfaces if source_files else ():
            listing = _element(interface, "SourceFiles")
            for name in source_files:
                _element(listing, "File", name=name)
    else:
        root = _element(None, "fmiModelDescription", fmiVersion="3.0", modelName=model.name,
                        instantiationToken=token, description=model.description, generationTool=GENERATION_TOOL,
                        variableNamingConvention="flat")
        if model.has_model_exchange:
            # CompletedIntegratorStep reports Discards of invalid states and events an importer's root finder
            # missed; FMI 3 importers call it only when asked to (FMI 2 always does)
            _element(root, "ModelExchange", modelIdentifier=ident, needsCompletedIntegratorStep="true", **caps)
        _element(root, "CoSimulation", modelIdentifier=ident, canHandleVariableCommunicationStepSize="true",
                 mightReturnEarlyFromDoStep="false", **caps)
    if table.units:
        units = _element(root, "UnitDefinitions")
        for unit in table.units:
            declared = _element(units, "Unit", name=unit)
            base = table.unit_base(unit)
            if base is not None:  # a unit of unknown symbols is declared by name only, never dropped
                _element(declared, "BaseUnit", **{k: _num(v) for k, v in base.items()})
    categories = _element(root, "LogCategories")
    for name, text in LOG_CATEGORIES:
        _element(categories, "Category", name=name, description=text)
    _element(root, "DefaultExperiment", startTime=_num(t0), stopTime=_num(t1), stepSize=_num(h))
    variables = _element(root, "ModelVariables")
    index = {}  # FMI 2 uses 1-based indices into ModelVariables
    # FMI 2 makes the independent variable optional, and FMI Library based importers (libcosim,
    # OMSimulator) reject a start-less "time"; FMI 3 requires it. So it is declared for FMI 3 only.
    listed = [v for v in table if fmi_version == 3 or v.kind != "independent"]
    for k, v in enumerate(listed, start=1):
        index[v.value_reference] = k
        common = dict(name=v.name, valueReference=v.value_reference, description=v.description,
                      causality=v.causality, variability=v.variability, initial=v.initial)
        values = dict(start=None if v.start is None else _num(v.start),
                      min=None if v.min is None else _num(v.min), max=None if v.max is None else _num(v.max))
        unit = v.unit if v.type == "Real" else None
        if fmi_version == 2:
            scalar = _element(variables, "ScalarVariable", **common)
            _element(scalar, "Real" if v.type == "Real" else "Integer", unit=unit,
                     derivative=None if v.derivative_of is None else index[v.derivative_of], **values)
        else:
            _element(variables, "Float64" if v.type == "Real" else "Int32", **common, **values, unit=unit,
                     derivative=v.derivative_of)
    model_structure = _element(root, "ModelStructure")
    if fmi_version == 2:
        for group, items in (("Outputs", structure.outputs), ("Derivatives", structure.derivatives),
                             ("InitialUnknowns", structure.initial_unknowns)):
            if items:
                parent = _element(model_structure, group)
                for vr, deps in items.items():
                    # an empty dependency list is declared, not omitted: "depends on nothing"
                    ET.SubElement(parent, "Unknown", {"index": str(index[vr]),
                                                      "dependencies": " ".join(str(index[d]) for d in deps)})
    else:
        for tag, items in (("Output", structure.outputs), ("ContinuousStateDerivative", structure.derivatives),
                           ("InitialUnknown", structure.initial_unknowns), ("EventIndicator", structure.event_indicators)):
            for vr, deps in items.items():
                ET.SubElement(model_structure, tag, {"valueReference": str(vr),
                                                     "dependencies": " ".join(map(str, deps))})
    tree = ET.ElementTree(root)
    ET.indent(tree, space="  ")
    return tree


def model_description_xml(model: FmuModel, fmi_version: int, token: str, source_files: Sequence[str] = ()) -> str:
    """The ``modelDescription.xml`` text of ``model`` for FMI ``fmi_version`` (2 or 3), UTF-8 with declaration.

    See :func:`model_description_tree` for the parameters.
    """
    tree = model_description_tree(model, fmi_version, token, source_files)
    body = ET.tostring(tree.getroot(), encoding="unicode")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + body + "\n"
