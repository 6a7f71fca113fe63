"""Parameters of the 2-axis PAM arm: the TOML schema, :class:`PAMParameters`, loading and validation.

Every Function of :mod:`symbolic.pam2.model` takes the flat parameter vector ``p`` whose entries
are named by :data:`PARAMETER_NAMES` (``section_key`` or ``section_key_<joint>``), with the units
of :data:`PARAMETER_UNITS` (canonical spellings of :mod:`symbolic.units`) and the lower bounds of
:data:`PARAMETER_MIN`.

Parameter set "PAM2-A" (``symbolic/pam2/data/pam2.toml``; each value is commented there)
-----------------------------------------------------------------------------------
==========================  ====================  ==============================================
key                         value                 source
==========================  ====================  ==============================================
valve.supply_pressure       5 bar                 seed 001, section 2.2
valve.voltage_min/max       0 / 10 V              FESTO MPYE-5 datasheet
valve.neutral_voltage       5 V                   FESTO MPYE-5 datasheet (mid position)
valve.neutral_pressure      2.5 bar               assumption (half the supply)
valve.pressure_gain         0.5 bar/V             assumption (0-10 V spans 0..supply)
valve.time_constant         0.08 s                assumption (valve + muscle volume)
muscle.inner_diameter       10 mm                 FESTO MAS-10 datasheet
muscle.nominal_length       220 mm                FESTO MAS-10-N-220 datasheet
muscle.braid_angle          20.46 deg             fitted: F(0, 6 bar) = 630 N (MAS-10 datasheet)
muscle.end_correction       1.535                 fitted: F = 0 at 25 % contraction (MAS datasheet)
muscle.precontraction       0.10                  assumption
joints.pulley_radius        25, 20 mm             assumption
joints.viscous              1.0, 0.5 N m s/rad    assumption
joints.hysteresis_torque    0.10, 0.05 N m        assumption
links.length / mass         0.30, 0.25 m / 0.8,   assumption (benchtop elbow/wrist arm)
                            0.5 kg
contact.stiffness           200 N/m               assumption
==========================  ====================  ==============================================

>>> params = load_parameters()
>>> params.name, params.valve["supply_pressure"], params.joints["pulley_radius"].tolist()
('PAM2-A', 500000.0, [0.025, 0.02])
>>> dict(zip(PARAMETER_NAMES, PARAMETER_UNITS))["joints_viscous_1"]
'N.m.s/rad'
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from symbolic.parameter_files import read_toml, shipped_file

__all__ = [
    "PAMParameters",
    "PAMParameterError",
    "PARAMETER_NAMES",
    "PARAMETER_UNITS",
    "PARAMETER_KEYS",
    "PARAMETER_MIN",
    "default_parameters_path",
    "load_parameters",
    "parameters_from_dict",
]


class PAMParameterError(ValueError):
    """A PAM parameter file or value is missing, malformed or physically invalid."""


# section -> key -> (length or None for a scalar, unit, lower bound, lower bound inclusive?)
_SCHEMA: dict[str, dict[str, tuple[int | None, str, float, bool]]] = {
    "valve": {
        "supply_pressure": (None, "Pa", 0.0, False),
        "voltage_min": (None, "V", -math.inf, False),
        "voltage_max": (None, "V", -math.inf, False),
        "neutral_voltage": (None, "V", -math.inf, False),
        "neutral_pressure": (None, "Pa", 0.0, True),
        "pressure_gain": (None, "Pa/V", 0.0, False),
        "time_constant": (None, "s", 0.0, False),
    },
    "muscle": {
        "inner_diameter": (None, "m", 0.0, False),
        "nominal_length": (None, "m", 0.0, False),
        "braid_angle": (None, "rad", 0.0, False),
        "end_correction": (None, "1", 0.0, False),
        "precontraction": (None, "1", 0.0, True),
        "force_smoothing": (None, "N", 0.0, False),
    },
    "joints": {
        "pulley_radius": (2, "m", 0.0, False),
        "viscous": (2, "N.m.s/rad", 0.0, True),
        "hysteresis_torque": (2, "N.m", 0.0, True),
        "hysteresis_angle": (2, "rad", 0.0, False),
        "velocity_smoothing": (None, "rad/s", 0.0, False),
    },
    "links": {
        "length": (2, "m", 0.0, False),
        "mass": (2, "kg", 0.0, False),
        "com": (2, "m", 0.0, True),
        "inertia": (2, "kg.m2", 0.0, True),
        "gravity": (None, "m/s2", 0.0, True),
    },
    "contact": {
        "wall_position": (None, "m", -math.inf, False),
        "stiffness": (None, "N/m", 0.0, True),
        "damping": (None, "s/m", 0.0, True),
        "smoothing": (None, "m", 0.0, False),
    },
}


def _flat_names() -> tuple[tuple[str, ...], tuple[str, ...], tuple[tuple[str, str, int | None], ...]]:
    names, units, slots = [], [], []
    for section, keys in _SCHEMA.items():
        for key, (length, unit, _, _) in keys.items():
            if length is None:
                names.append(f"{section}_{key}")
                units.append(unit)
                slots.append((section, key, None))
            else:
                for i in range(length):
                    names.append(f"{section}_{key}_{i + 1}")
                    units.append(unit)
                    slots.append((section, key, i))
    return tuple(names), tuple(units), tuple(slots)


#: Names and units of the entries of the parameter vector ``p`` taken by every Function, and
#: where each comes from in the TOML file: ``(section, key, joint index or None)``.
PARAMETER_NAMES, PARAMETER_UNITS, PARAMETER_KEYS = _flat_names()
_SLOTS = PARAMETER_KEYS
#: Lower bound of each parameter vector entry (-inf when unbounded).
PARAMETER_MIN = tuple(_SCHEMA[s][k][2] for s, k, _ in PARAMETER_KEYS)


@dataclass(frozen=True)
class PAMParameters:
    """Validated parameters of one 2-axis PAM arm (SI units, gauge pressures).

    The attributes mirror the TOML file one to one: ``valve``, ``muscle``, ``joints``,
    ``links`` and ``contact`` are dicts ``key -> float`` or ``key -> ndarray (2,)`` (one value
    per joint), and :attr:`PARAMETER_NAMES` lists the flat vector built by :meth:`vector`.
    """

    name: str
    description: str
    valve: dict
    muscle: dict
    joints: dict
    links: dict
    contact: dict

    def vector(self) -> np.ndarray:
        """The parameter vector ``p`` in the order of :data:`PARAMETER_NAMES`."""
        out = []
        for section, key, index in _SLOTS:
            value = getattr(self, section)[key]
            out.append(float(value if index is None else value[index]))
        return np.asarray(out)

    def with_changes(self, **changes: float) -> "PAMParameters":
        """A copy with some entries replaced; keywords are flat names ``section_key`` (or
        ``section_key_i`` for one joint), e.g. ``contact_stiffness=0.0``.

        Raises
        ------
        PAMParameterError
            An unknown name, or a value that fails validation.
        """
        sections = {s: {k: (np.array(v, dtype=float) if isinstance(v, np.ndarray) else v)
                        for k, v in getattr(self, s).items()} for s in _SCHEMA}
        lookup = {name: slot for name, slot in zip(PARAMETER_NAMES, _SLOTS)}
        for s, keys in _SCHEMA.items():
            for k in keys:
                lookup.setdefault(f"{s}_{k}", (s, k, None))
        for name, value in changes.items():
            if name not in lookup:
                raise PAMParameterError(
                    f"unknown PAM parameter {name!r}; expected one of {', '.join(PARAMETER_NAMES)}")
            section, key, index = lookup[name]
            if index is None:
                sections[section][key] = (np.array(value, dtype=float) if _SCHEMA[section][key][0]
                                          else float(value))
            else:
                sections[section][key][index] = float(value)
        return parameters_from_dict(
            {"name": self.name, "description": self.description,
             **{s: {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}
                for s, d in sections.items()}},
            source="with_changes")


def default_parameters_path() -> Path:
    """Path of the shipped parameter set "PAM2-A"."""
    return shipped_file("symbolic.pam2", "pam2.toml")


def load_parameters(path: str | Path | None = None) -> PAMParameters:
    """Read and validate a PAM parameter TOML file (the default set when ``path`` is None).

    Raises
    ------
    FileNotFoundError
        The file does not exist.
    PAMParameterError
        A section or key is missing or unknown, or a value has the wrong shape or range; the
        message names the key and the value.
    """
    path = default_parameters_path() if path is None else Path(path)
    return parameters_from_dict(read_toml(path, "PAM parameter file", PAMParameterError), source=str(path))


def parameters_from_dict(data: dict, source: str = "") -> PAMParameters:
    """Validate a parsed TOML document (see :func:`load_parameters`)."""
    where = f"{source}: " if source else ""
    unknown = set(data) - set(_SCHEMA) - {"name", "description"}
    if unknown:
        raise PAMParameterError(f"{where}unknown section(s) {sorted(unknown)}; expected {sorted(_SCHEMA)}")
    sections: dict[str, dict] = {}
    for section, keys in _SCHEMA.items():
        table = data.get(section)
        if not isinstance(table, dict):
            raise PAMParameterError(f"{where}missing section [{section}]")
        extra = set(table) - set(keys)
        if extra:
            raise PAMParameterError(f"{where}unknown key(s) {sorted(extra)} in [{section}]; expected {sorted(keys)}")
        values = {}
        for key, (length, unit, lower, inclusive) in keys.items():
            if key not in table:
                raise PAMParameterError(f"{where}missing key {section}.{key} [{unit}]")
            raw = table[key]
            try:
                value = np.asarray(raw, dtype=float)
            except (TypeError, ValueError):
                raise PAMParameterError(f"{where}{section}.{key} must be numeric, got {raw!r}") from None
            shape = () if length is None else (length,)
            if value.shape != shape:
                raise PAMParameterError(
                    f"{where}{section}.{key} must have shape {shape} (one value per joint)"
                    if length else f"{where}{section}.{key} must be a scalar, got {raw!r}")
            if not np.all(np.isfinite(value)):
                raise PAMParameterError(f"{where}{section}.{key} must be finite, got {raw!r}")
            bad = value < lower if inclusive else value <= lower
            if np.any(bad):
                rel = ">=" if inclusive else ">"
                raise PAMParameterError(f"{where}{section}.{key} must be {rel} {lower} {unit}, got {raw!r}")
            if length is not None:
                value = value.copy()
                value.flags.writeable = False  # the parameter set is immutable
            values[key] = float(value) if length is None else value
        sections[section] = values
    v, m, lk = sections["valve"], sections["muscle"], sections["links"]
    if not v["voltage_min"] < v["neutral_voltage"] < v["voltage_max"]:
        raise PAMParameterError(
            f"{where}valve.neutral_voltage must lie in (voltage_min, voltage_max) = "
            f"({v['voltage_min']}, {v['voltage_max']}) V, got {v['neutral_voltage']}")
    if v["neutral_pressure"] > v["supply_pressure"]:
        raise PAMParameterError(
            f"{where}valve.neutral_pressure must be <= supply_pressure = {v['supply_pressure']} Pa, "
            f"got {v['neutral_pressure']}")
    if not m["braid_angle"] < math.atan(math.sqrt(2.0)):
        raise PAMParameterError(
            f"{where}muscle.braid_angle must be below the neutral angle 54.7 deg = 0.9553 rad "
            f"(else the muscle cannot pull), got {m['braid_angle']}")
    if not m["precontraction"] < 1.0 / m["end_correction"]:
        raise PAMParameterError(
            f"{where}muscle.precontraction must be < 1/end_correction = {1.0 / m['end_correction']:.4g}, "
            f"got {m['precontraction']}")
    if np.any(lk["com"] > lk["length"]):
        raise PAMParameterError(f"{where}links.com must not exceed links.length = {lk['length'].tolist()}, "
                                f"got {lk['com'].tolist()}")
    return PAMParameters(name=str(data.get("name", "")), description=str(data.get("description", "")),
                         **sections)
