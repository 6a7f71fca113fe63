"""Numerical evaluation of the symbolic models: the evaluator interface, CasADi's interpreter, and the plug-in point for compiled C.

:mod:`symbolic` builds ``casadi.Function`` objects and never writes a file or starts a compiler. A
numerical front end such as :class:`symbolic.pgk6.Robot` asks an *evaluator backend* to turn its
Functions into *evaluators*: objects with

- ``ev(*inputs, n=None) -> list[ndarray]``: ``n`` samples per call, each input ``(nnz_in,)``
  (shared by all samples) or ``(n, nnz_in)``; each output ``(n, nnz_out)`` (``(nnz_out,)`` for
  ``n=None``), matrices flattened column-major as in CasADi;
- ``ev.call1(*inputs) -> list[ndarray]``: one sample, outputs ``(nnz_out,)``.

An evaluator may be shared by threads: a call never changes state that another call reads (each
call has its own work memory and returns arrays of its own), and a sample's result does not
depend on the thread, on the batch it is part of, or on its place in it.

A backend is ``backend(functions: dict[str, casadi.Function], label: str) -> dict[str, evaluator]``.
Two exist:

- :func:`interpreted` (here): CasADi's own virtual machine, pure, and slower than compiled C (the
  benchmark ``benchmarks/bench_pgk6.py`` measures both);
- the generated, compiled C of :func:`fmus.codegen.compile_functions`, registered under the entry-point
  group :data:`EVALUATOR_GROUP` by the package's ``pyproject.toml``. It is found at run time through
  the entry point, so :mod:`symbolic` never imports :mod:`fmus` (the import direction stays one way).
  Its batches run SIMD across samples (:class:`fmus.codegen.CompiledFunction`), and it gives the
  interpreter's results bit for bit (IEEE operations in the same order, no fused multiply-add; the
  sign of a zero from ``fmin``/``fmax`` excepted, where CasADi's interpreter and C's functions differ).

:func:`default_backend` picks the compiled backend when it is installed, unless
``$PGK_COSIM_EVALUATOR=interpreted``.

>>> import casadi as ca, numpy as np
>>> x = ca.SX.sym("x", 2)
>>> ev = interpreted({"sq": ca.Function("sq", [x], [x ** 2])}, "demo")["sq"]
>>> ev.call1(np.array([1.5, 2.0]))[0].tolist()
[2.25, 4.0]
>>> ev(np.array([[1.0, 2.0], [3.0, 4.0]]), n=2)[0].tolist()
[[1.0, 4.0], [9.0, 16.0]]
"""

from __future__ import annotations

import os
from collections.abc import Callable
from importlib.metadata import entry_points

import casadi as ca
import numpy as np

__all__ = ["EVALUATOR_GROUP", "InterpretedFunction", "interpreted", "default_backend"]

#: Entry-point group under which a package registers an evaluator backend.
EVALUATOR_GROUP = "pgk_cosim.evaluators"


class InterpretedFunction:
    """A casadi Function evaluated by CasADi's interpreter, with the evaluator interface.

    Shareable by threads: CasADi checks out work memory per call; the cache of mapped Functions
    (one per batch size) may be filled twice by a race, with equal Functions.

    Parameters
    ----------
    function : casadi.Function
        Dense inputs and outputs.
    """

    def __init__(self, function: ca.Function):
        self.function = function
        self.name = function.name()
        self.n_in, self.n_out = function.n_in(), function.n_out()
        self.in_sizes = [function.nnz_in(i) for i in range(self.n_in)]
        self.out_sizes = [function.nnz_out(j) for j in range(self.n_out)]
        self._maps: dict[int, ca.Function] = {}

    def call1(self, *inputs) -> list[np.ndarray]:
        """One sample; returns one flat array per output."""
        if len(inputs) != self.n_in:
            raise TypeError(f"{self.name} takes {self.n_in} inputs, got {len(inputs)}")
        outs = self.function(*[np.asarray(x, dtype=float).reshape(-1) for x in inputs])
        outs = outs if isinstance(outs, (list, tuple)) else [outs]
        return [np.asarray(o, dtype=float).ravel(order="F") for o in outs]

    def __call__(self, *inputs, n: int | None = None) -> list[np.ndarray]:
        """``n`` samples (``None``: one); see the module docs for the shapes."""
        if n is None:
            return self.call1(*inputs)
        if len(inputs) != self.n_in:
            raise TypeError(f"{self.name} takes {self.n_in} inputs, got {len(inputs)}")
        n = int(n)
        f = self._maps.get(n)
        if f is None:
            f = self._maps[n] = self.function.map(n)
        args = []
        for x, size in zip(inputs, self.in_sizes):
            a = np.asarray(x, dtype=float)
            args.append(np.tile(a.reshape(size, 1), (1, n)) if a.ndim <= 1 else a.reshape(n, size).T)
        outs = f(*args)
        outs = outs if isinstance(outs, (list, tuple)) else [outs]
        res = []
        for o, size in zip(outs, self.out_sizes):
            o = np.asarray(o, dtype=float)
            # map concatenates the outputs horizontally: (rows, cols * n), column-major per sample
            res.append(np.ascontiguousarray(o.reshape(o.shape[0], n, -1).transpose(1, 2, 0).reshape(n, size)))
        return res


def interpreted(functions: dict[str, ca.Function], label: str = "") -> dict[str, InterpretedFunction]:
    """The evaluator backend of CasADi's interpreter: no files, no compiler."""
    del label
    return {k: InterpretedFunction(f) for k, f in functions.items()}


def default_backend() -> Callable[[dict, str], dict]:
    """The compiled backend registered under :data:`EVALUATOR_GROUP`, else :func:`interpreted`.

    ``$PGK_COSIM_EVALUATOR`` names the backend (``interpreted``, or an entry-point name such as
    ``compiled``); an unknown name is an error that lists the known ones.
    """
    wanted = os.environ.get("PGK_COSIM_EVALUATOR", "compiled")
    if wanted == "interpreted":
        return interpreted
    found = {ep.name: ep for ep in entry_points(group=EVALUATOR_GROUP)}
    if wanted in found:
        return found[wanted].load()
    if wanted != "compiled":
        raise ValueError(f"$PGK_COSIM_EVALUATOR = {wanted!r} is not a known evaluator backend; "
                         f"known: {['interpreted', *sorted(found)]}")
    return interpreted
