"""``modelDescription.xml`` for FMI 2.0 and FMI 3.0 (CS + ME), generated from one :class:`~fmus.model.FmuModel`.

Both versions come from the same :class:`~fmus.variables.VariableTable` and the same
:class:`~fmus.model.ModelStructure` (dependencies from the CasADi sparsity, so direct feedthrough
is declared exactly where an output depends on an input).
"""

from __future__ import annotations

from xml.sax.saxutils import quoteattr

from fmus.model import FmuModel

__all__ = ["model_description_xml", "LOG_CATEGORIES", "GENERATION_TOOL"]

GENERATION_TOOL = "pgk-cosim fmus"

LOG_CATEGORIES = (
    ("logStatusError", "errors: bad input, out-of-range parameters, calls in the wrong state, invalid states"),
    ("logStatusDiscard", "doStep discarded: the DOPRI5 solver could not meet its tolerance"),
    ("logStatusWarning", "warnings"),
    ("logCalls", "trace of the FMI calls"),
)


def _num(x) -> str:
    if isinstance(x, int):
        return str(x)
    return repr(float(x))


def _attrs(**kw) -> str:
    return "".join(f" {k}={quoteattr(str(v))}" for k, v in kw.items() if v is not None and v != "")


def model_description_xml(model: FmuModel, fmi_version: int, token: str) -> str:
    """The ``modelDescription.xml`` text of ``model`` for FMI ``fmi_version`` (2 or 3).

    Parameters
    ----------
    model : FmuModel
        The model.
    fmi_version : {2, 3}
        FMI major version.
    token : str
        The FMI 2 ``guid`` / FMI 3 ``instantiationToken`` (also compiled into the binary).
    """
    if fmi_version not in (2, 3):
        raise ValueError(f"fmi_version must be 2 or 3, got {fmi_version!r}")
    table = model.variable_table()
    structure = model.structure()
    t0, t1, h = model.default_experiment
    ident = model.name
    caps = dict(canGetAndSetFMUstate="true", canSerializeFMUstate="true", providesDirectionalDerivative="true")
    lines = ['<?xml version="1.0" encoding="UTF-8"?>']
    if fmi_version == 2:
        lines.append(f"<fmiModelDescription{_attrs(fmiVersion='2.0', modelName=model.name, guid=token, description=model.description, generationTool=GENERATION_TOOL, variableNamingConvention='flat', numberOfEventIndicators='0')}>")
        if model.has_model_exchange:
            lines.append(f"  <ModelExchange{_attrs(modelIdentifier=ident, **caps)}/>")
        lines.append(f"  <CoSimulation{_attrs(modelIdentifier=ident, canHandleVariableCommunicationStepSize='true', **caps)}/>")
    else:
        caps3 = dict(canGetAndSetFMUState="true", canSerializeFMUState="true", providesDirectionalDerivatives="true")
        lines.append(f"<fmiModelDescription{_attrs(fmiVersion='3.0', modelName=model.name, instantiationToken=token, description=model.description, generationTool=GENERATION_TOOL, variableNamingConvention='flat')}>")
        if model.has_model_exchange:
            lines.append(f"  <ModelExchange{_attrs(modelIdentifier=ident, **caps3)}/>")
        lines.append(f"  <CoSimulation{_attrs(modelIdentifier=ident, canHandleVariableCommunicationStepSize='true', mightReturnEarlyFromDoStep='false', **caps3)}/>")
    if table.units:
        lines.append("  <UnitDefinitions>")
        for unit in table.units:
            base = _attrs(**{k: _num(v) for k, v in table.unit_base(unit).items()})
            lines.append(f"    <Unit name={quoteattr(unit)}><BaseUnit{base}/></Unit>")
        lines.append("  </UnitDefinitions>")
    lines.append("  <LogCategories>")
    for name, text in LOG_CATEGORIES:
        lines.append(f"    <Category{_attrs(name=name, description=text)}/>")
    lines.append("  </LogCategories>")
    lines.append(f"  <DefaultExperiment{_attrs(startTime=_num(t0), stopTime=_num(t1), stepSize=_num(h))}/>")
    lines.append("  <ModelVariables>")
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
        if fmi_version == 2:
            tag = "Real" if v.type == "Real" else "Integer"
            inner = dict(unit=v.unit if v.type == "Real" else None,
                         derivative=None if v.derivative_of is None else index[v.derivative_of], **values)
            lines.append(f"    <ScalarVariable{_attrs(**common)}><{tag}{_attrs(**inner)}/></ScalarVariable>")
        else:
            tag = "Float64" if v.type == "Real" else "Int32"
            extra = dict(unit=v.unit if v.type == "Real" else None,
                         derivative=v.derivative_of)
            lines.append(f"    <{tag}{_attrs(**common, **values, **extra)}/>")
    lines.append("  </ModelVariables>")
    lines.append("  <ModelStructure>")
    if fmi_version == 2:
        def unknown(vr, deps):
            return f'<Unknown index="{index[vr]}" dependencies="{" ".join(str(index[d]) for d in deps)}"/>'
        for group, items in (("Outputs", structure.outputs), ("Derivatives", structure.derivatives),
                             ("InitialUnknowns", structure.initial_unknowns)):
            if items:
                lines.append(f"    <{group}>")
                lines += [f"      {unknown(vr, deps)}" for vr, deps in items.items()]
                lines.append(f"    </{group}>")
    else:
        for tag, items in (("Output", structure.outputs), ("ContinuousStateDerivative", structure.derivatives),
                           ("InitialUnknown", structure.initial_unknowns)):
            for vr, deps in items.items():
                lines.append(f'    <{tag} valueReference="{vr}" dependencies="{" ".join(map(str, deps))}"/>')
    lines.append("  </ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"
