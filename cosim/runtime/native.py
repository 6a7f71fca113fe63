"""The runtime's native code: its C (``native.c``) compiled once through :mod:`fmus.codegen`, loaded with cffi, and the
kernel a block hands to the compiled run loop.

A block whose work is C exposes it as a :class:`NativeKernel`: a context struct and the C entry
points ``evaluate(ctx, t)`` and ``step(ctx, t, h)`` (see ``native.h``). The block's own Python
methods make one cffi call of the same entry points, and the compiled run loop
(:func:`cosim.runtime.algorithm.run`) calls them with no Python in between; both see one state.
The kernels here are generic (an FMU's set + doStep + get, a resampled table, an error-feedback
law); the identification package adds its NARX network and on-line learner on the same structs.

cffi is used in ABI mode (``ffi.dlopen`` of the library built by the toolkit's own compiler
cache): its calls cost less than ctypes calls with ``argtypes`` (``benchmarks/bench_fmu.py``,
table 4), its structs are declared once from the C header, and it needs no compiler at install
time. cffi is the maintained FFI of the PyPy project, a dependency of much of the scientific
Python stack.

>>> ffi, lib = library()
>>> grid = np.array([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0]])
>>> y = np.zeros(2)
>>> table = ffi.new("cosim_table *", {"grid": pointer(grid), "rows": 3, "cols": 2, "t0": 0.0, "h0": 0.5,
...                                   "y": pointer(y)})
>>> lib.cosim_table_step(table, 0.5, 0.5), y.tolist()        # the row of t + h = 1.0 s
(0, [4.0, 5.0])
"""

from __future__ import annotations

import ctypes
import functools
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["library", "pointer", "NativeKernel", "casadi_entry", "table_kernel", "feedback_kernel"]

_HERE = Path(__file__).resolve().parent
_LOCK = threading.Lock()
_LOADED: list = []


def library():
    """``(ffi, lib)``: the compiled ``native.c`` (built once per content hash) and its cffi declarations.

    Loaded once per process, under a lock (threads may ask at the same time).

    Raises
    ------
    RuntimeError
        There is no C compiler (the message names what needs one), or the C did not compile.
    """
    with _LOCK:
        if not _LOADED:
            _LOADED.append(_build_library())
        return _LOADED[0]


def _build_library():
    import cffi

    from fmus.build import fmi_headers_dir
    from fmus.codegen import compiled_library

    header = (_HERE / "native.h").read_text()
    sources = {"native.c": (_HERE / "native.c").read_text(), "native.h": header}
    try:
        # no -Werror here: a warning of another compiler version must not make the master unusable (the tests
        # compile this C with -Wall -Wextra -Werror)
        path = compiled_library("cosim_native", sources, include_dirs=(fmi_headers_dir(),))
    except RuntimeError as exc:
        raise RuntimeError(f"the co-simulation runtime needs its native code (cosim/runtime/native.c) compiled: "
                           f"{exc}") from exc
    ffi = cffi.FFI()
    ffi.cdef(header)
    return ffi, ffi.dlopen(str(path), ffi.RTLD_NOW | ffi.RTLD_LOCAL)


def pointer(array: np.ndarray, offset: int = 0, ctype: str = "double *"):
    """A cffi pointer to element ``offset`` of a C-contiguous numpy array (which the caller keeps alive)."""
    if not (isinstance(array, np.ndarray) and array.flags.c_contiguous):
        raise ValueError(f"a native buffer must be a C-contiguous numpy array, got {type(array).__name__}")
    ffi, _ = library()
    return ffi.cast(ctype, array.ctypes.data + offset * array.itemsize)


@dataclass
class NativeKernel:
    """What a block hands to the compiled run loop (:meth:`cosim.runtime.blocks.Block.native_kernel`).

    Attributes
    ----------
    ctx : cffi pointer
        The kernel's struct.
    evaluate, step : cffi function pointers or None
        ``int evaluate(void *ctx, double t)`` and ``int step(void *ctx, double t, double h)``; None:
        the loop calls the block's Python method instead.
    finish : callable
        ``finish(phase, code, t, h)`` for a code >= 2 of an entry point (``phase`` ``"evaluate"`` or
        ``"step"``): returns the step's :class:`~cosim.runtime.blocks.Status` (``None`` for an
        evaluation) or raises the error the code stands for, as the block's Python method would.
    keep : tuple
        Objects the pointers point into, kept alive with the kernel.
    """

    ctx: object
    evaluate: object = None
    step: object = None
    finish: Callable | None = None
    keep: tuple = field(default=(), repr=False)


def casadi_entry(functions: Mapping[str, object], label: str) -> dict[str, object]:
    """The batch drivers ``<f>_batch`` of CasADi Functions, built through :mod:`fmus.codegen`, as cffi pointers.

    Parameters
    ----------
    functions : mapping of str to casadi.Function
    label : str
        The library's name (a C identifier); the cache is keyed by the generated C.

    Returns
    -------
    dict
        Key -> ``cosim_casadi_fn`` pointer; the loaded library is kept alive by this module.
    """
    from fmus.codegen import compiled_library, generate_sources

    fs = list(functions.values())
    path = compiled_library(label, generate_sources(fs, label))
    lib = _casadi_library(str(path))
    ffi, _ = library()
    return {key: ffi.cast("cosim_casadi_fn", ctypes.cast(getattr(lib, f"{f.name()}_batch"), ctypes.c_void_p).value)
            for key, f in functions.items()}


@functools.lru_cache(maxsize=None)
def _casadi_library(path: str):
    # loaded once per file and never unloaded: kernels hold pointers into it
    return ctypes.CDLL(path)


def table_kernel(grid: np.ndarray, t0: float, h0: float, y: np.ndarray) -> NativeKernel:
    """``y = grid[round((t + h - t0) / h0)]`` at every step (the last row held): a resampled source."""
    grid = np.ascontiguousarray(grid, dtype=float)
    ffi, lib = library()
    ctx = ffi.new("cosim_table *", {"grid": pointer(grid), "rows": grid.shape[0], "cols": grid.shape[1],
                                    "t0": float(t0), "h0": float(h0), "y": pointer(_checked(y, grid.shape[1]))})
    return NativeKernel(ctx, step=lib.cosim_table_step, finish=_never, keep=(grid, y))


def feedback_kernel(K: np.ndarray, ref: np.ndarray, meas: np.ndarray, ff: np.ndarray, y: np.ndarray) -> NativeKernel:
    """``y = K (ref - meas) + ff`` at every evaluation (views of the block's buffers, updated in place)."""
    K = np.ascontiguousarray(K, dtype=float)
    n_y, n_e = K.shape
    e = np.empty(n_e)
    ffi, lib = library()
    ctx = ffi.new("cosim_feedback *", {"n_e": n_e, "n_y": n_y, "K": pointer(K), "ref": pointer(_checked(ref, n_e)),
                                       "meas": pointer(_checked(meas, n_e)), "ff": pointer(_checked(ff, n_y)),
                                       "e": pointer(e), "y": pointer(_checked(y, n_y))})
    return NativeKernel(ctx, evaluate=lib.cosim_feedback_evaluate, finish=_never, keep=(K, ref, meas, ff, e, y))


def _checked(a: np.ndarray, n: int) -> np.ndarray:
    if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous and a.size == n):
        raise ValueError(f"a kernel buffer must be a C-contiguous float64 array of {n} values, got "
                         f"{getattr(a, 'dtype', type(a).__name__)} of shape {getattr(a, 'shape', None)}")
    return a


def _never(phase, code, t, h):
    raise RuntimeError(f"native kernel returned the unexpected code {code} ({phase} at t = {t:.6g} s)")
