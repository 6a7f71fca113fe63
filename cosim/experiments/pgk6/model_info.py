"""What ``cosim model info`` reports about a 6-PGK parameter set (every parameter, given or derived, and the
figures at the home pose), and the checked robot file that ``cosim model new`` writes."""

from __future__ import annotations

import numpy as np

__all__ = ["robot_info", "robot_info_lines", "parameter_rows", "new_robot_toml", "NEW_ROBOT_DEFAULTS"]

#: The options of :func:`new_robot_toml` and their defaults: PGK-A's geometry, masses and limits.
NEW_ROBOT_DEFAULTS = {
    "name": "my-robot", "base_radius": 0.40, "base_pair_angle_deg": 10.0, "rail_tilt_deg": 30.0,
    "platform_radius": 0.15, "platform_pair_angle_deg": 50.0, "rod_length": 0.45, "platform_mass": 4.0,
    "payload_mass": 2.0, "slider_mass": 1.5, "stroke": (0.0, 0.40), "home_z": None, "max_condition": 200.0,
}


def _quick(robot):
    """The same robot on CasADi's interpreter: a handful of evaluations at one pose need no compiled library."""
    from symbolic.evaluation import interpreted
    from symbolic.pgk6 import Robot

    return Robot(robot.params, evaluator=interpreted)


def _pair_angle(azimuths_rad: np.ndarray) -> float | None:
    """``a`` [deg] when the azimuths are the pairs ``120 k -+ a`` of the geometry form, else None."""
    az = np.degrees(azimuths_rad)
    a = float(np.mod(az[1] - az[0], 360.0)) / 2.0
    expected = np.array([120.0 * k + s * a for k in range(3) for s in (-1.0, 1.0)])
    dev = np.abs(np.angle(np.exp(1j * np.radians(az - expected))))
    return a if 0.0 < a < 60.0 and np.all(dev < 1e-7) else None


def parameter_rows(params) -> list[dict]:
    """Every parameter of ``params`` as rows ``{key, value, unit, origin}``, in the file's order.

    ``key`` is ``section.key`` of the TOML format (:mod:`symbolic.pgk6.parameters`), the geometry
    form and the derived figures included; ``origin`` is ``"given"`` (read from the file),
    ``"default"`` (absent, the documented default) or ``"derived"`` (computed from other keys).
    """
    p = params

    def origin(key, fallback="derived"):
        return p.origin.get(key, fallback)

    def row(section, key, value, unit, how=None):
        return {"key": f"{section}.{key}", "value": np.asarray(value).tolist() if not isinstance(value, (str, type(None)))
                else value, "unit": unit, "origin": how or origin(key)}

    base_pair, plat_pair = _pair_angle(p.base_azimuths), _pair_angle(p.platform_azimuths)
    rows = [
        row("geometry", "base_radius", p.base_radii, "m"),
        row("geometry", "base_pair_angle_deg", base_pair, "deg"),
        row("geometry", "base_azimuths_deg", np.degrees(p.base_azimuths), "deg"),
        row("geometry", "base_points", p.base_points, "m"),
        row("geometry", "rail_tilt_deg", np.degrees(p.rail_angles), "deg"),
        row("geometry", "rail_headings_deg", np.degrees(p.rail_headings), "deg", "derived"),
        row("geometry", "rail_directions", p.rail_directions, "-"),
        row("geometry", "platform_radius", p.platform_radii, "m"),
        row("geometry", "platform_pair_angle_deg", plat_pair, "deg"),
        row("geometry", "platform_azimuths_deg", np.degrees(p.platform_azimuths), "deg"),
        row("geometry", "platform_points", p.platform_points, "m"),
        row("geometry", "rod_length", p.rod_lengths, "m"),
        row("geometry", "rod_lengths", p.rod_lengths, "m"),
        row("inertia", "platform_mass", p.platform_mass, "kg"),
        row("inertia", "payload_mass", p.payload_mass, "kg"),
        row("inertia", "total_mass", p.total_mass, "kg", "derived"),
        row("inertia", "platform_inertia", p.platform_inertia, "kg m2"),
        row("inertia", "platform_com", p.platform_com, "m"),
        row("inertia", "slider_masses", p.slider_masses, "kg"),
        row("inertia", "rod_masses", p.rod_masses, "kg"),
        row("inertia", "gravity", p.gravity, "m/s2"),
        row("friction", "viscous", p.viscous, "N s/m"),
        row("friction", "coulomb", p.coulomb, "N"),
        row("friction", "smoothing_velocity", p.smoothing_velocity, "m/s"),
        row("limits", "stroke", p.stroke, "m"),
        row("limits", "home_pose", p.home_pose, "m, rad"),
        row("limits", "max_condition", p.max_condition, "-"),
    ]
    # a pair angle that the azimuths do not follow is not a parameter of this robot
    return [r for r in rows if r["value"] is not None]


def robot_info(robot) -> dict:
    """Parameters and home-pose figures of ``robot`` as JSON-ready types.

    Keys: ``name``, ``source``, ``fingerprint`` (:meth:`~symbolic.pgk6.RobotParameters.digest`),
    ``parameters`` (:func:`parameter_rows`), and at the home pose q_home (m), cond(J), the static
    motor forces that hold the platform there (N), its potential energy (J) and any workspace
    violation.
    """
    p = robot.params
    quick = _quick(robot)
    home = p.home_pose
    zero = np.zeros(6)
    _, V = quick.energy(home, zero)
    return {
        "name": p.name,
        "source": p.source,
        "fingerprint": p.digest(),
        "parameters": parameter_rows(p),
        "total_mass_kg": p.total_mass,
        "rail_angles_deg": np.degrees(p.rail_angles).round(6).tolist(),
        "home_pose": home.tolist(),
        "q_home_m": quick.ik(home).tolist(),
        "cond_J_home": quick.condition(home),
        "static_motor_forces_home_N": quick.inverse_dynamics(home, zero, zero).tolist(),
        "potential_energy_home_J": V,
        "workspace_violations_home": quick.workspace_violations(home),
    }


def _fmt(value) -> str:
    """A value compactly: a vector whose entries are all equal as ``v (all 6)``, numbers with 6 significant digits."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        return f"{float(a):.6g}"
    if a.ndim == 1 and a.size > 1 and np.allclose(a, a[0], rtol=1e-12, atol=1e-12):
        return f"{float(a[0]):.6g} (all {a.size})"
    if a.ndim == 1:
        return "[" + ", ".join(f"{float(x):.6g}" for x in a) + "]"
    return "[" + ", ".join(_fmt(r) for r in a) + "]"


def robot_info_lines(robot, info: dict) -> list[str]:
    """:func:`robot_info` as text: one parameter per line with its unit and where it came from."""
    p = robot.params
    lines = [f"robot {p.name!r}  (fingerprint {info['fingerprint']}; {p.source or 'built in memory'})",
             "  given = read from the file, default = absent from the file, derived = computed from other keys"]
    width = max(len(r["key"].split(".", 1)[1]) for r in info["parameters"])
    section = None
    for r in info["parameters"]:
        sec = r["key"].split(".")[0]
        if sec != section:
            lines.append(f"  [{sec}]")
            section = sec
        unit = f"[{r['unit']}]"
        lines.append(f"    {r['key'].split('.', 1)[1]:{width}s} {r['origin']:8s} {unit:8s} "
                     f"{_fmt(r['value'])}")
    bad = info["workspace_violations_home"]
    lines += [
        "  at the home pose",
        f"    q_home = {_fmt(np.round(info['q_home_m'], 6))} m",
        f"    cond(J) = {info['cond_J_home']:.4g} (bound {p.max_condition:g})",
        f"    static motor forces = {_fmt(np.round(info['static_motor_forces_home_N'], 4))} N",
        f"    potential energy = {info['potential_energy_home_J']:.6g} J",
        "    inside the workspace" if not bad else f"    violates: {bad[0]}",
    ]
    return lines


def new_robot_toml(**options) -> str:
    """The text of a robot file in the geometry form, checked at its home pose (``cosim model new``).

    Parameters
    ----------
    **options
        Those of :data:`NEW_ROBOT_DEFAULTS` (lengths in m, angles in degrees, masses in kg).
        ``home_z=None`` puts the home pose where every slider is at mid-stroke.

    Raises
    ------
    symbolic.pgk6.ParameterError
        An option that makes no valid parameter set, or a home pose outside the workspace (the
        message names the option and the leg).
    """
    import tomllib

    from symbolic.pgk6 import Robot
    from symbolic.pgk6.parameters import ParameterError, geometry_toml, home_height, parameters_from_dict

    unknown = set(options) - set(NEW_ROBOT_DEFAULTS)
    if unknown:
        raise TypeError(f"unknown option(s) {sorted(unknown)}; expected {sorted(NEW_ROBOT_DEFAULTS)}")
    opts = {**NEW_ROBOT_DEFAULTS, **options}
    stroke = tuple(float(s) for s in opts["stroke"])
    if opts["home_z"] is None:
        # any height will do for the geometry; the home height then follows from it
        probe = parameters_from_dict(tomllib.loads(geometry_toml(**{**opts, "stroke": stroke, "home_z": 1.0})))
        z = home_height(probe, 0.5 * (stroke[0] + stroke[1]))
        if np.ptp(z) > 1e-9:  # pragma: no cover - the geometry form is symmetric
            raise ParameterError(f"the legs reach mid-stroke at different heights {z.tolist()}: give home_z")
        opts["home_z"] = float(np.round(z[0], 6))
    text = geometry_toml(**{**opts, "stroke": stroke})
    robot = _quick(Robot(parameters_from_dict(tomllib.loads(text))))
    bad = robot.workspace_violations(robot.params.home_pose)
    if bad:
        raise ParameterError(f"the home pose Z = {opts['home_z']:g} m of these options is outside the workspace: "
                             f"{bad[0]}")
    return text
