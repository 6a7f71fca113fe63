"""A trained NARX network (eq. (5) of the 6-PGK paper) as named casadi Functions, built from its weights dict.

Pure: the caller loads the model file (``cosim.identification.narx.NARX.to_dict()`` or the saved JSON/NPZ,
see :mod:`cosim.identification.narx` for the format) and passes the dict; nothing here touches files.

Two functions are provided:

``narx_regressor_function(model)`` -> ``regressor(regressor[n_x]) -> (y_hat[n_y])``
    the plain map from a raw (SI-unit) regressor, columns in the layout of
    :mod:`symbolic.narx.regressors`, to the raw output; the scaling is folded in.

``narx_step_function(model)`` -> ``narx_step(u_new[n_u], y_new[n_y], state[n_s]) -> (y_hat[n_y], state_next[n_s])``
    one step of a streaming predictor whose regressor delay line is the explicit state.
    At the call for sample ``k``: ``u_new = u(k)`` (newest exogenous sample) and
    ``y_new = y(k-1)`` (newest output sample: measured for one-step prediction, or the
    previous ``y_hat`` fed back for free-run). ``y_hat = y_hat(k)``.

State layout (``n_s = n_u * L_u + n_y * max(L_y - 1, 0)``, all channels at every lag, so
channels with fewer lags carry unused slots)::

    state = [u_1(k-1) .. u_nu(k-1),  u_1(k-2) .. u_nu(k-2),  ..,  u_1(k-L_u) .. u_nu(k-L_u),
             y_1(k-2) .. y_ny(k-2),  ..,  y_1(k-L_y) .. y_ny(k-L_y)]

with ``L_u`` the largest input lag used (``max_c d_c + n_u,c - 1``) and ``L_y`` the largest
output lag. ``state_next`` is the same layout one sample later (``u(k)`` and ``y(k-1)``
shifted in, the oldest dropped). A zero state means all past samples are 0; to start from
measured history, fill the state with it (see :func:`narx_state_names`).

A third builder serves on-line learning rather than a trained model:

``narx_online_update_function(n_x, n_h, n_y, activation)`` ->
``narx_online_update(weights[n_w], x[n_x], target[n_y], gamma) -> (y_hat[n_y], weights_next[n_w])``
    one sample of the 6-PGK paper's estimation-and-identification algorithm on *scaled*
    data: the estimate ``y_hat(k)`` with the current weights (eq. (5)), then one
    back-propagation step ``weights_next = weights - gamma dE/dweights`` on
    ``E(k) = 1/2 ||target - y_hat(k)||^2``, the gradient taken by CasADi's algorithmic
    differentiation. ``weights`` is the flat vector of :func:`cosim.identification.fann.flatten`,
    ``[W1.ravel(), b1, W2.ravel(), b2]`` with ``W1`` of shape ``(n_h, n_x)`` and ``W2`` of
    shape ``(n_y, n_h)`` raveled row by row.

``narx_online_stream_function(input_lags, input_delay, output_lags, n_h, activation)`` ->
``narx_online_stream(weights, line, sample, offset, scale, gamma, limit) ->
(y_hat, y_out, weights_next, line_next, scaled, n_ok)``
    the same update with the streaming around it, for a learner that calls C once per
    sample: the raw sample ``[u(k), y(k)]`` is scaled, ``scaled = (sample - offset) / scale``;
    the regressor of sample ``k`` is gathered from it and from the delay line of the past
    scaled samples, ``line = [scaled(k-1), .., scaled(k-k0)]`` (``k0`` the largest lag),
    and ``line_next`` is the line one sample later. ``y_out = offset_y + scale_y * y_hat``
    is the estimate in the units of the sample, and ``n_ok`` counts the entries of
    ``weights_next`` with ``|w| <= limit`` (a NaN fails the comparison), so the update
    diverged unless ``n_ok == n_w``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["narx_regressor_function", "narx_step_function", "narx_online_update_function",
           "narx_online_stream_function", "narx_state_names", "narx_dimensions"]

_REQUIRED = ("activation", "input_lags", "input_delay", "output_lags", "input_offset", "input_scale",
             "output_offset", "output_scale", "W1", "b1", "W2", "b2")


def _columns(model: dict):
    lags = [int(v) for v in model["input_lags"]]
    delay = [int(v) for v in model["input_delay"]]
    ylags = [int(v) for v in model["output_lags"]]
    top = max((d + n for d, n in zip(delay, lags) if n > 0), default=0)
    ucols = [(c, j) for j in range(top) for c in range(len(lags)) if delay[c] <= j < delay[c] + lags[c]]
    ycols = [(c, j) for j in range(1, max(ylags, default=0) + 1) for c in range(len(ylags)) if j <= ylags[c]]
    return lags, ylags, ucols, ycols


def narx_dimensions(model: dict) -> dict:
    """``n_u``, ``n_y``, ``n_x`` (regressor), ``n_h``, ``L_u``, ``L_y`` and ``n_state`` of a model dict."""
    _check(model)
    lags, ylags, ucols, ycols = _columns(model)
    L_u = max((j for _, j in ucols), default=0)
    L_y = max(ylags, default=0)
    n_u, n_y = len(lags), len(ylags)
    return {"n_u": n_u, "n_y": n_y, "n_x": len(ucols) + len(ycols), "n_h": int(np.shape(model["W1"])[0]),
            "L_u": L_u, "L_y": L_y, "n_state": n_u * L_u + n_y * max(L_y - 1, 0)}


def narx_state_names(model: dict, input_names=None, output_names=None) -> list[str]:
    """Names of the state entries in layout order, e.g. ``["X(k-1)", .., "Qm_6(k-2)"]``."""
    dims = narx_dimensions(model)
    un = list(input_names or model.get("input_names") or [f"u{i + 1}" for i in range(dims["n_u"])])
    yn = list(output_names or model.get("output_names") or [f"y{i + 1}" for i in range(dims["n_y"])])
    names = [f"{un[c]}(k-{j})" for j in range(1, dims["L_u"] + 1) for c in range(dims["n_u"])]
    names += [f"{yn[c]}(k-{j})" for j in range(2, dims["L_y"] + 1) for c in range(dims["n_y"])]
    return names


def _check(model: dict) -> None:
    if not isinstance(model, dict):
        raise ValueError(f"model must be a dict of weights and lags, got {type(model).__name__}")
    missing = [k for k in _REQUIRED if k not in model]
    if missing:
        raise ValueError(f"model dict lacks the entries {missing}")
    if model["activation"] not in ("tanh", "rbf"):
        raise ValueError(f"model activation must be 'tanh' or 'rbf', got {model['activation']!r}")
    if len(model["input_delay"]) != len(model["input_lags"]):
        raise ValueError(
            f"input_delay has {len(model['input_delay'])} entries but input_lags has {len(model['input_lags'])}"
        )


def _network(model: dict, x_raw):
    """Raw regressor (SX column) -> raw output (SX column), scaling applied explicitly."""
    _check(model)
    lags, ylags, ucols, ycols = _columns(model)
    W1 = np.asarray(model["W1"], dtype=float)
    b1 = np.asarray(model["b1"], dtype=float)
    W2 = np.asarray(model["W2"], dtype=float)
    b2 = np.asarray(model["b2"], dtype=float)
    n_x = len(ucols) + len(ycols)
    if W1.ndim != 2 or W1.shape[1] != n_x:
        raise ValueError(f"W1 must have shape (n_h, {n_x}) for the stored lags, got {W1.shape}")
    n_h = W1.shape[0]
    if b1.shape != (n_h,) or W2.shape != (len(ylags), n_h) or b2.shape != (len(ylags),):
        raise ValueError(f"b1 {b1.shape}, W2 {W2.shape}, b2 {b2.shape} do not fit W1 {W1.shape} and "
                         f"{len(ylags)} outputs")
    uo, us = np.asarray(model["input_offset"], float), np.asarray(model["input_scale"], float)
    yo, ys = np.asarray(model["output_offset"], float), np.asarray(model["output_scale"], float)
    off = np.array([uo[c] for c, _ in ucols] + [yo[c] for c, _ in ycols])
    sc = np.array([us[c] for c, _ in ucols] + [ys[c] for c, _ in ycols])
    xs = (x_raw - ca.DM(off)) / ca.DM(sc)
    a = ca.mtimes(ca.DM(W1), xs) + ca.DM(b1)
    h = ca.tanh(a) if model["activation"] == "tanh" else ca.exp(-a * a)
    y_s = ca.mtimes(ca.DM(W2), h) + ca.DM(b2)
    return ca.DM(yo) + ca.DM(ys) * y_s


def narx_regressor_function(model: dict) -> ca.Function:
    """The network as ``regressor(regressor[n_x]) -> (y_hat[n_y])`` on raw (SI-unit) values."""
    dims = narx_dimensions(model)
    x = ca.SX.sym("regressor", dims["n_x"])
    return ca.Function("regressor", [x], [_network(model, x)], ["regressor"], ["y_hat"])


def narx_step_function(model: dict) -> ca.Function:
    """The streaming predictor ``narx_step(u_new, y_new, state) -> (y_hat, state_next)`` (layout: module docstring)."""
    dims = narx_dimensions(model)
    _, _, ucols, ycols = _columns(model)
    n_u, n_y, L_u, L_y = dims["n_u"], dims["n_y"], dims["L_u"], dims["L_y"]
    u_new = ca.SX.sym("u_new", n_u)
    y_new = ca.SX.sym("y_new", n_y)
    state = ca.SX.sym("state", dims["n_state"])
    nsu = n_u * L_u
    # u_line[j] = u(k-j), j = 0..L_u ; y_line[j-1] = y(k-j), j = 1..L_y
    u_line = [u_new] + [state[n_u * (j - 1) : n_u * j] for j in range(1, L_u + 1)]
    y_line = ([y_new] if L_y >= 1 else []) + [state[nsu + n_y * (j - 2) : nsu + n_y * (j - 1)]
                                              for j in range(2, L_y + 1)]
    entries = [u_line[j][c] for c, j in ucols] + [y_line[j - 1][c] for c, j in ycols]
    x = ca.vertcat(*entries) if entries else ca.SX(0, 1)
    y_hat = _network(model, x)
    nxt = u_line[:L_u] + y_line[: max(L_y - 1, 0)]
    state_next = ca.vertcat(*nxt) if nxt else ca.SX(0, 1)
    return ca.Function("narx_step", [u_new, y_new, state], [y_hat, state_next],
                       ["u_new", "y_new", "state"], ["y_hat", "state_next"])


def narx_online_update_function(n_x: int, n_h: int, n_y: int, activation: str = "tanh") -> ca.Function:
    """One on-line estimation-and-identification sample as ``narx_online_update`` (layout: module docstring).

    Parameters
    ----------
    n_x : int
        Regressor length (eq. (7)), >= 1.
    n_h : int
        Hidden neurons, >= 1.
    n_y : int
        Outputs, >= 1.
    activation : {"tanh", "rbf"}
        Hidden-layer function of eq. (5): ``tanh(n)`` or ``exp(-n**2)``; the output layer is linear.

    Returns
    -------
    casadi.Function
        ``narx_online_update(weights[n_w], x[n_x], target[n_y], gamma) -> (y_hat[n_y], weights_next[n_w])``
        with ``n_w = n_h (n_x + 1) + n_y (n_h + 1)``; all values in scaled (network) units,
        ``gamma`` the learning rate of the paper.
    """
    for what, v in (("n_x", n_x), ("n_h", n_h), ("n_y", n_y)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{what} must be an int >= 1, got {v!r}")
    if activation not in ("tanh", "rbf"):
        raise ValueError(f"activation must be 'tanh' or 'rbf', got {activation!r}")
    n_x, n_h, n_y = int(n_x), int(n_h), int(n_y)
    n_w = n_h * (n_x + 1) + n_y * (n_h + 1)
    w = ca.SX.sym("weights", n_w)
    x = ca.SX.sym("x", n_x)
    target = ca.SX.sym("target", n_y)
    gamma = ca.SX.sym("gamma")
    i1 = n_h * n_x
    i2 = i1 + n_h
    i3 = i2 + n_y * n_h
    # casadi reshapes column by column: the transpose turns the row-major ravel back into the matrix
    W1 = ca.reshape(w[:i1], n_x, n_h).T
    b1 = w[i1:i2]
    W2 = ca.reshape(w[i2:i3], n_h, n_y).T
    b2 = w[i3:]
    a = ca.mtimes(W1, x) + b1
    h = ca.tanh(a) if activation == "tanh" else ca.exp(-a * a)
    y_hat = ca.mtimes(W2, h) + b2
    E = 0.5 * ca.sumsqr(target - y_hat)
    w_next = w - gamma * ca.gradient(E, w)
    return ca.Function("narx_online_update", [w, x, target, gamma], [y_hat, w_next],
                       ["weights", "x", "target", "gamma"], ["y_hat", "weights_next"], {"cse": True})


def narx_online_stream_function(input_lags, input_delay, output_lags, n_h: int,
                                activation: str = "tanh") -> ca.Function:
    """:func:`narx_online_update_function` with the scaling, delay line and divergence test around it.

    Parameters
    ----------
    input_lags, input_delay : sequence of int
        Per input channel: number of lags and first lag (eq. (7); layout of :mod:`symbolic.narx.regressors`).
    output_lags : sequence of int
        Per output channel: number of lags, lags ``1 .. n``.
    n_h : int
        Hidden neurons, >= 1.
    activation : {"tanh", "rbf"}

    Returns
    -------
    casadi.Function
        ``narx_online_stream(weights[n_w], line[k0 n_s], sample[n_s], offset[n_s], scale[n_s], gamma, limit)
        -> (y_hat[n_y], y_out[n_y], weights_next[n_w], line_next[k0 n_s], scaled[n_s], n_ok)`` with
        ``n_s = n_u + n_y`` (layout: module docstring).
    """
    lags = [int(v) for v in input_lags]
    delay = [int(v) for v in input_delay]
    ylags = [int(v) for v in output_lags]
    if len(delay) != len(lags):
        raise ValueError(f"input_delay has {len(delay)} entries but input_lags has {len(lags)}")
    if not ylags or min(lags + delay + ylags, default=0) < 0:
        raise ValueError(f"need >= 1 output channel and lags/delays >= 0, got input_lags={lags}, "
                         f"input_delay={delay}, output_lags={ylags}")
    _, _, ucols, ycols = _columns({"input_lags": lags, "input_delay": delay, "output_lags": ylags})
    n_u, n_y = len(lags), len(ylags)
    n_s = n_u + n_y
    n_x = len(ucols) + len(ycols)
    if n_x == 0:
        raise ValueError(f"the regressor is empty: input_lags={lags}, output_lags={ylags}")
    k0 = max([j for _, j in ucols] + ylags)
    update = narx_online_update_function(n_x, n_h, n_y, activation)
    n_w = update.nnz_in(0)
    w = ca.SX.sym("weights", n_w)
    line = ca.SX.sym("line", k0 * n_s)
    sample = ca.SX.sym("sample", n_s)
    offset = ca.SX.sym("offset", n_s)
    scale = ca.SX.sym("scale", n_s)
    gamma = ca.SX.sym("gamma")
    limit = ca.SX.sym("limit")
    scaled = (sample - offset) / scale
    rows = [scaled] + [line[n_s * j : n_s * (j + 1)] for j in range(k0)]  # rows[j] = scaled(k - j)
    x = ca.vertcat(*[rows[j][c] for c, j in ucols], *[rows[j][n_u + c] for c, j in ycols])
    y_hat, w_next = update(w, x, scaled[n_u:], gamma)
    y_out = offset[n_u:] + scale[n_u:] * y_hat
    line_next = ca.vertcat(*rows[:k0]) if k0 else ca.SX(0, 1)
    n_ok = ca.sum1(ca.le(ca.fabs(w_next), limit))
    return ca.Function("narx_online_stream", [w, line, sample, offset, scale, gamma, limit],
                       [y_hat, y_out, w_next, line_next, scaled, n_ok],
                       ["weights", "line", "sample", "offset", "scale", "gamma", "limit"],
                       ["y_hat", "y_out", "weights_next", "line_next", "scaled", "n_ok"], {"cse": True})
