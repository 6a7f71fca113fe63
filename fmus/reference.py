"""The reference semantics of an :class:`~fmus.model.FmuModel` in Python: what its FMU computes, sample by sample
and event by event, independently of the C core (the golden run of :mod:`fmus.package` is made here).

- continuous time: scipy ``solve_ivp`` (DOP853, ``rtol = 1e-11``, ``atol = 1e-12``); with event
  indicators, each crossing is located by ``solve_ivp``'s own event search on the indicator whose
  mode it leaves, the integration stops there, :func:`event_iteration` runs, and it restarts;
  inputs are held over each grid interval, like a co-simulation master holds them over a step;
- discrete time: the samples ``t_k = t_0 + k Ts`` before each grid time are processed in order,
  ``y(k) = g(x(k), u, p)``, ``x(k+1) = f(x(k), u, p)``, the outputs holding ``y`` of the last one.

Parameters stay at their start values, and so do the inputs unless a table is given (the golden
run's convention).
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


def _segment(model, t_span, x, m, u, p, log):
    """Integrate from ``t_span[0]`` with the modes ``m``, stopping at the first state event: returns the dense
    solution, the stop time, and (after an event) the state and modes after the event iteration."""
    from scipy.integrate import solve_ivp

    tiny = np.finfo(float).tiny
    nz = model.n_events

    def indicator(j):
        # leaving mode 1 is z <= 0; leaving mode 0 is z > 0, i.e. z - tiny >= 0 (never a root at z = 0)
        def event(_t, x):
            return _vec(model.indicator(x, u, p))[j] - (0.0 if m[j] else tiny)
        event.terminal = True
        return event

    sol = solve_ivp(lambda _t, x: _call(model.f, x, u, p, m), t_span, x, method="DOP853", rtol=_RTOL, atol=_ATOL,
                    dense_output=True, events=[indicator(j) for j in range(nz)] or None)
    if not sol.success:
        raise RuntimeError(f"{model.name}: reference run failed at t = {t_span[0]!r}: {sol.message}")
    if sol.status != 1:
        return sol, sol.t[-1], None
    j = min((j for j in range(nz) if sol.t_events[j].size), key=lambda j: sol.t_events[j][0])
    t_event, x = _crossed_side(model, sol.sol, sol.t[-1], t_span[1], u, p, m, j)
    x, m_new = event_iteration(model, x, u, p, m)
    log.append((t_event, model.event_indicators[j].name, bool(m_new[j])))
    return sol, sol.t[-1], (t_event, x, m_new)


def _continuous(model, t, x0, U, p, log):
    """States and modes on the grid ``t``, the inputs ``U[i]`` held over ``[t_i, t_(i+1))``."""
    from scipy.integrate import solve_ivp

    nz = model.n_events
    held = U.ndim == 2
    if nz == 0 and not held:
        sol = solve_ivp(lambda _t, x: _vec(model.f(x, U, p)), (t[0], t[-1]), x0, method="DOP853", t_eval=t,
                        rtol=_RTOL, atol=_ATOL)
        if not sol.success:
            raise RuntimeError(f"{model.name}: golden run failed: {sol.message}")
        return sol.y.T, np.zeros((t.size, 0))
    xs, ms = np.empty((t.size, x0.size)), np.empty((t.size, nz))
    x, m = x0.copy(), np.zeros(nz)
    # the initial modes, as ExitInitializationMode
    x, m = event_iteration(model, x, U[0] if held else U, p, m) if nz else (x, m)
    xs[0], ms[0] = x, m
    breaks = range(1, t.size) if held else [t.size - 1]
    i = 1
    t_now = t[0]
    for b in breaks:
        u = U[b - 1] if held else U
        if nz and b > 1 and held:
            # inputs set between steps take effect by an event iteration at the step's start, as in doStep
            if np.any((_vec(model.indicator(x, u, p)) > 0) != m.astype(bool)):
                x, m = event_iteration(model, x, u, p, m)
        while True:
            sol, t_stop, event = _segment(model, (t_now, t[b]), x, m, u, p, log)
            while i <= b and t[i] <= t_stop:
                xs[i], ms[i] = _vec(sol.sol(t[i])), m
                i += 1
            if event is None:
                x, t_now = _vec(sol.y[:, -1]), t[b]
                break
            t_now, x, m = event
            if len(log) > _MAX_EVENTS:
                raise RuntimeError(f"{model.name}: more than {_MAX_EVENTS} state events before t = {t[-1]!r} "
                                   f"(stopped at t = {t_now!r}): a Zeno model has no reference run")
    return xs, ms


def simulate(model: FmuModel, t=None, u=None, events: list | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reference run of ``model``, its parameters at their start values.

    Parameters
    ----------
    model : FmuModel
    t : array_like, optional
        Output grid [s], increasing from the start time; the ``default_experiment`` grid by default.
    u : array_like, optional
        The inputs at their start values (default), or one row per grid time, ``u[i]`` held over
        ``[t_i, t_(i+1))`` (as a co-simulation master holds them over a step).
    events : list, optional
        Receives ``(time, indicator name, new mode)`` of every state event (continuous models).

    Returns
    -------
    t, x, y : ndarray
        The grid, the states ``(len(t), nx)`` and the outputs ``(len(t), ny)`` at each grid time
        (the held outputs for a discrete-time model).
    """
    t = _grid(model) if t is None else np.asarray(t, dtype=float)
    x0 = np.array([s.start for s in model.states], dtype=float)
    p = np.array([s.start for s in model.parameters], dtype=float)
    if u is None:
        U = np.array([s.start for s in model.inputs], dtype=float)
    else:
        U = np.asarray(u, dtype=float).reshape(t.size, len(model.inputs))
        if model.is_discrete or x0.size == 0:
            raise ValueError(f"{model.name}: input tables are for continuous models with states")
    log = [] if events is None else events
    if model.is_discrete:
        xs, ys = _discrete(model, t, x0, U, p)
    elif x0.size == 0:
        m = event_iteration(model, x0, U, p, np.zeros(model.n_events))[1] if model.n_events else np.zeros(0)
        xs = np.zeros((t.size, 0))
        ys = np.tile(_call(model.g, x0, U, p, m), (t.size, 1))
    else:
        xs, ms = _continuous(model, t, x0, U, p, log)
        uu = U if U.ndim == 2 else np.tile(U, (t.size, 1))
        if model.n_events:
            ys = np.array([_call(model.g, x_, u_, p, m_) for x_, u_, m_ in zip(xs, uu, ms)])
        else:
            ys = np.array([_vec(model.g(x_, u_, p)) for x_, u_ in zip(xs, uu)])
    return t, xs, ys
