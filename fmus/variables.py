"""The FMU variable table: the single source of names, value references, causality, units and ranges.

From one :class:`VariableTable` are generated the FMI 2.0 and FMI 3.0 ``modelDescription.xml``
(:mod:`fmus.model_description`), the C value-reference tables (:meth:`VariableTable.c_tables`) and
the Python names (:attr:`VariableTable.names`, :meth:`VariableTable.vr`).

Value references are laid out in blocks so that the shared C core can address every block by an
offset: ``time`` (0), states ``x``, derivatives ``der(x)``, inputs ``u``, model parameters ``p``,
outputs ``y``, event indicators ``z``, then the solver's Float64 parameters, then the Integer parameters.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from symbolic.units import base_unit, canonical_unit

__all__ = ["Signal", "Variable", "VariableTable", "KINDS"]

# Variable kinds, in value-reference block order; the numbers match fmu_core.h KIND_*.
KINDS = ("independent", "state", "derivative", "input", "fixed", "tunable", "output", "indicator")

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class Signal:
    """A user-facing description of one scalar of a model vector (state, input, parameter or output).

    Parameters
    ----------
    name : str
        Flat FMU name, a C-identifier-like string such as ``pose_X``, ``Qm_3`` or ``q_dot_5``.
    unit : str or None
        Any unit string (:mod:`symbolic.units`: ``"N.m/A"``, ``"m/s^2"``, ``"kg m2"``...), stored in its
        canonical spelling (``"m/s2"``); ``None`` or ``""`` for none. A malformed string is an error.
    start : float
        Start value (states, inputs, parameters); ignored for outputs.
    min, max : float
        Admissible range; setting a value outside is an FMI error naming the variable.
    description : str
        One line for ``modelDescription.xml``.

    Examples
    --------
    >>> Signal("acc_Z", "m/s^2", description="platform acceleration Z").unit     # canonical spelling
    'm/s2'
    >>> Signal("torque_constant", "N m / A", start=0.05, min=0.0)
    Signal(name='torque_constant', unit='N.m/A', start=0.05, min=0.0, max=inf, description='')
    >>> Signal("x", min=1.0, max=0.0)
    Traceback (most recent call last):
    ...
    ValueError: signal x: min = 1.0 must be <= max = 0.0
    """

    name: str
    unit: str | None = None
    start: float = 0.0
    min: float = -math.inf
    max: float = math.inf
    description: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise ValueError(f"signal name must match {_NAME.pattern}, got {self.name!r}")
        # frozen: the canonical spelling replaces the one written, so that m/s^2 and m/s2 are one unit
        object.__setattr__(self, "unit", canonical_unit(self.unit, variable=f"signal {self.name}"))
        for label in ("start", "min", "max"):
            value = getattr(self, label)
            if not isinstance(value, (int, float)) or math.isnan(value):
                raise ValueError(f"signal {self.name}: {label} must be a number, got {value!r}")
        if not self.min <= self.max:
            raise ValueError(f"signal {self.name}: min = {self.min} must be <= max = {self.max}")
        if not math.isfinite(self.start):
            raise ValueError(f"signal {self.name}: start must be finite, got {self.start!r}")


@dataclass(frozen=True)
class Variable:
    """One FMU variable (one row of the table), in FMI terms.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`: what the C core does with it.
    type : str
        ``"Real"`` (FMI 3: Float64) or ``"Integer"`` (FMI 3: Int32).
    derivative_of : int or None
        For a derivative, the value reference of its state.
    """

    name: str
    value_reference: int
    kind: str
    causality: str
    variability: str
    initial: str | None
    unit: str | None
    start: float | int | None
    min: float | int | None
    max: float | int | None
    description: str
    type: str = "Real"
    derivative_of: int | None = None


class VariableTable:
    """All variables of one FMU, with unique names and value references.

    Parameters
    ----------
    variables : sequence of Variable
        In value-reference order (the constructor checks uniqueness and block order).

    Examples
    --------
    The table of a model is made by :meth:`fmus.model.FmuModel.variable_table`:

    >>> import casadi as ca
    >>> from fmus.model import FmuModel
    >>> x = ca.SX.sym("x")
    >>> model = FmuModel(name="Decay", f=ca.Function("f", [x, ca.SX(0, 1), ca.SX(0, 1)], [-x]),
    ...                  g=ca.Function("g", [x, ca.SX(0, 1), ca.SX(0, 1)], [x]),
    ...                  states=(Signal("x", "m", start=1.0),), outputs=(Signal("y", "m"),))
    >>> table = model.variable_table()
    >>> table.names[:4], table.vr("y"), table["der(x)"].unit
    (('time', 'x', 'der(x)', 'y'), 3, 'm/s')
    """

    def __init__(self, variables):
        self.variables: tuple[Variable, ...] = tuple(variables)
        names = [v.name for v in self.variables]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"variable names must be unique, repeated: {dup}")
        vrs = [v.value_reference for v in self.variables]
        if vrs != list(range(len(vrs))):
            raise ValueError(f"value references must be 0..{len(vrs) - 1} in order, got {vrs}")
        self._by_name = {v.name: v for v in self.variables}

    def __len__(self) -> int:
        return len(self.variables)

    def __iter__(self):
        return iter(self.variables)

    def __getitem__(self, name: str) -> Variable:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no variable named {name!r}; known: {', '.join(self.names)}") from None

    @property
    def names(self) -> tuple[str, ...]:
        """Variable names in value-reference order."""
        return tuple(v.name for v in self.variables)

    def vr(self, name: str) -> int:
        """Value reference of the variable ``name``."""
        return self[name].value_reference

    def of_kind(self, *kinds: str) -> list[Variable]:
        """The variables whose kind is one of ``kinds`` (value-reference order)."""
        for k in kinds:
            if k not in KINDS:
                raise ValueError(f"kind must be one of {KINDS}, got {k!r}")
        return [v for v in self.variables if v.kind in kinds]

    @property
    def units(self) -> list[str]:
        """The units used by the variables, sorted."""
        return sorted({v.unit for v in self.variables if v.unit is not None})

    @staticmethod
    def unit_base(unit: str) -> dict[str, float] | None:
        """The ``<BaseUnit>`` attributes of ``unit`` (exponents, ``factor`` and ``offset`` where not 1 and 0),
        or ``None`` for a unit declared without base units (:func:`symbolic.units.base_unit`)."""
        return base_unit(unit)

    # -- C generation ---------------------------------------------------------------------------
    def c_tables(self) -> str:
        """C definitions of the name, kind, start, min and max tables indexed by value reference."""
        reals = [v for v in self.variables if v.type == "Real"]
        ints = [v for v in self.variables if v.type == "Integer"]
        kind_index = {k: i for i, k in enumerate(KINDS)}

        def num(x, default):
            if x is None:
                return default
            if math.isinf(x):
                return "HUGE_VAL" if x > 0 else "-HUGE_VAL"
            return repr(float(x))

        def block(ctype, name, items):
            body = ",\n    ".join(items) if items else "0"
            return f"static const {ctype} {name}[] = {{\n    {body}\n}};\n"

        out = [
            block("char *const", "REAL_NAMES", [_c_string(v.name) for v in reals]),
            block("unsigned char", "REAL_KIND", [str(kind_index[v.kind]) for v in reals]),
            block("double", "REAL_START", [num(v.start, "0.0") for v in reals]),
            block("double", "REAL_MIN", [num(v.min, "-HUGE_VAL") for v in reals]),
            block("double", "REAL_MAX", [num(v.max, "HUGE_VAL") for v in reals]),
            block("char *const", "INT_NAMES", [_c_string(v.name) for v in ints]),
            block("int", "INT_START", [str(int(v.start)) for v in ints]),
            block("int", "INT_LO", [str(int(v.min)) for v in ints]),
            block("int", "INT_HI", [str(int(v.max)) for v in ints]),
        ]
        return "".join(out)

    def python_names(self) -> dict[str, int]:
        """``name -> value reference`` for importers written in Python."""
        return {v.name: v.value_reference for v in self.variables}


def _c_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'
