"""The 6-PGK conventions, in one place: pose order, rotation, angular velocity, signs and names.

- The pose is ``q_p = [X_p, Y_p, Z_p, psi, phi, theta]`` in the paper's order (m, m, m, rad, rad, rad):
  the position of the mobile frame ``oxyz`` in the base frame ``OXYZ`` and three angles.
- The orientation is ``R = Rz(psi) @ Ry(theta) @ Rx(phi)``: yaw psi, pitch theta, roll phi (ZYX).
  It maps mobile-frame coordinates to base-frame coordinates, ``P = r + R p``. Unlike ZXZ Euler
  angles it is not singular at the home pose; it is singular only at ``theta = +-pi/2``.
- ``q_i`` is the displacement of slider i from ``B_i`` along its rail direction ``u_i`` [m].
- The motor force ``Q_mi`` acts along the rail, positive in the direction of ``u_i`` [N].
- Gravity acts along ``-Z`` of the base frame.
- The velocity Jacobian follows eq. (2): ``q_p_dot = J q_dot``; its inverse ``J_inv = dq/dq_p``.
"""

from __future__ import annotations

import casadi as ca

from symbolic.units import derivative_unit

__all__ = [
    "POSE_NAMES",
    "POSE_UNITS",
    "VEL_UNITS",
    "ACC_UNITS",
    "N_LEGS",
    "rotation_matrix",
    "angular_velocity_map",
    "skew",
]

#: Names of the six pose coordinates, in the paper's order.
POSE_NAMES: tuple[str, ...] = ("X", "Y", "Z", "psi", "phi", "theta")
#: Their SI units.
POSE_UNITS: tuple[str, ...] = ("m", "m", "m", "rad", "rad", "rad")
#: Units of the pose rates (the platform twist in pose coordinates): m/s and rad/s.
VEL_UNITS: tuple[str, ...] = tuple(derivative_unit(u) for u in POSE_UNITS)
#: Units of the second derivatives of the pose: m/s2 and rad/s2 (the FMI / Modelica spelling of m/s^2).
ACC_UNITS: tuple[str, ...] = tuple(derivative_unit(u) for u in VEL_UNITS)
#: Number of legs (actuated sliders).
N_LEGS = 6


def rotation_matrix(psi, phi, theta):
    """``R = Rz(psi) Ry(theta) Rx(phi)`` as a casadi 3x3 expression (works for SX, MX and DM).

    Parameters
    ----------
    psi, phi, theta : casadi scalar
        Yaw, roll and pitch [rad] (the last three pose coordinates, in pose order).
    """
    cps, sps = ca.cos(psi), ca.sin(psi)
    cph, sph = ca.cos(phi), ca.sin(phi)
    cth, sth = ca.cos(theta), ca.sin(theta)
    Rz = ca.vertcat(ca.horzcat(cps, -sps, 0), ca.horzcat(sps, cps, 0), ca.horzcat(0, 0, 1))
    Ry = ca.vertcat(ca.horzcat(cth, 0, sth), ca.horzcat(0, 1, 0), ca.horzcat(-sth, 0, cth))
    Rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, cph, -sph), ca.horzcat(0, sph, cph))
    return ca.mtimes([Rz, Ry, Rx])


def angular_velocity_map(psi, phi, theta):
    """The matrix ``E`` with ``omega = E @ [psi_dot, phi_dot, theta_dot]`` in the base frame.

    For ``R = Rz(psi) Ry(theta) Rx(phi)``:
    ``omega = psi_dot e_z + theta_dot Rz(psi) e_y + phi_dot Rz(psi) Ry(theta) e_x``.
    These are the paper's ``omega_x, omega_y, omega_z`` of eq. (3), expressed in ``OXYZ``.
    """
    del phi  # omega does not depend on the roll angle itself
    cps, sps = ca.cos(psi), ca.sin(psi)
    cth, sth = ca.cos(theta), ca.sin(theta)
    return ca.vertcat(
        ca.horzcat(0, cps * cth, -sps),
        ca.horzcat(0, sps * cth, cps),
        ca.horzcat(1, -sth, 0),
    )


def skew(v):
    """The cross-product matrix ``[v]_x`` with ``[v]_x w = v x w``."""
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]),
        ca.horzcat(v[2], 0, -v[0]),
        ca.horzcat(-v[1], v[0], 0),
    )
