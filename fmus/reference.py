"""The reference semantics of an :class:`~fmus.model.FmuModel` in Python: what its FMU computes, sample by sample
and event by event, independently of the C core (the golden run of :mod:`fmus.package` is made here).

- continuous time: scipy ``solve_ivp`` (DOP853, ``rtol = 1e-11``, ``atol = 1e-12``); with event
  indicators, each crossing is located by ``solve_ivp``'s own event search on the indicator whose
  mode it leaves, the integration stops there, :func:`event_iteration` runs, and it restarts;
- discrete time: the samples ``t_k = t_0 + k Ts`` before each grid time are processed in order,
  ``y(k) = g(x(k), u, p)``, ``x(k+1) = f(x(k), u, p)``, the outputs holding ``y`` of the last one.

Inputs and parameters stay at their start values (the golden run's convention).
"""

from __future__ import annotations

import math

import numpy as np

from fmus.model import MAX_EVENT_ITERATIONS, FmuModel

__all__ = ["event_iteration", "simulate"]

_RTOL, _ATOL = 1e-11, 1e-12
_MAX_EVENTS = 100_000  # a reference run with more events is a Zeno model, refused
_SAMPLE_TOL = 1e-6     # as SAMPLE_TOL of fmu_core.c


def _vec(value) -> np.ndarray:
    return np.asarray(value, dtype=float).ravel()


def _call(fn, x, u, p, m):
    return _vec(fn(x, u, p) if fn.n_in() == 3 else fn(x, u, p, m))


def event_iteration(model: FmuModel, x, u, p, m) -> tuple[np.ndarray, np.ndarray]:
    """The event iteration of ``model`` at ``(x, u, p)`` from the modes ``m``: returns the settled ``(x, m)``.

    ``m := [z(x, u, p) > 0]``, then ``x := reset(x, u, p, m)``, repeated until neither changes (the
    same rounds as ``event_iteration`` in ``fmus/c/fmu_core.c``).

    Raises
    ------
    RuntimeError
        The iteration does not settle in :data:`fmus.model.MAX_EVENT_ITERATIONS` rounds.

    Examples
    --------
    A ball at height ``h`` with velocity ``v`` bounces with restitution ``e`` when ``h`` crosses 0:

    >>> import casadi as ca
    >>> from fmus import FmuModel, Signal
    >>> x, u, p, m = ca.SX.sym("x", 2), ca.SX.sym("u", 0), ca.SX.sym("p", 1), ca.SX.sym("m", 1)
    >>> ball = FmuModel(
    ...     name="Ball", f=ca.Function("f", [x, u, p, m], [ca.vertcat(x[1], -9.81)]),
    ...     g=ca.Function("g", [x, u, p, m], [x[0]]), indicator=ca.Function("z", [x, u, p], [x[0]]),
    ...     reset=ca.Function("r", [x, u, p, m], [ca.vertcat(x[0], ca.if_else((m[0] == 0) * (x[1] < 0),
    ...                                                                   -p[0] * x[1], x[1]))]),
    ...     states=(Signal("h", "m", start=1.0), Signal("v", "m/s")), parameters=(Signal("e", start=0.5),),
    ...     outputs=(Signal("height", "m"),), event_indicators=(Signal("z_floor", "m"),))
    >>> event_iteration(ball, [-1e-9, -4.0], [], [0.5], [1.0])     # through the floor: bounce, mode 0
    (array([-1.e-09,  2.e+00]), array([0.]))
    """
    x, m = _vec(x).copy(), _vec(m).copy()
    for _ in range(MAX_EVENT_ITERATIONS):
        m_new = (_vec(model.indicator(x, u, p)) > 0).astype(float)
        x_new = _call(model.reset, x, u, p, m_new) if model.reset is not None else x
        if np.array_equal(m_new, m) and np.array_equal(x_new, x):
            return x, m
        x, m = x_new, m_new
    raise RuntimeError(f"{model.name}: the event iteration did not settle in {MAX_EVENT_ITERATIONS} rounds")


def _grid(model: FmuModel) -> np.ndarray:
    t0, t1, h = model.default_experiment
    return t0 + h * np.arange(int(round((t1 - t0) / h)) + 1)


def _discrete(model, t, x0, u, p):
    xs, ys = np.empty((t.size, x0.size)), np.empty((t.size, len(model.outputs)))
    x, y = x0.copy(), np.array([s.start for s in model.outputs], dtype=float)
    k_done = 0
    for i, ti in enumerate(t):
        k_end = math.ceil((ti - t[0]) / model.sample_period - _SAMPLE_TOL)
        while k_done < k_end:
            y = _vec(model.g(x, u, p))
            x = _vec(model.f(x, u, p)) if x.size else x
            k_done += 1
        xs[i], ys[i] = x, y
    return xs, ys


def _crossed_side(model, dense, t_event, t_limit, u, p, m, j):
    """A time at or just after ``t_event`` (at most ``t_limit``) where indicator ``j`` has left the domain of its
    mode ``m[j]``, and the state there: ``solve_ivp`` places a root within a few ulp, on either side."""
    step = 4 * np.finfo(float).eps * max(1.0, abs(t_event))
    t = t_event
    for _ in range(80):
        x = _vec(dense(t))
        if (_vec(model.indicator(x, u, p))[j] > 0) != bool(m[j]):
            return t, x
        t = min(t_event + step, t_limit)
        step *= 2.0
    raise RuntimeError(f"{model.name}: the state event of {model.event_indicators[j].name} at t = {t_event!r} "
                       "could not be placed on its far side")


def _continuous(model, t, x0, u, p):
    from scipy.integrate import solve_ivp

    nz = model.n_events
    tiny = np.finfo(float).tiny
    if nz == 0:
        sol = solve_ivp(lambda _t, x: _vec(model.f(x, u, p)), (t[0], t[-1]), x0, method="DOP853", t_eval=t,
                        rtol=_RTOL, atol=_ATOL)
        if not sol.success:
            raise RuntimeError(f"{model.name}: golden run failed: {sol.message}")
        return sol.y.T, np.array([_vec(model.g(x, u, p)) for x in sol.y.T]), 0
    x, m = event_iteration(model, x0, u, p, np.zeros(nz))   # the initial modes, as ExitInitializationMode
    xs, ms = np.empty((t.size, x0.size)), np.empty((t.size, nz))
    xs[0], ms[0] = x, m
    i, t_now, n_events = 1, t[0], 0
    while i < t.size:
        def indicator(j, m=m):
            # leaving mode 1 is z <= 0; leaving mode 0 is z > 0, i.e. z - tiny >= 0 (never a root at z = 0)
            def event(_t, x):
                return _vec(model.indicator(x, u, p))[j] - (0.0 if m[j] else tiny)
            event.terminal = True
            return event

        sol = solve_ivp(lambda _t, x, m=m: _call(model.f, x, u, p, m), (t_now, t[-1]), x, method="DOP853",
                        rtol=_RTOL, atol=_ATOL, dense_output=True, events=[indicator(j) for j in range(nz)])
        if not sol.success:
            raise RuntimeError(f"{model.name}: golden run failed at t = {t_now!r}: {sol.message}")
        t_stop = sol.t[-1]
        while i < t.size and t[i] <= t_stop:
            xs[i], ms[i] = _vec(sol.sol(t[i])), m
            i += 1
        if sol.status != 1:
            break
        j = min((j for j in range(nz) if sol.t_events[j].size), key=lambda j: sol.t_events[j][0])
        t_now, x = _crossed_side(model, sol.sol, t_stop, t[-1], u, p, m, j)
        x, m = event_iteration(model, x, u, p, m)
        n_events += 1
        if n_events > _MAX_EVENTS:
            raise RuntimeError(f"{model.name}: more than {_MAX_EVENTS} state events before t = {t[-1]!r} "
                               f"(stopped at t = {t_now!r}): a Zeno model has no golden run")
    ys = np.array([_call(model.g, x_, u, p, m_) for x_, m_ in zip(xs, ms)])
    return xs, ys, n_events


def simulate(model: FmuModel, t=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reference run of ``model`` with its inputs and parameters at their start values.

    Parameters
    ----------
    model : FmuModel
    t : array_like, optional
        Output grid [s], increasing from the start time; the ``default_experiment`` grid by default.

    Returns
    -------
    t, x, y : ndarray
        The grid, the states ``(len(t), nx)`` and the outputs ``(len(t), ny)`` at each grid time
        (the held outputs for a discrete-time model).
    """
    t = _grid(model) if t is None else np.asarray(t, dtype=float)
    x0 = np.array([s.start for s in model.states], dtype=float)
    u = np.array([s.start for s in model.inputs], dtype=float)
    p = np.array([s.start for s in model.parameters], dtype=float)
    if model.is_discrete:
        xs, ys = _discrete(model, t, x0, u, p)
    elif x0.size == 0:
        m = event_iteration(model, x0, u, p, np.zeros(model.n_events))[1] if model.n_events else np.zeros(0)
        xs = np.zeros((t.size, 0))
        ys = np.tile(_call(model.g, x0, u, p, m), (t.size, 1))
    else:
        xs, ys, _ = _continuous(model, t, x0, u, p)
    return t, xs, ys
