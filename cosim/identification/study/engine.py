"""The study's time loops in C (``engine.c``): the on-line pass and the free run of a stack of networks.

The same arithmetic as :func:`cosim.identification.fann.online_run` and
:func:`cosim.identification.fann.freerun_batch` (which stay the reference, and the engine of
:meth:`cosim.identification.narx.NARX.partial_fit`), with the same arguments and results, but one network after
the other in compiled C instead of one interpreted numpy step per sample for all of them: the
study's cost is then its arithmetic. The sums run in another order than numpy's BLAS and einsum
kernels, so results agree to rounding; where the on-line dynamics amplify rounding (large learning
rates, continued RBF runs), single networks differ by more (the tests measure both).

The C is compiled once per content hash through :func:`fmus.codegen.compiled_library` and loaded
with cffi (ABI mode), which releases the GIL during a call.

>>> from cosim.identification import fann
>>> w = {k: v[None] for k, v in fann.init_weights(2, 3, 1, 0).items()}
>>> X, T = np.linspace(-1, 1, 40).reshape(20, 2), np.linspace(0, 1, 20)[:, None]
>>> ours, theirs = online_run(w, X, T, 0.1, "tanh"), fann.online_run(w, X, T, 0.1, "tanh")
>>> bool(np.allclose(ours.sq_error, theirs.sq_error, rtol=1e-12))
True
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from cosim.identification.fann import ACTIVATIONS, OnlineResult

__all__ = ["online_run", "freerun_batch"]

_HERE = Path(__file__).resolve().parent
_LANES = 4  # networks per vector in engine.c (LANES)
_LOCK = threading.Lock()
_LOADED: list = []


def _library():
    """``(ffi, lib)`` of ``engine.c``, loaded once per process (under a lock: the study's threads may ask together)."""
    with _LOCK:
        if not _LOADED:
            _LOADED.append(_build_library())
        return _LOADED[0]


def _build_library():
    import cffi

    from fmus.codegen import compiled_library

    header = (_HERE / "engine.h").read_text()
    path = compiled_library("cosim_study_engine", {"engine.c": (_HERE / "engine.c").read_text(), "engine.h": header},
                            extra_flags=("-O3", "-ffp-contract=off"))
    ffi = cffi.FFI()
    ffi.cdef(header)
    return ffi, ffi.dlopen(str(path), ffi.RTLD_NOW | ffi.RTLD_LOCAL)


def _check(activation: str) -> None:
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")


def _ptr(ffi, a, ctype="double *"):
    return ffi.NULL if a is None else ffi.cast(ctype, a.ctypes.data)


def _stacked(X, groups, what):
    """``X`` as (G, N, n) and the group index per network (None: all on the one sequence)."""
    X = np.ascontiguousarray(X, dtype=float)
    if groups is None:
        if X.ndim != 2:
            raise ValueError(f"{what} must be 2-D (N, n) without groups, got shape {X.shape}")
        return X[None], None
    if X.ndim != 3:
        raise ValueError(f"{what} must be 3-D (G, N, n) with groups, got shape {X.shape}")
    return X, np.ascontiguousarray(groups, dtype=np.int_)


def online_run(weights: dict, X, T, gamma, activation: str, *, hidden_mask=None, limit: float = 1e6,
               check_every: int = 50, input_mask=None, start=None, groups=None) -> OnlineResult:
    """:func:`cosim.identification.fann.online_run` in C (no ``store``: the study needs no per-sample estimates).

    As there, the masked columns of ``W1`` (``input_mask`` 0) must start at 0 (a ValueError otherwise).
    """
    _check(activation)
    W1, b1, W2, b2 = (np.array(weights[k], dtype=float, order="C") for k in ("W1", "b1", "W2", "b2"))
    B, n_h, n_x = W1.shape
    n_y = W2.shape[1]
    Xs, grp = _stacked(X, groups, "X")
    Ts, _ = _stacked(T, groups, "T")
    N = Xs.shape[1]
    if Xs.shape[2] != n_x or Ts.shape[1:] != (N, n_y) or (grp is not None and grp.shape != (B,)):
        raise ValueError(f"X {np.shape(X)} and T {np.shape(T)} do not match weights W1 {W1.shape}, W2 {W2.shape}")
    g = np.array(np.broadcast_to(np.asarray(gamma, dtype=float), (B,)))
    hm = None if hidden_mask is None else np.ascontiguousarray(hidden_mask, dtype=float)
    im = None if input_mask is None else np.ascontiguousarray(input_mask, dtype=float)
    if im is not None and np.any(W1 * (im == 0.0)[:, None, :]):
        # the loop skips masked columns, which is exact only while their weights are zero
        raise ValueError("the masked regressor columns of W1 (input_mask = 0) must start at 0")
    st = None if start is None else np.ascontiguousarray(start, dtype=np.int_)
    sq = np.zeros((B, n_y))
    diverged = np.zeros(B, dtype=np.int8)
    work = np.empty(_LANES * (n_h * (n_x + n_y + 5) + 3 * n_x + 4 * n_y))
    index = np.empty(n_h + n_x, dtype=np.int_)
    ffi, lib = _library()
    batch = ffi.new("cosim_online_batch *", {
        "B": B, "N": N, "n_x": n_x, "n_h": n_h, "n_y": n_y, "X": _ptr(ffi, Xs), "T": _ptr(ffi, Ts),
        "group": _ptr(ffi, grp, "long *"), "W1": _ptr(ffi, W1), "b1": _ptr(ffi, b1), "W2": _ptr(ffi, W2),
        "b2": _ptr(ffi, b2), "gamma": _ptr(ffi, g),
        "hidden_mask": _ptr(ffi, hm), "input_mask": _ptr(ffi, im), "start": _ptr(ffi, st, "long *"),
        "limit": float(limit), "check_every": int(check_every), "tanh": activation == "tanh", "sq": _ptr(ffi, sq),
        "diverged": ffi.cast("char *", diverged.ctypes.data), "work": _ptr(ffi, work),
        "index": _ptr(ffi, index, "long *")})
    lib.cosim_online_run(batch)
    return OnlineResult({"W1": W1, "b1": b1, "W2": W2, "b2": b2}, sq, diverged.astype(bool), None)


def freerun_batch(weights: dict, Xu, Y0, output_columns, activation: str, *, hidden_mask=None, start=None,
                  Y_rest=None, groups=None) -> np.ndarray:
    """:func:`cosim.identification.fann.freerun_batch` in C: free-run predictions (B, N', n_y), NaN if blown up.

    ``Xu`` is (N', n_xu), shared by the networks, or (G, N', n_xu) with ``groups`` (as ``Y0`` and ``Y_rest``).
    """
    _check(activation)
    W1, b1, W2, b2 = (np.ascontiguousarray(weights[k], dtype=float) for k in ("W1", "b1", "W2", "b2"))
    B, n_h, n_x = W1.shape
    n_y = W2.shape[1]
    Xs, grp = _stacked(Xu, groups, "Xu")
    Y0s, _ = _stacked(Y0, groups, "Y0")
    N, n_xu = Xs.shape[1], Xs.shape[2]
    k0 = Y0s.shape[1]
    rest = None
    if start is not None:
        if Y_rest is None:
            raise ValueError(f"start needs Y_rest of shape ({N}, {n_y}) (or (G, {N}, {n_y}) with groups)")
        rest, _ = _stacked(Y_rest, groups, "Y_rest")
    ch = np.array([c for c, _ in output_columns], dtype=np.int_)
    lag = np.array([lg for _, lg in output_columns], dtype=np.int_)
    if n_xu + len(ch) != n_x:
        raise ValueError(f"Xu has {n_xu} columns and there are {len(ch)} output columns, but W1 takes {n_x}")
    hm = None if hidden_mask is None else np.ascontiguousarray(hidden_mask, dtype=float)
    st = None if start is None else np.ascontiguousarray(start, dtype=np.int_)
    out = np.empty((B, N, n_y))
    buf = np.empty(_LANES * (n_h * (n_x + n_y + 4) + n_x + n_y + (k0 + N) * n_y))
    index = np.empty(n_h + n_x, dtype=np.int_)
    ffi, lib = _library()
    batch = ffi.new("cosim_freerun_batch *", {
        "B": B, "N": N, "n_xu": n_xu, "n_h": n_h, "n_y": n_y, "k0": k0, "n_oc": len(ch), "Xu": _ptr(ffi, Xs),
        "Y0": _ptr(ffi, Y0s), "Y_rest": _ptr(ffi, rest), "group": _ptr(ffi, grp, "long *"),
        "start": _ptr(ffi, st, "long *"), "channel": _ptr(ffi, ch, "long *"), "lag": _ptr(ffi, lag, "long *"),
        "W1": _ptr(ffi, W1), "b1": _ptr(ffi, b1), "W2": _ptr(ffi, W2), "b2": _ptr(ffi, b2),
        "hidden_mask": _ptr(ffi, hm), "tanh": activation == "tanh", "out": _ptr(ffi, out), "buf": _ptr(ffi, buf),
        "index": _ptr(ffi, index, "long *")})
    lib.cosim_freerun(batch)
    return out
