"""The free-run (parallel) simulation of a NARX network over a record and its simulation-error loss, as casadi Functions.

Simulation-error ("parallel", output-error) training fits the network on its own fed-back
predictions: the regressor of eq. (7) of the 6-PGK paper takes the past *estimates*
``y_hat(k-1) .. y_hat(k-n_y)`` instead of the measured outputs. The loss and its gradient go
through the whole recurrence; CasADi's algorithmic differentiation (reverse mode through the
nested unrolled loops of :func:`fold_shared`) gives the gradient, so nothing here is
differentiated by hand.

Network (scaled units, eq. (5) with an optional linear bypass)::

    y_hat(k) = W2 F(W1 x(k) + b1) + b2 + L x(k)

``L`` (``n_y x n_x``) is the linear ARX part of a residual structure: initialised from least
squares, it carries the linear dynamics, and the tanh units learn what is left. Without it the
network is eq. (5) alone.

Parameter vector ``theta = [W1.ravel(), b1, W2.ravel(), b2, L.ravel()]`` (row-major ravels; the first
four blocks are :func:`cosim.identification.fann.flatten`, ``L`` only with ``linear=True``).

Data of a segment, one column per sample ``k`` (``n_d = n_xu + n_y + 1`` rows)::

    d(k) = [x_u(k) (the input part of the scaled regressor), y(k) (scaled target), w(k) (weight)]

and the output window at its start, ``window = [y(k0-1), y(k0-2), .., y(k0-L_y)]`` (lag-major,
all ``n_y`` channels per lag, ``L_y`` the largest output lag): measured samples, so a segment
is warmed up from data. The segment's sum of weighted squared errors is
``sum_k w(k) ||y_hat(k) - y(k)||^2``; padding samples have ``w = 0``.

Examples
--------
>>> import numpy as np
>>> spec = RegressorSpec.from_lags([1], [1], [1])
>>> f = freerun_function(spec, n_h=2, horizon=3)
>>> f.name_in(), f.name_out()
(['theta', 'window', 'data'], ['sse', 'y_hat'])
>>> theta = np.zeros(n_parameters(spec, 2, linear=True)); theta[-1] = 0.5   # y_hat(k) = 0.5 y_hat(k-1)
>>> sse, y = f(theta, [2.0], np.zeros((3, 3)))
>>> np.asarray(y).ravel().tolist()
[1.0, 0.5, 0.25]
"""

from __future__ import annotations

import casadi as ca

from symbolic.narx.regressors import RegressorSpec
from symbolic.narx.schema import ACTIVATIONS

__all__ = ["n_parameters", "parameter_blocks", "freerun_step_function", "fold_shared", "freerun_function",
           "freerun_loss_function"]


def parameter_blocks(spec: RegressorSpec, n_h: int, linear: bool = True) -> list[tuple[str, tuple[int, int]]]:
    """``(name, shape)`` of each block of ``theta`` in order: ``W1, b1, W2, b2`` and, with ``linear``, ``L``."""
    n_x, n_y = spec.n_features, spec.n_outputs
    blocks = [("W1", (n_h, n_x)), ("b1", (n_h,)), ("W2", (n_y, n_h)), ("b2", (n_y,))]
    return blocks + [("L", (n_y, n_x))] if linear else blocks


def n_parameters(spec: RegressorSpec, n_h: int, linear: bool = True) -> int:
    """Length of ``theta``: ``n_h (n_x + 1) + n_y (n_h + 1)``, plus ``n_y n_x`` with the linear bypass."""
    total = 0
    for _, shape in parameter_blocks(spec, n_h, linear):
        size = 1
        for s in shape:
            size *= s
        total += size
    return total


def _unpack(theta, spec: RegressorSpec, n_h: int, linear: bool) -> dict:
    out, i = {}, 0
    for name, shape in parameter_blocks(spec, n_h, linear):
        if len(shape) == 1:
            out[name] = theta[i : i + shape[0]]
            i += shape[0]
        else:
            rows, cols = shape
            # casadi reshapes column by column: the transpose turns the row-major ravel back into the matrix
            out[name] = ca.reshape(theta[i : i + rows * cols], cols, rows).T
            i += rows * cols
    return out


def freerun_step_function(spec: RegressorSpec, n_h: int, activation: str = "tanh",
                          linear: bool = True) -> ca.Function:
    """One free-run sample: ``narx_freerun_step(acc, d, theta) -> (acc_next, y_hat)``.

    ``acc = [window (n_y L_y), sse]``: the past estimates (layout of the module docstring) and the
    running sum of weighted squared errors; ``d`` one data column. ``acc_next`` has ``y_hat(k)``
    shifted into the window and the sample's weighted squared error added.
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
    if isinstance(n_h, bool) or not isinstance(n_h, int) or n_h < 1:
        raise ValueError(f"n_h must be an int >= 1, got {n_h!r}")
    n_y = spec.n_outputs
    L_y = spec.output_history
    n_xu = len(spec.input_columns)
    n_win = n_y * L_y
    theta = ca.SX.sym("theta", n_parameters(spec, n_h, linear))
    acc = ca.SX.sym("acc", n_win + 1)
    d = ca.SX.sym("d", n_xu + n_y + 1)
    p = _unpack(theta, spec, n_h, linear)
    window = acc[:n_win]
    fed_back = [window[(lag - 1) * n_y + c] for c, lag in spec.output_columns]
    x = ca.vertcat(d[:n_xu], *fed_back)
    a = ca.mtimes(p["W1"], x) + p["b1"]
    h = ca.tanh(a) if activation == "tanh" else ca.exp(-a * a)
    y_hat = ca.mtimes(p["W2"], h) + p["b2"]
    if linear:
        y_hat = y_hat + ca.mtimes(p["L"], x)
    err = y_hat - d[n_xu : n_xu + n_y]
    older = [window[i] for i in range(n_win - n_y)]  # the window shifted by one lag (empty for L_y = 1)
    shifted = [y_hat, *older] if n_win else []  # no output lags: nothing is fed back
    acc_next = ca.vertcat(*shifted, acc[n_win] + d[n_xu + n_y] * ca.sumsqr(err))
    return ca.Function("narx_freerun_step", [acc, d, theta], [acc_next, y_hat], ["acc", "d", "theta"],
                       ["acc_next", "y_hat"], {"cse": True})


def fold_shared(step: ca.Function, n: int, base: int = 10, name: str = "fold") -> ca.Function:
    """``step`` applied ``n`` times with its first input/output accumulated and its last input shared.

    ``step(acc, d, p) -> (acc_next, y)`` becomes ``F(acc0, D, p) -> (acc_n, Y)`` with ``D`` and
    ``Y`` stacking one column per step. Unlike ``Function.mapaccum``, the parameter ``p`` is one
    input of every nested call rather than a column per step, so its reverse-mode adjoint stays a
    single vector. The graph is a tower of unrolled loops of ``base`` calls (``base**j`` samples
    at level ``j``), so its size grows with ``log(n)``, and CasADi differentiates it level by level.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    n_acc, n_d, n_p = step.nnz_in(0), step.nnz_in(1), step.nnz_in(2)
    levels = [step]  # levels[j] covers base**j samples

    def chain(parts, m):
        acc = ca.MX.sym("acc", n_acc)
        D = ca.MX.sym("D", n_d, m)
        p = ca.MX.sym("p", n_p)
        a, ys, c = acc, [], 0
        for f, width in parts:
            a, y = f(a, D[:, c : c + width], p)
            ys.append(y)
            c += width
        return [acc, D, p], [a, ca.horzcat(*ys)]

    while base ** len(levels) <= n:
        width = base ** (len(levels) - 1)
        ins, outs = chain([(levels[-1], width)] * base, width * base)
        levels.append(ca.Function(f"{name}_level{len(levels)}", ins, outs, ["acc", "D", "p"], ["acc_next", "Y"]))
    parts, c = [], 0
    for j in reversed(range(len(levels))):
        while c + base ** j <= n:
            parts.append((levels[j], base ** j))
            c += base ** j
    ins, outs = chain(parts, n)
    return ca.Function(name, ins, outs, ["acc", "D", "p"], ["acc_next", "Y"])


def freerun_function(spec: RegressorSpec, n_h: int, horizon: int, activation: str = "tanh",
                     linear: bool = True) -> ca.Function:
    """Free run of one segment: ``narx_freerun(theta, window, data) -> (sse, y_hat)``.

    ``window`` (``n_y L_y``) the measured outputs before the segment, ``data`` (``n_d x horizon``)
    its columns (module docstring); ``sse`` the weighted sum of squared errors, ``y_hat``
    (``n_y x horizon``) the estimates.
    """
    step = freerun_step_function(spec, n_h, activation, linear)
    fold = fold_shared(step, int(horizon), name="narx_freerun_fold")
    theta = ca.MX.sym("theta", step.nnz_in(2))
    window = ca.MX.sym("window", step.nnz_in(0) - 1)
    data = ca.MX.sym("data", step.nnz_in(1), int(horizon))
    acc, Y = fold(ca.vertcat(window, 0), data, theta)
    return ca.Function("narx_freerun", [theta, window, data], [acc[-1], Y], ["theta", "window", "data"],
                       ["sse", "y_hat"])


def freerun_loss_function(spec: RegressorSpec, n_h: int, horizon: int, n_segments: int,
                          activation: str = "tanh", linear: bool = True, name: str = "narx_simerr") -> ca.Function:
    """The simulation-error loss of ``n_segments`` segments and its gradient: ``(theta, windows, data) -> (sse, grad)``.

    ``windows`` is ``n_y L_y x n_segments`` (the measured outputs before each segment), ``data``
    ``n_d x (horizon n_segments)`` (the segments side by side). ``sse`` sums every segment's
    weighted squared errors; ``grad = d sse / d theta`` by reverse-mode AD. One segment spanning
    the record is the full free run; several short ones, each warmed up from measured outputs,
    the truncated (multi-step) simulation error.
    """
    seg = freerun_function(spec, n_h, horizon, activation, linear)
    n_p, n_win, n_d = seg.nnz_in(0), seg.nnz_in(1), seg.size1_in(2)
    theta = ca.MX.sym("theta", n_p)
    windows = ca.MX.sym("windows", n_win, int(n_segments))
    data = ca.MX.sym("data", n_d, int(horizon) * int(n_segments))
    if n_segments == 1:
        sse = seg(theta, windows, data)[0]
    else:
        sse_only = ca.Function("narx_freerun_sse", [seg.mx_in(0), seg.mx_in(1), seg.mx_in(2)],
                               [seg(*seg.mx_in())[0]])
        sse = ca.sum2(sse_only.map(int(n_segments), "serial")(theta, windows, data))
    return ca.Function(name, [theta, windows, data], [sse, ca.gradient(sse, theta)],
                       ["theta", "windows", "data"], ["sse", "grad"])
