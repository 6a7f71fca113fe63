"""Dynamics by physical laws: power balance, energy conservation, an independent Newton-Euler
model, forward(inverse) = identity, and the three-fold symmetry of PGK-A.

Every law is checked for both formulations: the generated Newton-Euler model
(:mod:`symbolic.pgk6.dynamics`, the default of ``Robot``) and the Lagrange reference
(:mod:`symbolic.pgk6.lagrange`).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from conftest import random_states
from symbolic.conventions import angular_velocity_map, rotation_matrix
from symbolic.pgk6 import Robot, load_parameters
from symbolic.pgk6.lagrange import lagrange_functions

_BUILDERS = {"newton-euler": None, "lagrange": lagrange_functions}


@functools.lru_cache(maxsize=None)
def model(formulation: str, **changes) -> Robot:
    """PGK-A (with ``changes``, values as tuples) in one formulation, built once per test process."""
    params = load_parameters()
    if changes:
        params = params.with_changes(**changes)
    return Robot(params, dynamics=_BUILDERS[formulation])


@pytest.fixture(params=sorted(_BUILDERS))
def formulation(request) -> str:
    return request.param


_COM_OFFSET = dict(platform_com=(0.02, -0.01, 0.03),
                   platform_inertia=((0.07, 0.004, 0.0), (0.004, 0.05, 0.002), (0.0, 0.002, 0.11)))

_a = ca.SX.sym("a", 3)
_R_f = ca.Function("R", [_a], [rotation_matrix(_a[0], _a[1], _a[2])])
_rates = ca.SX.sym("w", 3)
_E_f = ca.Function("E", [_a], [angular_velocity_map(_a[0], _a[1], _a[2])])
_Edot_w = ca.Function("Edot_w", [_a, _rates], [ca.jtimes(ca.mtimes(angular_velocity_map(_a[0], _a[1], _a[2]), _rates), _a, _rates)])


def R_of(angles):
    return np.array(_R_f(angles))


def _path(pose, vel, acc):
    return lambda t: pose + vel * t + 0.5 * acc * t * t


def _dEdt(robot, pose, vel, acc, h=1e-4, **kw):
    """d/dt (T + V) along the quadratic path through (pose, vel, acc), by central differences."""
    p = _path(pose, vel, acc)

    def E(t):
        return sum(robot.energy(p(t), vel + acc * t, **kw))

    return (E(h) - E(-h)) / (2 * h), abs(E(0.0))


@pytest.mark.parametrize("changes", [{}, {"rod_masses": (0.3,) * 6},
                                     {"rod_masses": (0.1, 0.4, 0.2, 0.3, 0.0, 0.25), **_COM_OFFSET}],
                         ids=["paper", "rods", "rods+com"])
def test_power_balance(formulation, changes):
    """sum Q_mi q_dot_i = d/dt (T + V) for frictionless motion (relative error <= 1e-6)."""
    r = model(formulation, **changes)
    pose, vel, acc = random_states(r, 8, seed=10)
    for k in range(8):
        Qm = r.inverse_dynamics(pose[k], vel[k], acc[k])
        _, q_dot = r.actuators(pose[k], vel[k])
        power = Qm @ q_dot
        dE, _ = _dEdt(r, pose[k], vel[k], acc[k])
        assert abs(power - dE) <= 1e-6 * max(abs(dE), abs(Qm) @ abs(q_dot)), (k, power, dE)


def test_power_balance_with_friction(formulation):
    robot = model(formulation, coulomb=(0.5,) * 6)        # a parameter set with Coulomb friction
    visc = np.array([5.0, 4.0, 3.0, 6.0, 2.0, 1.0])
    coul = np.array([1.0, 2.0, 0.5, 1.5, 0.0, 3.0])
    pose, vel, acc = random_states(robot, 4, seed=11)
    for k in range(4):
        Qm = robot.inverse_dynamics(pose[k], vel[k], acc[k], viscous=visc, coulomb=coul)
        _, q_dot = robot.actuators(pose[k], vel[k])
        dissipated = np.sum((visc * q_dot + coul * np.tanh(q_dot / robot.params.smoothing_velocity)) * q_dot)
        dE, _ = _dEdt(robot, pose[k], vel[k], acc[k])
        assert abs(Qm @ q_dot - dE - dissipated) <= 1e-6 * abs(Qm) @ abs(q_dot)


def test_rod_mass_matters_about_ten_percent(formulation):
    """The extension the paper neglects: 0.3 kg rods change PGK-A's motor forces by roughly 10 %."""
    robot, heavy = model(formulation), model(formulation, rod_masses=(0.3,) * 6)
    pose, vel, acc = random_states(robot, 20, seed=12)
    rel = np.linalg.norm(heavy.inverse_dynamics(pose, vel, acc) - robot.inverse_dynamics(pose, vel, acc), axis=1) \
        / np.linalg.norm(robot.inverse_dynamics(pose, vel, acc), axis=1)
    assert 0.03 < np.median(rel) < 0.3


@pytest.mark.parametrize("changes", [{}, {"coulomb": (0.2,) * 6},
                                     {"rod_masses": (0.1, 0.4, 0.2, 0.3, 0.0, 0.25), "coulomb": (0.2,) * 6,
                                      **_COM_OFFSET}],
                         ids=["paper", "coulomb", "rods+com+coulomb"])
def test_forward_inverts_inverse(formulation, changes):
    robot = model(formulation, **changes)
    pose, vel, acc = random_states(robot, 200, seed=13)
    tuned = {"payload_mass": 3.5, "viscous": np.full(6, 3.0)}
    if "coulomb" in changes:
        tuned["coulomb"] = np.full(6, 0.7)
    for kw in ({}, tuned):
        Qm = robot.inverse_dynamics(pose, vel, acc, **kw)
        np.testing.assert_allclose(robot.forward_dynamics(pose, vel, Qm, **kw), acc, rtol=0, atol=1e-9 * np.abs(acc).max())


@pytest.mark.parametrize("changes", [{}, {"rod_masses": (0.1, 0.4, 0.2, 0.3, 0.0, 0.25), **_COM_OFFSET}],
                         ids=["paper", "rods+com"])
def test_mass_matrix_is_kinetic_energy_hessian(formulation, changes):
    robot = model(formulation, **changes)
    pose, vel, _ = random_states(robot, 10, seed=14)
    M = robot.mass_matrix(pose)
    T, _ = robot.energy(pose, vel)
    np.testing.assert_allclose(0.5 * np.einsum("ni,nij,nj->n", vel, M, vel), T, rtol=1e-12)
    np.testing.assert_allclose(M, M.transpose(0, 2, 1), atol=1e-14)
    assert np.all(np.linalg.eigvalsh(M) > 0)


def _newton_euler(robot, pose, vel, acc, h=1e-4):
    """Independent model: rigid-body Newton-Euler for the platform, massless two-force rods,
    sliders on their rails; all kinematic rates by central differences of the geometry."""
    p = robot.params
    path = _path(pose, vel, acc)

    def R(t):
        return R_of(path(t)[3:])

    def com(t):
        return path(t)[:3] + R(t) @ p.platform_com

    a_G = (com(h) - 2 * com(0) + com(-h)) / h**2

    def omega(t):
        W = (R(t + h) - R(t - h)) / (2 * h) @ R(t).T
        return np.array([W[2, 1], W[0, 2], W[1, 0]])

    w = omega(0.0)
    w_dot = (omega(h) - omega(-h)) / (2 * h)
    I = R(0) @ p.platform_inertia @ R(0).T
    M = p.total_mass
    force = M * (a_G + np.array([0, 0, p.gravity]))
    torque = I @ w_dot + np.cross(w, I @ w)

    def q(t):
        return robot.ik(path(t))

    q0 = q(0.0)
    q_ddot = (q(h) - 2 * q0 + q(-h)) / h**2
    P = pose[:3] + (R(0) @ p.platform_points.T).T
    S = p.base_points + q0[:, None] * p.rail_directions
    w_rod = (P - S) / p.rod_lengths[:, None]
    G = com(0)
    A = np.vstack([w_rod.T, np.cross(P - G, w_rod).T])
    f = np.linalg.solve(A, np.concatenate([force, torque]))
    return p.slider_masses * (q_ddot + p.gravity * p.rail_directions[:, 2]) + f * np.einsum("ij,ij->i", w_rod, p.rail_directions)


def test_matches_independent_newton_euler(formulation):
    robot = model(formulation)
    pose, vel, acc = random_states(robot, 6, seed=15)
    for k in range(6):
        np.testing.assert_allclose(robot.inverse_dynamics(pose[k], vel[k], acc[k]),
                                   _newton_euler(robot, pose[k], vel[k], acc[k]), rtol=2e-5)


def test_newton_euler_with_com_offset(formulation):
    robot, offset = model(formulation), model(formulation, **_COM_OFFSET)
    pose, vel, acc = random_states(robot, 3, seed=16)
    for k in range(3):
        np.testing.assert_allclose(offset.inverse_dynamics(pose[k], vel[k], acc[k]),
                                   _newton_euler(offset, pose[k], vel[k], acc[k]), rtol=2e-5)


def test_energy_conserved_when_held_by_springs(formulation):
    """Unforced, frictionless motion held by actuator springs Q_m = -k (q - q_home): T + V + V_spring stays constant."""
    robot = model(formulation)
    k_s = 4000.0
    q0 = robot.ik(robot.params.home_pose) - 0.004  # springs pre-loaded against gravity, roughly
    x0 = np.concatenate([robot.params.home_pose + [0.01, -0.005, 0.004, 0.05, -0.03, 0.02], [0.05, 0.0, -0.03, 0.2, 0.1, -0.1]])

    def rhs(_t, x):
        q = robot.ik(x[:6])
        return np.concatenate([x[6:], robot.forward_dynamics(x[:6], x[6:], -k_s * (q - q0))])

    def energy(x):
        T, V = robot.energy(x[:6], x[6:])
        return T + V + 0.5 * k_s * np.sum((robot.ik(x[:6]) - q0) ** 2)

    sol = solve_ivp(rhs, (0.0, 0.5), x0, method="DOP853", rtol=1e-11, atol=1e-13, dense_output=False)
    assert sol.success
    E = np.array([energy(x) for x in sol.y.T])
    T_max = max(robot.energy(x[:6], x[6:])[0] for x in sol.y.T)
    assert T_max > 1e-3  # it really moved
    assert np.ptp(E) <= 1e-7 * T_max


def _rotated_state(pose, vel, acc, S):
    """The same motion rotated by S about z: r' = S r, R' = S R S^T, omega' = S omega."""
    R = R_of(pose[3:])
    Rn = S @ R @ S.T
    theta = -np.arcsin(Rn[2, 0])
    psi = np.arctan2(Rn[1, 0], Rn[0, 0])
    phi = np.arctan2(Rn[2, 1], Rn[2, 2])
    ang_n = np.array([psi, phi, theta])
    E, En = np.array(_E_f(pose[3:])), np.array(_E_f(ang_n))
    w = E @ vel[3:]
    w_dot = E @ acc[3:] + np.array(_Edot_w(pose[3:], vel[3:])).ravel()
    rates_n = np.linalg.solve(En, S @ w)
    acc_n = np.linalg.solve(En, S @ w_dot - np.array(_Edot_w(ang_n, rates_n)).ravel())
    return (np.concatenate([S @ pose[:3], ang_n]), np.concatenate([S @ vel[:3], rates_n]),
            np.concatenate([S @ acc[:3], acc_n]))


def test_threefold_symmetry_permutes_motor_forces(formulation):
    robot = model(formulation)
    c, s = np.cos(2 * np.pi / 3), np.sin(2 * np.pi / 3)
    S = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    pose, vel, acc = random_states(robot, 5, seed=17)
    for k in range(5):
        Qm = robot.inverse_dynamics(pose[k], vel[k], acc[k])
        Qm_rot = robot.inverse_dynamics(*_rotated_state(pose[k], vel[k], acc[k], S))
        # leg i of the rotated motion does what leg i-2 did (legs come in pairs every 120 degrees)
        np.testing.assert_allclose(Qm_rot, np.roll(Qm, 2), rtol=1e-10)
        assert not np.allclose(Qm_rot, Qm, rtol=1e-3)  # the test is not trivially satisfied


def test_static_gravity_balance(formulation):
    """At rest, virtual work: J_inv^T Q_m = dV/dq_p (central differences of V)."""
    robot = model(formulation)
    pose, _, _ = random_states(robot, 3, seed=18)
    h = 1e-6
    for x in pose:
        Qm = robot.inverse_dynamics(x, np.zeros(6), np.zeros(6))
        grad_V = np.array([(robot.energy(x + h * e, np.zeros(6))[1] - robot.energy(x - h * e, np.zeros(6))[1]) / (2 * h)
                           for e in np.eye(6)])
        np.testing.assert_allclose(robot.jacobian_inverse(x).T @ Qm, grad_V, rtol=1e-7, atol=1e-7)


def test_payload_mass_changes_only_translational_mass(formulation):
    robot = model(formulation)
    pose, vel, acc = random_states(robot, 3, seed=19)
    d = robot.inverse_dynamics(pose, vel, acc, payload_mass=3.0) - robot.inverse_dynamics(pose, vel, acc, payload_mass=2.0)
    # one extra kg at the COM (origin): d = J^T [ (a + g e_z) ; 0 ] per sample
    for k in range(3):
        f = np.concatenate([acc[k, :3] + [0, 0, robot.params.gravity], np.zeros(3)])
        # generalized force of a point mass at the platform origin: d Q_gen/d(m) = dr/dq_p^T (a + g)
        np.testing.assert_allclose(robot.jacobian_inverse(pose[k]).T @ d[k], f, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="payload_mass must be >= 0 kg, got -1.0"):
        robot.inverse_dynamics(pose, vel, acc, payload_mass=-1.0)
    with pytest.raises(ValueError, match=r"viscous must have shape \(6,\)"):
        robot.inverse_dynamics(pose, vel, acc, viscous=np.zeros((2, 6)))
