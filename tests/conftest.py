"""Shared fixtures: one robot per session (its generated C is compiled once and cached on disk)."""

from __future__ import annotations

import numpy as np
import pytest

from symbolic.pgk6 import Robot

# Ecos (ecospy) needs no library path here: its users (tests/_ecos_run.py, ``cosim ssp run --engine ecos``)
# import it through cosim.runtime.engines.import_ecospy, which loads oneTBB from PyPI's tbb package.


@pytest.fixture(scope="session")
def robot() -> Robot:
    """The shipped default robot "PGK-A"."""
    return Robot.default()


@pytest.fixture(scope="session")
def paper_trajs(robot):
    """The six paper trajectories of the default robot."""
    from symbolic.pgk6.trajectories import paper_trajectories

    return paper_trajectories(robot)


def random_states(robot: Robot, n: int, seed: int = 0, scale: float = 1.0):
    """``n`` random (pose, vel, acc) samples well inside the default workspace."""
    rng = np.random.default_rng(seed)
    box = np.array([0.04, 0.04, 0.03, 0.12, 0.08, 0.08]) * scale
    pose = robot.params.home_pose + rng.uniform(-1, 1, (n, 6)) * box
    vel = rng.uniform(-1, 1, (n, 6)) * np.array([0.2, 0.2, 0.2, 0.8, 0.8, 0.8])
    acc = rng.uniform(-1, 1, (n, 6)) * np.array([2.0, 2.0, 2.0, 6.0, 6.0, 6.0])
    return pose, vel, acc
