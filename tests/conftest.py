"""Shared fixtures: one robot per session (its generated C is compiled once and cached on disk)."""

from __future__ import annotations

import ctypes
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from symbolic.pgk6 import Robot


def _use_pip_tbb() -> None:
    """Ecos (ecospy), an independent FMI importer of the tests, links oneTBB (libtbb.so.12).

    Without the system library, use the one of PyPI's ``tbb`` package (a test dependency): put it
    on the library path of the importer subprocesses (:func:`cosim.runtime.ssp.engine_environment`) and
    preload it for the tests that import ecospy in this process.
    """
    from cosim.runtime.ssp import engine_environment

    env = engine_environment()
    if env.get("LD_LIBRARY_PATH") != os.environ.get("LD_LIBRARY_PATH"):
        os.environ["LD_LIBRARY_PATH"] = env["LD_LIBRARY_PATH"]
        ctypes.CDLL(str(Path(sys.prefix) / "lib" / "libtbb.so.12"), mode=ctypes.RTLD_GLOBAL)


_use_pip_tbb()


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
