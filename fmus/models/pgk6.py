"""The two 6-PGK FMUs, ``PGK6_Plant_<robot>`` and ``PGK6_InverseDynamics_<robot>``, as FmuModel objects.

Both are built from the named casadi Functions of :class:`symbolic.pgk6.Robot` (any robot TOML):
the geometry is fixed at build time, the payload mass and the actuator friction are tunable
parameters (``payload_mass`` [kg], ``viscous_i`` [N s/m], ``coulomb_i`` [N], i = 1..6).

Names: the model name (the FMI ``modelName`` and ``modelIdentifier``, hence the binary and the file
``<model>_fmi<v>.fmu``) is the stem ``PGK6_Plant`` / ``PGK6_InverseDynamics`` followed by the robot's
tag, :func:`robot_tag`: the TOML ``name`` with every run of characters outside ``[A-Za-z0-9]``
replaced by one ``_`` (the shipped "PGK-A" is ``PGK_A``, so ``PGK6_Plant_PGK_A_fmi2.fmu``; a file
without a name is ``unnamed``). The shipped robot follows the same rule as any other, so that two
robots built into one folder never overwrite each other unless their TOML files share a name.
The description of each FMU names the robot and the fingerprint of all its parameters.

``PGK6_Plant_<robot>``
    states ``pose_*`` (q_p = [X, Y, Z, psi, phi, theta], m / rad) and ``vel_*`` (q_p_dot), both also
    outputs; inputs the motor forces ``Qm_1..Qm_6`` [N]; outputs the actuator positions ``q_i`` [m]
    and velocities ``q_dot_i`` [m/s] (eq. (1) and eq. (2)), ``energy`` = T + V, ``kinetic_energy``
    T and ``potential_energy`` V [J]. Written in platform coordinates (forward dynamics), so q is a
    function of q_p and the closed chains cannot drift apart. The workspace test b^2 - c >= 0 per
    leg (eq. (1)) is the validity hook: a pose outside is an FMI error naming the leg.
    Start values hold the robot at rest at its home pose: the ``Qm_i`` start at the static forces
    (the inverse dynamics at home with zero velocity and acceleration, eqs. (1)-(4), for the TOML's
    payload), so that the default experiment shows the robot standing still.
``PGK6_InverseDynamics_<robot>``
    no states, direct feedthrough; inputs ``pose_*``, ``vel_*``, ``acc_*``; outputs ``Qm_1..Qm_6``
    [N] (eqs. (1)-(4)) and ``q_1..q_6`` [m].

>>> plant = plant_model()
>>> plant.name, plant.sizes                        # (nx, nu, np, ny)
('PGK6_Plant_PGK_A', (12, 6, 13, 15))
>>> [s.name for s in plant.inputs][:3], plant.states[9].name, plant.states[9].unit
(['Qm_1', 'Qm_2', 'Qm_3'], 'vel_psi', 'rad/s')

``build_pgk6_fmus()`` builds both models for FMI 2.0 and 3.0 and returns them under keys that name
the role, not the robot: ``{"PGK6_Plant_fmi2": Path(".../PGK6_Plant_PGK_A_fmi2.fmu"),
"PGK6_Plant_fmi3": ..., "PGK6_InverseDynamics_fmi2": ..., ...}``.
"""

from __future__ import annotations

import hashlib
import re

import casadi as ca
import numpy as np

from fmus.build import build_fmus
from fmus.model import FmuModel, SolverDefaults
from fmus.variables import Signal
from symbolic.conventions import ACC_UNITS, N_LEGS, POSE_NAMES, POSE_UNITS, VEL_UNITS
from symbolic.pgk6.dynamics import coulomb_is_modelled

__all__ = ["plant_model", "inverse_dynamics_model", "build_pgk6_fmus", "robot_tag", "POSE_SIGNALS", "PARAMETER_NAMES",
           "MODEL_STEMS"]

#: The pose coordinates in the FMU variable names (``pose_X``, ``vel_psi``, ``acc_theta``): those of
#: :data:`symbolic.conventions.POSE_NAMES`, the one definition.
POSE_SIGNALS = POSE_NAMES
PARAMETER_NAMES = ("payload_mass",) + tuple(f"viscous_{i}" for i in range(1, N_LEGS + 1)) + \
    tuple(f"coulomb_{i}" for i in range(1, N_LEGS + 1))
#: The stems of the model names (DESIGN.md's names); the robot's tag follows them.
MODEL_STEMS = ("PGK6_Plant", "PGK6_InverseDynamics")
_MAX_FORCE = 1.0e5      # N, a generous sanity bound on the motor-force inputs
_MAX_PAYLOAD = 1.0e3    # kg


def _robot(robot):
    if robot is None:
        from symbolic.pgk6 import Robot

        return Robot.default()
    if not hasattr(robot, "functions") or not hasattr(robot, "params"):
        raise ValueError(f"robot must be a symbolic.pgk6.Robot or None, got {type(robot).__name__}")
    return robot


def robot_tag(params) -> str:
    """The robot's part of the FMU names: its TOML ``name`` reduced to ``[A-Za-z0-9_]`` (``"PGK-A"`` -> ``"PGK_A"``).

    >>> from symbolic.pgk6 import load_parameters
    >>> robot_tag(load_parameters().with_changes(name="my robot (2025) v1.2"))
    'my_robot_2025_v1_2'
    """
    return re.sub(r"[^0-9A-Za-z]+", "_", str(params.name)).strip("_") or "unnamed"


def _about(params) -> str:
    """The robot and a short fingerprint of every parameter, for the FMU descriptions."""
    digest = hashlib.sha256(params.fingerprint().encode()).hexdigest()[:12]
    return f"robot {params.name!r}, parameter fingerprint {digest}"


def _parameter_signals(params, functions) -> tuple[Signal, ...]:
    sig = [Signal("payload_mass", "kg", float(params.payload_mass), 0.0, _MAX_PAYLOAD, "payload mass mp")]
    sig += [Signal(f"viscous_{i + 1}", "N.s/m", float(params.viscous[i]), 0.0, 1.0e6,
                   f"viscous friction of actuator {i + 1}") for i in range(6)]
    # a parameter set without Coulomb friction gets a model without the term: its coulomb_i are pinned at 0
    modelled = coulomb_is_modelled(functions)
    note = "smoothed by tanh(q_dot / v_eps)" if modelled else "fixed at 0: the robot's parameter set has none"
    sig += [Signal(f"coulomb_{i + 1}", "N", float(params.coulomb[i]), 0.0, 1.0e6 if modelled else 0.0,
                   f"Coulomb friction of actuator {i + 1} ({note})") for i in range(6)]
    return tuple(sig)


def _pose_signals(prefix: str, start, derivative: int, what: str) -> tuple[Signal, ...]:
    units = (POSE_UNITS, VEL_UNITS, ACC_UNITS)[derivative]
    return tuple(Signal(f"{prefix}_{n}", u, float(start[i]), description=f"{what} {n}")
                 for i, (n, u) in enumerate(zip(POSE_NAMES, units)))


def _workspace(fn_in_out, pose):
    b, c = fn_in_out(pose)
    return b * b - c


def plant_model(robot=None, solver: SolverDefaults | None = None) -> FmuModel:
    """``PGK6_Plant_<robot>``: forward dynamics in platform coordinates (see the module docstring).

    Start values: the home pose of the robot TOML at rest, and the motor forces that hold the
    platform there (inverse dynamics at the home pose with zero velocity and acceleration), so
    that the default experiment and the golden run show the robot at rest.
    """
    robot = _robot(robot)
    fns = robot.functions
    prm = robot.params
    home = np.asarray(prm.home_pose, dtype=float)
    hold = np.asarray(robot.inverse_dynamics(home, np.zeros(6), np.zeros(6)), dtype=float).ravel()
    x, u, p = ca.SX.sym("x", 12), ca.SX.sym("u", 6), ca.SX.sym("p", 13)
    pose, vel = x[:6], x[6:]
    mp, visc, coul = p[0], p[1:7], p[7:13]
    acc = fns["forward_dynamics"](pose, vel, u, mp, visc, coul)
    q, q_dot = fns["actuators"](pose, vel)
    T, V = fns["energy"](pose, vel, mp)
    f = ca.Function("pgk6_plant_f", [x, u, p], [ca.vertcat(vel, acc)])
    g = ca.Function("pgk6_plant_g", [x, u, p], [ca.vertcat(q, q_dot, T + V, T, V)])
    valid = ca.Function("pgk6_plant_valid", [x, u, p], [_workspace(fns["in_out"], pose)])
    states = _pose_signals("pose", home, 0, "platform pose") + _pose_signals("vel", np.zeros(6), 1, "platform velocity")
    inputs = tuple(Signal(f"Qm_{i + 1}", "N", float(hold[i]), -_MAX_FORCE, _MAX_FORCE,
                          f"motor force of actuator {i + 1} along its rail (start: holds the home pose)")
                   for i in range(6))
    outputs = tuple(Signal(f"q_{i + 1}", "m", description=f"slider displacement of actuator {i + 1} (eq. 1)")
                    for i in range(6))
    outputs += tuple(Signal(f"q_dot_{i + 1}", "m/s", description=f"slider velocity of actuator {i + 1} (eq. 2)")
                     for i in range(6))
    outputs += (Signal("energy", "J", description="total mechanical energy T + V"),
                Signal("kinetic_energy", "J", description="kinetic energy T"),
                Signal("potential_energy", "J", description="potential energy V"))
    return FmuModel(
        name=f"{MODEL_STEMS[0]}_{robot_tag(prm)}",
        f=f, g=g, valid=valid,
        valid_labels=tuple(f"leg {i + 1} b^2 - c" for i in range(6)),
        valid_message="pose outside the workspace (eq. (1): a leg cannot reach it)",
        states=states, inputs=inputs, parameters=_parameter_signals(prm, fns), outputs=outputs,
        state_outputs=tuple(s.name for s in states),
        solver=solver or SolverDefaults(),
        description=f"6-PGK parallel robot plant ({_about(prm)}): platform pose and velocity driven by six motor "
                    f"forces; starts at rest at the home pose",
        default_experiment=(0.0, 0.2, 1e-3),
    )


def inverse_dynamics_model(robot=None) -> FmuModel:
    """``PGK6_InverseDynamics_<robot>``: motor forces from pose, velocity and acceleration (eqs. (1)-(4))."""
    robot = _robot(robot)
    fns = robot.functions
    prm = robot.params
    home = np.asarray(prm.home_pose, dtype=float)
    x, u, p = ca.SX.sym("x", 0), ca.SX.sym("u", 18), ca.SX.sym("p", 13)
    pose, vel, acc = u[:6], u[6:12], u[12:18]
    mp, visc, coul = p[0], p[1:7], p[7:13]
    Qm = fns["inverse_dynamics"](pose, vel, acc, mp, visc, coul)
    q = fns["ik"](pose)
    g = ca.Function("pgk6_id_g", [x, u, p], [ca.vertcat(Qm, q)])
    valid = ca.Function("pgk6_id_valid", [x, u, p], [_workspace(fns["in_out"], pose)])
    inputs = (_pose_signals("pose", home, 0, "platform pose") + _pose_signals("vel", np.zeros(6), 1, "platform velocity")
              + _pose_signals("acc", np.zeros(6), 2, "platform acceleration"))
    outputs = tuple(Signal(f"Qm_{i + 1}", "N", description=f"motor force of actuator {i + 1} (eqs. 1-4)")
                    for i in range(6))
    outputs += tuple(Signal(f"q_{i + 1}", "m", description=f"slider displacement of actuator {i + 1} (eq. 1)")
                     for i in range(6))
    return FmuModel(
        name=f"{MODEL_STEMS[1]}_{robot_tag(prm)}",
        g=g, valid=valid,
        valid_labels=tuple(f"leg {i + 1} b^2 - c" for i in range(6)),
        valid_message="pose outside the workspace (eq. (1): a leg cannot reach it)",
        inputs=inputs, parameters=_parameter_signals(prm, fns), outputs=outputs,
        description=f"6-PGK parallel robot inverse dynamics ({_about(prm)}): motor forces from the platform motion",
        default_experiment=(0.0, 0.01, 1e-3),
    )


def build_pgk6_fmus(robot=None, fmi_versions=(2, 3), out_dir=None, win64: bool = False) -> dict:
    """Build (cached) ``PGK6_Plant_<robot>`` and ``PGK6_InverseDynamics_<robot>`` for each FMI version.

    Parameters
    ----------
    robot : symbolic.pgk6.Robot, optional
        The robot (any TOML via ``Robot.from_toml``); the shipped PGK-A by default.
    fmi_versions : iterable of {2, 3}
        FMI major versions to build.
    out_dir : path, optional
        Copy the ``.fmu`` files and their golden ``_ref.csv`` there.
    win64 : bool
        Also ship a Windows binary cross-compiled by mingw-w64 (see :func:`fmus.build.build_fmu`).

    Returns
    -------
    dict
        ``{"PGK6_Plant_fmi2": Path, "PGK6_InverseDynamics_fmi2": Path, ...}``: keys by role and FMI
        version, the same for every robot; the file names carry the robot's tag.
    """
    robot = _robot(robot)
    paths = {}
    for stem, model in zip(MODEL_STEMS, (plant_model(robot), inverse_dynamics_model(robot))):
        for key, path in build_fmus(model, fmi_versions, out_dir, win64=win64).items():
            paths[stem + key[len(model.name):]] = path          # "<stem>_<tag>_fmi2" -> "<stem>_fmi2"
    return paths
