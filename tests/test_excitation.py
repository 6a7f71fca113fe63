"""Identification-grade excitation: the regressor that is linear in the parameters, its base columns, the Fourier
series, and the designs (optimised and multisine) within their limits."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.identification.excitation import (ExcitationLimits, design_excitation, excitation_margins,
                                             excitation_trajectory, quintic_transfer, random_multisine)
from symbolic.evaluation import interpreted
from symbolic.pgk6 import Robot, paper_trajectories
from symbolic.pgk6.excitation import (PARAMETER_GROUPS, PARAMETER_NAMES, BaseRegressor, FourierExcitation,
                                      condition_number, parameter_vector)


@pytest.fixture(scope="module")
def regressor(robot):
    return BaseRegressor(robot.params)


def _samples(robot, n, seed=1):
    rng = np.random.default_rng(seed)
    pose = robot.params.home_pose + rng.uniform(-1, 1, (n, 6)) * [0.03, 0.03, 0.03, 0.1, 0.1, 0.1]
    return pose, rng.uniform(-1, 1, (n, 6)) * 0.3, rng.uniform(-1, 1, (n, 6)) * 2.0


def test_regressor_times_the_parameters_is_the_inverse_dynamics(robot, regressor):
    """Y theta = Qm: the Lagrangian written linear in theta (inertia about the origin) and the robot's model agree."""
    pose, vel, acc = _samples(robot, 40)
    Q = regressor.regressor(pose, vel, acc) @ parameter_vector(robot.params)
    np.testing.assert_allclose(Q, robot.inverse_dynamics(pose, vel, acc), rtol=0, atol=1e-9)


def test_regressor_holds_with_com_offset_rods_friction_and_another_payload(robot):
    """Every parameter group enters: a COM offset (first moments and the parallel-axis inertia), rods, friction."""
    params = robot.params.with_changes(platform_com=[0.01, -0.02, 0.015], rod_masses=[0.3] * 6,
                                       viscous=[2.0, 1.0, 3.0, 0.5, 1.5, 2.5], coulomb=[1.0] * 6,
                                       platform_inertia=[[0.06, 0.004, -0.002], [0.004, 0.07, 0.001],
                                                         [-0.002, 0.001, 0.12]])
    other = Robot(params, evaluator=interpreted)
    reg = BaseRegressor(params, evaluator=interpreted, groups=tuple(PARAMETER_GROUPS))
    pose, vel, acc = _samples(robot, 6)
    for mp in (0.0, 4.5):
        Q = reg.regressor(pose, vel, acc) @ parameter_vector(params, payload_mass=mp)
        np.testing.assert_allclose(Q, other.inverse_dynamics(pose, vel, acc, payload_mass=mp), rtol=0, atol=1e-9)


def test_regressor_is_the_jacobian_of_the_forces_by_finite_differences(robot):
    """Y[:, k] = dQm/dtheta_k: a finite change of one parameter moves Qm by Y[:, k] times it (linearity)."""
    reg = BaseRegressor(robot.params, evaluator=interpreted)
    pose, vel, acc = _samples(robot, 3)
    Y = reg.regressor(pose, vel, acc)
    mass = PARAMETER_NAMES.index("M")
    heavier = Robot(robot.params.with_changes(payload_mass=robot.params.payload_mass + 1.5), evaluator=interpreted)
    dQ = heavier.inverse_dynamics(pose, vel, acc) - robot.inverse_dynamics(pose, vel, acc)
    np.testing.assert_allclose(dQ, 1.5 * Y[:, :, mass], rtol=1e-9, atol=1e-9)


def test_base_columns_are_the_identified_groups_and_dependence_shows_in_the_condition(robot):
    """The default groups (no rods) are all independent over random motion; a duplicated column or a zero column
    makes the observation matrix singular for :func:`condition_number`."""
    reg = BaseRegressor(robot.params, evaluator=interpreted, samples=30)
    assert reg.base_names == tuple(n for n in PARAMETER_NAMES if not n.startswith("m_rod"))
    with pytest.raises(ValueError, match="groups must be a non-empty subset"):
        BaseRegressor(robot.params, groups=("platform", "wheels"))
    W = np.random.default_rng(0).normal(size=(50, 3))
    assert condition_number(np.column_stack([W, W[:, 0]])) > 1e12
    assert condition_number(np.column_stack([W, np.zeros(50)])) == float("inf")


def test_fourier_series_starts_at_rest_and_its_derivatives_are_analytic():
    rng = np.random.default_rng(3)
    free = rng.normal(size=FourierExcitation.n_free(5)) * 0.02
    ex = FourierExcitation.from_free(8.0, [0.0, 0.0, 0.55, 0.0, 0.0, 0.0], free, harmonics=5)
    np.testing.assert_allclose(ex.free, free, rtol=0, atol=1e-15)        # the free coordinates round-trip
    t = np.linspace(0.0, 8.0, 801)
    pose, vel, acc = ex.evaluate(t)
    for k in (0, -1):                                                    # at rest at the centre, both ends
        np.testing.assert_allclose(pose[k], ex.centre, rtol=0, atol=1e-14)
        np.testing.assert_allclose(vel[k], 0, atol=1e-14)
        np.testing.assert_allclose(acc[k], 0, atol=1e-13)
    dt = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(pose, dt, axis=0)[2:-2], vel[2:-2], rtol=0, atol=2e-4 * np.abs(vel).max())
    np.testing.assert_allclose(np.gradient(vel, dt, axis=0)[2:-2], acc[2:-2], rtol=0, atol=2e-4 * np.abs(acc).max())
    back = FourierExcitation.from_dict(ex.to_dict())
    np.testing.assert_array_equal(back.a, ex.a)
    with pytest.raises(ValueError, match="free must have 12 \\(harmonics - 1\\) = 48 values, got 3"):
        FourierExcitation.from_free(8.0, np.zeros(6), [1.0, 2.0, 3.0], harmonics=5)
    with pytest.raises(ValueError, match="harmonics must be >= 2"):
        FourierExcitation.from_free(8.0, np.zeros(6), [], harmonics=1)


def test_quintic_transfer_is_rest_to_rest():
    p, v, a = quintic_transfer(np.zeros(6), np.ones(6), 2.0, [0.0, 1.0, 2.0])
    np.testing.assert_allclose(p[[0, 2]], [np.zeros(6), np.ones(6)], atol=0)
    np.testing.assert_allclose(v[[0, 2]], 0, atol=1e-15)
    np.testing.assert_allclose(a[[0, 2]], 0, atol=1e-15)
    np.testing.assert_allclose(p[1], 0.5, atol=1e-15)


@pytest.fixture(scope="module")
def designs(robot, regressor):
    kw = dict(segments=2, period=5.0, harmonics=4, seed=2, regressor=regressor, transfer_time=1.0)
    return random_multisine(robot, **kw), design_excitation(robot, max_iter=8, rounds=1, **kw)


def test_designs_stay_inside_every_limit(robot, designs):
    """On a grid finer than any used in the design, every sample is inside every limit, and the joined trajectory is
    in the workspace and continuous."""
    for d in designs:
        assert min(d.min_margins.values()) >= 0.0, d.min_margins
        for ex in d.segments:
            t = ex.period * np.arange(4001) / 4000
            m = excitation_margins(robot, *ex.evaluate(t), d.limits, ex.centre)
            assert min(float(np.min(v)) for v in m.values()) >= 0.0
        tr = excitation_trajectory(robot, d, "x")
        assert tr.t.size == int(round(d.duration / 0.01)) + 1
        np.testing.assert_allclose(tr.pose[[0, -1]], [robot.params.home_pose] * 2, atol=1e-12)
        step = np.abs(np.diff(tr.pose, axis=0)).max(axis=0)                 # no jump between pieces
        assert np.all(step <= 0.01 * np.asarray(d.limits.max_velocity) * 1.001), step


def test_optimised_design_conditions_better_than_its_multisine_start(designs):
    multisine, optimised = designs
    assert optimised.condition < multisine.condition
    assert all(c < 1e3 for c in optimised.segment_conditions)


def test_a_design_round_trips_through_its_dict(designs):
    from cosim.identification.excitation import ExcitationDesign

    d = designs[1]
    back = ExcitationDesign.from_dict(d.to_dict())
    assert back.condition == d.condition and back.limits == d.limits
    for a, b in zip(back.segments, d.segments):
        np.testing.assert_array_equal(a.b, b.b)


def test_bad_design_arguments_are_clear_errors(robot, regressor):
    with pytest.raises(ValueError, match="segments must be an int >= 1, got 0"):
        design_excitation(robot, segments=0, regressor=regressor)
    with pytest.raises(ValueError, match="harmonics must be an int >= 2, got 1"):
        random_multisine(robot, harmonics=1, regressor=regressor)
    with pytest.raises(ValueError, match="centres must have shape \\(segments, 6\\) = \\(2, 6\\)"):
        random_multisine(robot, segments=2, centres=np.zeros((3, 6)), regressor=regressor)
    with pytest.raises(ValueError, match="centre 1 of the excitation, .* is outside the workspace: leg"):
        random_multisine(robot, segments=1, centres=[[0, 0, 2.0, 0, 0, 0]], regressor=regressor)
    with pytest.raises(ValueError, match=r"the move to centre 2 .* needs transfer_time >= 0.439 s to stay within "
                                         r"the velocity and acceleration limits, got 0.1 s"):
        random_multisine(robot, segments=3, transfer_time=0.1, regressor=regressor)
    with pytest.raises(ValueError, match=r"box must be 6 finite values > 0"):
        ExcitationLimits(box=(0.1, 0.1))
    with pytest.raises(ValueError, match="max_condition must be > 1 or None, got 0.5"):
        ExcitationLimits(max_condition=0.5)


def test_the_paper_trajectory_is_poorly_conditioned_for_identification(robot, regressor, designs):
    """One closed path at one height excites the parameters unevenly: its observation matrix is worse
    conditioned than a designed excitation's."""
    tr = paper_trajectories(robot)[2]
    assert regressor.condition(tr.pose[::20], tr.vel[::20], tr.acc[::20]) > 2 * designs[1].condition
