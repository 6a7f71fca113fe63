"""Exceptions of the symbolic models: they name the leg, the pose and the quantity that failed."""

from __future__ import annotations

import numpy as np

__all__ = ["WorkspaceError", "ConvergenceError"]


class WorkspaceError(ValueError):
    """A pose the robot cannot take: a leg cannot reach it, a slider leaves its stroke, or J is ill-conditioned.

    Attributes
    ----------
    leg : int or None
        1-based index of the offending leg (None for a conditioning failure).
    pose : ndarray (6,)
        The pose [X, Y, Z, psi, phi, theta].
    value : float
        The offending quantity (``b^2 - c``, ``q`` or ``cond(J)``).
    """

    def __init__(self, message: str, leg: int | None, pose, value: float):
        super().__init__(message)
        self.leg = leg
        self.pose = np.asarray(pose, dtype=float)
        self.value = float(value)


class ConvergenceError(RuntimeError):
    """An iterative solve (forward kinematics) did not converge; carries its last residual.

    Attributes
    ----------
    residual : float
        Max-norm of the residual of eq. (1) at the last iterate.
    iterations : int
        Iterations performed.
    last : ndarray
        The last iterate.
    """

    def __init__(self, message: str, residual: float, iterations: int, last):
        super().__init__(message)
        self.residual = float(residual)
        self.iterations = int(iterations)
        self.last = np.asarray(last, dtype=float)
