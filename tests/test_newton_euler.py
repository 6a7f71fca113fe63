"""The generated Newton-Euler dynamics against the Lagrange reference, and its Coulomb parameter check.

The two derivations share nothing but the kinematics of eq. (1); they must give the same Functions
to 1e-10 (relative to the largest value) over the whole workspace, with rods, a COM offset, a full
inertia tensor, payload changes and friction.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from _fmu_helpers import built, get_real, init, instance, set_real, vrs
from conftest import random_states
from fmus import build_fmu
from fmus.models.pgk6 import POSE_SIGNALS, inverse_dynamics_model
from symbolic.pgk6 import Robot, load_parameters
from symbolic.pgk6.dynamics import coulomb_is_modelled, dynamics_functions
from symbolic.pgk6.lagrange import lagrange_functions

_NAMES = ("inverse_dynamics", "forward_dynamics", "mass_matrix", "energy", "generalized_forces")
_COULOMB = (0.4, 1.1, 0.0, 2.0, 0.7, 1.5)
_HEAVY = dict(rod_masses=(0.1, 0.4, 0.2, 0.3, 0.0, 0.25), platform_com=(0.02, -0.01, 0.03),
              platform_inertia=((0.07, 0.004, -0.003), (0.004, 0.05, 0.002), (-0.003, 0.002, 0.11)))
_INPUTS = [f"{kind}_{n}" for kind in ("pose", "vel", "acc") for n in POSE_SIGNALS]
_QM = [f"Qm_{i}" for i in range(1, 7)]
_COULOMB_VARS = [f"coulomb_{i}" for i in range(1, 7)]


def _params(**changes):
    return load_parameters().with_changes(**changes) if changes else load_parameters()


def _workspace_states(robot, n, seed):
    """``n`` random states over a box four times that of ``random_states``, kept where the workspace check passes."""
    pose, vel, acc = random_states(robot, 2 * n, seed=seed, scale=4.0)
    keep = np.array([not robot.workspace_violations(p) for p in pose])
    assert keep.sum() >= n
    return pose[keep][:n], vel[keep][:n], acc[keep][:n]


def _outputs(f, args):
    out = f(*args)
    return [np.array(o, dtype=float) for o in (out if isinstance(out, (list, tuple)) else [out])]


@pytest.mark.parametrize("changes", [{}, {"coulomb": _COULOMB}, {**_HEAVY, "coulomb": _COULOMB}],
                         ids=["paper", "coulomb", "rods+com+inertia+coulomb"])
def test_newton_euler_agrees_with_lagrange_on_random_states(changes):
    """All five Functions, symbolic (CasADi's interpreter), to 1e-10 of the largest value."""
    params = _params(**changes)
    ne, lag = dynamics_functions(params), lagrange_functions(params)
    robot = Robot(params)
    rng = np.random.default_rng(21)
    pose, vel, acc = _workspace_states(robot, 30, seed=22)
    worst = {}
    for k in range(pose.shape[0]):
        mp = rng.uniform(0.0, 4.0)
        visc = rng.uniform(0.0, 20.0, 6)
        coul = rng.uniform(0.0, 3.0, 6) if "coulomb" in changes and k % 2 else np.zeros(6)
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
    params = _params(**_HEAVY, coulomb=_COULOMB)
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
def test_no_coulomb_friction_in_the_parameters_means_no_tanh(name):
    """The parameter check: PGK-A has no Coulomb friction, so its Functions hold no tanh and ignore the
    ``coulomb`` input; one non-zero coefficient brings the six tanh back. The reference always has them."""
    paper, rough = dynamics_functions(_params()), dynamics_functions(_params(coulomb=(0, 0, 0, 0.3, 0, 0)))
    assert _op_count(paper[name], ca.OP_TANH) == 0
    assert _op_count(rough[name], ca.OP_TANH) == 6
    assert not coulomb_is_modelled(paper)
    assert coulomb_is_modelled(rough)
    assert coulomb_is_modelled(lagrange_functions(_params()))
    assert paper[name].n_instructions() < rough[name].n_instructions()


def test_robot_without_coulomb_friction_rejects_a_coulomb_value(robot):
    pose, vel, acc = random_states(robot, 2, seed=28)
    assert not robot.models_coulomb
    Qm = robot.inverse_dynamics(pose, vel, acc, coulomb=np.zeros(6))       # zero is the model itself
    np.testing.assert_array_equal(Qm, robot.inverse_dynamics(pose, vel, acc))
    message = r"coulomb = \[0.0, 0.0, 0.5, 0.0, 0.0, 0.0\] N, but robot 'PGK-A' is modelled without Coulomb friction"
    for call, third in ((robot.inverse_dynamics, acc), (robot.forward_dynamics, Qm)):
        with pytest.raises(ValueError, match=message):
            call(pose, vel, third, coulomb=[0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    assert Robot(robot.params, dynamics=lagrange_functions).models_coulomb


@pytest.mark.parametrize("leg", range(6))
def test_coulomb_coefficients_stay_tunable_when_modelled(leg):
    """With Coulomb friction in the parameter set, each coefficient is a tunable input: the motor forces
    change by exactly ``coulomb tanh(q_dot / v_s)`` on that leg and nowhere else, from zero upward."""
    robot = Robot(_params(coulomb=_COULOMB))
    pose, vel, acc = random_states(robot, 5, seed=24)
    coul = np.zeros(6)
    coul[leg] = 1.7
    _, q_dot = robot.actuators(pose, vel)
    base = robot.inverse_dynamics(pose, vel, acc, coulomb=np.zeros(6))
    change = robot.inverse_dynamics(pose, vel, acc, coulomb=coul) - base
    expected = coul * np.tanh(q_dot / robot.params.smoothing_velocity)
    np.testing.assert_allclose(change, expected, rtol=0, atol=1e-12 * np.abs(base).max())
    assert np.abs(change[:, leg]).min() > 0.1   # the states really move the slider
    np.testing.assert_allclose(robot.forward_dynamics(pose, vel, base + change, coulomb=coul), acc,
                               rtol=0, atol=1e-9 * np.abs(acc).max())


def test_directional_derivatives_match_lagrange_including_the_coulomb_coefficients():
    """``jtimes`` (the FMUs' directional derivatives) in pose, velocity and the Coulomb coefficients; at
    ``coulomb = 0`` the derivative in ``coulomb_i`` is ``tanh(q_dot_i / v_s)``, not zero."""
    params = _params(coulomb=_COULOMB)
    x = {n: ca.SX.sym(n, 6) for n in ("pose", "vel", "acc", "coul", "dpose", "dvel", "dcoul")}

    def jvp(fns):
        Qm = fns["inverse_dynamics"](x["pose"], x["vel"], x["acc"], params.payload_mass, np.full(6, 2.0), x["coul"])
        d = ca.jtimes(Qm, ca.vertcat(x["pose"], x["vel"], x["coul"]),
                      ca.vertcat(x["dpose"], x["dvel"], x["dcoul"]))
        return ca.Function("jvp", [x[n] for n in ("pose", "vel", "acc", "coul", "dpose", "dvel", "dcoul")], [d])

    f_ne, f_lag = jvp(dynamics_functions(params)), jvp(lagrange_functions(params))
    robot = Robot(params)
    pose, vel, acc = random_states(robot, 4, seed=25)
    rng = np.random.default_rng(26)
    for k in range(4):
        coul = np.zeros(6) if k % 2 else np.array(_COULOMB)
        dp, dv, dc = rng.normal(size=6) * 0.01, rng.normal(size=6) * 0.1, rng.normal(size=6)
        a = np.array(f_ne(pose[k], vel[k], acc[k], coul, dp, dv, dc)).ravel()
        b = np.array(f_lag(pose[k], vel[k], acc[k], coul, dp, dv, dc)).ravel()
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * np.abs(b).max())
        assert np.abs(b).max() > 1.0
        _, q_dot = robot.actuators(pose[k], vel[k])
        d_coul = np.array(f_ne(pose[k], vel[k], acc[k], coul, np.zeros(6), np.zeros(6), dc)).ravel()
        np.testing.assert_allclose(d_coul, dc * np.tanh(q_dot / params.smoothing_velocity), rtol=1e-12, atol=1e-12)


def test_fmu_pins_coulomb_at_zero_without_coulomb_friction():
    with instance(built("PGK6_InverseDynamics", 2)) as (fmu, md, log):
        variables = {v.name: v for v in md.modelVariables}
        assert float(variables["coulomb_4"].max) == 0.0
        with pytest.raises(FMICallException):
            init(fmu, md, setup=lambda f: set_real(f, md, vrs(md, ["coulomb_4"]), [0.5]))
    assert "coulomb_4 = 0.5 is outside its range" in log.text()


def test_fmu_tunes_coulomb_when_modelled():
    """``coulomb_i`` of PGK6_InverseDynamics built for a robot with Coulomb friction, set at initialization."""
    robot = Robot(_params(coulomb=_COULOMB))
    coul = np.array([0.0, 1.2, 0.0, 0.0, 2.0, 0.0])
    pose, vel, acc = random_states(robot, 6, seed=27)
    expected = robot.inverse_dynamics(pose, vel, acc, coulomb=coul)
    assert np.abs(expected - robot.inverse_dynamics(pose, vel, acc)).max() > 0.1
    with instance(build_fmu(inverse_dynamics_model(robot), 2)) as (fmu, md, _):
        init(fmu, md, setup=lambda f: set_real(f, md, vrs(md, _COULOMB_VARS), coul))
        got = []
        for k in range(pose.shape[0]):
            set_real(fmu, md, vrs(md, _INPUTS), np.concatenate([pose[k], vel[k], acc[k]]))
            got.append(get_real(fmu, md, vrs(md, _QM)))
    np.testing.assert_allclose(np.array(got), expected, rtol=1e-12, atol=1e-12 * np.abs(expected).max())
