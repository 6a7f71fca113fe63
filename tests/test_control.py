"""PD design from the plant linearised at home: Jacobians vs finite differences, poles, closed-loop behaviour, bad inputs."""

import numpy as np
import pytest

from cosim.runtime.blocks import Port, PythonBlock
from cosim.control.pd import POSE_UNITS, VEL_UNITS, design_pd, linearize_at_home, pd_block
from cosim.runtime.system import System


@pytest.fixture(scope="module")
def robot():
    from symbolic.pgk6 import Robot

    return Robot.default()


def test_linearisation_matches_finite_differences_of_forward_dynamics(robot):
    plant, Qm0 = linearize_at_home(robot)
    home = robot.params.home_pose
    zero = np.zeros(6)
    np.testing.assert_allclose(robot.forward_dynamics(home, zero, Qm0), 0.0, atol=1e-9)
    A, B = np.asarray(plant.A), np.asarray(plant.B)
    eps = 1e-6
    for j in range(6):
        d = np.zeros(6)
        d[j] = eps
        fd_pose = (robot.forward_dynamics(home + d, zero, Qm0) - robot.forward_dynamics(home - d, zero, Qm0)) / (2 * eps)
        fd_q = (robot.forward_dynamics(home, zero, Qm0 + d) - robot.forward_dynamics(home, zero, Qm0 - d)) / (2 * eps)
        np.testing.assert_allclose(A[6:, j], fd_pose, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(B[6:, j], fd_q, rtol=1e-6, atol=1e-8)
    np.testing.assert_array_equal(A[:6, 6:], np.eye(6))
    assert np.max(np.linalg.eigvals(A).real) > 0  # the platform falls without control


def test_pole_placement_places_the_poles_and_lqr_stabilises(robot):
    g = design_pd(robot, method="place", bandwidth=20.0)
    np.testing.assert_allclose(np.sort(g.poles.real), np.sort(-20.0 * np.linspace(1.0, 1.5, 12)), rtol=1e-6)
    lqr = design_pd(robot, method="lqr")
    assert lqr.Kp.shape == (6, 6) and lqr.Kd.shape == (6, 6) and np.max(lqr.poles.real) < 0
    # a heavier weight on position error gives a faster slowest pole
    fast = design_pd(robot, method="lqr", pose_tolerance=[5e-4] * 3 + [2.5e-3] * 3)
    assert np.min(np.abs(fast.poles.real)) > np.min(np.abs(lqr.poles.real))


def test_pd_alone_brings_nonlinear_plant_back_to_home(robot):
    gains = design_pd(robot)
    home = robot.params.home_pose

    def f(t, x, u, p):
        return np.concatenate([x[6:], robot.forward_dynamics(x[:6], x[6:], u)])

    x0 = np.concatenate([home + np.array([3e-3, -2e-3, 4e-3, 0.01, -0.01, 0.005]), np.zeros(6)])
    plant = PythonBlock("plant", updfcn=f, outfcn=lambda t, x, u, p: x, inputs=[Port("Qm", 6, "N")],
                        outputs=[Port("pose", 6, POSE_UNITS), Port("vel", 6, VEL_UNITS)], x0=x0, feedthrough=False)
    ref = PythonBlock("ref", outfcn=lambda t, x, u, p: np.concatenate([home, np.zeros(6)]),
                      outputs=[Port("pose", 6, POSE_UNITS), Port("vel", 6, VEL_UNITS)], feedthrough=False)
    ctrl = pd_block("ctrl", gains, feedforward=False)
    res = System([ref, plant, ctrl], [("ref.pose", "ctrl.pose_ref"), ("ref.vel", "ctrl.vel_ref"),
                                      ("plant.pose", "ctrl.pose"), ("plant.vel", "ctrl.vel"),
                                      ("ctrl.Qm", "plant.Qm")]).run(t_end=0.5, h=1e-3)
    err = np.linalg.norm(res["plant.pose"] - home, axis=1)
    assert err[-1] < 1e-3 * err[0]
    np.testing.assert_allclose(res["ctrl.Qm"][-1], gains.Qm0, atol=1e-3)


@pytest.mark.parametrize("kw, match", [
    (dict(method="mpc"), "method must be 'lqr' or 'place'"),
    (dict(pose_tolerance=[1e-3] * 5), "pose_tolerance must be 6 finite values > 0"),
    (dict(velocity_tolerance=[0.0] * 6), "velocity_tolerance must be 6 finite values > 0"),
    (dict(force_budget=0.0), "force_budget must be a finite force > 0 N"),
    (dict(method="place", bandwidth=-5.0), "bandwidth must be a finite value > 0 rad/s"),
    (dict(payload_mass=-1.0), "payload_mass must be a finite mass >= 0 kg"),
])
def test_bad_design_inputs_raise(robot, kw, match):
    with pytest.raises(ValueError, match=match):
        design_pd(robot, **kw)


def test_pd_block_refuses_other_gains():
    with pytest.raises(ValueError, match="gains must be PDGains"):
        pd_block("c", {"Kp": np.eye(6)})
