"""The one-hidden-layer feed-forward network (FANN, eq. (5) of the 6-PGK paper): forward pass, gradients, and
on-line back-propagation advanced for many networks at once.

Every neuron computes eq. (5), ``a = F(sum_j w_j x_j + theta)``. The hidden layer uses

* ``"tanh"`` (HTF): ``F(n) = tanh(n)``;
* ``"rbf"`` (RBF): ``F(n) = exp(-n**2)``, the radial-basis transfer function of the MATLAB
  Neural Network Toolbox (``radbas``) applied to the weighted sum of eq. (5);

and the output layer is linear. Weights of one network are the dict ``{"W1": (n_h, n_x),
"b1": (n_h,), "W2": (n_y, n_h), "b2": (n_y,)}``; the flat parameter vector is
``[W1.ravel(), b1, W2.ravel(), b2]`` (``n_w = n_h (n_x + 1) + n_y (n_h + 1)``).

An optional entry ``"L": (n_y, n_x)`` is a linear bypass, ``y_hat = W2 F(W1 x + b1) + b2 + L x``
(the residual structure of :mod:`symbolic.narx.simulation`): :func:`forward`, :func:`jacobian` and
:func:`freerun_batch` add it when present; :func:`flatten` and :func:`unflatten` cover eq. (5)'s
four blocks only (the estimator appends ``L``).

The per-sample cost is ``E(k) = 1/2 ||y(k) - y_hat(k)||^2`` (in scaled units), so one
on-line back-propagation update with learning rate ``gamma`` is ``w <- w - gamma dE/dw``.
:func:`online_run` does that for a stack of ``B`` networks in one time loop: this is the
vectorised engine behind both :meth:`cosim.identification.narx.NARX.partial_fit` (``B = 1``) and the
paper's study (:mod:`cosim.identification.study.algorithm`), so there is a single implementation of the update.

Examples
--------
>>> w = init_weights(n_x=2, n_h=3, n_y=1, seed=0)
>>> n_weights(2, 3, 1), forward(w, np.zeros((4, 2)), "tanh").shape
(13, (4, 1))
>>> bool(np.array_equal(flatten(unflatten(flatten(w), 2, 3, 1)), flatten(w)))
True

One on-line pass with learning rate 0 only estimates; the estimates are the forward pass:

>>> X, T = np.ones((5, 2)), np.zeros((5, 1))
>>> res = online_run({k: v[None] for k, v in w.items()}, X, T, 0.0, "tanh", store=True)
>>> bool(np.allclose(res.estimates[0], forward(w, X, "tanh")))
True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "ACTIVATIONS",
    "init_weights",
    "n_weights",
    "flatten",
    "unflatten",
    "forward",
    "jacobian",
    "input_jacobian",
    "OnlineResult",
    "online_run",
    "freerun_batch",
]

ACTIVATIONS = ("tanh", "rbf")
_KEYS = ("W1", "b1", "W2", "b2")


def _check_activation(activation: str) -> None:
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")


def n_weights(n_x: int, n_h: int, n_y: int) -> int:
    """Number of weights and biases, ``n_h (n_x + 1) + n_y (n_h + 1)``."""
    return n_h * (n_x + 1) + n_y * (n_h + 1)


def init_weights(n_x: int, n_h: int, n_y: int, seed) -> dict[str, np.ndarray]:
    """Initial weights uniform in [-0.5, 0.5] (Step 0 of the General Algorithm), reproducible from ``seed``.

    One flat vector of ``n_w`` draws from ``numpy.random.default_rng(seed)`` is split in the
    order ``W1, b1, W2, b2``, so a seed fixes the whole weight set.
    """
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-0.5, 0.5, n_weights(n_x, n_h, n_y))
    return unflatten(theta, n_x, n_h, n_y)


def flatten(w: dict[str, np.ndarray]) -> np.ndarray:
    """Flat parameter vector ``[W1.ravel(), b1, W2.ravel(), b2]``."""
    return np.concatenate([np.asarray(w[k], dtype=float).ravel() for k in _KEYS])


def unflatten(theta: np.ndarray, n_x: int, n_h: int, n_y: int) -> dict[str, np.ndarray]:
    """Inverse of :func:`flatten`."""
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (n_weights(n_x, n_h, n_y),):
        raise ValueError(f"theta must have shape ({n_weights(n_x, n_h, n_y)},), got {theta.shape}")
    i = 0
    out = {}
    for k, shape in zip(_KEYS, ((n_h, n_x), (n_h,), (n_y, n_h), (n_y,))):
        size = int(np.prod(shape))
        out[k] = theta[i : i + size].reshape(shape).copy()
        i += size
    return out


def _act(a: np.ndarray, activation: str) -> tuple[np.ndarray, np.ndarray]:
    """Hidden activation and its derivative dF/dn."""
    if activation == "tanh":
        h = np.tanh(a)
        return h, 1.0 - h * h
    h = np.exp(-a * a)
    return h, -2.0 * a * h


def forward(w: dict[str, np.ndarray], X: np.ndarray, activation: str) -> np.ndarray:
    """Network output ``y_hat = W2 F(W1 x + b1) + b2`` for the rows of ``X`` (shape (N, n_x)) -> (N, n_y)."""
    _check_activation(activation)
    h, _ = _act(X @ w["W1"].T + w["b1"], activation)
    y = h @ w["W2"].T + w["b2"]
    return y + X @ w["L"].T if "L" in w else y


def jacobian(w: dict[str, np.ndarray], X: np.ndarray, activation: str) -> tuple[np.ndarray, np.ndarray]:
    """Output and its Jacobian with respect to the flat parameters.

    Returns
    -------
    Yhat : ndarray, shape (N, n_y)
    J : ndarray, shape (N, n_y, n_w)
        ``J[k, i, p] = d y_hat_i(k) / d theta_p``, parameter order of :func:`flatten`, followed by
        ``L.ravel()`` (row-major) when ``w`` has a linear bypass.
    """
    _check_activation(activation)
    W1, W2 = w["W1"], w["W2"]
    N, n_x = X.shape
    n_h, n_y = W1.shape[0], W2.shape[0]
    h, dh = _act(X @ W1.T + w["b1"], activation)
    Yhat = h @ W2.T + w["b2"]
    linear = "L" in w
    if linear:
        Yhat = Yhat + X @ w["L"].T
    G = W2[None, :, :] * dh[:, None, :]  # (N, n_y, n_h): d y_i / d a_j
    n_w = n_weights(n_x, n_h, n_y)
    J = np.empty((N, n_y, n_w + (n_y * n_x if linear else 0)))
    i = n_h * n_x
    J[:, :, :i] = (G[:, :, :, None] * X[:, None, None, :]).reshape(N, n_y, i)
    J[:, :, i : i + n_h] = G
    i += n_h
    J[:, :, i : i + n_y * n_h] = (np.eye(n_y)[None, :, :, None] * h[:, None, None, :]).reshape(N, n_y, n_y * n_h)
    J[:, :, i + n_y * n_h : n_w] = np.eye(n_y)[None]
    if linear:
        J[:, :, n_w:] = (np.eye(n_y)[None, :, :, None] * X[:, None, None, :]).reshape(N, n_y, n_y * n_x)
    return Yhat, J


def input_jacobian(w: dict[str, np.ndarray], X: np.ndarray, activation: str) -> np.ndarray:
    """``d y_hat / d x``, shape (N, n_y, n_x)."""
    _check_activation(activation)
    _, dh = _act(X @ w["W1"].T + w["b1"], activation)
    J = np.einsum("yh,nh,hx->nyx", w["W2"], dh, w["W1"])
    return J + w["L"][None] if "L" in w else J


@dataclass
class OnlineResult:
    """What :func:`online_run` returns for ``B`` networks.

    Attributes
    ----------
    weights : dict of ndarray
        Final stacked weights ``W1 (B, n_h, n_x)``, ``b1 (B, n_h)``, ``W2 (B, n_y, n_h)``, ``b2 (B, n_y)``.
    sq_error : ndarray, shape (B, n_y)
        Sum over the samples of the squared estimation error of the estimates made *before*
        each update (scaled units), the denominator of eq. (6) up to the output scale.
    diverged : ndarray of bool, shape (B,)
        Weights became non-finite or exceeded ``limit`` in magnitude.
    estimates : ndarray, shape (B, N, n_y) or None
        The estimates made before each update (scaled units), if requested.
    """

    weights: dict
    sq_error: np.ndarray
    diverged: np.ndarray
    estimates: np.ndarray | None


def online_run(
    weights: dict,
    X: np.ndarray,
    T: np.ndarray,
    gamma,
    activation: str,
    *,
    hidden_mask: np.ndarray | None = None,
    limit: float = 1e6,
    check_every: int = 50,
    store: bool = False,
    input_mask: np.ndarray | None = None,
    start: np.ndarray | None = None,
    groups: np.ndarray | None = None,
) -> OnlineResult:
    """On-line estimation and identification of the 6-PGK paper, for ``B`` networks in one time loop.

    At each sample ``k``: the estimation phase computes ``y_hat(k)`` with the current weights;
    the identification phase makes one back-propagation step ``w <- w - gamma_b dE(k)/dw``.

    Parameters
    ----------
    weights : dict
        Stacked initial weights (see :class:`OnlineResult`), copied, not modified.
    X : ndarray, shape (N, n_x), or (G, N, n_x) with ``groups``
        Scaled regressors, shared by all networks, or ``G`` sequences of which network ``b``
        sees ``X[groups[b]]``. Columns that a smaller network does not use may be zero-padded
        (see ``input_mask``).
    T : ndarray, shape (N, n_y), or (G, N, n_y) with ``groups``
        Scaled targets.
    gamma : float or ndarray, shape (B,)
        Learning rate of each network.
    activation : {"tanh", "rbf"}
    hidden_mask : ndarray, shape (B, n_h), optional
        1 for the hidden units a network has, 0 for padding (exact: masked units output 0
        and receive no update), so networks with different ``n_h`` share one loop.
    limit : float
        Weight magnitude above which a network counts as diverged.
    check_every : int
        Samples between divergence checks.
    store : bool
        Keep the per-sample estimates.
    input_mask : ndarray, shape (B, n_x), optional
        1 for the regressor columns a network uses, 0 for the others. The masked columns of
        ``W1`` must start at 0; they then stay 0, so networks with different lags can share
        one superset regressor exactly.
    start : ndarray of int, shape (B,), optional
        First row at which each network estimates and learns (rows before it are skipped,
        for networks whose own regressor starts later than the shared one).
    groups : ndarray of int, shape (B,), optional
        Sequence index of each network when ``X`` and ``T`` hold several sequences.
    """
    _check_activation(activation)
    W1 = np.array(weights["W1"], dtype=float)
    b1 = np.array(weights["b1"], dtype=float)
    W2 = np.array(weights["W2"], dtype=float)
    b2 = np.array(weights["b2"], dtype=float)
    B, n_h, n_x = W1.shape
    n_y = W2.shape[1]
    grouped = groups is not None
    if grouped:
        groups = np.asarray(groups, dtype=int)
        if X.ndim != 3 or T.ndim != 3 or groups.shape != (B,):
            raise ValueError(f"groups needs X (G, N, n_x), T (G, N, n_y) and one index per network; got X {X.shape}, "
                             f"T {T.shape}, groups {groups.shape}")
    elif X.ndim != 2 or T.ndim != 2:
        raise ValueError(f"X and T must be 2-D (N, n) without groups, got {X.shape} and {T.shape}")
    N = X.shape[-2]
    if X.shape[-1] != n_x or T.shape[-2] != N or T.shape[-1] != n_y:
        raise ValueError(f"X {X.shape} and T {T.shape} do not match weights W1 {W1.shape}, W2 {W2.shape}")
    g = np.broadcast_to(np.asarray(gamma, dtype=float), (B,)).copy()[:, None]
    mask = None if hidden_mask is None else np.asarray(hidden_mask, dtype=float)
    if mask is not None and mask.all():
        mask = None
    imask = None if input_mask is None else np.asarray(input_mask, dtype=float)
    if imask is not None and imask.all():
        imask = None
    first = None if start is None else np.asarray(start, dtype=int)
    last_start = -1 if first is None else int(first.max())
    sq = np.zeros((B, n_y))
    diverged = np.zeros(B, dtype=bool)
    est = np.empty((B, N, n_y)) if store else None
    tanh = activation == "tanh"
    W1r = W1.reshape(B * n_h, n_x)  # a view: updates of W1 show through
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(N):
            if grouped:
                x = X[groups, k]
                t = T[groups, k]
                a = np.einsum("bhx,bx->bh", W1, x) + b1
            else:
                x = X[k]
                t = T[k]
                a = (W1r @ x).reshape(B, n_h) + b1  # one BLAS gemv for all networks
            if tanh:
                h = np.tanh(a)
                dh = 1.0 - h * h
            else:
                h = np.exp(-a * a)
                dh = -2.0 * a * h
            if mask is not None:
                h = h * mask
                dh = dh * mask
            yhat = np.einsum("byh,bh->by", W2, h) + b2
            e = t - yhat
            if k <= last_start:
                e = e * (k >= first)[:, None]
            if store:
                est[:, k] = yhat
            sq += e * e
            ge = g * e
            delta = np.einsum("byh,by->bh", W2, ge) * dh
            W2 += ge[:, :, None] * h[:, None, :]
            b2 += ge
            if imask is not None:
                W1 += delta[:, :, None] * (imask * x)[:, None, :]
            elif grouped:
                W1 += delta[:, :, None] * x[:, None, :]
            else:
                W1 += delta[:, :, None] * x[None, None, :]
            b1 += delta
            if (k + 1) % check_every == 0 or k == N - 1:
                big = np.maximum(np.abs(W1).max(axis=(1, 2)), np.abs(W2).max(axis=(1, 2)))
                bad = ~(big <= limit) | ~np.isfinite(sq).all(axis=1)
                new = bad & ~diverged
                if new.any():
                    diverged |= new
                    # freeze the diverged networks so they cannot overflow further
                    g[new] = 0.0
                    W1[new] = 0.0
                    b1[new] = 0.0
                    W2[new] = 0.0
                    b2[new] = 0.0
    sq[diverged] = np.nan
    if store:
        est[diverged] = np.nan
    return OnlineResult({"W1": W1, "b1": b1, "W2": W2, "b2": b2}, sq, diverged, est)


def freerun_batch(
    weights: dict,
    Xu: np.ndarray,
    Y0: np.ndarray,
    output_columns: list[tuple[int, int]],
    activation: str,
    *,
    hidden_mask: np.ndarray | None = None,
    start: np.ndarray | None = None,
    Y_rest: np.ndarray | None = None,
    groups: np.ndarray | None = None,
) -> np.ndarray:
    """Free-run (parallel) simulation with frozen weights: past predictions replace measured outputs.

    Parameters
    ----------
    weights : dict
        Stacked weights of ``B`` networks (with ``"L"`` of shape (B, n_y, n_x) for a linear bypass).
    Xu : ndarray, shape (N', n_xu) or (B, N', n_xu)
        Scaled input part of the regressor for samples ``k0 ..``.
    Y0 : ndarray, shape (k0, n_y) or (B, k0, n_y)
        Scaled measured outputs of the first ``k0`` samples (initial conditions).
    output_columns : list of (channel, lag)
        Output part of the regressor (:attr:`symbolic.narx.regressors.RegressorSpec.output_columns`).
    hidden_mask : ndarray, shape (B, n_h), optional
        As for :func:`online_run`.
    start : ndarray of int, shape (B,), optional
        Row from which each network simulates; before it, its outputs are the measured
        ``Y_rest`` (networks with shorter lags sharing a superset regressor start earlier).
    Y_rest : ndarray, shape (N', n_y)
        Scaled measured outputs of samples ``k0 ..``, needed with ``start``.
    groups : ndarray of int, shape (B,), optional
        With ``Xu`` of shape (G, N', n_xu) and ``Y0`` of shape (G, k0, n_y): the sequence of each network.

    Returns
    -------
    ndarray, shape (B, N', n_y)
        Scaled predictions for samples ``k0 ..``; all NaN for a simulation that blows up.
    """
    _check_activation(activation)
    W1, b1, W2, b2 = (np.asarray(weights[k], dtype=float) for k in _KEYS)
    B, n_h, n_x = W1.shape
    n_y = W2.shape[1]
    k0 = Y0.shape[-2]
    Np = Xu.shape[-2]
    buf = np.empty((B, k0 + Np, n_y))
    if groups is not None:
        groups = np.asarray(groups, dtype=int)
        buf[:, :k0] = Y0[groups]
    else:
        buf[:, :k0] = Y0
    first = None if start is None else np.asarray(start, dtype=int)
    if first is not None:
        if Y_rest is None or Y_rest.shape[-2:] != (Np, n_y):
            raise ValueError(f"start needs Y_rest of shape ({Np}, {n_y}) (or (G, {Np}, {n_y}) with groups)")
        buf[:, k0:] = Y_rest if groups is None else Y_rest[groups]
    ch = np.array([c for c, _ in output_columns], dtype=int)
    lag = np.array([lg for _, lg in output_columns], dtype=int)
    mask = None if hidden_mask is None else np.asarray(hidden_mask, dtype=float)
    if mask is not None and mask.all():
        mask = None
    n_xu = Xu.shape[-1]
    # the input part of the hidden sums does not depend on the fed-back outputs: all samples at once
    W1u = np.ascontiguousarray(W1[:, :, :n_xu].transpose(0, 2, 1))  # (B, n_xu, n_h)
    if groups is not None:
        Au = np.stack([Xu[gi] @ W1u[b] for b, gi in enumerate(groups)]) if n_xu else np.zeros((B, Np, n_h))
    elif Xu.ndim == 2:
        Au = np.matmul(Xu[None], W1u) if n_xu else np.zeros((B, Np, n_h))
    else:
        Au = np.matmul(Xu, W1u) if n_xu else np.zeros((B, Np, n_h))
    Au += b1[:, None, :]
    W1y = np.ascontiguousarray(W1[:, :, n_xu:])  # (B, n_h, n_yc)
    linear = "L" in weights
    if linear:  # the bypass: its input part for all samples at once, like the hidden sums
        L = np.asarray(weights["L"], dtype=float)
        Lu = np.ascontiguousarray(L[:, :, :n_xu].transpose(0, 2, 1))  # (B, n_xu, n_y)
        Ly = np.ascontiguousarray(L[:, :, n_xu:])  # (B, n_y, n_yc)
        if groups is not None:
            Bu = np.stack([Xu[gi] @ Lu[b] for b, gi in enumerate(groups)])
        else:
            Bu = np.matmul(Xu[None] if Xu.ndim == 2 else Xu, Lu)
        Bu = Bu + b2[:, None, :]
    with np.errstate(over="ignore", invalid="ignore"):
        for i in range(Np):
            k = k0 + i
            if len(ch):
                past = buf[:, k - lag, ch]
                a = Au[:, i] + np.einsum("bhx,bx->bh", W1y, past)
            else:
                a = Au[:, i]
            h = np.tanh(a) if activation == "tanh" else np.exp(-a * a)
            if mask is not None:
                h = h * mask
            if linear:
                y = np.einsum("byh,bh->by", W2, h) + Bu[:, i]
                if len(ch):
                    y = y + np.einsum("byx,bx->by", Ly, past)
            else:
                y = np.einsum("byh,bh->by", W2, h) + b2
            if first is None:
                buf[:, k] = y
            else:
                on = i >= first
                buf[on, k] = y[on]
    out = buf[:, k0:]
    out[~np.isfinite(out).all(axis=(1, 2))] = np.nan  # a blown-up simulation is NaN throughout
    return out
