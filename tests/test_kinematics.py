"""Kinematics by geometry and calculus: rod lengths, fk(ik) = identity, Jacobian vs finite differences."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from conftest import random_states
from symbolic.conventions import angular_velocity_map, rotation_matrix
from symbolic.errors import ConvergenceError, WorkspaceError


def _R(angles):
    return np.array(ca.Function("R", [a := ca.SX.sym("a", 3)], [rotation_matrix(a[0], a[1], a[2])])(angles))


def test_rotation_convention_is_zyx():
    psi, phi, theta = 0.3, -0.2, 0.1
    c, s = np.cos, np.sin
    Rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    Ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    Rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    np.testing.assert_allclose(_R([psi, phi, theta]), Rz @ Ry @ Rx, atol=1e-15)


def test_angular_velocity_map_matches_rotation_rate():
    """skew(omega) = R_dot R^T, with R_dot by central differences along a line in angle space."""
    a = ca.SX.sym("a", 3)
    E = ca.Function("E", [a], [angular_velocity_map(a[0], a[1], a[2])])
    ang, rates, h = np.array([0.4, -0.3, 0.25]), np.array([0.7, -1.1, 0.5]), 1e-6
    R_dot = (_R(ang + h * rates) - _R(ang - h * rates)) / (2 * h)
    W = R_dot @ _R(ang).T
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(W, -W.T, atol=1e-9)
    np.testing.assert_allclose(np.array(E(ang)) @ rates, omega, rtol=1e-8, atol=1e-10)


def test_ik_satisfies_rod_lengths(robot):
    pose, _, _ = random_states(robot, 50, seed=1)
    q = robot.ik(pose)
    p = robot.params
    for k in range(pose.shape[0]):
        R = _R(pose[k, 3:])
        P = pose[k, :3] + (R @ p.platform_points.T).T
        S = p.base_points + q[k][:, None] * p.rail_directions
        np.testing.assert_allclose(np.linalg.norm(P - S, axis=1), p.rod_lengths, rtol=1e-12)
        # the documented root: the slider is the lower of the two rail/sphere intersections
        b, c = robot.in_out(pose[k])
        np.testing.assert_allclose(q[k], b - np.sqrt(b * b - c), rtol=1e-14)
        assert np.all(q[k] <= b)


def test_home_actuator_positions(robot):
    np.testing.assert_allclose(robot.ik(robot.params.home_pose), 0.1802, atol=5e-5)


def test_fk_inverts_ik_across_workspace(robot, paper_trajs):
    pose, _, _ = random_states(robot, 40, seed=2, scale=1.3)
    pose = np.vstack([pose, paper_trajs[0].pose[::400], paper_trajs[-1].pose[::400]])
    back = robot.fk(robot.ik(pose))
    np.testing.assert_allclose(back, pose, rtol=0, atol=1e-10)


def test_fk_from_far_guess_and_single_sample(robot):
    pose = robot.params.home_pose + np.array([0.03, -0.02, 0.02, 0.1, -0.05, 0.07])
    q = robot.ik(pose)
    np.testing.assert_allclose(robot.fk(q, guess=robot.params.home_pose), pose, atol=1e-10)
    assert robot.fk(q).shape == (6,)


def test_fk_failure_carries_residual(robot):
    q = robot.ik(robot.params.home_pose + np.array([0.03, 0, 0.02, 0.1, 0, 0]))
    with pytest.raises(ConvergenceError, match=r"did not converge in 1 iterations.*residual") as info:
        robot.fk(q, max_iter=1)
    assert info.value.residual > 1e-12
    with pytest.raises(ConvergenceError, match="residual.*other assembly branch") as info:
        robot.fk(np.full(6, 0.9))  # beyond the stroke: Newton lands on the rods-down assembly
    assert np.isfinite(info.value.residual)


def test_jacobian_against_finite_differences(robot):
    pose, _, _ = random_states(robot, 5, seed=3)
    h = 1e-6
    for x in pose:
        Ji = robot.jacobian_inverse(x)
        fd = np.column_stack([(robot.ik(x + h * e) - robot.ik(x - h * e)) / (2 * h) for e in np.eye(6)])
        np.testing.assert_allclose(Ji, fd, rtol=1e-7, atol=1e-8)
        np.testing.assert_allclose(robot.jacobian(x) @ Ji, np.eye(6), atol=1e-10)
    # batch form agrees with single calls
    Jb = robot.jacobian(pose)
    assert Jb.shape == (5, 6, 6)
    np.testing.assert_allclose(Jb[3], robot.jacobian(pose[3]), rtol=1e-14)


def test_velocity_map_of_eq2(robot):
    pose, vel, _ = random_states(robot, 3, seed=4)
    q, q_dot = robot.actuators(pose, vel)
    for k in range(3):
        np.testing.assert_allclose(robot.jacobian(pose[k]) @ q_dot[k], vel[k], rtol=1e-10, atol=1e-12)


def test_workspace_check(robot):
    assert robot.workspace_violations(robot.params.home_pose) == []
    assert robot.condition(robot.params.home_pose) < robot.params.max_condition
    problems = robot.workspace_violations([0.0, 0.0, 0.80, 0.0, 0.0, 0.0])
    assert any("outside the stroke [0.0, 0.4]" in p for p in problems)
    problems = robot.workspace_violations([0.5, 0.0, 0.55, 0.0, 0.0, 0.0])
    assert problems and "leg 1 cannot reach" in problems[0]
    with pytest.raises(WorkspaceError, match="cannot reach"):
        robot.check_workspace([0.5, 0.0, 0.55, 0.0, 0.0, 0.0])


def test_unreachable_pose_names_leg_pose_and_discriminant(robot):
    pose = [0.5, 0.0, 0.55, 0.0, 0.0, 0.0]
    with pytest.raises(WorkspaceError, match=r"leg 1 cannot reach pose \[0.5, 0, 0.55, 0, 0, 0\]: b\^2 - c = -0.00") as info:
        robot.ik(pose)
    assert info.value.leg == 1 and info.value.value < 0
    with pytest.raises(WorkspaceError, match=r"sample 1\): b\^2 - c"):
        robot.inverse_dynamics(np.array([robot.params.home_pose, pose]), np.zeros(6), np.zeros(6))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_is_value_error(robot, bad):
    pose = robot.params.home_pose.copy()
    pose[4] = bad
    with pytest.raises(ValueError, match=r"pose contains NaN or inf: pose\[phi\]"):
        robot.ik(pose)
    with pytest.raises(ValueError, match=r"vel contains NaN or inf"):
        robot.inverse_dynamics(robot.params.home_pose, [0, 0, bad, 0, 0, 0], np.zeros(6))


@pytest.mark.parametrize("shape", [(5,), (2, 5), (6, 1), (2, 3, 6), ()])
def test_wrong_shape_gives_expected_shape(robot, shape):
    with pytest.raises(ValueError, match=r"pose must have shape \(6,\) or \(N, 6\), got shape"):
        robot.ik(np.zeros(shape))


def test_mismatched_batch_sizes(robot):
    pose = np.tile(robot.params.home_pose, (3, 1))
    with pytest.raises(ValueError, match=r"vel has 2 samples, expected 3"):
        robot.inverse_dynamics(pose, np.zeros((2, 6)), np.zeros((3, 6)))
