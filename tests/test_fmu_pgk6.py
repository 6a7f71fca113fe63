"""The 6-PGK FMUs against the Python robot model: inverse dynamics, plant trajectory, laws, bad input."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from _fmu_helpers import built, description, get_real, init, instance, reference_beside, set_int, set_real, vrs
from fmus.models.pgk6 import POSE_SIGNALS

VERSIONS = [2, 3]
POSE = [f"pose_{n}" for n in POSE_SIGNALS]
VEL = [f"vel_{n}" for n in POSE_SIGNALS]
ACC = [f"acc_{n}" for n in POSE_SIGNALS]
QM = [f"Qm_{i}" for i in range(1, 7)]
Q = [f"q_{i}" for i in range(1, 7)]
QD = [f"q_dot_{i}" for i in range(1, 7)]


@functools.lru_cache(maxsize=None)
def robot():
    from symbolic.pgk6 import Robot

    return Robot.default()


@functools.lru_cache(maxsize=None)
def trajectories():
    from symbolic.pgk6.trajectories import paper_trajectories

    return paper_trajectories(robot())


@pytest.mark.parametrize("name", ["PGK6_Plant", "PGK6_InverseDynamics"])
@pytest.mark.parametrize("version", VERSIONS)
def test_pgk6_fmus_validate_clean(name, version):
    assert validate_fmu(str(built(name, version))) == []


@pytest.mark.parametrize("version", VERSIONS)
def test_declared_dependencies_match_the_physics(version):
    plant = description(built("PGK6_Plant", version))
    deps = {u.variable.name: {d.name for d in (u.dependencies or [])} for u in plant.outputs}
    assert deps["q_3"] == set(POSE)                       # q depends on the pose only (eq. 1)
    assert not any(set(QM) & d for d in deps.values())   # no direct feedthrough of the forces
    der = {u.variable.name: {d.name for d in (u.dependencies or [])} for u in plant.derivatives}
    assert der["der(pose_X)"] == {"vel_X"} and set(QM) <= der["der(vel_Z)"]
    inv = description(built("PGK6_InverseDynamics", version))
    deps = {u.variable.name: {d.name for d in (u.dependencies or [])} for u in inv.outputs}
    assert set(ACC) <= deps["Qm_1"] and deps["q_1"] <= set(POSE)   # direct feedthrough, truthfully
    assert not any(v.derivative for v in inv.modelVariables)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("kind", ["cs", "me"])
def test_inverse_dynamics_matches_the_python_model(version, kind):
    tr = trajectories()[2]
    idx = np.arange(0, tr.t.size, 40)
    expected_qm = robot().inverse_dynamics(tr.pose[idx], tr.vel[idx], tr.acc[idx])
    expected_q = robot().ik(tr.pose[idx])
    with instance(built("PGK6_InverseDynamics", version), kind=kind) as (fmu, md, _):
        init(fmu, md)
        in_vr, out_vr = vrs(md, POSE + VEL + ACC), vrs(md, QM + Q)
        got = []
        for k in idx:
            set_real(fmu, md, in_vr, np.concatenate([tr.pose[k], tr.vel[k], tr.acc[k]]))
            got.append(get_real(fmu, md, out_vr))
    got = np.array(got)
    scale = np.abs(expected_qm).max()
    np.testing.assert_allclose(got[:, :6], expected_qm, rtol=1e-9, atol=1e-9 * scale)
    np.testing.assert_allclose(got[:, 6:], expected_q, rtol=1e-9, atol=1e-12)


def _reference_plant(x0, qm_zoh, h):
    """A tight scipy solve of robot.forward_dynamics with the forces held over each step."""
    r = robot()
    xs = [np.asarray(x0, float)]
    for qm in qm_zoh:
        sol = solve_ivp(lambda _t, x, qm=qm: np.concatenate([x[6:], r.forward_dynamics(x[:6], x[6:], qm)]),
                        (0.0, h), xs[-1], method="DOP853", rtol=1e-12, atol=1e-13)
        xs.append(sol.y[:, -1])
    return np.array(xs)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("solver", ["rk4", "dopri5"])
def test_plant_trajectory_matches_a_tight_scipy_solution(version, solver):
    tr = trajectories()[0]
    n, h = 40, float(tr.t[1] - tr.t[0])
    x0 = np.concatenate([tr.pose[0], tr.vel[0]])
    ref = _reference_plant(x0, tr.Qm[:n], h)
    with instance(built("PGK6_Plant", version)) as (fmu, md, _):
        def setup(f):
            set_real(f, md, vrs(md, POSE + VEL), x0)
            if solver == "rk4":
                set_int(f, md, vrs(md, ["solver", "n_substeps"]), [1, 10])
            else:
                set_int(f, md, vrs(md, ["solver"]), [2])
                set_real(f, md, vrs(md, ["rel_tol", "abs_tol"]), [1e-11, 1e-12])
        init(fmu, md, setup=setup)
        x_vr, qm_vr = vrs(md, POSE + VEL), vrs(md, QM)
        got = [get_real(fmu, md, x_vr)]
        for k in range(n):
            set_real(fmu, md, qm_vr, tr.Qm[k])
            fmu.doStep(currentCommunicationPoint=tr.t[0] + k * h, communicationStepSize=h)
            got.append(get_real(fmu, md, x_vr))
    got = np.array(got)
    assert np.abs(ref[-1] - ref[0]).max() > 1e-3                      # the platform really moved
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9)


def _golden(name):
    return reference_beside(built(name, 2))


def _start_values(md) -> dict:
    return {v.name: float(v.start) for v in md.modelVariables if v.start is not None}


def test_golden_run_of_the_plant_is_the_robot_at_rest():
    """The start values hold the platform at its home pose: the standard golden run stands still."""
    cols, rows = _golden("PGK6_Plant")
    r = robot()
    start = _start_values(description(built("PGK6_Plant", 2)))
    qm = np.array([start[n] for n in QM])
    home = r.params.home_pose
    np.testing.assert_allclose(qm, r.inverse_dynamics(home, np.zeros(6), np.zeros(6)), rtol=1e-12)
    np.testing.assert_allclose(r.forward_dynamics(home, np.zeros(6), qm), np.zeros(6), atol=1e-9)
    np.testing.assert_allclose(rows[:, [cols.index(n) for n in POSE]], np.tile(home, (rows.shape[0], 1)),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(rows[:, [cols.index(n) for n in VEL]], 0.0, atol=1e-12)
    T, V = r.energy(home, np.zeros(6))
    np.testing.assert_allclose(rows[:, cols.index("energy")], T + V, rtol=1e-12)
    np.testing.assert_allclose(rows[:, [cols.index(n) for n in Q]], np.tile(r.ik(home), (rows.shape[0], 1)),
                               rtol=1e-12)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("kind", ["CoSimulation", "ModelExchange"])
def test_fmpy_simulate_on_defaults_shows_the_robot_at_rest(version, kind):
    """``fmpy simulate`` with nothing set: the default experiment keeps the platform at home (was a 0.11 m drift)."""
    path = built("PGK6_Plant", version)
    res = simulate_fmu(str(path), fmi_type=kind)
    ex = description(path).defaultExperiment
    assert res["time"][-1] == pytest.approx(float(ex.stopTime))
    home = robot().params.home_pose
    for name, h in zip(POSE, home):
        np.testing.assert_allclose(res[name], h, rtol=0, atol=1e-10, err_msg=name)
    for name in VEL:
        np.testing.assert_allclose(res[name], 0.0, atol=1e-9, err_msg=name)


def _off_equilibrium(version):
    """Start values with every motor force 2 % above the holding force, and a tight scipy solution from them."""
    path = built("PGK6_Plant", version)
    start = _start_values(description(path))
    qm = 1.02 * np.array([start[n] for n in QM])
    x0 = np.array([start[n] for n in POSE + VEL])
    r = robot()
    t = np.linspace(0.0, 0.2, 201)
    sol = solve_ivp(lambda _t, x: np.concatenate([x[6:], r.forward_dynamics(x[:6], x[6:], qm)]),
                    (t[0], t[-1]), x0, t_eval=t, method="DOP853", rtol=1e-12, atol=1e-13)
    return path, dict(zip(QM, qm)), t, sol.y.T


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("kind", ["CoSimulation", "ModelExchange"])
def test_fmpy_simulation_off_equilibrium_matches_the_robot_model(version, kind):
    path, forces, t, ref = _off_equilibrium(version)
    assert ref[-1, 2] - ref[0, 2] > 1e-3                                    # 2 % above the hold: it rises
    opts = dict(solver="CVode", relative_tolerance=1e-10) if kind == "ModelExchange" else {}
    start = dict(forces, **({} if kind == "ModelExchange" else {"n_substeps": 4}))
    res = simulate_fmu(str(path), fmi_type=kind, stop_time=0.2, output_interval=1e-3, start_values=start,
                       output=POSE + VEL + ["energy"], **opts)
    got = np.column_stack([np.interp(t, res["time"], res[n]) for n in POSE + VEL])
    np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9)
    T, V = robot().energy(ref[:, :6], ref[:, 6:])
    np.testing.assert_allclose(np.interp(t, res["time"], res["energy"]), T + V, rtol=1e-7)


@pytest.mark.parametrize("version", VERSIONS)
def test_power_balance_of_the_plant_outputs(version):
    """dE/dt = sum_i Qm_i q_dot_i - friction power: the energy output obeys the work of the motors."""
    with instance(built("PGK6_Plant", version)) as (fmu, md, _):
        init(fmu, md, setup=lambda f: set_int(f, md, vrs(md, ["n_substeps"]), [4]))
        qm_vr, qd_vr, e_vr = vrs(md, QM), vrs(md, QD), vrs(md, ["energy"])
        qm = get_real(fmu, md, qm_vr) * np.array([1.0, 1.01, 0.99, 1.0, 1.02, 0.98])
        set_real(fmu, md, qm_vr, qm)
        h, n = 1e-3, 150
        power, energy = [qm @ get_real(fmu, md, qd_vr)], [get_real(fmu, md, e_vr)[0]]
        for k in range(n):
            fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
            power.append(qm @ get_real(fmu, md, qd_vr))
            energy.append(get_real(fmu, md, e_vr)[0])
        work = np.trapezoid(power, dx=h)
        assert abs(work) > 1e-3
        assert energy[-1] - energy[0] == pytest.approx(work, rel=1e-5)
        # now with viscous friction: the same forces do more work than the energy gained
        fmu.reset()
        init(fmu, md, setup=lambda f: set_real(f, md, vrs(md, [f"viscous_{i}" for i in range(1, 7)]), [200.0] * 6))
        set_real(fmu, md, qm_vr, qm)
        power, energy = [0.0], [get_real(fmu, md, e_vr)[0]]
        for k in range(n):
            fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
            power.append(qm @ get_real(fmu, md, qd_vr))
            energy.append(get_real(fmu, md, e_vr)[0])
        assert energy[-1] - energy[0] < np.trapezoid(power, dx=h) - 1e-6


@pytest.mark.parametrize("version", VERSIONS)
def test_actuator_outputs_are_the_kinematics_of_the_pose(version):
    tr = trajectories()[1]
    with instance(built("PGK6_Plant", version)) as (fmu, md, _):
        init(fmu, md, setup=lambda f: set_real(f, md, vrs(md, POSE + VEL), np.concatenate([tr.pose[50], tr.vel[50]])))
        q, qd = robot().actuators(tr.pose[50], tr.vel[50])
        np.testing.assert_allclose(get_real(fmu, md, vrs(md, Q + QD)), np.concatenate([q, qd]), rtol=1e-10,
                                   atol=1e-13)


@pytest.mark.parametrize("version", VERSIONS)
def test_plant_directional_derivative_matches_finite_differences_of_the_robot(version):
    r = robot()
    pose = np.array([0.02, -0.01, 0.56, 0.05, -0.03, 0.02])
    vel = np.array([0.1, 0.0, -0.05, 0.2, 0.0, 0.1])
    qm = np.array([20.0, 25.0, 22.0, 24.0, 26.0, 21.0])
    with instance(built("PGK6_Plant", version)) as (fmu, md, _):
        init(fmu, md, setup=lambda f: set_real(f, md, vrs(md, POSE + VEL), np.concatenate([pose, vel])))
        set_real(fmu, md, vrs(md, QM), qm)
        unknowns = vrs(md, [f"der({n})" for n in VEL])
        dd = np.array(fmu.getDirectionalDerivative(unknowns, vrs(md, ["Qm_2"]), [1.0]))
        e = np.eye(6)[1] * 1e-4
        fd = (r.forward_dynamics(pose, vel, qm + e) - r.forward_dynamics(pose, vel, qm - e)) / 2e-4
        np.testing.assert_allclose(dd, fd, rtol=1e-6, atol=1e-8)
        dd = np.array(fmu.getDirectionalDerivative(unknowns, vrs(md, ["pose_Z"]), [1.0]))
        e = np.eye(6)[2] * 1e-6
        fd = (r.forward_dynamics(pose + e, vel, qm) - r.forward_dynamics(pose - e, vel, qm)) / 2e-6
        np.testing.assert_allclose(dd, fd, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("version", VERSIONS)
def test_pose_outside_the_workspace_is_an_error_naming_the_leg(version):
    far = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])          # beyond every rod's reach
    with instance(built("PGK6_InverseDynamics", version)) as (fmu, md, log):
        init(fmu, md)
        set_real(fmu, md, vrs(md, POSE), far)
        with pytest.raises(FMICallException) as err:
            get_real(fmu, md, vrs(md, QM))
        assert err.value.status == 3
        text = log.text()
        assert "pose outside the workspace" in text and "leg 1 b^2 - c = -" in text and "pose_Z = 2" in text
        fmu.reset()                                           # usable again after reset
        init(fmu, md)
        assert np.all(np.isfinite(get_real(fmu, md, vrs(md, QM))))
    with instance(built("PGK6_Plant", version)) as (fmu, md, log):
        if version == 3:
            fmu.enterInitializationMode(startTime=0.0)
        else:
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
        set_real(fmu, md, vrs(md, POSE), far)
        with pytest.raises(FMICallException):
            fmu.exitInitializationMode()
        assert "b^2 - c = -" in log.text()


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name, value, message", [
    ("payload_mass", -2.0, "payload_mass = -2 is outside its range [0, 1000]"),
    ("coulomb_4", -0.5, "coulomb_4 = -0.5 is outside its range"),
    ("Qm_2", float("nan"), "Qm_2 = nan is not finite"),
])
def test_bad_plant_parameters_and_inputs_are_errors(version, name, value, message):
    with instance(built("PGK6_Plant", version)) as (fmu, md, log):
        init(fmu, md)
        with pytest.raises(FMICallException):
            set_real(fmu, md, vrs(md, [name]), [value])
        assert message in log.text()
