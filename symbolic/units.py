"""The one unit vocabulary: any unit string parsed into FMI base-unit exponents, spelled one canonical way.

A unit string is a product of factors, written with ``.``, ``*`` or a space between them, divided
by ``/``; a factor is a symbol with an optional integer power (``m2``, ``m^2``, ``m**2``,
``s-1``), ``1``, or a parenthesised expression. Symbols may carry an SI prefix (``mm``, ``kPa``,
``ms``, ``uA``). Nothing is looked up as a whole string: ``N.m.s/rad`` is ``N`` times ``m`` times
``s`` over ``rad``, each symbol with its exponents of the eight FMI base units
(:data:`BASE_UNITS`) and, where the unit is not coherent SI, its ``factor`` (``bar`` = 1e5 Pa,
``deg`` = pi/180 rad, ``%`` = 0.01) and ``offset`` (``degC``).

The canonical spelling is the Modelica / FMI one: factors joined by ``.``, powers as suffixes,
one ``/`` before the denominator (parenthesised when it has several factors), aliases resolved::

    m/s^2 -> m/s2      N m -> N.m      kg m^2 -> kg.m2      s-1 -> 1/s      Ω -> Ohm

A well-formed unit whose symbols are not all known (``counts/s``) is kept, in canonical spelling,
as a declared unit without base units: never dropped. A malformed string is a :class:`UnitError`
that names the variable it belongs to.

>>> u = parse_unit("N m^2 / A")
>>> u.name, u.base_unit()
('N.m2/A', {'kg': 1, 'm': 3, 's': -2, 'A': -1})
>>> parse_unit("bar").base_unit()
{'kg': 1, 'm': -1, 's': -2, 'factor': 100000.0}
>>> derivative_unit("rad/s"), derivative_unit("N.m.s/rad")
('rad/s2', 'N.m/rad')
>>> parse_unit("counts/s").base_unit() is None        # kept as a declared unit
True
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

__all__ = ["BASE_UNITS", "Unit", "UnitError", "parse_unit", "canonical_unit", "base_unit", "derivative_unit"]

#: The base units of FMI ``<BaseUnit>``, in the order the standard lists them.
BASE_UNITS: tuple[str, ...] = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


class UnitError(ValueError):
    """A unit string that is not a unit expression; the message names the variable and the string."""


def _e(**exponents: int) -> dict[str, int]:
    return exponents


# symbol -> (base-unit exponents, factor, offset): what one factor of the grammar means
_SYMBOLS: dict[str, tuple[dict[str, int], float, float]] = {
    "1": (_e(), 1.0, 0.0),
    "kg": (_e(kg=1), 1.0, 0.0),
    "g": (_e(kg=1), 1e-3, 0.0),
    "m": (_e(m=1), 1.0, 0.0),
    "s": (_e(s=1), 1.0, 0.0),
    "A": (_e(A=1), 1.0, 0.0),
    "K": (_e(K=1), 1.0, 0.0),
    "mol": (_e(mol=1), 1.0, 0.0),
    "cd": (_e(cd=1), 1.0, 0.0),
    "rad": (_e(rad=1), 1.0, 0.0),
    "Hz": (_e(s=-1), 1.0, 0.0),
    "N": (_e(kg=1, m=1, s=-2), 1.0, 0.0),
    "Pa": (_e(kg=1, m=-1, s=-2), 1.0, 0.0),
    "bar": (_e(kg=1, m=-1, s=-2), 1e5, 0.0),
    "J": (_e(kg=1, m=2, s=-2), 1.0, 0.0),
    "W": (_e(kg=1, m=2, s=-3), 1.0, 0.0),
    "C": (_e(s=1, A=1), 1.0, 0.0),
    "V": (_e(kg=1, m=2, s=-3, A=-1), 1.0, 0.0),
    "F": (_e(kg=-1, m=-2, s=4, A=2), 1.0, 0.0),
    "Ohm": (_e(kg=1, m=2, s=-3, A=-2), 1.0, 0.0),
    "S": (_e(kg=-1, m=-2, s=3, A=2), 1.0, 0.0),
    "Wb": (_e(kg=1, m=2, s=-2, A=-1), 1.0, 0.0),
    "T": (_e(kg=1, s=-2, A=-1), 1.0, 0.0),
    "H": (_e(kg=1, m=2, s=-2, A=-2), 1.0, 0.0),
    "l": (_e(m=3), 1e-3, 0.0),
    "min": (_e(s=1), 60.0, 0.0),
    "h": (_e(s=1), 3600.0, 0.0),
    "d": (_e(s=1), 86400.0, 0.0),
    "deg": (_e(rad=1), math.pi / 180.0, 0.0),
    "rev": (_e(rad=1), 2.0 * math.pi, 0.0),
    "rpm": (_e(rad=1, s=-1), 2.0 * math.pi / 60.0, 0.0),
    "degC": (_e(K=1), 1.0, 273.15),
    "%": (_e(), 0.01, 0.0),
}
# other spellings of a symbol, resolved before lookup (a value may be a product, as "N.m")
_ALIASES = {"Ω": "Ohm", "ohm": "Ohm", "°": "deg", "°C": "degC", "sec": "s", "L": "l", "Nm": "N.m"}
# SI prefixes, and the symbols that take them (min, h, d, deg, ... do not)
_PREFIXES = {"P": 1e15, "T": 1e12, "G": 1e9, "M": 1e6, "k": 1e3, "h": 1e2, "d": 1e-1, "c": 1e-2, "m": 1e-3,
             "u": 1e-6, "µ": 1e-6, "n": 1e-9, "p": 1e-12, "f": 1e-15}
_PREFIXABLE = {"m", "s", "g", "A", "K", "mol", "rad", "Hz", "N", "Pa", "bar", "J", "W", "C", "V", "F", "Ohm", "S",
               "Wb", "T", "H", "l"}

_TOKEN = re.compile(r"""
    (?P<symbol>[A-Za-z_%°Ωµ]+)(?:(?:\^|\*\*)?(?P<power>[+-]?\d+))?
  | (?P<one>1)(?!\d)
  | (?P<op>[./*()])
  | (?P<space>\s+)
""", re.VERBOSE)


@dataclass(frozen=True)
class Unit:
    """One parsed unit.

    Attributes
    ----------
    name : str
        The canonical spelling (the FMU's ``Unit name``).
    exponents : dict or None
        Exponents of the :data:`BASE_UNITS` (the non-zero ones); ``None`` when a symbol is unknown:
        the unit is then declared without base units.
    factor, offset : float
        ``value_in_base_units = factor * value + offset``.
    """

    name: str
    exponents: dict | None
    factor: float = 1.0
    offset: float = 0.0

    def base_unit(self) -> dict | None:
        """The attributes of FMI ``<BaseUnit>`` (exponents, then ``factor``/``offset`` when not 1/0), or None."""
        if self.exponents is None:
            return None
        out: dict = {b: self.exponents[b] for b in BASE_UNITS if self.exponents.get(b)}
        if self.factor != 1.0:
            out["factor"] = self.factor
        if self.offset != 0.0:
            out["offset"] = self.offset
        return out


def parse_unit(text: str | None, variable: str | None = None) -> Unit | None:
    """Parse a unit string (see the module docs); ``None`` or a blank string means no unit.

    Parameters
    ----------
    text : str or None
        The unit as the user wrote it.
    variable : str, optional
        The variable it belongs to, named in the error message.

    Raises
    ------
    UnitError
        ``text`` is not a string, or not a unit expression (``"m//s"``, ``"kg/m.s2"`` without
        parentheses, ``"m^"``).

    >>> parse_unit("m/s^2").name, parse_unit("kg m^2").name, parse_unit("1/s").name
    ('m/s2', 'kg.m2', '1/s')
    >>> parse_unit("deg").base_unit()["factor"] == math.pi / 180
    True
    >>> parse_unit("m//s", variable="v_1")
    Traceback (most recent call last):
    ...
    symbolic.units.UnitError: v_1: unit 'm//s' is malformed: expected a unit factor at position 2, got '/'
    """
    if text is None:
        return None
    where = f"{variable}: " if variable else ""
    if not isinstance(text, str):
        raise UnitError(f"{where}unit must be a string or None, got {text!r}")
    if not text.strip():
        return None
    terms = _Parser(text, where).parse()
    return _unit(terms)


def canonical_unit(text: str | None, variable: str | None = None) -> str | None:
    """The canonical spelling of ``text`` (``None`` for no unit); see :func:`parse_unit`.

    >>> canonical_unit("N m s/rad"), canonical_unit("m s-2"), canonical_unit("Ω")
    ('N.m.s/rad', 'm/s2', 'Ohm')
    """
    unit = parse_unit(text, variable)
    return None if unit is None else unit.name


def base_unit(text: str, variable: str | None = None) -> dict | None:
    """The ``<BaseUnit>`` attributes of ``text`` (see :meth:`Unit.base_unit`); ``None`` for an unknown symbol."""
    unit = parse_unit(text, variable)
    if unit is None:
        raise UnitError(f"{variable + ': ' if variable else ''}no unit given, got {text!r}")
    return unit.base_unit()


def derivative_unit(text: str | None, variable: str | None = None) -> str | None:
    """The unit of the time derivative of a quantity in ``text``: ``text`` per second (``None`` stays ``None``).

    >>> derivative_unit("m"), derivative_unit("m/s"), derivative_unit("Pa"), derivative_unit("1")
    ('m/s', 'm/s2', 'Pa/s', '1/s')
    """
    unit = parse_unit(text, variable)
    if unit is None:
        return None
    terms = _Parser(unit.name, "").parse()
    return _unit(_combine(terms, [("s", -1)])).name


# -- parsing ------------------------------------------------------------------------------------
class _Parser:
    """Recursive descent over ``expr := product ('/' denominator)*``, ``denominator := factor``.

    A product after ``/`` is ambiguous (``kg/m.s2``: ``kg/(m.s2)`` or ``kg.s2/m``?) and refused.
    """

    def __init__(self, text: str, where: str):
        self.text, self.where = text, where
        self.tokens = self._tokenize()
        self.i = 0

    def _fail(self, reason: str):
        raise UnitError(f"{self.where}unit {self.text!r} is malformed: {reason}")

    def _tokenize(self) -> list[tuple[str, str, int]]:
        out, pos = [], 0
        while pos < len(self.text):
            m = _TOKEN.match(self.text, pos)
            if m is None:
                self._fail(f"unexpected {self.text[pos]!r} at position {pos}")
            if m.group("symbol"):
                out.append(("symbol", m.group("symbol"), pos))
                power = m.group("power")
                out.append(("power", power if power is not None else "1", pos))
            elif m.group("one"):
                out.append(("one", "1", pos))
            elif m.group("op"):
                out.append(("op", m.group("op"), pos))
            pos = m.end()
        return out

    def _peek(self):
        return self.tokens[self.i] if self.i < len(self.tokens) else None

    def parse(self) -> list[tuple[str, int]]:
        terms = self._expression()
        tok = self._peek()
        if tok is not None:
            self._fail(f"unexpected {tok[1]!r} at position {tok[2]}")
        return terms

    def _expression(self) -> list[tuple[str, int]]:
        terms = self._product()
        while self._peek() is not None and self._peek()[1] == "/":
            self.i += 1
            terms = _combine(terms, [(s, -p) for s, p in self._factor(denominator=True)])
            tok = self._peek()
            if tok is not None and (tok[1] in ".*" or self._starts_factor(tok)):
                self._fail(f"a product after '/' is ambiguous at position {tok[2]}: "
                           f"put the denominator in parentheses, as in 'kg/(m.s2)'")
        return terms

    def _product(self) -> list[tuple[str, int]]:
        terms = self._factor()
        while True:
            tok = self._peek()
            if tok is not None and tok[0] == "op" and tok[1] in ".*":
                self.i += 1
                terms = _combine(terms, self._factor())
            elif tok is not None and self._starts_factor(tok):  # a space, or "(" after a factor
                terms = _combine(terms, self._factor())
            else:
                return terms

    @staticmethod
    def _starts_factor(tok) -> bool:
        return tok[0] in ("symbol", "one") or tok[1] == "("

    def _factor(self, denominator: bool = False) -> list[tuple[str, int]]:
        tok = self._peek()
        if tok is None:
            self._fail("it ends where a unit factor is expected")
        if tok[0] == "symbol":
            self.i += 2
            return [(sym, p * int(self.tokens[self.i - 1][1])) for sym, p in _resolve_alias(tok[1])]
        if tok[0] == "one" and not denominator:
            self.i += 1
            return []
        if tok[1] == "(":
            self.i += 1
            inner = self._expression()
            close = self._peek()
            if close is None or close[1] != ")":
                self._fail(f"the parenthesis at position {tok[2]} is not closed")
            self.i += 1
            return inner
        self._fail(f"expected a unit factor at position {tok[2]}, got {tok[1]!r}")


def _resolve_alias(symbol: str) -> list[tuple[str, int]]:
    spelled = _ALIASES.get(symbol, symbol)
    if spelled[:1] == "µ" and spelled not in _SYMBOLS:
        spelled = "u" + spelled[1:]
    return [(s, 1) for s in spelled.split(".")]


def _combine(a: list[tuple[str, int]], b: list[tuple[str, int]]) -> list[tuple[str, int]]:
    """The product of two factor lists: powers of a repeated symbol add, a zero power drops it."""
    powers: dict[str, int] = {}
    for sym, p in [*a, *b]:
        powers[sym] = powers.get(sym, 0) + p
    return [(s, p) for s, p in powers.items() if p != 0]


def _lookup(symbol: str) -> tuple[dict[str, int], float, float] | None:
    if symbol in _SYMBOLS:
        return _SYMBOLS[symbol]
    prefix, rest = symbol[:1], symbol[1:]  # an SI prefix, then a symbol that takes one
    if prefix in _PREFIXES and rest in _PREFIXABLE:
        exps, factor, _ = _SYMBOLS[rest]
        return exps, _PREFIXES[prefix] * factor, 0.0
    return None


def _spell(terms: list[tuple[str, int]]) -> str:
    num = [s if p == 1 else f"{s}{p}" for s, p in terms if p > 0]
    den = [s if p == -1 else f"{s}{-p}" for s, p in terms if p < 0]
    text = ".".join(num) or "1"
    if den:
        text += "/" + (den[0] if len(den) == 1 else "(" + ".".join(den) + ")")
    return text


def _unit(terms: list[tuple[str, int]]) -> Unit:
    name = _spell(terms)
    exponents: dict[str, int] | None = {}
    factor, offset = 1.0, 0.0
    for sym, p in terms:
        found = _lookup(sym)
        if found is None:
            exponents = None
            break
        exps, f, off = found
        for b, e in exps.items():
            exponents[b] = exponents.get(b, 0) + e * p
        factor *= f ** p
        # an offset (degC) applies to an absolute value only: the unit alone, to the first power
        offset = off if len(terms) == 1 and p == 1 else 0.0
    if exponents is None:
        return Unit(name, None)
    return Unit(name, {b: e for b, e in exponents.items() if e}, factor, offset)
