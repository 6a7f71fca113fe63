"""Physics of the 2-axis PAM arm (symbolic/pam2/): muscle law, equilibrium, symmetry, energy, integration, errors."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from symbolic.pam2 import (PARAMETER_NAMES, STATE_NAMES, PAMArm, PAMParameterError, default_parameters_path,
                           load_parameters)


@pytest.fixture(scope="module")
def arm() -> PAMArm:
    return PAMArm.default()


@pytest.fixture(scope="module")
def free_arm(arm) -> PAMArm:
    """The arm without the contact pad (the only left-right asymmetric part)."""
    return PAMArm(arm.params.with_changes(contact_stiffness=0.0))


def _random_states(arm, n, seed=0):
    rng = np.random.default_rng(seed)
    p_s = arm.params.valve["supply_pressure"]
    x = np.column_stack([
        rng.uniform(-0.4, 0.4, (n, 2)), rng.uniform(-2.0, 2.0, (n, 2)),
        rng.uniform(0.05, 0.95, (n, 4)) * p_s, rng.uniform(-1.0, 1.0, (n, 2)),
    ])
    u = rng.uniform(0.0, 10.0, (n, 2))
    return x, u


def _mirror(x):
    """Mirror about the vertical: angles and rates flip sign, agonist and antagonist swap, z flips."""
    return np.array([-x[0], -x[1], -x[2], -x[3], x[5], x[4], x[7], x[6], -x[8], -x[9]])


# ------------------------------------------------------------------------------------- muscle law


def test_muscle_force_matches_the_datasheet_figures_it_was_fitted_to(arm):
    f = arm.functions["muscle_force"]
    p = arm.parameter_vector
    # MAS-10: theoretical force 630 N at 6 bar and zero contraction; no force at 25 % contraction
    assert float(f(6e5, 0.0, p)) == pytest.approx(630.0, rel=2e-4)
    assert float(f(6e5, 0.25, p)) < 0.1
    # force grows with pressure and falls with contraction (Tondu-Lopez, within the valid range)
    eps = np.linspace(0.0, 0.2, 9)
    forces = np.array([[float(f(pr, e, p)) for e in eps] for pr in (1e5, 3e5, 5e5)])
    assert np.all(np.diff(forces, axis=0) > 0)
    assert np.all(np.diff(forces, axis=1) < 0)
    # and is proportional to the pressure (the law is linear in p away from the smooth max)
    assert forces[2] / forces[0] == pytest.approx(np.full(9, 5.0), rel=1e-4)


def test_muscles_only_pull(arm):
    f = arm.functions["muscle_force"]
    p = arm.parameter_vector
    for eps in (0.26, 0.3, 0.4, 0.5):
        assert 0.0 <= float(f(5e5, eps, p)) < 0.1


# ------------------------------------------------------------------------------------- equilibrium


def test_static_equilibrium_at_neutral_voltages(arm):
    x0 = arm.rest_state()
    xdot = np.asarray(arm.functions["ode"](x0, [5.0, 5.0], arm.parameter_vector)).ravel()
    np.testing.assert_allclose(xdot, 0.0, atol=1e-12)
    assert float(arm.functions["outputs"](x0, [5.0, 5.0], arm.parameter_vector)[2]) == pytest.approx(0.0, abs=1e-12)
    # stable: the mechanical and pressure states decay (the Dahl states are neutral at rest)
    x, u = ca.SX.sym("x", 10), ca.SX.sym("u", 2)
    jac = ca.Function("J", [x, u], [ca.jacobian(arm.functions["ode"](x, u, arm.parameter_vector), x)])
    a = np.asarray(jac(x0, [5.0, 5.0]))[:8, :8]
    assert np.max(np.linalg.eigvals(a).real) < -0.1
    # and a displaced arm returns to it (exactly without hysteresis; the Dahl elements keep a
    # rest offset of the order of T_h / joint stiffness)
    start = x0.copy()
    start[:4] = [0.2, -0.3, 0.0, 1.0]
    plain = PAMArm(arm.params.with_changes(joints_hysteresis_torque_1=0.0, joints_hysteresis_torque_2=0.0))
    sim = plain.simulate(np.full((300, 2), 5.0), 0.1, x0=start)
    np.testing.assert_allclose(sim.x_end[:4], 0.0, atol=1e-6)
    sim = arm.simulate(np.full((300, 2), 5.0), 0.1, x0=start)
    np.testing.assert_allclose(sim.x_end[:4], 0.0, atol=0.02)


def test_equilibrium_solver_balances_the_torques_and_is_monotone(arm):
    p = arm.parameter_vector
    q1 = []
    for u1 in (4.4, 4.8, 5.2, 5.6):
        xe = arm.equilibrium([u1, 5.0])
        np.testing.assert_allclose(np.asarray(arm.functions["ode"](xe, [u1, 5.0], p)).ravel(), 0.0, atol=1e-8)
        q1.append(xe[0])
    assert np.all(np.diff(q1) > 0)  # more agonist voltage, more joint angle
    # the simulated step response settles on the static solution
    xe = arm.equilibrium([5.5, 4.6])
    sim = arm.simulate(np.tile([5.5, 4.6], (400, 1)), 0.1)
    np.testing.assert_allclose(sim.x_end[:2], xe[:2], atol=0.02)  # Dahl hysteresis leaves a small offset


# ------------------------------------------------------------------------------------- symmetry


def test_antagonistic_symmetry_of_the_equations(free_arm):
    ode = free_arm.functions["ode"]
    p = free_arm.parameter_vector
    x, u = _random_states(free_arm, 20, seed=1)
    for xi, ui in zip(x, u):
        lhs = np.asarray(ode(_mirror(xi), 10.0 - ui, p)).ravel()
        rhs = _mirror(np.asarray(ode(xi, ui, p)).ravel())
        np.testing.assert_allclose(lhs, rhs, rtol=1e-9, atol=1e-9 * np.abs(rhs).max())


def test_antagonistic_symmetry_of_a_simulation(free_arm):
    rng = np.random.default_rng(4)
    d = np.repeat(rng.uniform(-0.6, 0.6, (20, 2)), 10, axis=0)
    a = free_arm.simulate(5.0 + d, 0.1)
    b = free_arm.simulate(5.0 - d, 0.1)
    assert np.abs(a.x[:, 0]).max() > 0.05
    np.testing.assert_allclose(b.x, np.array([_mirror(x) for x in a.x]), atol=1e-9)


def test_the_pad_breaks_the_symmetry_only_on_its_side(arm):
    p = arm.parameter_vector
    out = arm.functions["outputs"]
    right = arm.equilibrium([5.6, 5.5])
    left = arm.equilibrium([4.4, 4.5])
    assert float(out(right, [5.6, 5.5], p)[2]) > 0.1
    assert float(out(left, [4.4, 4.5], p)[2]) == pytest.approx(0.0, abs=1e-9)


# ------------------------------------------------------------------------------------- energy and power


def test_power_balance_at_random_states(arm):
    """d(T + V)/dt along the ODE equals the sum of the external powers (checks M, Coriolis, gravity)."""
    x, u, p = ca.SX.sym("x", 10), ca.SX.sym("u", 2), ca.SX.sym("p", len(PARAMETER_NAMES))
    t_, v_ = arm.functions["energy"](x, p)
    e_dot = ca.jacobian(t_ + v_, x) @ arm.functions["ode"](x, u, p)
    powers = arm.functions["power"](x, u, p)
    check = ca.Function("check", [x, u, p], [e_dot, sum(powers), powers[3]])
    xs, us = _random_states(arm, 50, seed=2)
    for xi, ui in zip(xs, us):
        lhs, rhs, p_visc = (float(v) for v in check(xi, ui, arm.parameter_vector))
        assert lhs == pytest.approx(rhs, rel=1e-9, abs=1e-9)
        assert p_visc <= 0.0


def test_energy_change_equals_the_work_along_a_trajectory(arm):
    """Integrate the work W' = sum(P) beside the state: E(x) - W stays constant."""
    x, u, p, w = ca.SX.sym("x", 10), ca.SX.sym("u", 2), ca.SX.sym("p", len(PARAMETER_NAMES)), ca.SX.sym("w")
    f = ca.Function("f", [ca.vertcat(x, w), u, p],
                    [ca.vertcat(arm.functions["ode"](x, u, p), sum(arm.functions["power"](x, u, p)))])
    h = 1e-3
    z = ca.SX.sym("z", 11)
    k1 = f(z, u, p)
    k2 = f(z + h / 2 * k1, u, p)
    k3 = f(z + h / 2 * k2, u, p)
    k4 = f(z + h * k3, u, p)
    step = ca.Function("step", [z, u, p], [z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    rng = np.random.default_rng(7)
    uu = np.repeat(rng.uniform(4.4, 5.6, (8, 2)), 250, axis=0)
    pv = arm.parameter_vector
    traj = np.asarray(step.mapaccum(len(uu))(np.append(arm.rest_state(), 0.0), uu.T, np.tile(pv[:, None], len(uu))))
    energy = ca.Function("E", [x, p], [sum(arm.functions["energy"](x, p))]).map(len(uu))
    e = np.asarray(energy(traj[:10], np.tile(pv[:, None], len(uu)))).ravel()
    e0 = float(sum(arm.functions["energy"](arm.rest_state(), pv)))
    swing = np.abs(e - e0).max()
    assert swing > 1e-3
    np.testing.assert_allclose(e - e0, traj[10], atol=1e-6 * swing)


def test_gravity_potential_and_kinetic_energy_laws(arm):
    p = arm.parameter_vector
    lk = arm.params.links
    m1, m2 = lk["mass"]
    l1 = lk["length"][0]
    c1, c2 = lk["com"]
    x = arm.rest_state()
    _, v_rest = (float(v) for v in arm.functions["energy"](x, p))
    assert v_rest == pytest.approx(-lk["gravity"] * (m1 * c1 + m2 * (l1 + c2)), rel=1e-12)
    x[0] = np.pi / 2  # link 1 horizontal, link 2 continues it
    x[2] = 1.5
    t_, v_ = (float(v) for v in arm.functions["energy"](x, p))
    assert v_ == pytest.approx(0.0, abs=1e-12)
    inertia = lk["inertia"][0] + m1 * c1 ** 2 + lk["inertia"][1] + m2 * (l1 + c2) ** 2
    assert t_ == pytest.approx(0.5 * inertia * 1.5 ** 2, rel=1e-12)


# ------------------------------------------------------------------------------------- hysteresis


def _loop_width(arm):
    """Angle of joint 1 at 5 V on the rising minus the falling branch of a slow voltage cycle."""
    t = np.arange(0, 160, 0.1)
    tri = 5.0 + 0.6 * (2 * np.abs(((t / 80.0) % 1.0) - 0.5) * 2 - 1)  # 4.4 -> 5.6 -> 4.4 V in 80 s
    u = np.column_stack([tri, np.full_like(t, 4.6)])
    sim = arm.simulate(u, 0.1)
    second = t >= 80
    up = second & (np.gradient(tri) > 0) & (np.abs(tri - 5.0) < 0.2)
    down = second & (np.gradient(tri) < 0) & (np.abs(tri - 5.0) < 0.2)
    return np.interp(5.0, tri[up], sim.x[up, 0]) - np.interp(5.0, tri[down][::-1], sim.x[down, 0][::-1])


def test_hysteresis_opens_a_loop_and_switching_it_off_closes_it(arm):
    with_h = _loop_width(arm)
    without = _loop_width(PAMArm(arm.params.with_changes(joints_hysteresis_torque_1=0.0,
                                                         joints_hysteresis_torque_2=0.0)))
    # rate-independent: the Dahl loop stays open on a slow cycle, the viscous lag nearly closes
    assert abs(with_h) > 0.015
    assert abs(without) < 0.15 * abs(with_h)


# ------------------------------------------------------------------------------------- integration


def test_rk4_simulation_matches_a_tight_reference_integrator(arm):
    rng = np.random.default_rng(3)
    u = np.repeat(rng.uniform(4.4, 5.6, (8, 2)), 10, axis=0)
    h = 0.1
    ode, p = arm.functions["ode"], arm.parameter_vector
    x = arm.rest_state()
    ref = [x]
    for k in range(len(u)):
        sol = solve_ivp(lambda _t, s: np.asarray(ode(s, u[k], p)).ravel(), (0, h), x, method="DOP853",
                        rtol=1e-12, atol=1e-12)
        x = sol.y[:, -1]
        ref.append(x)
    ref = np.array(ref)
    errors = []
    for substeps in (20, 200):
        sim = arm.simulate(u, h, substeps=substeps)
        errors.append(np.abs(np.vstack([sim.x, sim.x_end])[:, :4] - ref[:, :4]).max())
    assert errors[1] < 1e-7
    assert errors[0] / errors[1] > 100  # converges at (nearly) fourth order


def test_time_is_computed_and_outputs_are_aligned(arm):
    sim = arm.simulate(np.full((7, 2), 5.0), 0.1, t0=2.0)
    np.testing.assert_array_equal(sim.t, 2.0 + 0.1 * np.arange(7))
    np.testing.assert_allclose(sim.y[:, :2], sim.x[:, :2])
    np.testing.assert_allclose(sim.y[:, 3:], sim.x[:, 4:8])


# ------------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("bad, match", [
    (10.5, r"u\[3, 0\] \(u_1\) = 10.5 V is outside the valve range \[0.0, 10.0\] V"),
    (-0.1, r"u\[3, 0\] \(u_1\) = -0.1 V is outside"),
    (np.nan, r"u\[3, 0\] \(u_1\) must be finite"),
])
def test_voltages_outside_the_valve_range_are_rejected(arm, bad, match):
    u = np.full((5, 2), 5.0)
    u[3, 0] = bad
    with pytest.raises(ValueError, match=match):
        arm.simulate(u, 0.1)


def test_bad_simulation_arguments(arm):
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        arm.simulate(np.full((5, 3), 5.0), 0.1)
    with pytest.raises(ValueError, match="dt must be a positive"):
        arm.simulate(np.full((5, 2), 5.0), 0.0)
    with pytest.raises(ValueError, match="x0 must be 10 finite states"):
        arm.simulate(np.full((5, 2), 5.0), 0.1, x0=np.zeros(9))
    with pytest.raises(ValueError, match="substeps must be an integer >= 1"):
        arm.simulate(np.full((5, 2), 5.0), 0.1, substeps=0)
    with pytest.raises(ValueError, match=r"outside the valve range"):
        arm.equilibrium([11.0, 5.0])


# ------------------------------------------------------------------------------------- parameter files


def _write(tmp_path, text):
    path = tmp_path / "arm.toml"
    path.write_text(text)
    return path


def _edited(old, new):
    text = default_parameters_path().read_text()
    assert old in text
    return text.replace(old, new, 1)


def test_default_file_round_trips_and_documents_every_value():
    params = load_parameters()
    assert params.name == "PAM2-A"
    assert params.vector().shape == (len(PARAMETER_NAMES),)
    # every value line of the shipped file states its source
    for line in default_parameters_path().read_text().splitlines():
        if "=" in line and not line.startswith(("#", "name", "description")) and not line.startswith(" "):
            assert any(tag in line for tag in ("[seed 001]", "[datasheet]", "[fitted]", "[assumption]")) or \
                "gravity" in line, line
    same = PAMArm.from_toml(default_parameters_path())
    np.testing.assert_array_equal(same.parameter_vector, params.vector())


@pytest.mark.parametrize("old, new, match", [
    ("mass = [0.80, 0.50]", "mass = [0.80, -0.50]", r"links.mass must be > 0.0 kg, got \[0.8, -0.5\]"),
    ("mass = [0.80, 0.50]", "mass = [0.80]", r"links.mass must have shape \(2,\)"),
    ("time_constant = 0.08", "time_constant = 0.0", r"valve.time_constant must be > 0.0 s, got 0.0"),
    ("neutral_voltage = 5.0", "neutral_voltage = 12.0", r"valve.neutral_voltage must lie in"),
    ("braid_angle = 0.357086", "braid_angle = 1.2", r"muscle.braid_angle must be below the neutral angle"),
    ("stiffness = 200.0", "stiffness = \"soft\"", r"contact.stiffness must be numeric, got 'soft'"),
    ("stiffness = 200.0", "stiffnes = 200.0", r"unknown key\(s\) \['stiffnes'\] in \[contact\]"),
    ("[contact]", "[contacts]", r"unknown section"),
])
def test_bad_parameter_files_name_the_key_and_value(tmp_path, old, new, match):
    with pytest.raises(PAMParameterError, match=match):
        load_parameters(_write(tmp_path, _edited(old, new)))


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="PAM parameter file not found"):
        load_parameters(tmp_path / "nope.toml")
    with pytest.raises(PAMParameterError, match="not valid TOML"):
        load_parameters(_write(tmp_path, "[valve\nsupply = "))
    with pytest.raises(PAMParameterError, match=r"missing key valve.time_constant"):
        load_parameters(_write(tmp_path, _edited("time_constant = 0.08", "")))


def test_with_changes_validates_and_rejects_unknown_names(arm):
    changed = arm.params.with_changes(contact_stiffness=50.0, joints_viscous_2=0.7)
    assert changed.contact["stiffness"] == 50.0 and changed.joints["viscous"][1] == 0.7
    assert arm.params.contact["stiffness"] == 200.0  # the original is untouched
    with pytest.raises(ValueError, match="read-only"):
        arm.params.joints["viscous"][0] = 3.0
    with pytest.raises(PAMParameterError, match="unknown PAM parameter 'contact_stifness'"):
        arm.params.with_changes(contact_stifness=1.0)
    with pytest.raises(PAMParameterError, match=r"links.mass must be > 0.0 kg"):
        arm.params.with_changes(links_mass_1=0.0)


def test_named_functions_have_named_ports(arm):
    ode = arm.functions["ode"]
    assert ode.name_in() == ["x", "u", "p"] and ode.name_out() == ["xdot"]
    assert ode.size_in(0) == (len(STATE_NAMES), 1)
    assert arm.functions["outputs"].name_out() == ["y"]
    assert arm.functions["outputs"].size_out(0) == (7, 1)
    assert isinstance(arm.functions["ode"].sx_in(0), ca.SX)


def test_docstring_examples_run():
    import doctest

    import cosim.identification.prbs
    import symbolic.pam2.arm
    import symbolic.pam2.model
    import symbolic.pam2.parameters

    for module in (symbolic.pam2.parameters, symbolic.pam2.model, symbolic.pam2.arm, cosim.identification.prbs):
        failed, attempted = doctest.testmod(module)
        assert failed == 0 and attempted > 0, module.__name__
