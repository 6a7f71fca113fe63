"""The classical fourth-order Runge-Kutta step, written once for casadi expressions and numpy arrays alike.

The same arithmetic serves a symbolic discretisation (the PAM arm's sampled step Function,
:mod:`symbolic.pam2`) and the numerical integration of Python and model-exchange blocks
(:mod:`cosim.runtime.integrators`): ``f`` may return casadi SX/MX/DM or numpy values.

>>> import numpy as np
>>> x = rk4(lambda t, x: -x, 0.0, np.array([1.0]), 0.1, substeps=10)
>>> float(abs(x[0] - np.exp(-0.1))) < 1e-10
True
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["rk4"]


def rk4(f: Callable, t, x, h, substeps: int = 1):
    """Advance ``x' = f(t, x)`` from ``t`` to ``t + h`` by ``substeps`` classical RK4 steps.

    Parameters
    ----------
    f : callable
        ``f(t, x) -> dx/dt``, with inputs held by the caller's closure.
    t, h : float or casadi scalar
        Start time and step length (s); the sub-step is ``h / substeps``.
    x : array_like or casadi expression
        State at ``t``.
    substeps : int
        Number of RK4 steps (>= 1).

    Returns
    -------
    The state at ``t + h``, of the type ``f`` returns.

    Examples
    --------
    The same call discretises a casadi expression (here one step of the harmonic oscillator):

    >>> import casadi as ca
    >>> x, h = ca.SX.sym("x", 2), ca.SX.sym("h")
    >>> step = ca.Function("step", [x, h], [rk4(lambda t, x: ca.vertcat(x[1], -x[0]), 0.0, x, h)])
    >>> [round(float(v), 12) for v in step([1.0, 0.0], 0.1).nonzeros()]
    [0.995004166667, -0.099833333333]
    """
    if not isinstance(substeps, int) or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got {substeps!r}")
    dt = h / substeps
    for j in range(substeps):
        tj = t + j * dt  # computed, not accumulated
        k1 = f(tj, x)
        k2 = f(tj + 0.5 * dt, x + 0.5 * dt * k1)
        k3 = f(tj + 0.5 * dt, x + 0.5 * dt * k2)
        k4 = f(tj + dt, x + dt * k3)
        x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x
