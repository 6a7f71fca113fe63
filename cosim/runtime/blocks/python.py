"""Blocks written in Python: :class:`PythonBlock` (python-control's ``f(t, x, u, params)``)."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable, Mapping, Sequence

import numpy as np

from cosim.runtime.blocks.base import Block, Status, StepDiscarded
from cosim.runtime.integrators import rk4

__all__ = ["PythonBlock"]


class PythonBlock(Block):
    """A block defined by Python functions, in python-control's ``f(t, x, u, params)`` style.

    Parameters
    ----------
    name : str
        Block name.
    outfcn : callable
        ``outfcn(t, x, u, params) -> y``: outputs (flat, in output port order) from time (s),
        state ``x`` and flat inputs ``u`` (input port order). With ports of type String, Binary,
        Int64 or UInt64, ``u`` and ``y`` are sequences of Python values (str, bytes, int, float)
        in port order.
    updfcn : callable, optional
        ``updfcn(t, x, u, params)``: the state derivative ``dx/dt`` (``kind="continuous"``,
        integrated by RK4 with ``substeps`` stages per block step) or the next state
        (``kind="discrete"``, applied once per block step from ``t`` to ``t + h``). A discrete
        update that declares a keyword parameter ``h`` (or ``**kwargs``) also gets the block's step
        length ``h`` [s] (``rate`` times the macro step), ``updfcn(t, x, u, params, h=h)``, so a
        discrete controller or filter need not copy the step into ``params``. It may raise
        :class:`StepDiscarded` to reject a step (the block then returns DISCARD, state unchanged).
    inputs, outputs : sequence of Port or str
    x0 : array_like, optional
        Initial state (default: no state).
    params : dict, optional
        Passed unchanged to the functions.
    kind : {"continuous", "discrete"}
    substeps : int
        RK4 stages per block step (continuous only).
    feedthrough : bool or mapping
        Declared direct feedthrough (see :class:`Block`); default ``True``.
    rate : int
        Multiple of the base step.

    Examples
    --------
    A first-order lag ``x' = (u - x) / tau`` driven by a unit step, integrated by RK4:

    >>> import numpy as np
    >>> from cosim.runtime.system import System
    >>> lag = PythonBlock("lag", updfcn=lambda t, x, u, p: (u - x) / p["tau"], outfcn=lambda t, x, u, p: x,
    ...                   inputs=["u"], outputs=["y"], x0=[0.0], params={"tau": 0.5}, substeps=10,
    ...                   feedthrough=False)
    >>> step = PythonBlock("step", outfcn=lambda t, x, u, p: [1.0], outputs=["y"], feedthrough=False)
    >>> res = System([step, lag], [("step.y", "lag.u")]).run(t_end=1.0, h=0.1)
    >>> bool(abs(res["lag.y"][-1] - (1.0 - np.exp(-2.0))) < 1e-8)
    True

    A discrete integrator ``x(k+1) = x(k) + h u(k)`` that takes its step length from the master:

    >>> acc = PythonBlock("acc", kind="discrete", updfcn=lambda t, x, u, p, h: x + h * u,
    ...                   outfcn=lambda t, x, u, p: x, inputs=["u"], outputs=["y"], x0=[0.0], feedthrough=False)
    >>> System([step, acc], [("step.y", "acc.u")]).run(t_end=1.0, h=0.25)["acc.y"].tolist()
    [0.0, 0.25, 0.5, 0.75, 1.0]
    """

    can_rollback = True

    def __init__(self, name: str, *, outfcn: Callable, updfcn: Callable | None = None,
                 inputs: Sequence = (), outputs: Sequence = (), x0=None, params: dict | None = None,
                 kind: str = "continuous", substeps: int = 1,
                 feedthrough: bool | Mapping[str, Iterable[str]] = True, rate: int = 1):
        super().__init__(name, inputs, outputs, feedthrough=feedthrough, rate=rate)
        if not callable(outfcn):
            raise ValueError(f"block {name!r}: outfcn must be callable, got {outfcn!r}")
        if updfcn is not None and not callable(updfcn):
            raise ValueError(f"block {name!r}: updfcn must be callable or None, got {updfcn!r}")
        if kind not in ("continuous", "discrete"):
            raise ValueError(f"block {name!r}: kind must be 'continuous' or 'discrete', got {kind!r}")
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"block {name!r}: substeps must be an integer >= 1, got {substeps!r}")
        self.x0 = np.zeros(0) if x0 is None else np.array(x0, dtype=float).ravel()
        if self.x0.size and updfcn is None:
            raise ValueError(f"block {name!r}: a state x0 of size {self.x0.size} needs an updfcn")
        self.outfcn, self.updfcn = outfcn, updfcn
        self.params = {} if params is None else dict(params)
        self.kind, self.substeps = kind, substeps
        self.x = self.x0.copy()
        self._saved = self.x0.copy()
        self._objects = bool(self.u_obj.size or self.y_obj.size)
        self._update_takes_h = kind == "discrete" and updfcn is not None and _accepts_keyword(updfcn, "h")

    def _inputs(self):
        """``u`` for the functions: the numeric inputs, or with String / Binary / 64-bit ports every input in port
        order (an object array)."""
        if not self._objects:
            return self.u
        return np.concatenate([self.in_buffer(p.name)[self.in_slices[p.name]] for p in self.inputs]).astype(object) \
            if self.inputs else np.empty(0, dtype=object)

    def _out(self, t):
        if not self._objects:
            self.y[:] = self.outfcn(t, self.x, self.u, self.params)
            return
        values = list(self.outfcn(t, self.x, self._inputs(), self.params))
        i = 0
        for p in self.outputs:
            self.out_buffer(p.name)[self.out_slices[p.name]] = values[i:i + p.size]
            i += p.size

    def setup(self, t0, h, n_steps):
        self.x = self.x0.copy()
        self._reset_inputs()
        y = self.outfcn(t0, self.x, self._inputs(), self.params)
        n = len(y) if self._objects else np.asarray(y, dtype=float).size
        if n != self.n_y + self.y_obj.size:
            raise ValueError(f"block {self.name!r}: outfcn returned {n} values, "
                             f"expected {self.n_y + self.y_obj.size} (outputs {[p.name for p in self.outputs]})")
        self._out(t0)

    def evaluate(self, t):
        self._out(t)

    def step(self, t, h):
        if self.updfcn is not None:
            f, u, p = self.updfcn, self._inputs(), self.params
            try:
                if self.kind == "discrete":
                    x = np.asarray(f(t, self.x, u, p, h=h) if self._update_takes_h else f(t, self.x, u, p), dtype=float)
                else:
                    x = rk4(lambda tj, xj: f(tj, xj, u, p), t, self.x, h, self.substeps)
            except StepDiscarded:
                return Status.DISCARD
            if x.shape != self.x.shape:
                raise ValueError(f"block {self.name!r}: updfcn returned a state of shape {x.shape}, "
                                 f"expected {self.x.shape}")
            self.x = x
        self._out(t + h)
        return Status.OK

    def save(self):
        self._saved = self.x.copy()

    def restore(self):
        self.x = self._saved.copy()


def _accepts_keyword(function: Callable, name: str) -> bool:
    """Whether ``function`` takes a keyword argument ``name`` (by name or through ``**kwargs``)."""
    try:
        params = inspect.signature(function).parameters.values()
    except (TypeError, ValueError):  # a builtin without a signature: call it the plain way
        return False
    return any(q.kind is q.VAR_KEYWORD or (q.name == name and q.kind in (q.POSITIONAL_OR_KEYWORD, q.KEYWORD_ONLY))
               for q in params)
