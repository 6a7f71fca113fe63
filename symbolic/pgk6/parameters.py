"""Robot parameter sets of the 6-PGK: the TOML format, its loading and its validation.

One parameter set lives in one TOML file, and everything reads it through
:class:`RobotParameters`. The shipped default is the synthetic set "PGK-A"
(``symbolic/pgk6/data/pgk_a.toml``); its values and their rationale are documented in
that file and in the README.

Keys (SI units)::

    name, description                       (optional strings)
    [geometry]  base_points[6][3], rail_directions[6][3], platform_points[6][3], rod_lengths[6]
    [inertia]   platform_mass, payload_mass, platform_inertia[3][3], platform_com[3],
                slider_masses[6], rod_masses[6], gravity
    [friction]  viscous[6], coulomb[6], smoothing_velocity            (optional section)
    [limits]    stroke[2], home_pose[6], max_condition                (max_condition optional)
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from symbolic.parameter_files import read_toml, shipped_file

__all__ = ["RobotParameters", "load_parameters", "default_parameters_path", "ParameterError"]


class ParameterError(ValueError):
    """A robot parameter file has a missing, malformed or physically invalid entry."""


_UNIT_TOL = 1e-9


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

    @property
    def total_mass(self) -> float:
        """M = m0 + mp [kg], the paper's M of eq. (3)."""
        return self.platform_mass + self.payload_mass

    @property
    def rail_angles(self) -> np.ndarray:
        """lambda_i, the angle of each guide to the vertical [rad]."""
        return np.arccos(np.clip(self.rail_directions[:, 2], -1.0, 1.0))

    def with_changes(self, **changes) -> "RobotParameters":
        """Return a validated copy with some fields replaced (e.g. ``payload_mass=3.0``)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise TypeError(f"unknown robot parameter(s): {sorted(unknown)}")
        new = replace(self, **{k: _as_array_like(getattr(self, k), v) for k, v in changes.items()})
        new.validate()
        return new

    def fingerprint(self) -> str:
        """A text that changes whenever any numeric parameter changes (for build caches)."""
        parts = []
        for f in fields(self):
            if f.name in ("source", "description"):
                continue
            v = getattr(self, f.name)
            parts.append(f"{f.name}={np.asarray(v).tolist()!r}" if not isinstance(v, str) else f"{f.name}={v}")
        return ";".join(parts)

    def validate(self) -> None:
        """Check shapes, signs and physical consistency; raise :class:`ParameterError` naming the key."""
        _check_shape("geometry.base_points", self.base_points, (6, 3))
        _check_shape("geometry.rail_directions", self.rail_directions, (6, 3))
        _check_shape("geometry.platform_points", self.platform_points, (6, 3))
        _check_shape("geometry.rod_lengths", self.rod_lengths, (6,))
        _check_shape("inertia.platform_inertia", self.platform_inertia, (3, 3))
        _check_shape("inertia.platform_com", self.platform_com, (3,))
        _check_shape("inertia.slider_masses", self.slider_masses, (6,))
        _check_shape("inertia.rod_masses", self.rod_masses, (6,))
        _check_shape("friction.viscous", self.viscous, (6,))
        _check_shape("friction.coulomb", self.coulomb, (6,))
        _check_shape("limits.stroke", self.stroke, (2,))
        _check_shape("limits.home_pose", self.home_pose, (6,))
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
        A key is missing, has the wrong shape or an invalid value; the message names the key.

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
    return parameters_from_dict(read_toml(path, "robot parameter file", ParameterError), source=str(path))


def parameters_from_dict(data: dict, source: str = "") -> RobotParameters:
    """Build and validate :class:`RobotParameters` from the nested dict of a robot TOML file."""
    known = {"name", "description", "geometry", "inertia", "friction", "limits"}
    unknown = set(data) - known
    if unknown:
        raise ParameterError(f"{source or 'robot parameters'}: unknown top-level key(s) {sorted(unknown)}")

    def get(section: str, key: str, default=None, required: bool = True):
        sec = data.get(section, {})
        if not isinstance(sec, dict):
            raise ParameterError(f"[{section}] must be a table, got {sec!r}")
        if key not in sec:
            if required:
                raise ParameterError(f"missing key {section}.{key} in {source or 'robot parameters'}")
            return default
        return sec[key]

    def arr(section: str, key: str, default=None, required: bool = True) -> np.ndarray:
        value = get(section, key, default, required)
        try:
            a = np.asarray(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"{section}.{key} = {value!r} is not numeric (rectangular)") from exc
        if not np.all(np.isfinite(a)):
            raise ParameterError(f"{section}.{key} = {value!r} contains NaN or inf")
        return a

    def num(section: str, key: str, default=None, required: bool = True) -> float:
        a = arr(section, key, default, required)
        if a.shape != ():
            raise ParameterError(f"{section}.{key} must be a number, got shape {a.shape}: {a.tolist()}")
        return float(a)

    for section, keys in {
        "geometry": {"base_points", "rail_directions", "platform_points", "rod_lengths"},
        "inertia": {"platform_mass", "payload_mass", "platform_inertia", "platform_com",
                    "slider_masses", "rod_masses", "gravity"},
        "friction": {"viscous", "coulomb", "smoothing_velocity"},
        "limits": {"stroke", "home_pose", "max_condition"},
    }.items():
        extra = set(data.get(section, {})) - keys
        if extra:
            raise ParameterError(f"unknown key(s) in [{section}]: {sorted(extra)}; expected {sorted(keys)}")

    zeros6 = [0.0] * 6
    params = RobotParameters(
        base_points=arr("geometry", "base_points"),
        rail_directions=arr("geometry", "rail_directions"),
        platform_points=arr("geometry", "platform_points"),
        rod_lengths=arr("geometry", "rod_lengths"),
        platform_mass=num("inertia", "platform_mass"),
        payload_mass=num("inertia", "payload_mass"),
        platform_inertia=arr("inertia", "platform_inertia"),
        platform_com=arr("inertia", "platform_com", [0.0, 0.0, 0.0], required=False),
        slider_masses=arr("inertia", "slider_masses"),
        rod_masses=arr("inertia", "rod_masses", zeros6, required=False),
        gravity=num("inertia", "gravity", 9.81, required=False),
        viscous=arr("friction", "viscous", zeros6, required=False),
        coulomb=arr("friction", "coulomb", zeros6, required=False),
        smoothing_velocity=num("friction", "smoothing_velocity", 1e-3, required=False),
        stroke=arr("limits", "stroke"),
        home_pose=arr("limits", "home_pose"),
        max_condition=num("limits", "max_condition", 100.0, required=False),
        name=str(data.get("name", Path(source).stem if source else "unnamed")),
        description=str(data.get("description", "")),
        source=source,
    )
    params.validate()
    return params


def _as_array_like(old, new):
    if isinstance(old, np.ndarray):
        return np.asarray(new, dtype=float)
    if isinstance(old, float):
        return float(new)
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
