"""6-PGK kinematics as named casadi Functions: in-out equations (1), inverse kinematics, Jacobian (2).

Geometry of leg i: the slider sits at ``S_i = B_i + q_i u_i`` on its rail, the rod of length ``L_i``
joins the spherical pair on the slider to the cardan centre ``P_i = r + R p_i`` of the platform.
With ``d_i = P_i - B_i`` the rod constraint ``|d_i - q_i u_i|^2 = L_i^2`` is the paper's eq. (1)::

    q_i^2 - 2 b_i q_i + c_i = 0,    b_i = u_i . d_i,    c_i = |d_i|^2 - L_i^2.

Root choice: ``q_i = b_i - sqrt(b_i^2 - c_i)``, the intersection of the rail line with the sphere
of radius ``L_i`` about ``P_i`` that lies lower on the rail, i.e. the slider below the cardan
centre with the rod pointing up the rail (the 6-PGK's assembly mode). The leg can reach the pose
only if ``b_i^2 - c_i >= 0``.

Differentiating (1) in time gives ``q_dot = J_inv q_p_dot`` with ``J_inv = dq/dq_p``, so the
paper's Jacobian of eq. (2), ``q_p_dot = J q_dot``, is ``J = J_inv^-1``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from symbolic.conventions import N_LEGS, rotation_matrix
from symbolic.pgk6.parameters import RobotParameters

__all__ = [
    "platform_points_in_base",
    "in_out_coefficients",
    "actuator_positions",
    "kinematics_functions",
]


def platform_points_in_base(pose, params: RobotParameters) -> list:
    """``P_i = r + R p_i``: the six cardan centres in the base frame, as casadi 3-vectors."""
    r = pose[0:3]
    R = rotation_matrix(pose[3], pose[4], pose[5])
    return [r + ca.mtimes(R, ca.DM(params.platform_points[i])) for i in range(N_LEGS)]


def in_out_coefficients(pose, params: RobotParameters):
    """The coefficients ``b_i, c_i`` of the in-out equations (1), as two casadi 6-vectors."""
    P = platform_points_in_base(pose, params)
    b, c = [], []
    for i in range(N_LEGS):
        d = P[i] - ca.DM(params.base_points[i])
        b.append(ca.dot(ca.DM(params.rail_directions[i]), d))
        c.append(ca.dot(d, d) - float(params.rod_lengths[i]) ** 2)
    return ca.vertcat(*b), ca.vertcat(*c)


def actuator_positions(pose, params: RobotParameters):
    """Inverse kinematics ``q = b - sqrt(b^2 - c)`` (eq. 1, documented root), a casadi 6-vector [m]."""
    b, c = in_out_coefficients(pose, params)
    return b - ca.sqrt(b * b - c)


def kinematics_functions(params: RobotParameters) -> dict[str, ca.Function]:
    """Named kinematics Functions of one robot.

    Returns
    -------
    dict
        ``"in_out"``: (pose) -> (b, c);
        ``"ik"``: (pose) -> (q);
        ``"jacobian"``: (pose) -> (J, J_inv), ``q_p_dot = J q_dot`` (eq. 2), ``J_inv = dq/dq_p``;
        ``"actuators"``: (pose, vel) -> (q, q_dot);
        ``"fk_residual"``: (pose, q) -> (residual, d_residual), the left side of (1) for given ``q``
        and its Jacobian with respect to the pose, used by forward kinematics.

    Examples
    --------
    >>> import numpy as np
    >>> from symbolic.pgk6.parameters import load_parameters
    >>> params = load_parameters()
    >>> fns = kinematics_functions(params)
    >>> q = np.asarray(fns["ik"](params.home_pose)).ravel()
    >>> round(float(q[0]), 4)                                     # q_home of PGK-A [m]
    0.1802
    >>> J, J_inv = (np.asarray(m) for m in fns["jacobian"](params.home_pose))
    >>> bool(np.allclose(J @ J_inv, np.eye(6), atol=1e-12))
    True
    """
    pose = ca.SX.sym("pose", 6)
    vel = ca.SX.sym("vel", 6)
    qa = ca.SX.sym("q", 6)
    b, c = in_out_coefficients(pose, params)
    q = b - ca.sqrt(b * b - c)
    J_inv = ca.jacobian(q, pose)
    J = ca.solve(J_inv, ca.SX.eye(6))
    residual = qa * qa - 2 * b * qa + c
    opts = {"cse": True}
    return {
        "in_out": ca.Function("in_out", [pose], [b, c], ["pose"], ["b", "c"], opts),
        "ik": ca.Function("ik", [pose], [q], ["pose"], ["q"], opts),
        "jacobian": ca.Function("jacobian", [pose], [J, J_inv], ["pose"], ["J", "J_inv"], opts),
        "actuators": ca.Function(
            "actuators", [pose, vel], [q, ca.mtimes(J_inv, vel)], ["pose", "vel"], ["q", "q_dot"], opts
        ),
        "fk_residual": ca.Function(
            "fk_residual",
            [pose, qa],
            [residual, ca.jacobian(residual, pose)],
            ["pose", "q"],
            ["residual", "d_residual"],
            opts,
        ),
    }


def characteristic_length(params: RobotParameters) -> float:
    """Mean platform radius [m]: scales the angular columns of ``J_inv`` for a unit-consistent condition number."""
    return float(np.mean(np.linalg.norm(params.platform_points, axis=1)))
