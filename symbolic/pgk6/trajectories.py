"""The paper's platform trajectories (Figs. 2 and 3): one 3-D shape on six parallel surfaces.

The paper shows six trajectories of ``q_p`` "placed in parallel surfaces having the same 3D spatial
shape at different elevation", 2001 samples each, and the motor forces the inverse dynamic model
gives for them. Their exact formulas are not published, so this module defines a documented
stand-in with the same structure:

- a closed 3-D Lissajous curve in ``(X, Y, Z)`` with simultaneous yaw, roll and pitch motion,
  identical for all six trajectories except for the elevation ``Z_k``;
- traversed twice (``loops = 2``) along the path angle ``a(t) = 2 pi loops s(t/T)``, where
  ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` starts and ends at rest; the trajectory is therefore C^2
  on ``[0, T]`` and its velocity and acceleration are analytic (chain rule, no differencing);
- ``T = 20 s`` and 2001 samples (sampling time 10 ms).

The defaults are sized for the default robot "PGK-A"; :func:`paper_trajectories` checks every
sample against the robot's workspace and names the first violation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Trajectory", "TrajectoryShape", "paper_trajectories", "TRAINING_INDEX"]

#: Index of the trajectory used for training in the paper's study (the "red" one of Figs. 2-3).
TRAINING_INDEX = 2


@dataclass(frozen=True)
class TrajectoryShape:
    """The common shape: amplitudes [m, rad], integer frequencies and phases [rad] per pose coordinate.

    Coordinate ``j`` of the pose is ``offset_j + amplitude_j * sin(frequency_j * a + phase_j)``
    minus its value at ``a = 0`` (so every trajectory starts at ``[0, 0, Z_k, 0, 0, 0]``), with
    ``offset = (0, 0, Z_k, 0, 0, 0)``.
    """

    amplitude: tuple[float, ...] = (0.05, 0.04, 0.015, 0.12, 0.08, 0.08)
    frequency: tuple[int, ...] = (1, 2, 3, 1, 2, 3)
    phase: tuple[float, ...] = (0.0, 0.0, 0.5 * np.pi, 0.5 * np.pi, 0.0, 0.25 * np.pi)
    duration: float = 20.0
    samples: int = 2001
    loops: int = 2


@dataclass(frozen=True)
class Trajectory:
    """One platform trajectory with its motor forces.

    Attributes
    ----------
    name : str
    elevation : float
        ``Z_k`` of its surface [m].
    t : ndarray (N,)
        Time [s], ``t_k = k T / (N - 1)``.
    pose, vel, acc : ndarray (N, 6)
        ``q_p`` [m, rad] and its analytic first and second time derivatives.
    q : ndarray (N, 6)
        Slider displacements [m] (inverse kinematics).
    Qm : ndarray (N, 6)
        Motor forces [N] from the inverse dynamic model.
    """

    name: str
    elevation: float
    t: np.ndarray = field(repr=False)
    pose: np.ndarray = field(repr=False)
    vel: np.ndarray = field(repr=False)
    acc: np.ndarray = field(repr=False)
    q: np.ndarray = field(repr=False)
    Qm: np.ndarray = field(repr=False)

    @property
    def sampling_time(self) -> float:
        """T of eqs. (9)-(10) [s]."""
        return float(self.t[1] - self.t[0])


def _time_law(tau):
    """``s, ds/dtau, d2s/dtau2`` of the rest-to-rest quintic on [0, 1]."""
    s = tau**3 * (10 - 15 * tau + 6 * tau**2)
    ds = 30 * tau**2 * (1 - tau) ** 2
    dds = 60 * tau * (1 - tau) * (1 - 2 * tau)
    return s, ds, dds


def shape_samples(elevation: float, shape: TrajectoryShape = TrajectoryShape()):
    """``t, pose, vel, acc`` of one trajectory on the surface ``Z = elevation`` (analytic derivatives).

    >>> import numpy as np
    >>> t, pose, vel, acc = shape_samples(0.54)
    >>> t.size, float(t[1] - t[0]), pose[0].tolist()          # 2001 samples at 10 ms, from the surface's origin
    (2001, 0.01, [0.0, 0.0, 0.54, 0.0, 0.0, 0.0])
    >>> bool(np.abs(vel[[0, -1]]).max() == 0.0 and np.abs(acc[[0, -1]]).max() < 1e-12)   # rest to rest
    True
    """
    if shape.samples < 2 or shape.duration <= 0:
        raise ValueError(f"need samples >= 2 and duration > 0, got {shape.samples}, {shape.duration}")
    n = shape.samples
    t = shape.duration * np.arange(n) / (n - 1)
    s, ds, dds = _time_law(t / shape.duration)
    scale = 2 * np.pi * shape.loops
    a = scale * s
    a_dot = scale * ds / shape.duration
    a_ddot = scale * dds / shape.duration**2
    A = np.asarray(shape.amplitude, dtype=float)
    w = np.asarray(shape.frequency, dtype=float)
    ph = np.asarray(shape.phase, dtype=float)
    arg = np.outer(a, w) + ph
    offset = np.array([0.0, 0.0, elevation, 0.0, 0.0, 0.0])
    pose = offset + A * (np.sin(arg) - np.sin(ph))
    vel = A * w * np.cos(arg) * a_dot[:, None]
    acc = -A * w**2 * np.sin(arg) * (a_dot**2)[:, None] + A * w * np.cos(arg) * a_ddot[:, None]
    return t, pose, vel, acc


def paper_trajectories(robot, elevations=(0.50, 0.52, 0.54, 0.56, 0.58, 0.60),
                       shape: TrajectoryShape = TrajectoryShape()) -> list[Trajectory]:
    """The six trajectories of Figs. 2-3 for ``robot``, with their motor forces.

    Parameters
    ----------
    robot : symbolic.pgk6.Robot
    elevations : sequence of float
        The ``Z_k`` of the parallel surfaces [m].
    shape : TrajectoryShape
        The common spatial shape and timing.

    Raises
    ------
    symbolic.errors.WorkspaceError
        A sample leaves the robot's workspace; the message names the trajectory and the reason.
    """
    from symbolic.errors import WorkspaceError

    out = []
    for k, z in enumerate(elevations):
        name = f"trajectory_{k + 1}"
        t, pose, vel, acc = shape_samples(float(z), shape)
        problems = robot.workspace_violations(pose)
        if problems:
            raise WorkspaceError(f"{name} (Z = {z} m) leaves the workspace of robot {robot.params.name!r}: "
                                 f"{problems[0]} ({len(problems)} violations)", None, pose[0], np.nan)
        q = robot.ik(pose)
        Qm = robot.inverse_dynamics(pose, vel, acc)
        out.append(Trajectory(name, float(z), t, pose, vel, acc, q, Qm))
    return out
