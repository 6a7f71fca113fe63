"""Robot parameter sets of the 6-PGK: the TOML format, its geometry form, its loading and its validation.

One parameter set lives in one TOML file, and everything reads it through
:class:`RobotParameters`. The shipped default is the synthetic set "PGK-A"
(``symbolic/pgk6/data/pgk_a.toml``); its values and their rationale are documented in
that file and in the README.

Keys (SI units; an angle key ends in ``_deg`` and is in degrees)::

    name, description                       (optional strings)
    [geometry]  each of the four leg vectors given explicitly, or derived from the geometry form:
                base_points[6][3]        or  base_radius + (base_pair_angle_deg | base_azimuths_deg[6])
                rail_directions[6][3]    or  rail_tilt_deg
                platform_points[6][3]    or  platform_radius + (platform_pair_angle_deg | platform_azimuths_deg[6])
                rod_lengths[6]           or  rod_length
    [inertia]   platform_mass, payload_mass, platform_inertia[3][3], platform_com[3],
                slider_masses[6], rod_masses[6], gravity
    [friction]  viscous[6], coulomb[6], smoothing_velocity            (optional section)
    [limits]    stroke[2], home_pose[6], max_condition                (max_condition optional)

The geometry form (:data:`GEOMETRY_FORM`): the base points lie on a circle of ``base_radius``
in the plane Z = 0, at the six ``base_azimuths_deg`` or, with ``base_pair_angle_deg = a``, in
three pairs at ``120 k -+ a`` (legs ``2k+1`` and ``2k+2``, k = 0, 1, 2); the platform points
likewise on ``platform_radius`` in the plane z = 0 of the mobile frame; every rail is tilted
``rail_tilt_deg`` (the paper's lambda) from the vertical, toward the vertical axis (away from it
for a negative angle), in the vertical plane through its base point; every rod is ``rod_length``
long. :attr:`RobotParameters.origin` records for every key whether it was given, derived or
defaulted, and the derived figures (radii, azimuths, tilts, headings) are properties.

Values are typed strictly: a number is a TOML integer or float (never a boolean or a string), a
vector a list of numbers of the stated shape, a section a table; anything else is a
:class:`ParameterError` that names the file and the key.

>>> p = parameters_from_dict({"geometry": {"base_radius": 0.4, "base_pair_angle_deg": 10.0,
...     "rail_tilt_deg": 25.0, "platform_radius": 0.15, "platform_pair_angle_deg": 50.0, "rod_length": 0.5},
...     "inertia": {"platform_mass": 4.0, "payload_mass": 0.0, "slider_masses": [1.5] * 6,
...                 "platform_inertia": [[0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.1]]},
...     "limits": {"stroke": [0.0, 0.4], "home_pose": [0, 0, 0.6, 0, 0, 0]}})
>>> np.degrees(p.rail_angles).round(9).tolist() == [25.0] * 6, p.origin["rail_directions"]
(True, 'derived')
>>> parameters_from_dict({"geometry": 5})
Traceback (most recent call last):
...
symbolic.pgk6.parameters.ParameterError: geometry must be a table ([geometry] section), got the integer 5
"""

from __future__ import annotations

import hashlib
import tomllib
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from symbolic.parameter_files import read_toml, shipped_file

__all__ = ["RobotParameters", "load_parameters", "parameters_from_dict", "default_parameters_path",
           "ParameterError", "GEOMETRY_FORM", "home_height", "geometry_toml"]


class ParameterError(ValueError):
    """A robot parameter file has a missing, malformed or physically invalid entry."""


_UNIT_TOL = 1e-9
_N = 6

#: Keys of the geometry form, per leg vector they derive: ``vector -> (required keys, alternatives)``.
GEOMETRY_FORM = {
    "base_points": (("base_radius",), ("base_pair_angle_deg", "base_azimuths_deg")),
    "rail_directions": (("rail_tilt_deg",), ()),
    "platform_points": (("platform_radius",), ("platform_pair_angle_deg", "platform_azimuths_deg")),
    "rod_lengths": (("rod_length",), ()),
}

_SECTION_KEYS = {
    "geometry": ("base_points", "rail_directions", "platform_points", "rod_lengths",
                 *(k for req, alt in GEOMETRY_FORM.values() for k in (*req, *alt))),
    "inertia": ("platform_mass", "payload_mass", "platform_inertia", "platform_com", "slider_masses", "rod_masses",
                "gravity"),
    "friction": ("viscous", "coulomb", "smoothing_velocity"),
    "limits": ("stroke", "home_pose", "max_condition"),
}
_REQUIRED_SECTIONS = ("geometry", "inertia", "limits")


@dataclass(frozen=True)
class RobotParameters:
    """Validated parameters of one 6-PGK robot (SI units).

    Attributes
    ----------
    base_points : ndarray (6, 3)
        B_i, lower ends of the actuated guides in the base frame [m].
    rail_directions : ndarray (6, 3)
        Unit vectors u_i of the guides; the angle to the vertical is lambda_i.
    platform_points : ndarray (6, 3)
        Cardan centres p_i in the mobile frame [m].
    rod_lengths : ndarray (6,)
        L_i [m].
    platform_mass, payload_mass : float
        m0 and mp [kg]; their sum is the paper's M.
    platform_inertia : ndarray (3, 3)
        J_kl of platform + payload about their COM, mobile frame [kg m^2].
    platform_com : ndarray (3,)
        COM (x_p, y_p, z_p) of platform + payload in the mobile frame [m].
    slider_masses, rod_masses : ndarray (6,)
        m_i of the sliders and masses of the uniform rods [kg].
    gravity : float
        [m/s^2], acting along -Z of the base frame.
    viscous, coulomb : ndarray (6,)
        Actuator friction coefficients [N s/m] and [N].
    smoothing_velocity : float
        Velocity scale of the smooth Coulomb model ``F_c tanh(q_dot / v)`` [m/s].
    stroke : ndarray (2,)
        [q_min, q_max] of every slider [m].
    home_pose : ndarray (6,)
        [X, Y, Z, psi, phi, theta] [m, rad].
    max_condition : float
        Upper bound on cond(J) accepted by the workspace check.
    name, description : str
        The set's name (the file's stem if the file has none) and a free note.
    source : str
        The file it was read from ("" if built in memory).
    origin : mapping
        ``key -> "given" | "derived" | "default"`` for every key of the file format (the keys of the
        geometry form included): how the value came about. Not part of the comparison or the
        fingerprint.
    """

    base_points: np.ndarray
    rail_directions: np.ndarray
    platform_points: np.ndarray
    rod_lengths: np.ndarray
    platform_mass: float
    payload_mass: float
    platform_inertia: np.ndarray
    platform_com: np.ndarray
    slider_masses: np.ndarray
    rod_masses: np.ndarray
    gravity: float
    viscous: np.ndarray
    coulomb: np.ndarray
    smoothing_velocity: float
    stroke: np.ndarray
    home_pose: np.ndarray
    max_condition: float = 100.0
    name: str = "unnamed"
    description: str = ""
    source: str = field(default="", compare=False)
    origin: Mapping = field(default_factory=dict, compare=False, repr=False)

    @property
    def total_mass(self) -> float:
        """M = m0 + mp [kg], the paper's M of eq. (3)."""
        return self.platform_mass + self.payload_mass

    @property
    def rail_angles(self) -> np.ndarray:
        """lambda_i, the angle of each guide to the vertical [rad]."""
        return np.arccos(np.clip(self.rail_directions[:, 2], -1.0, 1.0))

    @property
    def base_radii(self) -> np.ndarray:
        """Horizontal distance of each B_i from the vertical axis [m]."""
        return np.hypot(self.base_points[:, 0], self.base_points[:, 1])

    @property
    def base_azimuths(self) -> np.ndarray:
        """Azimuth of each B_i about the vertical axis, in [0, 2 pi) [rad]."""
        return np.mod(np.arctan2(self.base_points[:, 1], self.base_points[:, 0]), 2 * np.pi)

    @property
    def platform_radii(self) -> np.ndarray:
        """Distance of each p_i from the z axis of the mobile frame [m]."""
        return np.hypot(self.platform_points[:, 0], self.platform_points[:, 1])

    @property
    def platform_azimuths(self) -> np.ndarray:
        """Azimuth of each p_i in the mobile frame, in [0, 2 pi) [rad]."""
        return np.mod(np.arctan2(self.platform_points[:, 1], self.platform_points[:, 0]), 2 * np.pi)

    @property
    def rail_headings(self) -> np.ndarray:
        """Direction of each guide's lean, in (-pi, pi] [rad]: the azimuth of the horizontal part of u_i
        measured from the inward radial direction -B_i (0: toward the vertical axis, pi: away from
        it); 0 for a vertical guide or a base point on the axis."""
        inward = np.arctan2(-self.base_points[:, 1], -self.base_points[:, 0])
        lean = np.arctan2(self.rail_directions[:, 1], self.rail_directions[:, 0])
        flat = (np.hypot(self.rail_directions[:, 0], self.rail_directions[:, 1]) < 1e-12) | (self.base_radii < 1e-12)
        heading = np.angle(np.exp(1j * (lean - inward)))
        return np.where(flat, 0.0, heading)

    def with_changes(self, **changes) -> "RobotParameters":
        """Return a validated copy with some fields replaced (e.g. ``payload_mass=3.0``); they count as given."""
        unknown = set(changes) - _FIELD_NAMES
        if unknown:
            raise TypeError(f"unknown robot parameter(s): {sorted(unknown)}")
        new = replace(self, **{k: _as_array_like(k, getattr(self, k), v) for k, v in changes.items()},
                      origin={**self.origin, **{k: "given" for k in changes}})
        new.validate()
        return new

    def fingerprint(self) -> str:
        """A text that changes whenever any numeric parameter (or the name) changes (for build caches)."""
        parts = []
        for f in fields(self):
            if f.name in _NOT_FINGERPRINTED:
                continue
            v = getattr(self, f.name)
            parts.append(f"{f.name}={np.asarray(v).tolist()!r}" if not isinstance(v, str) else f"{f.name}={v}")
        return ";".join(parts)

    def digest(self, length: int = 10) -> str:
        """The first ``length`` hex digits of the SHA-256 of :meth:`fingerprint`: the set's short name in reports."""
        return hashlib.sha256(self.fingerprint().encode()).hexdigest()[:length]

    @property
    def label(self) -> str:
        """The set as reports name it: ``'PGK-A' (parameter fingerprint a66bf64069)``."""
        return f"{self.name!r} (parameter fingerprint {self.digest()})"

    def validate(self) -> None:
        """Check shapes, signs and physical consistency; raise :class:`ParameterError` naming the key."""
        for key, shape in _SHAPES.items():
            _check_shape(key, getattr(self, key.split(".")[1]), shape)
        for key in _SHAPES:
            value = np.asarray(getattr(self, key.split(".")[1]), dtype=float)
            if not np.all(np.isfinite(value)):
                raise ParameterError(f"{key} = {value.tolist()} contains NaN or inf")
        for key in ("inertia.platform_mass", "inertia.payload_mass", "inertia.gravity",
                    "friction.smoothing_velocity", "limits.max_condition"):
            if not math.isfinite(getattr(self, key.split(".")[1])):
                raise ParameterError(f"{key} = {getattr(self, key.split('.')[1])!r} is NaN or inf")
        for i, u in enumerate(self.rail_directions):
            n = float(np.linalg.norm(u))
            if abs(n - 1.0) > _UNIT_TOL:
                raise ParameterError(
                    f"geometry.rail_directions[{i}] = {u.tolist()} is not a unit vector: |u| = {n:.12g}"
                )
        _check_positive("geometry.rod_lengths", self.rod_lengths)
        _check_positive("inertia.platform_mass", self.platform_mass)
        _check_positive("inertia.payload_mass", self.payload_mass, allow_zero=True)
        _check_positive("inertia.slider_masses", self.slider_masses)
        _check_positive("inertia.rod_masses", self.rod_masses, allow_zero=True)
        _check_positive("inertia.gravity", self.gravity, allow_zero=True)
        _check_positive("friction.viscous", self.viscous, allow_zero=True)
        _check_positive("friction.coulomb", self.coulomb, allow_zero=True)
        _check_positive("friction.smoothing_velocity", self.smoothing_velocity)
        _check_positive("limits.max_condition", self.max_condition)
        J = self.platform_inertia
        if not np.allclose(J, J.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(J).max()))):
            raise ParameterError(f"inertia.platform_inertia = {J.tolist()} is not symmetric")
        eig = np.linalg.eigvalsh(J)
        if eig.min() <= 0.0:
            raise ParameterError(
                f"inertia.platform_inertia = {J.tolist()} is not positive definite: eigenvalues {eig.tolist()}"
            )
        if not self.stroke[0] < self.stroke[1]:
            raise ParameterError(f"limits.stroke = {self.stroke.tolist()} must satisfy q_min < q_max")


_FIELD_NAMES = {f.name for f in fields(RobotParameters)} - {"source", "origin"}
_NOT_FINGERPRINTED = ("source", "description", "origin")
_SHAPES = {
    "geometry.base_points": (6, 3), "geometry.rail_directions": (6, 3), "geometry.platform_points": (6, 3),
    "geometry.rod_lengths": (6,), "inertia.platform_inertia": (3, 3), "inertia.platform_com": (3,),
    "inertia.slider_masses": (6,), "inertia.rod_masses": (6,), "friction.viscous": (6,), "friction.coulomb": (6,),
    "limits.stroke": (2,), "limits.home_pose": (6,),
}


def default_parameters_path() -> Path:
    """Path of the shipped parameter set "PGK-A"."""
    return shipped_file("symbolic.pgk6", "pgk_a.toml")


def load_parameters(path: str | Path | None = None) -> RobotParameters:
    """Load and validate a robot TOML file (the shipped "PGK-A" when ``path`` is None).

    Raises
    ------
    FileNotFoundError
        The file does not exist.
    ParameterError
        A key is missing, has the wrong type or shape or an invalid value; the message names the
        file and the key.

    Examples
    --------
    >>> params = load_parameters()
    >>> params.name, params.total_mass, params.home_pose.tolist()
    ('PGK-A', 6.0, [0.0, 0.0, 0.55, 0.0, 0.0, 0.0])
    >>> params.with_changes(payload_mass=-1.0)
    Traceback (most recent call last):
    ...
    symbolic.pgk6.parameters.ParameterError: inertia.payload_mass must be non-negative, got -1.0
    """
    path = default_parameters_path() if path is None else Path(path)
    try:
        data = read_toml(path, "robot parameter file", ParameterError)
    except UnicodeDecodeError as exc:
        raise ParameterError(f"{path}: not a text file (UTF-8): {exc.reason} at byte {exc.start}") from None
    return parameters_from_dict(data, source=str(path))


def parameters_from_dict(data: dict, source: str = "") -> RobotParameters:
    """Build and validate :class:`RobotParameters` from the nested dict of a robot TOML file.

    Raises
    ------
    ParameterError
        Any missing, unknown, mistyped, misshaped or invalid entry; the message starts with
        ``source`` (when given) and names the key.
    """
    try:
        return _from_dict(data, source)
    except ParameterError as exc:
        if source:
            raise ParameterError(f"{source}: {exc}") from None
        raise


def _from_dict(data, source: str) -> RobotParameters:
    if not isinstance(data, Mapping):
        raise ParameterError(f"a robot parameter file holds a table of sections, got {_kind(data)}")
    unknown = set(data) - {"name", "description", *_SECTION_KEYS}
    if unknown:
        raise ParameterError(f"unknown top-level key(s) {sorted(unknown)}; expected name, description and the "
                             f"sections {sorted(_SECTION_KEYS)}")
    sections = {}
    for section, keys in _SECTION_KEYS.items():
        if section not in data:
            if section in _REQUIRED_SECTIONS:
                raise ParameterError(f"missing section [{section}]")
            sections[section] = {}
            continue
        sec = data[section]
        if not isinstance(sec, Mapping):
            raise ParameterError(f"{section} must be a table ([{section}] section), got {_kind(sec)}")
        extra = set(sec) - set(keys)
        if extra:
            raise ParameterError(f"unknown key(s) in [{section}]: {sorted(extra)}; expected {sorted(keys)}")
        sections[section] = sec
    origin: dict[str, str] = {}

    def value(section: str, key: str, shape: tuple, default=None):
        sec = sections[section]
        if key not in sec:
            if default is None:
                raise ParameterError(f"missing key {section}.{key}")
            origin[key] = "default"
            return np.array(default, dtype=float).reshape(shape) if shape else float(default)
        origin[key] = "given"
        return _numbers(f"{section}.{key}", sec[key], shape)

    geometry = _geometry(sections["geometry"], origin)
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise ParameterError(f"{key} must be a string, got {_kind(data[key])}")
    zeros6 = [0.0] * 6
    params = RobotParameters(
        **geometry,
        platform_mass=value("inertia", "platform_mass", ()),
        payload_mass=value("inertia", "payload_mass", ()),
        platform_inertia=value("inertia", "platform_inertia", (3, 3)),
        platform_com=value("inertia", "platform_com", (3,), [0.0, 0.0, 0.0]),
        slider_masses=value("inertia", "slider_masses", (6,)),
        rod_masses=value("inertia", "rod_masses", (6,), zeros6),
        gravity=value("inertia", "gravity", (), 9.81),
        viscous=value("friction", "viscous", (6,), zeros6),
        coulomb=value("friction", "coulomb", (6,), zeros6),
        smoothing_velocity=value("friction", "smoothing_velocity", (), 1e-3),
        stroke=value("limits", "stroke", (2,)),
        home_pose=value("limits", "home_pose", (6,)),
        max_condition=value("limits", "max_condition", (), 100.0),
        name=data.get("name", Path(source).stem if source else "unnamed"),
        description=data.get("description", ""),
        source=source,
        origin=origin,
    )
    params.validate()
    return params


def _geometry(sec: Mapping, origin: dict) -> dict:
    """The four leg vectors of ``[geometry]``: given explicitly, or derived from the geometry form."""
    out = {}
    shapes = {"base_points": (6, 3), "rail_directions": (6, 3), "platform_points": (6, 3), "rod_lengths": (6,)}
    for vector, (required, alternatives) in GEOMETRY_FORM.items():
        form = [k for k in (*required, *alternatives) if k in sec]
        if vector in sec:
            if form:
                raise ParameterError(f"geometry.{vector} is given, and so is geometry.{form[0]}, which would derive "
                                     f"it: give one of the two")
            origin[vector] = "given"
            out[vector] = _numbers(f"geometry.{vector}", sec[vector], shapes[vector])
            continue
        if not form:
            raise ParameterError(f"missing key geometry.{vector} (or the geometry form: "
                                 f"{' + '.join(required)}{' + one of ' + ', '.join(alternatives) if alternatives else ''})")
        missing = [k for k in required if k not in sec]
        if missing:
            raise ParameterError(f"geometry.{form[0]} derives geometry.{vector} but needs geometry.{missing[0]} too")
        chosen = [k for k in alternatives if k in sec]
        if alternatives and len(chosen) != 1:
            raise ParameterError(f"geometry.{vector} from the geometry form needs exactly one of "
                                 f"{', '.join('geometry.' + k for k in alternatives)}, got "
                                 f"{', '.join(chosen) if chosen else 'none'}")
        origin[vector] = "derived"
        for k in (*required, *chosen):
            origin[k] = "given"
        out[vector] = None
    if out["base_points"] is None:
        out["base_points"] = _ring(sec, "base")
    if out["platform_points"] is None:
        out["platform_points"] = _ring(sec, "platform")
    if out["rod_lengths"] is None:
        length = _numbers("geometry.rod_length", sec["rod_length"], ())
        _check_positive("geometry.rod_length", length)
        out["rod_lengths"] = np.full(_N, length)
    if out["rail_directions"] is None:
        tilt = _numbers("geometry.rail_tilt_deg", sec["rail_tilt_deg"], ())
        if not -90.0 < tilt < 90.0:
            raise ParameterError(f"geometry.rail_tilt_deg must be in (-90, 90) deg from the vertical, got {tilt!r}")
        B = out["base_points"]
        if np.any(np.hypot(B[:, 0], B[:, 1]) < 1e-9) and tilt != 0.0:
            raise ParameterError("geometry.rail_tilt_deg leans each rail toward the vertical axis, but a base "
                                 "point lies on that axis: give geometry.rail_directions instead")
        az = np.arctan2(B[:, 1], B[:, 0])
        lam = np.radians(tilt)
        out["rail_directions"] = np.column_stack([-np.sin(lam) * np.cos(az), -np.sin(lam) * np.sin(az),
                                                  np.full(_N, np.cos(lam))])
    return out


def _ring(sec: Mapping, which: str) -> np.ndarray:
    """Six points on a circle of ``<which>_radius`` in the plane z = 0, at the azimuths of the geometry form."""
    radius = _numbers(f"geometry.{which}_radius", sec[f"{which}_radius"], ())
    _check_positive(f"geometry.{which}_radius", radius)
    if f"{which}_pair_angle_deg" in sec:
        a = _numbers(f"geometry.{which}_pair_angle_deg", sec[f"{which}_pair_angle_deg"], ())
        if not 0.0 < a < 60.0:
            raise ParameterError(f"geometry.{which}_pair_angle_deg must be in (0, 60) deg (the legs of a pair at "
                                 f"120 k -+ a), got {a!r}")
        az = np.array([120.0 * k + s * a for k in range(3) for s in (-1.0, 1.0)])
    else:
        az = _numbers(f"geometry.{which}_azimuths_deg", sec[f"{which}_azimuths_deg"], (6,))
    az = np.radians(az)
    return np.column_stack([radius * np.cos(az), radius * np.sin(az), np.zeros(_N)])


def home_height(params: RobotParameters, q: float) -> np.ndarray:
    """Height Z [m] at which each leg's slider sits at ``q`` [m] with the platform level and centred.

    With the pose ``[0, 0, Z, 0, 0, 0]`` the rod constraint ``|P_i - S_i| = L_i`` of eq. (1), with
    ``S_i = B_i + q u_i`` and ``P_i = Z e_z + p_i``, gives ``Z = -w_z + sqrt(L_i^2 - |w_xy|^2)``
    where ``w = p_i - B_i - q u_i``: the platform above the slider, the assembly mode of the
    inverse kinematics. One value per leg (all equal for a symmetric robot).

    Raises
    ------
    ParameterError
        A rod shorter than the horizontal gap it has to bridge at that ``q``.
    """
    w = params.platform_points - params.base_points - q * params.rail_directions
    gap2 = params.rod_lengths ** 2 - w[:, 0] ** 2 - w[:, 1] ** 2
    if np.any(gap2 < 0):
        i = int(np.argmin(gap2))
        raise ParameterError(f"leg {i + 1}: rod length {params.rod_lengths[i]:g} m cannot bridge the horizontal gap "
                             f"{math.hypot(w[i, 0], w[i, 1]):.4g} m from slider to platform at q = {q:g} m")
    return -w[:, 2] + np.sqrt(gap2)


def geometry_toml(*, name: str, base_radius: float, base_pair_angle_deg: float, rail_tilt_deg: float,
                  platform_radius: float, platform_pair_angle_deg: float, rod_length: float, platform_mass: float,
                  payload_mass: float, slider_mass: float, stroke: tuple[float, float], home_z: float,
                  max_condition: float, disc_thickness: float = 0.02) -> str:
    """The text of a robot TOML file in the geometry form (what ``cosim model new`` prints).

    The inertia of platform + payload is that of a uniform disc of radius ``platform_radius``,
    thickness ``disc_thickness`` [m] and mass ``platform_mass + payload_mass``, written out as
    the matrix. The text is parsed back and validated before it is returned.

    Raises
    ------
    ParameterError
        The values make no valid parameter set (the message names the key).
    """
    m, r, h = platform_mass + payload_mass, platform_radius, disc_thickness
    jxx, jzz = m * (3 * r * r + h * h) / 12.0, m * r * r / 2.0
    if not isinstance(name, str) or not name or any(c in name for c in '"\\\n'):
        raise ParameterError(f"name must be a non-empty string without quotes or backslashes, got {name!r}")

    def num(x) -> str:
        return repr(round(float(x), 12))

    def kv(key: str, value: str, comment: str = "") -> str:
        return f"{key} = {value}".ljust(34) + (f"# {comment}" if comment else "")

    vec = "[" + ", ".join([num(slider_mass)] * _N) + "]"
    lines = [
        "# Robot parameter file of the 6-PGK, written by `cosim model new`. SI units; angles in degrees (`_deg`).",
        "# Format: symbolic/pgk6/parameters.py. Check it with `cosim model info --robot THIS_FILE`.",
        f'name = "{name}"', "", "[geometry]",
        "# The geometry form. Each vector of the explicit form (base_points, rail_directions, platform_points,",
        "# rod_lengths) may replace its keys; `cosim model info` prints both and marks which were given.",
        kv("base_radius", num(base_radius), "[m], B_i on this circle in the plane Z = 0"),
        kv("base_pair_angle_deg", num(base_pair_angle_deg), "legs 2k+1, 2k+2 at azimuth 120 k -+ this [deg]"),
        kv("rail_tilt_deg", num(rail_tilt_deg), "lambda: each guide leans this far from the vertical, toward the "
                                                "axis [deg]"),
        kv("platform_radius", num(platform_radius), "[m], p_i on this circle in the plane z = 0 of the mobile frame"),
        kv("platform_pair_angle_deg", num(platform_pair_angle_deg), "legs 2k+1, 2k+2 at azimuth 120 k -+ this [deg]"),
        kv("rod_length", num(rod_length), "L_i [m]"),
        "", "[inertia]",
        kv("platform_mass", num(platform_mass), "m0 [kg]"),
        kv("payload_mass", num(payload_mass), "mp [kg]"),
        f"# platform + payload as a uniform disc r = {num(r)} m, h = {num(h)} m, {num(m)} kg:",
        "# Jxx = Jyy = m (3 r^2 + h^2) / 12, Jzz = m r^2 / 2 [kg m^2]",
        kv("platform_inertia", f"[[{num(jxx)}, 0.0, 0.0], [0.0, {num(jxx)}, 0.0], [0.0, 0.0, {num(jzz)}]]"),
        kv("platform_com", "[0.0, 0.0, 0.0]", "[m], in the mobile frame"),
        kv("slider_masses", vec, "[kg]"),
        kv("rod_masses", "[" + ", ".join(["0.0"] * _N) + "]", "[kg], 0 = the paper's massless rods"),
        kv("gravity", "9.81", "[m/s^2]"),
        "", "[limits]",
        kv("stroke", f"[{num(stroke[0])}, {num(stroke[1])}]", "[q_min, q_max] [m]"),
        kv("home_pose", f"[0.0, 0.0, {num(home_z)}, 0.0, 0.0, 0.0]", "[X, Y, Z, psi, phi, theta] [m, rad]"),
        kv("max_condition", num(max_condition), "bound on cond(J) of the workspace check"),
    ]
    text = "\n".join(lines) + "\n"
    parameters_from_dict(tomllib.loads(text), source="")
    return text


def _kind(value) -> str:
    """``value`` described for a message: its TOML type and, when short, the value."""
    kinds = {bool: "the boolean", int: "the integer", float: "the float", str: "the string"}
    for t, word in kinds.items():
        if type(value) is t:
            return f"{word} {value!r}"
    if isinstance(value, list):
        return f"an array of {len(value)}"
    if isinstance(value, Mapping):
        return f"a table with keys {sorted(map(str, value))[:6]}"
    return f"a {type(value).__name__} ({str(value)[:40]})"


def _numbers(key: str, value, shape: tuple[int, ...]):
    """``value`` as a float (``shape == ()``) or a float array of ``shape``; only TOML numbers are accepted."""

    def conv(v):
        if isinstance(v, bool) or not isinstance(v, (int, float, list)):
            raise ParameterError(f"{key} = {v!r} is not numeric: expected "
                                 f"{'a number' if not shape else f'numbers, shape {shape}'}, got {_kind(v)}")
        if isinstance(v, list):
            return [conv(x) for x in v]
        try:
            return float(v)
        except OverflowError:
            raise ParameterError(f"{key}: the integer {v} is too large for a float") from None

    converted = conv(value)
    try:
        a = np.array(converted, dtype=float)
    except ValueError:
        raise ParameterError(f"{key} must have shape {shape}, got a ragged array {value!r}") from None
    _check_shape(key, a, shape)
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"{key} = {a.tolist()} contains NaN or inf")
    return float(a) if shape == () else a


def _as_array_like(key: str, old, new):
    if isinstance(new, (bool, np.bool_)) or (isinstance(new, np.ndarray) and new.dtype == bool):
        raise ParameterError(f"{key} must be numeric, got the boolean {new!r}")
    if isinstance(old, np.ndarray):
        return np.asarray(new, dtype=float)
    if isinstance(old, float):
        return float(new)
    if isinstance(old, str) and not isinstance(new, str):
        raise ParameterError(f"{key} must be a string, got {new!r}")
    return new


def _check_shape(key: str, value: np.ndarray, shape: tuple[int, ...]) -> None:
    if np.shape(value) != shape:
        raise ParameterError(f"{key} must have shape {shape}, got shape {np.shape(value)}")


def _check_positive(key: str, value, allow_zero: bool = False) -> None:
    a = np.atleast_1d(np.asarray(value, dtype=float))
    bad = (a < 0.0) if allow_zero else (a <= 0.0)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        what = "non-negative" if allow_zero else "positive"
        where = f"{key}[{i}]" if np.ndim(value) else key
        raise ParameterError(f"{where} must be {what}, got {float(a[i])!r}")
