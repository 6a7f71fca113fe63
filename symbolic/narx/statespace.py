"""A neural state-space model (residual RNN): a linear state-space core plus small tanh residuals, as casadi Functions.

In scaled units (``u_s = (u - offset_u) / scale_u``, ``y = offset_y + scale_y y_s``)::

    x(k+1) = A x(k) + B u_s(k) + F tanh(Wx x(k) + Wu u_s(k) + bw)
    y_s(k) = C x(k) + D u_s(k) + G tanh(Vx x(k) + Vu u_s(k) + bv) + c

The linear core ``(A, B, C, D)`` comes from least-squares ARX in block observer-canonical form,
balanced (:func:`arx_state_space`); the residual networks start at zero output (``F = G = 0``), so
training starts from the ARX model and learns what the linear dynamics miss. This is the structure
the 6-PGK paper's NARX (eqs. (5), (7)) becomes when the fed-back outputs are replaced by a state.

Parameter vector ``theta``: the blocks of :func:`ss_parameter_blocks`, each raveled row-major. The
state at the first simulated sample follows from the measured samples before it through the linear
core's observer-canonical form (:func:`initial_state_map`); in training it is a free parameter
started there.

Model dict (``format`` ``"pgk-cosim-ss"``, version 1): ``nx``, ``hidden``, ``input_lags``,
``input_delay``, ``output_lags`` (the ARX initialisation), names, units, the four scaling arrays,
the blocks of :func:`ss_parameter_blocks` as arrays, ``initial_state_map`` (``nx x (k0 (n_u + n_y))``,
acting on the scaled samples ``[s(k0-1), .., s(0)]``, ``s = [u, y]``), ``hyperparameters`` and
``training``; checked by :func:`validate_ss`.

Examples
--------
>>> import numpy as np
>>> A, B, C, D = block_arx_state_space([np.array([[0.5]])], [np.array([[0.0]]), np.array([[1.0]])])
>>> A.tolist(), B.tolist(), C.tolist(), D.tolist()     # y(k) = 0.5 y(k-1) + u(k-1)
([[0.5]], [[1.0]], [[1.0]], [[0.0]])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np

from symbolic.narx.regressors import RegressorSpec
from symbolic.narx.schema import ModelSchemaError

__all__ = ["SS_FORMAT", "SS_VERSION", "ss_parameter_blocks", "ss_n_parameters", "block_arx_state_space", "balance",
           "initial_state_map", "ss_train_step_function", "ss_loss_function", "ss_step_function", "validate_ss",
           "CheckedStateSpace"]

SS_FORMAT = "pgk-cosim-ss"
SS_VERSION = 1


def ss_parameter_blocks(nx: int, n_u: int, n_y: int, n_h: int) -> list[tuple[str, tuple]]:
    """``(name, shape)`` of the blocks of ``theta`` in order."""
    return [("A", (nx, nx)), ("B", (nx, n_u)), ("C", (n_y, nx)), ("D", (n_y, n_u)),
            ("Wx", (n_h, nx)), ("Wu", (n_h, n_u)), ("bw", (n_h,)), ("F", (nx, n_h)),
            ("Vx", (n_h, nx)), ("Vu", (n_h, n_u)), ("bv", (n_h,)), ("G", (n_y, n_h)), ("c", (n_y,))]


def ss_n_parameters(nx: int, n_u: int, n_y: int, n_h: int) -> int:
    """Length of ``theta``."""
    return int(sum(np.prod(shape) for _, shape in ss_parameter_blocks(nx, n_u, n_y, n_h)))


def _blocks(theta, nx, n_u, n_y, n_h) -> dict:
    out, i = {}, 0
    for name, shape in ss_parameter_blocks(nx, n_u, n_y, n_h):
        size = int(np.prod(shape))
        part = theta[i : i + size]
        out[name] = part if len(shape) == 1 else ca.reshape(part, shape[1], shape[0]).T  # row-major ravel
        i += size
    return out


def _dynamics(p: dict, x, u):
    x_next = ca.mtimes(p["A"], x) + ca.mtimes(p["B"], u) + ca.mtimes(p["F"], ca.tanh(
        ca.mtimes(p["Wx"], x) + ca.mtimes(p["Wu"], u) + p["bw"]))
    y = ca.mtimes(p["C"], x) + ca.mtimes(p["D"], u) + ca.mtimes(p["G"], ca.tanh(
        ca.mtimes(p["Vx"], x) + ca.mtimes(p["Vu"], u) + p["bv"])) + p["c"]
    return x_next, y


def block_arx_state_space(A_lags, B_lags):
    """The block observer-canonical realisation of ``y(k) = sum_l A_l y(k-l) + sum_j B_j u(k-j)``.

    ``A_lags[l-1]`` (``n_y x n_y``) for ``l = 1 .. n`` and ``B_lags[j]`` (``n_y x n_u``) for ``j = 0 .. n``;
    returns ``(A, B, C, D)`` with ``n n_y`` states, ``x_i(k+1) = A_i y(k) + x_{i+1}(k) + B_i u(k)``
    and ``y = x_1 + B_0 u``.
    """
    n = len(A_lags)
    n_y, n_u = np.asarray(B_lags[0]).shape
    nx = n * n_y
    A = np.zeros((nx, nx))
    B = np.zeros((nx, n_u))
    B0 = np.asarray(B_lags[0], dtype=float)
    for i in range(n):
        Ai = np.asarray(A_lags[i], dtype=float)
        A[i * n_y : (i + 1) * n_y, :n_y] = Ai
        if i + 1 < n:
            A[i * n_y : (i + 1) * n_y, (i + 1) * n_y : (i + 2) * n_y] = np.eye(n_y)
        B[i * n_y : (i + 1) * n_y] = np.asarray(B_lags[i + 1], dtype=float) + Ai @ B0
    C = np.zeros((n_y, nx))
    C[:, :n_y] = np.eye(n_y)
    return A, B, C, B0.copy()


def balance(A, B, C):
    """A balanced realisation ``(T^-1 A T, T^-1 B, C T, T^-1)`` of a stable ``A`` (square-root method, both
    Gramians equal and diagonal); an unstable or unbalanceable system is returned unchanged with ``T^-1 = I``."""
    import scipy.linalg as sla

    nx = len(A)
    if nx == 0 or np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        return A, B, C, np.eye(nx)
    try:
        Wc = sla.solve_discrete_lyapunov(A, B @ B.T)
        Wo = sla.solve_discrete_lyapunov(A.T, C.T @ C)
        eps = 1e-12 * max(np.trace(Wc), np.trace(Wo), 1e-300)
        Lc = np.linalg.cholesky(Wc + eps * np.eye(nx))
        Lo = np.linalg.cholesky(Wo + eps * np.eye(nx))
        U, s, Vt = np.linalg.svd(Lo.T @ Lc)
    except np.linalg.LinAlgError:
        return A, B, C, np.eye(nx)
    S = np.diag(s ** -0.5)
    T = Lc @ Vt.T @ S
    Ti = S @ U.T @ Lo.T
    return Ti @ A @ T, Ti @ B, C @ T, Ti


def _arx_blocks(spec: RegressorSpec, coef: np.ndarray, order: int):
    """``A_l`` (l = 1 .. order) and ``B_j`` (j = 0 .. order) from ARX coefficients in the regressor layout."""
    n_u, n_y = spec.n_inputs, spec.n_outputs
    A_lags = [np.zeros((n_y, n_y)) for _ in range(order)]
    B_lags = [np.zeros((n_y, n_u)) for _ in range(order + 1)]
    n_xu = len(spec.input_columns)
    for col, (c, lag) in enumerate(spec.input_columns):
        B_lags[lag][:, c] = coef[:, col]
    for col, (c, lag) in enumerate(spec.output_columns):
        A_lags[lag - 1][:, c] = coef[:, n_xu + col]
    return A_lags, B_lags


def arx_state_space(spec: RegressorSpec, coef: np.ndarray):
    """The balanced state-space form of ARX coefficients ``coef`` (``n_y x n_x``, regressor layout), and its state map.

    Returns ``(A, B, C, D, M)`` where ``M`` maps the scaled past samples ``[s(k-1), .., s(k-n)]``
    (``s = [u, y]``, ``n = max(input_history, output_history, 1)``) to the state at ``k``.
    """
    order = max(spec.input_history, spec.output_history, 1)
    A_lags, B_lags = _arx_blocks(spec, coef, order)
    A, B, C, D = block_arx_state_space(A_lags, B_lags)
    A, B, C, Ti = balance(A, B, C)
    return A, B, C, D, Ti @ _ocf_state_map(A_lags, B_lags)


def _ocf_state_map(A_lags, B_lags) -> np.ndarray:
    """``x_i(k) = sum_{l=i}^{n} (A_l y(k-1-l+i) + B_l u(k-1-l+i))`` as a matrix on ``[s(k-1), .., s(k-n)]``."""
    n = len(A_lags)
    n_y, n_u = B_lags[0].shape
    n_s = n_u + n_y
    M = np.zeros((n * n_y, n * n_s))
    for i in range(1, n + 1):
        for lag_l in range(i, n + 1):
            back = lag_l - i + 1  # sample s(k - back)
            rows = slice((i - 1) * n_y, i * n_y)
            cols = slice((back - 1) * n_s, back * n_s)
            M[rows, cols][:, :n_u] += B_lags[lag_l]
            M[rows, cols][:, n_u:] += A_lags[lag_l - 1]
    return M


def initial_state_map(M: np.ndarray, n_u: int, n_y: int, k0: int) -> np.ndarray:
    """``M`` widened to the ``k0`` past samples ``[s(k0-1), .., s(0)]`` (zero columns beyond its order)."""
    n_s = n_u + n_y
    out = np.zeros((M.shape[0], k0 * n_s))
    width = min(M.shape[1], out.shape[1])
    out[:, :width] = M[:, :width]
    return out


def ss_train_step_function(nx: int, n_u: int, n_y: int, n_h: int) -> ca.Function:
    """One simulated sample for training: ``ss_train_step(acc, d, theta) -> (acc_next, y_hat)``.

    ``acc = [x, sse]``, ``d = [u_s, y_s, w]`` (scaled input, scaled target, weight), ``theta`` the
    parameters followed by the initial state (unused here: it enters through the first ``acc``).
    """
    n_p = ss_n_parameters(nx, n_u, n_y, n_h)
    theta = ca.SX.sym("theta", n_p + nx)
    acc = ca.SX.sym("acc", nx + 1)
    d = ca.SX.sym("d", n_u + n_y + 1)
    p = _blocks(theta, nx, n_u, n_y, n_h)
    x_next, y = _dynamics(p, acc[:nx], d[:n_u])
    err = y - d[n_u : n_u + n_y]
    acc_next = ca.vertcat(x_next, acc[nx] + d[n_u + n_y] * ca.sumsqr(err))
    return ca.Function("ss_train_step", [acc, d, theta], [acc_next, y], ["acc", "d", "theta"], ["acc_next", "y_hat"],
                       {"cse": True})


def ss_loss_function(nx: int, n_u: int, n_y: int, n_h: int, n: int) -> ca.Function:
    """The free run of ``n`` samples from the initial state in ``theta``: ``ss_simerr(theta, data) -> (sse, grad, y_hat)``.

    ``theta = [parameters, x0]``; ``data`` is ``(n_u + n_y + 1) x n`` (columns ``[u_s, y_s, w]``);
    ``grad = d sse / d theta`` by reverse-mode AD through :func:`symbolic.narx.simulation.fold_shared`.
    """
    from symbolic.narx.simulation import fold_shared

    step = ss_train_step_function(nx, n_u, n_y, n_h)
    fold = fold_shared(step, int(n), name="ss_fold")
    theta = ca.MX.sym("theta", step.nnz_in(2))
    data = ca.MX.sym("data", step.nnz_in(1), int(n))
    acc, Y = fold(ca.vertcat(theta[theta.numel() - nx :], 0), data, theta)
    sse = acc[nx]
    return ca.Function("ss_simerr", [theta, data], [sse, ca.gradient(sse, theta), Y], ["theta", "data"],
                       ["sse", "grad", "y_hat"])


@dataclass(frozen=True)
class CheckedStateSpace:
    """What :func:`validate_ss` returns: dimensions and the arrays as floats."""

    nx: int
    n_u: int
    n_y: int
    n_h: int
    k0: int
    arrays: dict


def validate_ss(model, *, source=None) -> CheckedStateSpace:
    """Check a state-space model dict (module docstring).

    Raises
    ------
    ModelSchemaError
        A wrong format or version, a missing field, or an array of the wrong shape or with non-finite entries.
    """
    where = "model dict" if source is None else f"model file {source}"
    if not isinstance(model, Mapping):
        raise ModelSchemaError(f"{where} must be a dict, got {type(model).__name__}")
    if model.get("format") != SS_FORMAT:
        raise ModelSchemaError(f"{where} is not a {SS_FORMAT} model: field 'format' is {model.get('format')!r}")
    if model.get("version") != SS_VERSION:
        raise ModelSchemaError(f"{where}: unsupported version {model.get('version')!r}, expected {SS_VERSION}")
    try:
        spec = RegressorSpec.from_lags(model["input_lags"], model["output_lags"], model["input_delay"])
        nx, n_h = int(model["nx"]), int(model["hidden"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelSchemaError(f"{where}: lags, 'nx' or 'hidden' missing or invalid: {exc}") from None
    n_u, n_y, k0 = spec.n_inputs, spec.n_outputs, spec.max_lag
    expect = dict(ss_parameter_blocks(nx, n_u, n_y, n_h))
    expect.update(input_offset=(n_u,), input_scale=(n_u,), output_offset=(n_y,), output_scale=(n_y,),
                  initial_state_map=(nx, k0 * (n_u + n_y)))
    arrays = {}
    for k, shape in expect.items():
        if k not in model:
            raise ModelSchemaError(f"{where} lacks the field {k!r}")
        try:
            a = np.array(model[k], dtype=float).reshape(shape) if np.size(model[k]) == np.prod(shape) else None
        except (TypeError, ValueError):
            a = None
        if a is None:
            raise ModelSchemaError(f"{where}: field {k!r} must be an array of shape {shape}, got "
                                   f"{np.shape(model[k])}")
        if not np.isfinite(a).all():
            raise ModelSchemaError(f"{where}: field {k!r} has non-finite entries")
        arrays[k] = a
    for k in ("input_scale", "output_scale"):
        if not (arrays[k] > 0).all():
            raise ModelSchemaError(f"{where}: field {k!r} must be > 0, got {arrays[k].tolist()}")
    return CheckedStateSpace(nx, n_u, n_y, n_h, k0, arrays)


def ss_step_function(model: dict) -> ca.Function:
    """One sample in raw units: ``ss_step(u_new[n_u], state[nx]) -> (y_hat[n_y], state_next[nx])``.

    ``u_new = u(k)``, ``state = x(k)`` (scaled-unit state), ``y_hat = y(k)``; the scaling is folded in.
    """
    m = validate_ss(model)
    a = m.arrays
    u = ca.SX.sym("u_new", m.n_u)
    x = ca.SX.sym("state", m.nx)
    us = (u - ca.DM(a["input_offset"])) / ca.DM(a["input_scale"])
    p = {k: ca.DM(a[k]) for k, _ in ss_parameter_blocks(m.nx, m.n_u, m.n_y, m.n_h)}
    x_next, ys = _dynamics(p, x, us)
    y = ca.DM(a["output_offset"]) + ca.DM(a["output_scale"]) * ys
    return ca.Function("ss_step", [u, x], [y, x_next], ["u_new", "state"], ["y_hat", "state_next"])
