"""6-PGK dynamics by the Lagrange method of eq. (3), the independent reference of the generated Newton-Euler model.

The Functions have the names, inputs and outputs of :func:`symbolic.pgk6.dynamics.dynamics_functions`,
so ``Robot(params, dynamics=lagrange_functions)`` evaluates this derivation instead; the tests check
the two against each other and both against the physical laws. Built with ``cse=False`` it is also
the naive baseline of ``benchmarks/bench_pgk6.py``.

The generalized coordinates are the platform pose ``q_p`` (see :mod:`symbolic.conventions`), so the
closed kinematic chains are satisfied by construction: every slider position is ``q_i(q_p)`` from
the in-out equations (1).

Kinetic energy ``T`` (the terms of eq. 3):

- platform + payload, mass ``M = m0 + mp``: ``1/2 M |v_G|^2 + 1/2 omega^T (R J R^T) omega``, with
  ``G = r + R c`` the COM (``c = (x_p, y_p, z_p)`` in the mobile frame), ``J`` the paper's ``J_kl``
  about the COM in the mobile frame and ``omega`` the base-frame angular velocity of the ZYX rates;
- sliders: ``1/2 sum m_i q_i_dot^2``;
- uniform slender rods of mass ``m_ri`` from ``S_i`` to ``P_i`` (an extension; the paper neglects
  them): ``m_ri/6 (|v_S|^2 + v_S . v_P + |v_P|^2)``.

Potential energy ``V = M g Z_G + sum m_i g (S_i)_Z + sum m_ri g (S_i + P_i)_Z / 2``; with the COM
offset this contains the paper's ``x_p gamma' + y_p gamma'' + z_p gamma'''`` term.

The Euler-Lagrange equations ``d/dt(dL/dq_p_dot) - dL/dq_p = Q`` give the generalized platform
forces ``Q`` (eq. 3); by virtual work ``Q = J_inv^T Q_act`` (eq. 4, ``l_ij`` = entries of
``J_inv = dq/dq_p``), and the motor forces are ``Q_m = J_inv^-T Q + F_f(q_dot)`` with the optional
per-actuator friction ``F_f = viscous q_dot + coulomb tanh(q_dot / v_s)``.

A tunable ``payload_mass`` changes the translational mass ``M`` only: ``J_kl`` stays as given, i.e.
the payload change is a point mass at the COM.
"""

from __future__ import annotations

import casadi as ca

from symbolic.conventions import N_LEGS, angular_velocity_map, rotation_matrix
from symbolic.pgk6.kinematics import actuator_positions, platform_points_in_base
from symbolic.pgk6.interface import dynamics_table
from symbolic.pgk6.parameters import RobotParameters

__all__ = ["lagrange_functions", "energies"]


def energies(pose, vel, payload_mass, params: RobotParameters):
    """Symbolic kinetic and potential energy of the whole robot, the Lagrangian ``T - V`` of eq. (3).

    Parameters
    ----------
    pose, vel : casadi 6-vectors
        Platform pose [m, rad] and its rates [m/s, rad/s].
    payload_mass : casadi scalar or float
        mp [kg].
    params : RobotParameters
        The robot.

    Returns
    -------
    tuple
        ``(T, V, q, q_dot)``: energies [J], slider positions [m] and velocities [m/s] (eqs. 1-2).
    """
    g = float(params.gravity)
    M = float(params.platform_mass) + payload_mass
    R = rotation_matrix(pose[3], pose[4], pose[5])
    omega = ca.mtimes(angular_velocity_map(pose[3], pose[4], pose[5]), vel[3:6])
    G = pose[0:3] + ca.mtimes(R, ca.DM(params.platform_com))
    v_G = ca.jtimes(G, pose, vel)
    J_base = ca.mtimes([R, ca.DM(params.platform_inertia), R.T])
    T = 0.5 * M * ca.dot(v_G, v_G) + 0.5 * ca.dot(omega, ca.mtimes(J_base, omega))
    V = M * g * G[2]

    q = actuator_positions(pose, params)
    q_dot = ca.jtimes(q, pose, vel)
    P = platform_points_in_base(pose, params)
    for i in range(N_LEGS):
        u = ca.DM(params.rail_directions[i])
        S = ca.DM(params.base_points[i]) + q[i] * u
        m_i = float(params.slider_masses[i])
        T += 0.5 * m_i * q_dot[i] ** 2
        V += m_i * g * S[2]
        m_r = float(params.rod_masses[i])
        if m_r > 0.0:
            v_S = q_dot[i] * u
            v_P = ca.jtimes(P[i], pose, vel)
            T += m_r / 6.0 * (ca.dot(v_S, v_S) + ca.dot(v_S, v_P) + ca.dot(v_P, v_P))
            V += m_r * g * 0.5 * (S[2] + P[i][2])
    return T, V, q, q_dot


def _solve_spd(A, b):
    """Solve ``A x = b`` for a symbolic symmetric positive definite 6x6 ``A`` by Cholesky (no pivoting needed)."""
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j][k] ** 2
        L[j][j] = ca.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i][k] * L[j][k]
            L[i][j] = s / L[j][j]
    y = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i][k] * y[k]
        y[i] = s / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k][i] * x[k]
        x[i] = s / L[i][i]
    return ca.vertcat(*x)


def _solve_lu(A, b):
    """Solve ``A x = b`` for a symbolic 6x6 ``A`` by Gaussian elimination without pivoting.

    Used for ``J_inv^T``, which is far from singular wherever the workspace check accepts a pose.
    """
    n = A.shape[0]
    U = [[A[i, j] for j in range(n)] for i in range(n)]
    y = [b[i] for i in range(n)]
    for k in range(n):
        for i in range(k + 1, n):
            f = U[i][k] / U[k][k]
            for j in range(k + 1, n):
                U[i][j] = U[i][j] - f * U[k][j]
            y[i] = y[i] - f * y[k]
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for j in range(i + 1, n):
            s -= U[i][j] * x[j]
        x[i] = s / U[i][i]
    return ca.vertcat(*x)


def lagrange_functions(params: RobotParameters, *, cse: bool = True) -> dict[str, ca.Function]:
    """Named dynamics Functions of one robot, derived by the Euler-Lagrange equations.

    Parameters
    ----------
    params : RobotParameters
        The robot.
    cse : bool
        Build the Functions with CasADi's common subexpression elimination (``False``: the expression
        graphs exactly as the symbolic differentiation leaves them, the naive baseline).

    Returns
    -------
    dict
        ``"mass_matrix"``: (pose, payload_mass) -> (M), the task-space mass matrix ``d^2T/dq_p_dot^2``;
        ``"energy"``: (pose, vel, payload_mass) -> (T, V) [J];
        ``"generalized_forces"``: (pose, vel, acc, payload_mass) -> (Q), eq. (3);
        ``"inverse_dynamics"``: (pose, vel, acc, payload_mass, viscous, coulomb) -> (Qm) [N], eqs. (3)-(4);
        ``"forward_dynamics"``: (pose, vel, Qm, payload_mass, viscous, coulomb) -> (acc).
    """
    pose = ca.SX.sym("pose", 6)
    vel = ca.SX.sym("vel", 6)
    acc = ca.SX.sym("acc", 6)
    Qm = ca.SX.sym("Qm", 6)
    mp = ca.SX.sym("payload_mass")
    visc = ca.SX.sym("viscous", 6)
    coul = ca.SX.sym("coulomb", 6)
    v_s = float(params.smoothing_velocity)

    T, V, q, q_dot = energies(pose, vel, mp, params)
    L = T - V
    p = ca.gradient(L, vel)                                   # dL/dq_p_dot
    dL_dq = ca.gradient(L, pose)
    dp_dt_bias = ca.jtimes(p, pose, vel)                      # d/dt(dL/dq_p_dot) without the q_p_ddot term
    M_task = ca.hessian(T, vel)[0]                            # d^2 T / d q_p_dot^2 (T is quadratic in q_p_dot)
    Q_bias = dp_dt_bias - dL_dq                               # Coriolis, centripetal and gravity
    Q_gen = ca.mtimes(M_task, acc) + Q_bias
    J_inv = ca.jacobian(q, pose)
    friction = visc * q_dot + coul * ca.tanh(q_dot / v_s)
    Qm_expr = _solve_lu(J_inv.T, Q_gen) + friction
    acc_expr = _solve_spd(M_task, ca.mtimes(J_inv.T, Qm - friction) - Q_bias)

    symbols = {"pose": pose, "vel": vel, "acc": acc, "Qm": Qm, "payload_mass": mp, "viscous": visc, "coulomb": coul}
    return dynamics_table(symbols, {"M": M_task, "T": T, "V": V, "Q": Q_gen, "Qm": Qm_expr, "acc": acc_expr}, cse=cse)
