"""The generated Newton-Euler dynamics against the Lagrange reference, and its Coulomb branch.

The two derivations share nothing but the kinematics of eq. (1); they must give the same Functions
to 1e-10 (relative to the largest value) over the whole workspace, with rods, a COM offset, a full
inertia tensor, payload changes and friction.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from _fmu_helpers import built, get_real, init, instance, set_real, vrs
from conftest import random_states
from fmus.models.pgk6 import POSE_SIGNALS
from symbolic.pgk6 import Robot, load_parameters
from symbolic.pgk6.dynamics import dynamics_functions
from symbolic.pgk6.lagrange import lagrange_functions

_NAMES = ("inverse_dynamics", "forward_dynamics", "mass_matrix", "energy", "generalized_forces")
_HEAVY = dict(rod_masses=(0.1, 0.4, 0.2, 0.3, 0.0, 0.25), platform_com=(0.02, -0.01, 0.03),
              platform_inertia=((0.07, 0.004, -0.003), (0.004, 0.05, 0.002), (-0.003, 0.002, 0.11)))


def _workspace_states(robot, n, seed):
    """``n`` random states over a box four times that of ``random_states``, kept where the workspace check passes."""
    pose, vel, acc = random_states(robot, 2 * n, seed=seed, scale=4.0)
    keep = np.array([not robot.workspace_violations(p) for p in pose])
    assert keep.sum() >= n
    return pose[keep][:n], vel[keep][:n], acc[keep][:n]


def _outputs(f, args):
    out = f(*args)
    return [np.array(o, dtype=float) for o in (out if isinstance(out, (list, tuple)) else [out])]


@pytest.mark.parametrize("changes", [{}, _HEAVY], ids=["paper", "rods+com+inertia"])
def test_newton_euler_agrees_with_lagrange_on_random_states(changes):
    """All five Functions, symbolic (CasADi's interpreter), to 1e-10 of the largest value."""
    params = load_parameters().with_changes(**changes) if changes else load_parameters()
    ne, lag = dynamics_functions(params), lagrange_functions(params)
    robot = Robot(params)
    rng = np.random.default_rng(21)
    pose, vel, acc = _workspace_states(robot, 30, seed=22)
    worst = {}
    for k in range(pose.shape[0]):
        mp = rng.uniform(0.0, 4.0)
        visc = rng.uniform(0.0, 20.0, 6)
        coul = rng.uniform(0.0, 3.0, 6) if k % 2 else np.zeros(6)
        Qm = rng.uniform(-80.0, 80.0, 6)
        args = {"inverse_dynamics": (pose[k], vel[k], acc[k], mp, visc, coul),
                "forward_dynamics": (pose[k], vel[k], Qm, mp, visc, coul),
                "mass_matrix": (pose[k], mp), "energy": (pose[k], vel[k], mp),
                "generalized_forces": (pose[k], vel[k], acc[k], mp)}
        for name in _NAMES:
            for a, b in zip(_outputs(ne[name], args[name]), _outputs(lag[name], args[name])):
                worst[name] = max(worst.get(name, 0.0), float(np.abs(a - b).max() / max(1.0, np.abs(b).max())))
    assert all(v <= 1e-10 for v in worst.values()), worst


def test_newton_euler_agrees_with_lagrange_through_the_compiled_c():
    """Robot's generated C of both formulations, batch evaluation with friction and a payload change."""
    params = load_parameters().with_changes(**_HEAVY)
    ne, lag = Robot(params), Robot(params, dynamics=lagrange_functions)
    pose, vel, acc = _workspace_states(ne, 200, seed=23)
    kw = {"payload_mass": 3.2, "viscous": np.full(6, 4.0), "coulomb": np.array([0.0, 1.0, 0.0, 2.5, 0.0, 0.3])}
    Qm = lag.inverse_dynamics(pose, vel, acc, **kw)
    np.testing.assert_allclose(ne.inverse_dynamics(pose, vel, acc, **kw), Qm, rtol=0, atol=1e-10 * np.abs(Qm).max())
    a_ne, a_lag = ne.forward_dynamics(pose, vel, Qm, **kw), lag.forward_dynamics(pose, vel, Qm, **kw)
    np.testing.assert_allclose(a_ne, a_lag, rtol=0, atol=1e-10 * np.abs(a_lag).max())
    np.testing.assert_allclose(a_ne, acc, rtol=0, atol=1e-9 * np.abs(acc).max())


def _op_count(f: ca.Function, op: int) -> int:
    return sum(f.instruction_id(k) == op for k in range(f.n_instructions()))


@pytest.mark.parametrize("name", ["inverse_dynamics", "forward_dynamics"])
def test_coulomb_term_is_a_branch_not_six_tanh(name):
    """No tanh in the generated Function itself: one call to ``coulomb_friction``, a Switch whose
    ``off`` branch has no tanh and whose ``on`` branch has the six."""
    f = dynamics_functions(load_parameters())[name]
    assert _op_count(f, ca.OP_TANH) == 0
    assert _op_count(f, ca.OP_CALL) == 1
    assert sorted(g.name() for g in f.find_functions()) == ["coulomb_friction", "coulomb_off", "coulomb_on",
                                                            "coulomb_switch"]
    inner = {g.name(): g for g in f.find_function("coulomb_friction").find_functions()}
    assert inner["coulomb_switch"].class_name() == "Switch"
    assert _op_count(inner["coulomb_off"], ca.OP_TANH) == 0
    assert _op_count(inner["coulomb_on"], ca.OP_TANH) == 6


@pytest.mark.parametrize("leg", range(6))
def test_coulomb_branch_switches_on_for_any_nonzero_coefficient(robot, leg):
    """One non-zero coefficient turns the branch on: the motor forces change by exactly
    ``coulomb tanh(q_dot / v_s)`` on that leg and nowhere else; zero coefficients give the frictionless forces."""
    pose, vel, acc = random_states(robot, 5, seed=24)
    coul = np.zeros(6)
    coul[leg] = 1.7
    _, q_dot = robot.actuators(pose, vel)
    base = robot.inverse_dynamics(pose, vel, acc, coulomb=np.zeros(6))
    change = robot.inverse_dynamics(pose, vel, acc, coulomb=coul) - base
    expected = coul * np.tanh(q_dot / robot.params.smoothing_velocity)
    np.testing.assert_allclose(change, expected, rtol=0, atol=1e-12 * np.abs(base).max())
    assert np.abs(change[:, leg]).min() > 0.1   # the states really move the slider
    # forward dynamics sees the same force: the friction it subtracts is the one added above
    np.testing.assert_allclose(robot.forward_dynamics(pose, vel, base + change, coulomb=coul), acc,
                               rtol=0, atol=1e-9 * np.abs(acc).max())


@pytest.mark.parametrize("coulomb", [0.0, 0.8], ids=["off", "on"])
def test_directional_derivative_through_the_branch_matches_lagrange(coulomb):
    """``jtimes`` (the FMUs' directional derivatives) differentiates through the ``coulomb_friction`` call."""
    params = load_parameters()
    ne, lag = dynamics_functions(params), lagrange_functions(params)
    x = {n: ca.SX.sym(n, 6) for n in ("pose", "vel", "acc", "dvel", "dpose")}
    mp, visc, coul = params.payload_mass, np.full(6, 2.0), np.full(6, coulomb)

    def jvp(fns):
        Qm = fns["inverse_dynamics"](x["pose"], x["vel"], x["acc"], mp, visc, coul)
        d = ca.jtimes(Qm, ca.vertcat(x["pose"], x["vel"]), ca.vertcat(x["dpose"], x["dvel"]))
        return ca.Function("jvp", [x["pose"], x["vel"], x["acc"], x["dpose"], x["dvel"]], [d])

    robot = Robot(params)
    pose, vel, acc = random_states(robot, 4, seed=25)
    rng = np.random.default_rng(26)
    f_ne, f_lag = jvp(ne), jvp(lag)
    for k in range(4):
        dp, dv = rng.normal(size=6) * 0.01, rng.normal(size=6) * 0.1
        a = np.array(f_ne(pose[k], vel[k], acc[k], dp, dv)).ravel()
        b = np.array(f_lag(pose[k], vel[k], acc[k], dp, dv)).ravel()
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * np.abs(b).max())
        assert np.abs(b).max() > 1.0


def test_coulomb_friction_stays_tunable_in_the_fmu(robot):
    """``coulomb_i`` of PGK6_InverseDynamics, set at initialization, reaches the branch in the FMU's C."""
    names = [f"{kind}_{n}" for kind in ("pose", "vel", "acc") for n in POSE_SIGNALS]
    coul = np.array([0.0, 1.2, 0.0, 0.0, 2.0, 0.0])
    pose, vel, acc = random_states(robot, 6, seed=27)
    expected = robot.inverse_dynamics(pose, vel, acc, coulomb=coul)
    assert np.abs(expected - robot.inverse_dynamics(pose, vel, acc)).max() > 0.1
    with instance(built("PGK6_InverseDynamics", 2)) as (fmu, md, _):
        init(fmu, md, setup=lambda f: set_real(f, md, vrs(md, [f"coulomb_{i}" for i in range(1, 7)]), coul))
        got = []
        for k in range(pose.shape[0]):
            set_real(fmu, md, vrs(md, names), np.concatenate([pose[k], vel[k], acc[k]]))
            got.append(get_real(fmu, md, vrs(md, [f"Qm_{i}" for i in range(1, 7)])))
    np.testing.assert_allclose(np.array(got), expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
