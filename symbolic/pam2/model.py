"""The 2-axis pneumatic-artificial-muscle (PAM) arm of seed 001 as named casadi Functions.

Seed 001 (Anh & Nam, "Identification of MIMO dynamic system using inverse MIMO neural NARX
model", section 2.2, Table 1) identifies a 2-joint arm whose joints are each driven by an
antagonistic pair of FESTO MAS-10-N-220 muscles through FESTO MPYE-5 proportional valves
(0-10 V, 5 bar supply); the joint angles y1, y2 come from encoders and the end-effector force
yF from a CBFS-10 force sensor. The paper has no model of its own (it identifies a black box),
so this module supplies a documented physical stand-in for the lab rig.

Model (all SI, gauge pressures)
-------------------------------
State ``x`` (10)::

    q_1, q_2          joint angles from the downward vertical [rad]  (q_2 relative to link 1)
    q_dot_1, q_dot_2  joint rates [rad/s]
    p_1a, p_1b        pressures of the agonist / antagonist muscle of joint 1 [Pa]
    p_2a, p_2b        the same for joint 2 [Pa]
    z_1, z_2          internal states of the Dahl hysteresis elements [-], |z| <= 1

Input ``u`` (2): valve voltages u_1, u_2 [V], valid range [voltage_min, voltage_max] = [0, 10].

* **Valve and pressure** (first order, one lag per muscle)::

      p_a* = clip(p_n + K_v (u - u_n), 0, p_s),  p_b* = clip(p_n - K_v (u - u_n), 0, p_s)
      tau_p dp/dt = p* - p

  At the neutral voltage u_n = 5 V both muscles sit at p_n; a voltage above 5 V inflates the
  agonist and deflates the antagonist by the same amount (the 5/3 MPYE feeds one muscle from
  port A and the other from port B).
* **Static muscle force** (Tondu & Lopez 2000; ``k = 1`` is Chou & Hannaford 1996)::

      F(p, eps) = smax0( pi r0^2 p [a (1 - k eps)^2 - b] ),   a = 3 / tan^2(alpha0),  b = 1 / sin^2(alpha0)

  with ``smax0(f) = (f + sqrt(f^2 + f_eps^2)) / 2`` because a muscle can only pull.
* **Antagonistic joint**: both muscles are wound on a pulley of radius r. The contractions are
  ``eps_a = eps0 + r q / L0`` and ``eps_b = eps0 - r q / L0``; the muscle torque is
  ``tau_m = r (F_a - F_b)``, restoring because F falls with contraction.
* **Arm**: two rigid links in a vertical plane (angles from the downward vertical), kinetic
  energy from the COM velocities and the link inertias, gravity potential; the equations of
  motion come from the Lagrangian by casadi differentiation::

      M(q) q_ddot + (d(M q_dot)/dq) q_dot - dT/dq + dV/dq = tau_m + tau_h - B q_dot + tau_c

* **Hysteresis** (optional): a Dahl element per joint, ``theta_h dz/dt = q_dot - |q_dot| z``,
  torque ``tau_h = -T_h z``; ``T_h = 0`` switches it off (the state stays, decoupled).
* **Contact and force sensor**: a compliant pad at ``x = x_w`` in front of the tip pushes back
  along -x with the Hunt-Crossley force ``F_c = max(0, k_c d+ (1 + alpha_c d_dot))``, where
  ``d+`` is a softplus of the penetration ``d = x_tip - x_w``; the sensor reads ``yF = F_c`` and
  the joints feel ``tau_c = -J_x^T F_c``.

Output ``y`` (7): ``y_1, y_2`` [rad], ``y_F`` [N], ``p_1a, p_1b, p_2a, p_2b`` [Pa].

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

Examples
--------
>>> arm = PAMArm.default()
>>> sorted(arm.functions)[:3]
['energy', 'kinematics', 'muscle_force']
>>> x0 = arm.rest_state()
>>> xdot = np.asarray(arm.functions["ode"](x0, [5.0, 5.0], arm.parameter_vector))
>>> bool(np.abs(xdot).max() < 1e-9)
True
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import cached_property
from importlib import resources
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = [
    "PAMArm",
    "PAMParameters",
    "PAMParameterError",
    "PAMSimulation",
    "STATE_NAMES",
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "PARAMETER_NAMES",
    "PARAMETER_UNITS",
    "PARAMETER_KEYS",
    "PARAMETER_MIN",
    "STATE_UNITS",
    "INPUT_UNITS",
    "OUTPUT_UNITS",
    "default_parameters_path",
    "load_parameters",
]

STATE_NAMES = ("q_1", "q_2", "q_dot_1", "q_dot_2", "p_1a", "p_1b", "p_2a", "p_2b", "z_1", "z_2")
STATE_UNITS = ("rad", "rad", "rad/s", "rad/s", "Pa", "Pa", "Pa", "Pa", "1", "1")
INPUT_NAMES = ("u_1", "u_2")
INPUT_UNITS = ("V", "V")
OUTPUT_NAMES = ("y_1", "y_2", "y_F", "p_1a", "p_1b", "p_2a", "p_2b")
OUTPUT_UNITS = ("rad", "rad", "N", "Pa", "Pa", "Pa", "Pa")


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
        "viscous": (2, "N m s/rad", 0.0, True),
        "hysteresis_torque": (2, "N m", 0.0, True),
        "hysteresis_angle": (2, "rad", 0.0, False),
        "velocity_smoothing": (None, "rad/s", 0.0, False),
    },
    "links": {
        "length": (2, "m", 0.0, False),
        "mass": (2, "kg", 0.0, False),
        "com": (2, "m", 0.0, True),
        "inertia": (2, "kg m^2", 0.0, True),
        "gravity": (None, "m/s^2", 0.0, True),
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
    return Path(str(resources.files("symbolic.pam2") / "data" / "pam2.toml"))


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
    if not path.is_file():
        raise FileNotFoundError(f"PAM parameter file not found: {path}")
    with path.open("rb") as handle:
        try:
            data = tomllib.load(handle)
        except tomllib.TOMLDecodeError as exc:
            raise PAMParameterError(f"{path}: not valid TOML: {exc}") from exc
    return parameters_from_dict(data, source=str(path))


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


@dataclass(frozen=True)
class PAMSimulation:
    """A sampled run of the arm: ``t[k] = t0 + k h``; ``x[k]`` and ``y[k]`` are measured at
    ``t[k]``, before the voltage ``u[k]`` is applied and held over ``[t[k], t[k+1])``.

    Attributes
    ----------
    t : ndarray (N,)   [s]
    u : ndarray (N, 2) [V]
    x : ndarray (N, 10) states (:data:`STATE_NAMES`)
    y : ndarray (N, 7) outputs (:data:`OUTPUT_NAMES`)
    x_end : ndarray (10,) state at ``t0 + N h``
    """

    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    y: np.ndarray
    x_end: np.ndarray

    def __iter__(self):
        return iter((self.t, self.y))


def _softplus(value, width):
    """Smooth max(value, 0) that never overflows: max(v, 0) + w log(1 + exp(-|v|/w))."""
    return ca.fmax(value, 0) + width * ca.log1p(ca.exp(-ca.fabs(value) / width))


class _Symbols:
    """Unpacks the parameter vector into named SX expressions."""

    def __init__(self, p: ca.SX):
        for i, name in enumerate(PARAMETER_NAMES):
            setattr(self, name, p[i])


def _muscle_force(pressure, contraction, s: _Symbols):
    """Tondu-Lopez static force [N] of one muscle at gauge ``pressure`` [Pa] and ``contraction`` [-]."""
    alpha0 = s.muscle_braid_angle
    a = 3.0 / ca.tan(alpha0) ** 2
    b = 1.0 / ca.sin(alpha0) ** 2
    area = math.pi / 4.0 * s.muscle_inner_diameter ** 2
    raw = area * pressure * (a * (1.0 - s.muscle_end_correction * contraction) ** 2 - b)
    return 0.5 * (raw + ca.sqrt(raw ** 2 + s.muscle_force_smoothing ** 2))


def _build_functions() -> dict[str, ca.Function]:
    x = ca.SX.sym("x", len(STATE_NAMES))
    u = ca.SX.sym("u", len(INPUT_NAMES))
    p = ca.SX.sym("p", len(PARAMETER_NAMES))
    s = _Symbols(p)
    q, qd, pr, z = x[0:2], x[2:4], x[4:8], x[8:10]

    r = ca.vertcat(s.joints_pulley_radius_1, s.joints_pulley_radius_2)
    visc = ca.vertcat(s.joints_viscous_1, s.joints_viscous_2)
    t_h = ca.vertcat(s.joints_hysteresis_torque_1, s.joints_hysteresis_torque_2)
    th_h = ca.vertcat(s.joints_hysteresis_angle_1, s.joints_hysteresis_angle_2)
    l1, l2 = s.links_length_1, s.links_length_2
    m1, m2 = s.links_mass_1, s.links_mass_2
    c1, c2 = s.links_com_1, s.links_com_2
    i1, i2 = s.links_inertia_1, s.links_inertia_2
    g = s.links_gravity

    # Valves: first-order lag of each muscle towards its voltage-dependent set-point.
    du = u - s.valve_neutral_voltage
    gain, p_n, p_s = s.valve_pressure_gain, s.valve_neutral_pressure, s.valve_supply_pressure

    def clip(v):
        return ca.fmin(ca.fmax(v, 0), p_s)

    p_set = ca.vertcat(clip(p_n + gain * du[0]), clip(p_n - gain * du[0]),
                       clip(p_n + gain * du[1]), clip(p_n - gain * du[1]))
    pr_dot = (p_set - pr) / s.valve_time_constant

    # Antagonistic pairs: agonist shortens as q grows.
    eps0, l0 = s.muscle_precontraction, s.muscle_nominal_length
    f = ca.vertcat(*[_muscle_force(pr[2 * j + side], eps0 + (1 - 2 * side) * r[j] * q[j] / l0, s)
                     for j in range(2) for side in range(2)])
    tau_m = ca.vertcat(r[0] * (f[0] - f[1]), r[1] * (f[2] - f[3]))

    # Dahl hysteresis elements.
    v_abs = ca.sqrt(qd ** 2 + s.joints_velocity_smoothing ** 2) - s.joints_velocity_smoothing
    z_dot = (qd - v_abs * z) / th_h
    tau_h = -t_h * z

    # Kinematics of the planar arm, angles from the downward vertical.
    a12 = q[0] + q[1]
    com1 = ca.vertcat(c1 * ca.sin(q[0]), -c1 * ca.cos(q[0]))
    com2 = ca.vertcat(l1 * ca.sin(q[0]) + c2 * ca.sin(a12), -l1 * ca.cos(q[0]) - c2 * ca.cos(a12))
    tip = ca.vertcat(l1 * ca.sin(q[0]) + l2 * ca.sin(a12), -l1 * ca.cos(q[0]) - l2 * ca.cos(a12))
    j_tip = ca.jacobian(tip, q)
    v1 = ca.jacobian(com1, q) @ qd
    v2 = ca.jacobian(com2, q) @ qd
    kinetic = 0.5 * (m1 * ca.dot(v1, v1) + i1 * qd[0] ** 2 + m2 * ca.dot(v2, v2) + i2 * (qd[0] + qd[1]) ** 2)
    potential = g * (m1 * com1[1] + m2 * com2[1])

    # Contact pad and force sensor.
    depth = tip[0] - s.contact_wall_position
    depth_rate = j_tip[0, :] @ qd
    depth_pos = _softplus(depth, s.contact_smoothing)
    f_contact = ca.fmax(s.contact_stiffness * depth_pos * (1.0 + s.contact_damping * depth_rate), 0)
    tau_c = -j_tip[0, :].T * f_contact

    # Lagrange: M q_ddot = tau - d(M q_dot)/dq q_dot + dT/dq - dV/dq.
    mass = ca.hessian(kinetic, qd)[0]
    momentum = mass @ qd
    rhs = (tau_m + tau_h - visc * qd + tau_c - ca.jacobian(momentum, q) @ qd
           + ca.gradient(kinetic, q) - ca.gradient(potential, q))
    qdd = ca.solve(mass, rhs)
    xdot = ca.vertcat(qd, qdd, pr_dot, z_dot)
    y = ca.vertcat(q, f_contact, pr)

    press = ca.SX.sym("pressure")
    contr = ca.SX.sym("contraction")
    return {
        "ode": ca.Function("ode", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"]),
        "outputs": ca.Function("outputs", [x, u, p], [y], ["x", "u", "p"], ["y"]),
        "energy": ca.Function("energy", [x, p], [kinetic, potential], ["x", "p"], ["T", "V"]),
        "power": ca.Function(
            "power", [x, u, p],
            [ca.dot(qd, tau_m), ca.dot(qd, tau_h), ca.dot(qd, tau_c), -ca.dot(qd, visc * qd)],
            ["x", "u", "p"], ["P_muscle", "P_hysteresis", "P_contact", "P_viscous"]),
        "muscle_force": ca.Function("muscle_force", [press, contr, p], [_muscle_force(press, contr, s)],
                                    ["pressure", "contraction", "p"], ["F"]),
        "muscle_torque": ca.Function("muscle_torque", [x, p], [tau_m, f], ["x", "p"], ["tau_m", "F"]),
        "kinematics": ca.Function("kinematics", [q, p], [tip, j_tip, mass], ["q", "p"], ["tip", "J_tip", "M"]),
    }


def _rk4_step(ode: ca.Function, substeps: int) -> ca.Function:
    """One sample of length h with ``substeps`` classical RK4 sub-steps, u held constant."""
    x = ca.SX.sym("x", len(STATE_NAMES))
    u = ca.SX.sym("u", len(INPUT_NAMES))
    p = ca.SX.sym("p", len(PARAMETER_NAMES))
    h = ca.SX.sym("h")
    dt = h / substeps
    xk = x
    for _ in range(substeps):
        k1 = ode(xk, u, p)
        k2 = ode(xk + dt / 2 * k1, u, p)
        k3 = ode(xk + dt / 2 * k2, u, p)
        k4 = ode(xk + dt * k3, u, p)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("step", [x, u, p, h], [xk], ["x", "u", "p", "h"], ["x_next"])


class PAMArm:
    """The 2-axis PAM arm: parameters, named casadi Functions and a sampled simulator.

    Parameters
    ----------
    params : PAMParameters
        A validated parameter set (:func:`load_parameters`).

    Attributes
    ----------
    functions : dict[str, casadi.Function]
        ``"ode"`` (x, u, p) -> xdot; ``"outputs"`` (x, u, p) -> y; ``"energy"`` (x, p) -> (T, V)
        [J]; ``"power"`` (x, u, p) -> (P_muscle, P_hysteresis, P_contact, P_viscous) [W];
        ``"muscle_force"`` (pressure, contraction, p) -> F [N]; ``"muscle_torque"`` (x, p) ->
        (tau_m [N m], F [N] of the four muscles); ``"kinematics"`` (q, p) -> (tip [m], J_tip, M).
    """

    def __init__(self, params: PAMParameters):
        self.params = params

    @classmethod
    def default(cls) -> "PAMArm":
        """The arm with the shipped parameter set "PAM2-A"."""
        return cls(load_parameters())

    @classmethod
    def from_toml(cls, path: str | Path) -> "PAMArm":
        """The arm with the parameters of a TOML file (format of ``symbolic/pam2/data/pam2.toml``)."""
        return cls(load_parameters(path))

    @cached_property
    def functions(self) -> dict[str, ca.Function]:
        return _build_functions()

    @property
    def parameter_vector(self) -> np.ndarray:
        """The vector ``p`` passed to every Function (order of :data:`PARAMETER_NAMES`)."""
        return self.params.vector()

    @property
    def voltage_range(self) -> tuple[float, float]:
        """Valid valve voltages [V]."""
        return self.params.valve["voltage_min"], self.params.valve["voltage_max"]

    def rest_state(self) -> np.ndarray:
        """The state at rest for neutral voltages: hanging arm, both muscles of each pair at
        the neutral pressure, hysteresis relaxed. It is an equilibrium when the tip does not
        touch the pad (true for PAM2-A)."""
        p_n = self.params.valve["neutral_pressure"]
        return np.array([0.0, 0.0, 0.0, 0.0, p_n, p_n, p_n, p_n, 0.0, 0.0])

    def check_voltages(self, u: np.ndarray, name: str = "u") -> np.ndarray:
        """Return ``u`` as a float (N, 2) array, or raise if it is malformed or out of range.

        Raises
        ------
        ValueError
            Wrong shape, a non-finite entry, or a voltage outside [voltage_min, voltage_max];
            the message names the sample, the joint and the value.
        """
        u = np.asarray(u, dtype=float)
        if u.ndim == 1 and u.shape == (2,):
            u = u[None, :]
        if u.ndim != 2 or u.shape[1] != 2:
            raise ValueError(f"{name} must have shape (N, 2) (valve voltages u_1, u_2 in V), got {u.shape}")
        bad = ~np.isfinite(u)
        if bad.any():
            k, j = np.argwhere(bad)[0]
            raise ValueError(f"{name}[{k}, {j}] (u_{j + 1}) must be finite, got {u[k, j]}")
        lo, hi = self.voltage_range
        bad = (u < lo) | (u > hi)
        if bad.any():
            k, j = np.argwhere(bad)[0]
            raise ValueError(
                f"{name}[{k}, {j}] (u_{j + 1}) = {u[k, j]} V is outside the valve range [{lo}, {hi}] V")
        return u

    def step_function(self, substeps: int = 10) -> ca.Function:
        """The Function ``step`` (x, u, p, h) -> x_next: one sample of length h [s] with
        ``substeps`` RK4 sub-steps and the voltage held."""
        if not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
        return _rk4_step(self.functions["ode"], int(substeps))

    def simulate(self, u, dt: float, x0=None, t0: float = 0.0, substeps: int = 10) -> PAMSimulation:
        """Simulate the arm under sampled valve voltages held over each sample (zero-order hold).

        Parameters
        ----------
        u : array_like (N, 2)
            Valve voltages [V], each within [voltage_min, voltage_max].
        dt : float
            Sampling period h [s]; sample k is at ``t0 + k dt``.
        x0 : array_like (10,), optional
            Initial state (default :meth:`rest_state`).
        t0 : float
            Time of the first sample [s].
        substeps : int
            RK4 sub-steps per sample (the default 10 at h = 0.05 s resolves the pressure lag,
            the contact and the Dahl element; see ``tests/test_pam_plant.py``).

        Returns
        -------
        PAMSimulation
        """
        u = self.check_voltages(u)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive sampling period in s, got {dt!r}")
        x0 = self.rest_state() if x0 is None else np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (len(STATE_NAMES),) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be 10 finite states {STATE_NAMES}, got {x0!r}")
        n = u.shape[0]
        step = self.step_function(substeps)
        sim = step.mapaccum("simulate", n)
        pvec = self.parameter_vector
        traj = np.asarray(sim(x0, u.T, np.tile(pvec[:, None], (1, n)), dt))
        xs = np.hstack([x0[:, None], traj])  # (10, N+1)
        outputs = self.functions["outputs"].map(n + 1)
        ys = np.asarray(outputs(xs, np.hstack([u.T, u.T[:, -1:]]), np.tile(pvec[:, None], (1, n + 1))))
        t = t0 + dt * np.arange(n)
        return PAMSimulation(t=t, u=u, x=xs[:, :n].T.copy(), y=ys[:, :n].T.copy(), x_end=xs[:, n].copy())

    def equilibrium(self, u, guess=None) -> np.ndarray:
        """The static state for constant voltages ``u`` (2,) [V]: pressures at their
        set-points, zero rates, relaxed hysteresis, and the angles where muscle torque, gravity
        and contact balance (Newton's method on the joint torques).

        Raises
        ------
        ValueError
            ``u`` out of range, or Newton does not converge (the residual is in the message).
        """
        u = self.check_voltages(u)[0]
        ode = self.functions["ode"]
        pvec = self.parameter_vector
        v = self.params.valve
        du = u - v["neutral_voltage"]
        p_set = np.clip(v["neutral_pressure"] + v["pressure_gain"] * np.array([du[0], -du[0], du[1], -du[1]]),
                        0.0, v["supply_pressure"])
        q = np.zeros(2) if guess is None else np.asarray(guess, dtype=float).copy()
        qs = ca.SX.sym("q", 2)
        acc = ode(ca.vertcat(qs, 0, 0, ca.DM(p_set), 0, 0), ca.DM(u), ca.DM(pvec))[2:4]
        res = ca.Function("res", [qs], [acc, ca.jacobian(acc, qs)])
        for _ in range(50):
            r, jac = (np.asarray(a) for a in res(q))
            r = r.ravel()
            if np.max(np.abs(r)) < 1e-10:
                break
            q = q - np.linalg.solve(jac, r)
        else:
            raise ValueError(f"no static equilibrium found for u = {u.tolist()} V: residual acceleration "
                             f"{np.max(np.abs(r)):.3g} rad/s^2 after 50 Newton steps")
        return np.concatenate([q, [0.0, 0.0], p_set, [0.0, 0.0]])

