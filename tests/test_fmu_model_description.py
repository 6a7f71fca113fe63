"""modelDescription.xml of the shipped models: schema-valid for fmpy, every attribute read back as the variable table."""

from __future__ import annotations

import functools

import pytest
from fmpy import read_model_description

from _fmu_helpers import discrete_model, pendulum_model

SHIPPED = ["Pendulum", "Filter2", "PGK6_Plant", "PGK6_InverseDynamics", "PAM2_Plant"]


@functools.lru_cache(maxsize=None)
def _model(name):
    if name == "Pendulum":
        return pendulum_model()
    if name == "Filter2":
        return discrete_model()
    if name == "PAM2_Plant":
        from fmus.models.pam2 import pam2_model

        return pam2_model()
    from fmus.models import pgk6

    return pgk6.plant_model() if name == "PGK6_Plant" else pgk6.inverse_dynamics_model()


def _read(model, version, tmp_path):
    from fmus.model_description import model_description_xml

    path = tmp_path / f"{model.name}_{version}.xml"
    path.write_text(model_description_xml(model, version, "{0b8a5f2e-0000-4000-8000-000000000001}"))
    # the FMI schema, the variable-name EBNF and the model structure, all checked by fmpy
    return read_model_description(str(path), validate=True, validate_variable_names=True,
                                  validate_model_structure=True)


def _same(declared, expected):
    if expected is None:
        return declared is None
    return declared is not None and float(declared) == float(expected)


@pytest.mark.parametrize("name", SHIPPED)
@pytest.mark.parametrize("version", [2, 3])
def test_description_reads_back_as_the_variable_table(name, version, tmp_path):
    model = _model(name)
    md = _read(model, version, tmp_path)
    table = model.variable_table()
    expected = [v for v in table if version == 3 or v.kind != "independent"]   # FMI 2: no "time"
    assert [v.name for v in md.modelVariables] == [v.name for v in expected]
    for got, v in zip(md.modelVariables, expected):
        assert (got.valueReference, got.causality, got.variability) == (v.value_reference, v.causality,
                                                                         v.variability), v.name
        assert v.initial is None or got.initial == v.initial, v.name      # fmpy fills in the FMI default
        assert (got.description or "") == v.description, v.name
        assert got.unit == (v.unit if v.type == "Real" else None), v.name
        assert _same(got.start, v.start) and _same(got.min, v.min) and _same(got.max, v.max), v.name
        assert (got.derivative.name if got.derivative else None) == \
            (None if v.derivative_of is None else table.variables[v.derivative_of].name), v.name
    declared = {u.name: u.baseUnit for u in md.unitDefinitions}
    assert sorted(declared) == table.units
    for unit, base in declared.items():
        want = table.unit_base(unit)
        assert float(base.factor) == want.get("factor", 1.0) and float(base.offset) == want.get("offset", 0.0)
        for b in ("kg", "m", "s", "A", "K", "mol", "cd", "rad"):
            assert int(getattr(base, b)) == want.get(b, 0), (unit, b)
    structure = model.structure()
    by_vr = {v.value_reference: v.name for v in table}
    for got, want in ((md.outputs, structure.outputs), (md.derivatives, structure.derivatives),
                      (md.initialUnknowns, structure.initial_unknowns)):
        assert {u.variable.name: sorted(d.name for d in u.dependencies) for u in got} == \
            {by_vr[vr]: sorted(by_vr[d] for d in deps) for vr, deps in want.items()}
    t0, t1, h = model.default_experiment
    ex = md.defaultExperiment
    assert (float(ex.startTime), float(ex.stopTime), float(ex.stepSize)) == (t0, t1, h)
    assert (md.modelExchange is None) == model.is_discrete


@pytest.mark.parametrize("version", [2, 3])
def test_markup_characters_in_descriptions_are_escaped(version, tmp_path):
    text = 'a <b> & "c" \'d\''
    from fmus import Signal

    model = pendulum_model(description=text, outputs=(Signal("energy", "J", description=text),
                                                       Signal("power", "W")))
    md = _read(model, version, tmp_path)
    assert md.description == text
    assert {v.name: v.description for v in md.modelVariables}["energy"] == text


def test_fmi_version_other_than_2_or_3_is_rejected():
    from fmus.model_description import model_description_xml

    with pytest.raises(ValueError, match="fmi_version must be 2 or 3, got 1"):
        model_description_xml(pendulum_model(), 1, "t")


def test_pam2_declares_every_unit_of_its_parameter_schema():
    """No unit of the PAM parameter schema is dropped on the way into the FMU (Pa/V, N/m, s/m, 1 ...)."""
    from symbolic.pam2 import PARAMETER_NAMES, PARAMETER_UNITS, STATE_NAMES, STATE_UNITS
    from symbolic.units import canonical_unit

    model = _model("PAM2_Plant")
    table = model.variable_table()
    for name, unit in zip(PARAMETER_NAMES + STATE_NAMES, PARAMETER_UNITS + STATE_UNITS):
        assert table[name].unit == canonical_unit(unit) is not None, name
    assert table["valve_pressure_gain"].unit == "Pa/V"
    assert table.unit_base("Pa/V") == {"m": -3, "s": 1, "A": 1}
    assert table["der(p_1a)"].unit == "Pa/s" and table["der(z_1)"].unit == "1/s"
