"""The unit vocabulary (symbolic.units): parsing into base units, canonical spelling, and units carried into the FMU."""

from __future__ import annotations

import math

import pytest

from symbolic.units import BASE_UNITS, UnitError, base_unit, canonical_unit, derivative_unit, parse_unit


@pytest.mark.parametrize("text, name, base", [
    ("A", "A", {"A": 1}),
    ("V", "V", {"kg": 1, "m": 2, "s": -3, "A": -1}),
    ("Ohm", "Ohm", {"kg": 1, "m": 2, "s": -3, "A": -2}),
    ("H", "H", {"kg": 1, "m": 2, "s": -2, "A": -2}),
    ("W", "W", {"kg": 1, "m": 2, "s": -3}),
    ("J", "J", {"kg": 1, "m": 2, "s": -2}),
    ("N", "N", {"kg": 1, "m": 1, "s": -2}),
    ("Pa", "Pa", {"kg": 1, "m": -1, "s": -2}),
    ("N.m", "N.m", {"kg": 1, "m": 2, "s": -2}),
    ("N.m/A", "N.m/A", {"kg": 1, "m": 2, "s": -2, "A": -1}),
    ("Pa/V", "Pa/V", {"m": -3, "s": 1, "A": 1}),
    ("kg.m2", "kg.m2", {"kg": 1, "m": 2}),
    ("N.m.s/rad", "N.m.s/rad", {"kg": 1, "m": 2, "s": -1, "rad": -1}),
    ("m/s2", "m/s2", {"m": 1, "s": -2}),
    ("rad/s2", "rad/s2", {"rad": 1, "s": -2}),
    ("1/s", "1/s", {"s": -1}),
    ("1", "1", {}),
    ("mol/(m3.s)", "mol/(m3.s)", {"mol": 1, "m": -3, "s": -1}),
    ("cd", "cd", {"cd": 1}),
    ("K", "K", {"K": 1}),
])
def test_coherent_si_units_resolve_to_base_unit_exponents(text, name, base):
    unit = parse_unit(text)
    assert unit.name == name
    assert unit.base_unit() == base
    assert set(unit.base_unit()) <= set(BASE_UNITS)


@pytest.mark.parametrize("text, base, factor, offset", [
    ("bar", {"kg": 1, "m": -1, "s": -2}, 1e5, 0.0),
    ("deg", {"rad": 1}, math.pi / 180.0, 0.0),
    ("%", {}, 0.01, 0.0),
    ("mm", {"m": 1}, 1e-3, 0.0),
    ("kPa", {"kg": 1, "m": -1, "s": -2}, 1e3, 0.0),
    ("g", {"kg": 1}, 1e-3, 0.0),
    ("min", {"s": 1}, 60.0, 0.0),
    ("rpm", {"rad": 1, "s": -1}, 2 * math.pi / 60.0, 0.0),
    ("degC", {"K": 1}, 1.0, 273.15),
    ("degC/s", {"K": 1, "s": -1}, 1.0, 0.0),     # a rate of temperature: no offset
    ("deg/s2", {"rad": 1, "s": -2}, math.pi / 180.0, 0.0),
    ("mm2", {"m": 2}, 1e-6, 0.0),
])
def test_non_coherent_units_carry_factor_and_offset(text, base, factor, offset):
    got = parse_unit(text).base_unit()
    assert {k: v for k, v in got.items() if k in BASE_UNITS} == base
    assert got.get("factor", 1.0) == pytest.approx(factor, rel=1e-15)
    assert got.get("offset", 0.0) == offset


@pytest.mark.parametrize("alias, canonical", [
    ("m/s^2", "m/s2"), ("m s-2", "m/s2"), ("m.s^-2", "m/s2"), ("m/s/s", "m/s2"), ("m*s**-2", "m/s2"),
    ("N m", "N.m"), ("N*m", "N.m"), ("Nm", "N.m"), ("N  m", "N.m"),
    ("kg m^2", "kg.m2"), ("kg*m**2", "kg.m2"),
    ("N m s/rad", "N.m.s/rad"), ("(N.m)/(rad/s)", "N.m.s/rad"),
    ("s-1", "1/s"), ("s^-1", "1/s"), ("Hz", "Hz"),
    ("Ω", "Ohm"), ("ohm", "Ohm"), ("°", "deg"), ("°C", "degC"), ("µs", "us"),
    ("kg/(m s^2)", "kg/(m.s2)"), ("m.s/s", "m"), (" rad / s ", "rad/s"),
])
def test_aliases_normalise_to_one_spelling(alias, canonical):
    assert canonical_unit(alias) == canonical
    assert canonical_unit(canonical) == canonical          # the canonical spelling is a fixed point


def test_spellings_of_one_unit_have_the_same_base_units():
    assert base_unit("N.m/A") == base_unit("kg m^2 s^-2 A^-1") == base_unit("V.s")
    assert base_unit("J") == base_unit("N.m") == base_unit("W.s")
    assert base_unit("Ohm") == base_unit("V/A")
    assert base_unit("H") == base_unit("Ohm.s")


def test_a_unit_of_unknown_symbols_is_kept_as_a_declared_unit():
    unit = parse_unit("counts / s")
    assert unit.name == "counts/s" and unit.exponents is None and unit.base_unit() is None
    assert canonical_unit("furlong") == "furlong"


@pytest.mark.parametrize("text", [None, "", "   "])
def test_no_unit(text):
    assert parse_unit(text) is None and canonical_unit(text) is None and derivative_unit(text) is None


@pytest.mark.parametrize("text, reason", [
    ("m//s", "expected a unit factor at position 2, got '/'"),
    ("m/", "it ends where a unit factor is expected"),
    ("(m", "the parenthesis at position 0 is not closed"),
    ("m)", "unexpected ')' at position 1"),
    ("m^", "unexpected '^' at position 1"),
    ("2", "unexpected '2' at position 0"),
    ("m 2", "unexpected '2' at position 2"),
    ("m@s", "unexpected '@' at position 1"),
    ("kg/m.s2", "a product after '/' is ambiguous at position 4: put the denominator in parentheses, "
                "as in 'kg/(m.s2)'"),
    ("m/1", "expected a unit factor at position 2, got '1'"),
])
def test_malformed_units_are_errors_naming_the_variable(text, reason):
    with pytest.raises(UnitError) as err:
        parse_unit(text, variable="Qm_3")
    assert str(err.value) == f"Qm_3: unit {text!r} is malformed: {reason}"
    assert isinstance(err.value, ValueError)


def test_non_string_unit_is_an_error():
    with pytest.raises(UnitError, match=r"^x: unit must be a string or None, got 3$"):
        parse_unit(3, variable="x")


@pytest.mark.parametrize("unit, rate", [
    ("m", "m/s"), ("rad", "rad/s"), ("m/s", "m/s2"), ("rad/s", "rad/s2"), ("Pa", "Pa/s"), ("1", "1/s"),
    ("s", "1"), ("1/s", "1/s2"), ("N.m.s/rad", "N.m/rad"), ("kg/(m.s2)", "kg/(m.s3)"), ("counts", "counts/s"),
])
def test_derivative_units_divide_by_seconds(unit, rate):
    assert derivative_unit(unit) == rate
    base, dbase = parse_unit(unit).base_unit(), parse_unit(rate).base_unit()
    if base is not None:
        assert dbase.get("s", 0) == base.get("s", 0) - 1


def test_every_unit_a_signal_carries_reaches_the_unit_definitions(tmp_path):
    """Units the FMU pipeline did not know are declared (with base units where known), never dropped."""
    import casadi as ca
    from fmpy import read_model_description

    from fmus import FmuModel, Signal
    from fmus.model_description import model_description_xml

    x, u, p = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("p", 1)
    model = FmuModel(
        name="Coil", f=ca.Function("f", [x, u, p], [(u[0] - x[0]) / p[0]]),
        g=ca.Function("g", [x, u, p], [ca.vertcat(x[0] * 0.05, x[0])]),
        states=(Signal("current", "A"),), inputs=(Signal("voltage", "V"),),
        parameters=(Signal("tau", "s", start=0.01, min=1e-6),),
        outputs=(Signal("torque", "N m / A"), Signal("ticks", "counts/s")))
    path = tmp_path / "md.xml"
    path.write_text(model_description_xml(model, 2, "{00000000-0000-4000-8000-000000000000}"))
    md = read_model_description(str(path), validate=True)
    units = {v.name: v.unit for v in md.modelVariables if v.unit}
    assert units == {"current": "A", "der(current)": "A/s", "voltage": "V", "tau": "s", "torque": "N.m/A",
                     "ticks": "counts/s"}
    declared = {d.name: d.baseUnit for d in md.unitDefinitions}
    assert sorted(declared) == sorted(set(units.values()))
    assert declared["counts/s"] is None                               # declared by name: unknown symbols
    nm_a = declared["N.m/A"]
    assert (nm_a.kg, nm_a.m, nm_a.s, nm_a.A) == (1, 2, -2, -1)
    a_s = declared["A/s"]
    assert (a_s.A, a_s.s) == (1, -1)
