"""A trained NARX network (eq. (5) of the 6-PGK paper) as named casadi Functions, built from its weights dict.

Pure: the caller loads the model file (``cosim.identification.narx.NARX.to_dict()`` or the saved JSON/NPZ,
format and validation in :mod:`symbolic.narx.schema`) and passes the dict; nothing here touches files. Regressor
columns and delay lines come from :class:`symbolic.narx.regressors.RegressorSpec` (``sample_columns``,
``state_columns``).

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

from symbolic.narx.regressors import RegressorSpec
from symbolic.narx.schema import ACTIVATIONS, CheckedModel, validate

__all__ = ["narx_regressor_function", "narx_step_function", "narx_online_update_function",
           "narx_online_stream_function", "narx_state_names", "narx_dimensions"]


def narx_dimensions(model: dict) -> dict:
    """``n_u``, ``n_y``, ``n_x`` (regressor), ``n_h``, ``L_u``, ``L_y`` and ``n_state`` of a model dict."""
    checked = validate(model, header=False)
    spec = checked.spec
    return {"n_u": spec.n_inputs, "n_y": spec.n_outputs, "n_x": spec.n_features, "n_h": checked.n_hidden,
            "L_u": spec.input_history, "L_y": spec.output_history, "n_state": len(spec.state_columns)}


def narx_state_names(model: dict, input_names=None, output_names=None) -> list[str]:
    """Names of the state entries in layout order, e.g. ``["X(k-1)", .., "Qm_6(k-2)"]``."""
    spec = validate(model, header=False).spec
    n_u = spec.n_inputs
    un = list(input_names or model.get("input_names") or [f"u{i + 1}" for i in range(n_u)])
    yn = list(output_names or model.get("output_names") or [f"y{i + 1}" for i in range(spec.n_outputs)])
    names = un + yn  # entry j of the stacked sample [u, y]
    return [f"{names[j]}(k-{lag})" for lag, j in spec.state_columns]


def _network(checked: CheckedModel, x_raw):
    """Raw regressor (SX column) -> raw output (SX column), scaling applied explicitly."""
    a = checked.arrays
    off, sc = checked.spec.feature_affine(a["input_offset"], a["input_scale"], a["output_offset"], a["output_scale"])
    xs = (x_raw - ca.DM(off)) / ca.DM(sc)
    n = ca.mtimes(ca.DM(a["W1"]), xs) + ca.DM(a["b1"])
    h = ca.tanh(n) if checked.activation == "tanh" else ca.exp(-n * n)
    y_s = ca.mtimes(ca.DM(a["W2"]), h) + ca.DM(a["b2"])
    if "L" in a:  # the linear bypass of a residual network
        y_s = y_s + ca.mtimes(ca.DM(a["L"]), xs)
    return ca.DM(a["output_offset"]) + ca.DM(a["output_scale"]) * y_s


def narx_regressor_function(model: dict) -> ca.Function:
    """The network as ``regressor(regressor[n_x]) -> (y_hat[n_y])`` on raw (SI-unit) values."""
    checked = validate(model, header=False)
    x = ca.SX.sym("regressor", checked.spec.n_features)
    return ca.Function("regressor", [x], [_network(checked, x)], ["regressor"], ["y_hat"])


def narx_step_function(model: dict) -> ca.Function:
    """The streaming predictor ``narx_step(u_new, y_new, state) -> (y_hat, state_next)`` (layout: module docstring)."""
    checked = validate(model, header=False)
    spec = checked.spec
    n_u, n_y = spec.n_inputs, spec.n_outputs
    u_new = ca.SX.sym("u_new", n_u)
    y_new = ca.SX.sym("y_new", n_y)
    state = ca.SX.sym("state", len(spec.state_columns))
    # entry j of the stacked sample s(k - lag): the newest samples are inputs, the older ones state
    known = {(0, c): u_new[c] for c in range(n_u)}
    known.update({(1, n_u + c): y_new[c] for c in range(n_y)})
    known.update({col: state[i] for i, col in enumerate(spec.state_columns)})
    entries = [known[col] for col in spec.sample_columns]
    x = ca.vertcat(*entries) if entries else ca.SX(0, 1)
    y_hat = _network(checked, x)
    nxt = [known[(lag - 1, j)] for lag, j in spec.state_columns]  # one sample later, every entry is one lag older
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
    if activation not in ACTIVATIONS:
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
    spec = RegressorSpec.from_lags(input_lags, output_lags, input_delay)
    n_u, n_y = spec.n_inputs, spec.n_outputs
    n_s = n_u + n_y
    n_x = spec.n_features
    k0 = spec.max_lag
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
    x = ca.vertcat(*[rows[lag][j] for lag, j in spec.sample_columns])
    y_hat, w_next = update(w, x, scaled[n_u:], gamma)
    y_out = offset[n_u:] + scale[n_u:] * y_hat
    line_next = ca.vertcat(*rows[:k0]) if k0 else ca.SX(0, 1)
    n_ok = ca.sum1(ca.le(ca.fabs(w_next), limit))
    return ca.Function("narx_online_stream", [w, line, sample, offset, scale, gamma, limit],
                       [y_hat, y_out, w_next, line_next, scaled, n_ok],
                       ["weights", "line", "sample", "offset", "scale", "gamma", "limit"],
                       ["y_hat", "y_out", "weights_next", "line_next", "scaled", "n_ok"], {"cse": True})
