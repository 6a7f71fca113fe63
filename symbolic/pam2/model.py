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

Smooth switches and their exact, event form
-------------------------------------------
Three switches of the arm are smoothed above so that a fixed-step integrator can cross them: the
penetration ``d+`` (softplus of width ``w_c``), the pull-only muscle force ``smax0`` (width
``f_eps``) and ``|q_dot|`` of the Dahl element (width ``v_eps``); the Hunt-Crossley force is clipped
at 0 (``max``). ``model_functions(events=True)`` gives the same arm with each switch exact and
driven by a mode ``m`` that holds between state events (:data:`INDICATOR_NAMES`, the indicators
``z`` of the ``"indicators"`` Function; ``m_i = 1`` while ``z_i > 0`` at the last event)::

    d+ = m_c d                      z_c  = d                (contact, 1 when the tip presses the pad)
    F_c = m_r k_c d+ (1 + a_c d_dot) z_r  = 1 + a_c d_dot   (the pad only pushes)
    F = m_F F_raw                   z_F  = F_raw            (per muscle: it only pulls)
    |q_dot| = (2 m_v - 1) q_dot     z_v  = q_dot            (per joint, the Dahl element)

The valve saturation ``clip`` depends on the input alone, which is held over a co-simulation step,
so it needs no event. How the two forms relate: each smooth term differs from its exact one by at
most ``w_c ln 2`` (penetration), ``f_eps / 2`` (muscle force) and ``v_eps`` (``|q_dot|``), and the
smooth model tends to the event model as the widths go to 0. The smooth form serves the sampled
simulation of :class:`~symbolic.pam2.arm.PAMArm` (RK4 without event location, the identification
data); the event form is the ``PAM2_Plant`` FMU (:mod:`fmus.models.pam2`), whose contact onset no
longer depends on the step size.

The parameters (``p``) and their TOML file: :mod:`symbolic.pam2.parameters`; the arm as a Python object:
:class:`symbolic.pam2.arm.PAMArm`.

>>> import numpy as np
>>> from symbolic.pam2.parameters import load_parameters
>>> fns = model_functions()
>>> sorted(fns)
['energy', 'kinematics', 'muscle_force', 'muscle_torque', 'ode', 'outputs', 'power']
>>> p = load_parameters().vector()
>>> round(float(fns["muscle_force"](6e5, 0.0, p)))      # the MAS-10 datasheet: 630 N at 6 bar, no contraction
630
"""

from __future__ import annotations

import math

import casadi as ca

from symbolic.integrators import rk4
from symbolic.pam2.parameters import PARAMETER_NAMES

__all__ = [
    "STATE_NAMES",
    "STATE_UNITS",
    "INPUT_NAMES",
    "INPUT_UNITS",
    "OUTPUT_NAMES",
    "OUTPUT_UNITS",
    "INDICATOR_NAMES",
    "INDICATOR_UNITS",
    "model_functions",
    "step_function",
]

STATE_NAMES = ("q_1", "q_2", "q_dot_1", "q_dot_2", "p_1a", "p_1b", "p_2a", "p_2b", "z_1", "z_2")
STATE_UNITS = ("rad", "rad", "rad/s", "rad/s", "Pa", "Pa", "Pa", "Pa", "1", "1")
INPUT_NAMES = ("u_1", "u_2")
INPUT_UNITS = ("V", "V")
OUTPUT_NAMES = ("y_1", "y_2", "y_F", "p_1a", "p_1b", "p_2a", "p_2b")
OUTPUT_UNITS = ("rad", "rad", "N", "Pa", "Pa", "Pa", "Pa")
INDICATOR_NAMES = ("contact_depth", "contact_push", "force_1a", "force_1b", "force_2a", "force_2b",
                   "rate_1", "rate_2")
INDICATOR_UNITS = ("m", "1", "N", "N", "N", "N", "rad/s", "rad/s")



def _softplus(value, width):
    """Smooth max(value, 0) that never overflows: max(v, 0) + w log(1 + exp(-|v|/w))."""
    return ca.fmax(value, 0) + width * ca.log1p(ca.exp(-ca.fabs(value) / width))


class _Symbols:
    """Unpacks the parameter vector into named SX expressions."""

    def __init__(self, p: ca.SX):
        for i, name in enumerate(PARAMETER_NAMES):
            setattr(self, name, p[i])


def _muscle_raw(pressure, contraction, s: _Symbols):
    """Tondu-Lopez static force law [N] of one muscle before the pull-only switch."""
    alpha0 = s.muscle_braid_angle
    a = 3.0 / ca.tan(alpha0) ** 2
    b = 1.0 / ca.sin(alpha0) ** 2
    area = math.pi / 4.0 * s.muscle_inner_diameter ** 2
    return area * pressure * (a * (1.0 - s.muscle_end_correction * contraction) ** 2 - b)


def _muscle_force(pressure, contraction, s: _Symbols):
    """Tondu-Lopez static force [N] of one muscle at gauge ``pressure`` [Pa] and ``contraction`` [-]."""
    raw = _muscle_raw(pressure, contraction, s)
    return 0.5 * (raw + ca.sqrt(raw ** 2 + s.muscle_force_smoothing ** 2))


def model_functions(events: bool = False) -> dict[str, ca.Function]:
    """The named Functions of the arm (their inputs and outputs are named too; see :class:`~symbolic.pam2.arm.PAMArm`).

    ``"ode"`` (x, u, p) -> xdot; ``"outputs"`` (x, u, p) -> y; ``"energy"`` (x, p) -> (T, V) [J];
    ``"power"`` (x, u, p) -> (P_muscle, P_hysteresis, P_contact, P_viscous) [W]; ``"muscle_force"``
    (pressure, contraction, p) -> F [N]; ``"muscle_torque"`` (x, p) -> (tau_m [N.m], F [N] of the four
    muscles); ``"kinematics"`` (q, p) -> (tip [m], J_tip, M).

    With ``events=True`` (module docstring: the exact, event form) ``"ode"``, ``"outputs"``, ``"power"`` and
    ``"muscle_torque"`` take the modes ``m`` (8, :data:`INDICATOR_NAMES`) as a last input, and
    ``"indicators"`` (x, u, p) -> z (8) is added.
    """
    x = ca.SX.sym("x", len(STATE_NAMES))
    u = ca.SX.sym("u", len(INPUT_NAMES))
    p = ca.SX.sym("p", len(PARAMETER_NAMES))
    m = ca.SX.sym("m", len(INDICATOR_NAMES))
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
    f_raw = ca.vertcat(*[_muscle_raw(pr[2 * j + side], eps0 + (1 - 2 * side) * r[j] * q[j] / l0, s)
                         for j in range(2) for side in range(2)])
    if events:
        f = m[2:6] * f_raw
    else:
        f = 0.5 * (f_raw + ca.sqrt(f_raw ** 2 + s.muscle_force_smoothing ** 2))
    tau_m = ca.vertcat(r[0] * (f[0] - f[1]), r[1] * (f[2] - f[3]))

    # Dahl hysteresis elements.
    if events:
        v_abs = (2 * m[6:8] - 1) * qd
    else:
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
    push = 1.0 + s.contact_damping * depth_rate
    if events:
        f_contact = m[0] * m[1] * s.contact_stiffness * depth * push
    else:
        f_contact = ca.fmax(s.contact_stiffness * _softplus(depth, s.contact_smoothing) * push, 0)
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
    xup, names = ([x, u, p, m], ["x", "u", "p", "m"]) if events else ([x, u, p], ["x", "u", "p"])
    xp, xp_names = ([x, p, m], ["x", "p", "m"]) if events else ([x, p], ["x", "p"])
    fns = {
        "ode": ca.Function("ode", xup, [xdot], names, ["xdot"]),
        "outputs": ca.Function("outputs", xup, [y], names, ["y"]),
        "energy": ca.Function("energy", [x, p], [kinetic, potential], ["x", "p"], ["T", "V"]),
        "power": ca.Function(
            "power", xup,
            [ca.dot(qd, tau_m), ca.dot(qd, tau_h), ca.dot(qd, tau_c), -ca.dot(qd, visc * qd)],
            names, ["P_muscle", "P_hysteresis", "P_contact", "P_viscous"]),
        "muscle_force": ca.Function("muscle_force", [press, contr, p], [_muscle_force(press, contr, s)],
                                    ["pressure", "contraction", "p"], ["F"]),
        "muscle_torque": ca.Function("muscle_torque", xp, [tau_m, f], xp_names, ["tau_m", "F"]),
        "kinematics": ca.Function("kinematics", [q, p], [tip, j_tip, mass], ["q", "p"], ["tip", "J_tip", "M"]),
    }
    if events:
        z = ca.vertcat(depth, push, f_raw, qd)
        fns["indicators"] = ca.Function("indicators", [x, u, p], [z], ["x", "u", "p"], ["z"])
    return fns


def step_function(ode: ca.Function, substeps: int) -> ca.Function:
    """The Function ``step`` (x, u, p, h) -> x_next: one sample of length ``h`` [s] of ``ode`` (x, u, p) -> xdot
    with ``substeps`` classical RK4 sub-steps (:func:`symbolic.integrators.rk4`), the input held."""
    x = ca.SX.sym("x", ode.size1_in(0))
    u = ca.SX.sym("u", ode.size1_in(1))
    p = ca.SX.sym("p", ode.size1_in(2))
    h = ca.SX.sym("h")
    x_next = rk4(lambda _t, xk: ode(xk, u, p), 0.0, x, h, substeps=substeps)
    return ca.Function("step", [x, u, p, h], [x_next], ["x", "u", "p", "h"], ["x_next"])
