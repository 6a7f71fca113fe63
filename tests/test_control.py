"""Controllers: the PD design from the plant linearised at home (Jacobians vs finite differences, poles,
closed-loop behaviour) and the discrete PID (steady-state error, anti-windup), with their bad inputs."""

import numpy as np
import pytest

from cosim.control.pd import design_pd, linearize_at_home, pd_block
from cosim.control.pid import PIDGains, pid_block, pid_step
from cosim.runtime.blocks import Port, PythonBlock
from cosim.runtime.system import System
from symbolic.conventions import POSE_UNITS, VEL_UNITS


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


# ------------------------------------------------------------------------------------------------ PID
_A, _B, _H = 0.9, 0.5, 0.1  # the discrete plant y(k+1) = a y(k) + b u(k), sampled every h


def _pid_loop(gains, r, n=400, limits=(-1e3, 1e3)):
    """The PID block closing the loop around the first-order discrete plant, through the master.

    The plant has a second, unused output to check that the PID acts on the ``controlled`` signal only."""
    plant = PythonBlock("plant", kind="discrete", x0=[0.0], updfcn=lambda t, x, u, p: _A * x + _B * u,
                        outfcn=lambda t, x, u, p: [123.0, x[0]], inputs=[Port("u", 1, "V")],
                        outputs=[Port("y", 2, ("N", "m"))], feedthrough=False)
    ref = PythonBlock("ref", outfcn=lambda t, x, u, p: [0.0, r, 0.0], outputs=[Port("y_ref", 2, ("N", "m")),
                                                                            Port("u_ff", 1, "V")], feedthrough=False)
    pid = pid_block("pid", gains, _H, limits, measured_units=("N", "m"), output_unit="V", controlled=[1])
    return System([plant, ref, pid], [("plant.y", "pid.y"), ("ref.y_ref", "pid.y_ref"), ("ref.u_ff", "pid.u_ff"),
                                      ("pid.u", "plant.u")]).run(t_end=n * _H, h=_H)


def test_proportional_control_leaves_the_static_error_of_the_theory_and_integral_action_removes_it():
    kp, r = 0.4, 1.0
    p_only = _pid_loop(PIDGains(kp=(kp,), ki=(0.0,), kd=(0.0,)), r)
    gain = _B / (1 - _A)  # static gain of the plant
    np.testing.assert_allclose(r - p_only["plant.y"][-1, 1], r / (1 + kp * gain), rtol=1e-9)
    pi = _pid_loop(PIDGains(kp=(kp,), ki=(0.5,), kd=(0.0,)), r)
    assert abs(r - pi["plant.y"][-1, 1]) < 1e-9


def test_the_integral_holds_while_the_output_is_saturated():
    gains = PIDGains(kp=(1.0, 1.0), ki=(2.0, 2.0), kd=(0.0, 0.0))
    integral = np.array([0.3, 0.3])
    u, nxt = pid_step([0.0, 0.0], [0.5, -0.5], [0.5, -0.5], integral, gains, 0.1, (-1.0, 0.5))
    # channel 1: 0.5 + 2 (0.3 + 0.05) = 1.2 is clipped to 0.5; channel 2: -0.5 + 2 (0.3 - 0.05) = 0 is not
    np.testing.assert_allclose(u, [0.5, 0.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(nxt, [0.3, 0.25], rtol=0, atol=1e-15)
    # no gains: the clipped feedforward, the integral untouched
    u, nxt = pid_step([2.0, -2.0], [1.0, 1.0], [0.0, 0.0], integral, None, 0.1, (-1.0, 1.0))
    np.testing.assert_array_equal(u, [1.0, -1.0])
    np.testing.assert_array_equal(nxt, integral)


def test_derivative_term_is_the_error_difference_over_the_period_and_zero_at_the_first_sample():
    gains = PIDGains(kp=(0.0,), ki=(0.0,), kd=(0.2,))
    u, _ = pid_step([0.0], [0.3], [0.1], [0.0], gains, 0.1, (-10, 10))
    np.testing.assert_allclose(u, [0.2 * (0.3 - 0.1) / 0.1], rtol=1e-12)
    u, _ = pid_step([0.0], [0.3], [0.1], [0.0], gains, 0.1, (-10, 10), first=True)
    np.testing.assert_array_equal(u, [0.0])


@pytest.mark.parametrize("make, match", [
    (lambda: PIDGains(kp=(1.0, 2.0), ki=(1.0,), kd=(0.0, 0.0)), r"one value per channel each, got sizes"),
    (lambda: PIDGains(kp=(), ki=(), kd=()), r"one value per channel each"),
    (lambda: PIDGains(kp=(np.nan,), ki=(0.0,), kd=(0.0,)), r"PIDGains.kp must be finite"),
    (lambda: pid_block("p", PIDGains(kp=(1.0,), ki=(0.0,), kd=(0.0,)), 0.1, (0, 1), measured_units=("m",),
                       output_unit="V", controlled=[1]), r"controlled must be 1 indices into the 1 measured"),
    (lambda: pid_block("p", PIDGains(kp=(1.0,), ki=(0.0,), kd=(0.0,)), 0.0, (0, 1), measured_units=("m",),
                       output_unit="V"), r"h must be a sampling period > 0 s, got 0.0"),
])
def test_bad_pid_inputs_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()
