"""The paper's trajectories: structure, smoothness, analytic derivatives, workspace and files."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.io.trajectories import load_trajectory, write_trajectories
from symbolic.errors import WorkspaceError
from symbolic.pgk6.trajectories import TrajectoryShape, paper_trajectories, shape_samples


def test_six_parallel_trajectories_of_2001_samples(paper_trajs):
    assert len(paper_trajs) == 6
    ref = paper_trajs[0]
    for tr in paper_trajs:
        assert tr.pose.shape == tr.vel.shape == tr.acc.shape == tr.Qm.shape == (2001, 6)
        shifted = tr.pose.copy()
        shifted[:, 2] -= tr.elevation - ref.elevation
        np.testing.assert_allclose(shifted, ref.pose, atol=1e-15)  # same shape, other elevation
    assert len({tr.elevation for tr in paper_trajs}) == 6
    assert np.ptp(ref.pose, axis=0).min() > 0.01  # every coordinate moves


def test_analytic_derivatives_match_finite_differences(paper_trajs):
    tr = paper_trajs[2]
    h = tr.sampling_time
    np.testing.assert_allclose((tr.pose[2:] - tr.pose[:-2]) / (2 * h), tr.vel[1:-1], atol=1e-3 * np.abs(tr.vel).max())
    np.testing.assert_allclose((tr.vel[2:] - tr.vel[:-2]) / (2 * h), tr.acc[1:-1], atol=1e-3 * np.abs(tr.acc).max())
    # at a finer step the analytic velocity matches to differencing accuracy (tests the chain rule exactly)
    t, pose, vel, acc = shape_samples(0.55, TrajectoryShape(samples=200001))
    hh = t[1] - t[0]
    np.testing.assert_allclose((pose[2:] - pose[:-2]) / (2 * hh), vel[1:-1], atol=1e-8)
    np.testing.assert_allclose((vel[2:] - vel[:-2]) / (2 * hh), acc[1:-1], atol=1e-7)


def test_c2_start_and_end_at_rest(paper_trajs):
    for tr in paper_trajs:
        np.testing.assert_allclose(tr.vel[[0, -1]], 0.0, atol=1e-15)
        np.testing.assert_allclose(tr.acc[[0, -1]], 0.0, atol=1e-14)
        np.testing.assert_allclose(tr.pose[0], [0, 0, tr.elevation, 0, 0, 0], atol=1e-15)


def test_inside_workspace_and_forces_from_inverse_dynamics(robot, paper_trajs):
    for tr in paper_trajs:
        assert robot.workspace_violations(tr.pose) == []
        np.testing.assert_array_equal(tr.Qm, robot.inverse_dynamics(tr.pose, tr.vel, tr.acc))
        np.testing.assert_array_equal(tr.q, robot.ik(tr.pose))


def test_workspace_violation_is_named(robot):
    with pytest.raises(WorkspaceError, match=r"trajectory_1 \(Z = 0.9 m\) leaves the workspace of robot 'PGK-A'"):
        paper_trajectories(robot, elevations=(0.9,))


def test_csv_and_npz_round_trip(paper_trajs, tmp_path):
    files = write_trajectories(paper_trajs, tmp_path)
    assert {f.name for f in files} == {f"trajectory_{k}.csv" for k in range(1, 7)} | {"trajectories.npz"}
    back = load_trajectory(tmp_path / "trajectory_3.csv")
    for field in ("t", "pose", "vel", "acc", "q", "Qm"):
        np.testing.assert_array_equal(getattr(back, field), getattr(paper_trajs[2], field))
    header = (tmp_path / "trajectory_1.csv").read_text().splitlines()[0]
    assert header.startswith("t [s],X [m],Y [m],Z [m],psi [rad],phi [rad],theta [rad],X_dot [m/s]")
    assert header.endswith("Qm_6 [N]")
    assert "X_ddot [m/s2]" in header and "theta_ddot [rad/s2]" in header    # the canonical spelling
    with np.load(tmp_path / "trajectories.npz") as z:
        np.testing.assert_array_equal(z["Qm"][4], paper_trajs[4].Qm)
        assert "acc=m/s2,m/s2,m/s2,rad/s2,rad/s2,rad/s2" in z["__units__"].tolist()


def test_a_trajectory_file_in_other_units_is_refused(paper_trajs, tmp_path):
    write_trajectories(paper_trajs[:1], tmp_path)
    path = tmp_path / "trajectory_1.csv"
    text = path.read_text()
    path.write_text(text.replace("X [m]", "X [mm]", 1))
    with pytest.raises(ValueError, match=r"trajectory_1.csv: column unit\(s\) X \[mm\] \(expected \[m\]\)"):
        load_trajectory(path)
    path.write_text(text.replace("Qm_6 [N]", "Qm_7 [N]", 1))
    with pytest.raises(ValueError, match=r"missing trajectory column\(s\) \['Qm_6'\]"):
        load_trajectory(path)
