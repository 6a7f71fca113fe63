"""Simulation-error (free-run, parallel) training of a NARX network: the loss and gradient as generated C, and the optimisers.

The loss is :func:`symbolic.narx.simulation.freerun_loss_function`: the network's free run over
the training record (or over segments of it, each warmed up from measured outputs), the weighted
squared error and its gradient by CasADi's reverse-mode AD. It is generated to C and compiled
once per structure and record length (:func:`fmus.codegen.compiled_library`, cached by content
hash), then called through ctypes with its work arrays on the heap. ``scipy.optimize`` (L-BFGS-B)
or Adam drive it; Levenberg-Marquardt uses the Jacobian of the free-run residuals.

The objective in scaled units is the MSSE of eq. (6) of seed 001 on the free run,
``E = sse / (2 n)`` with ``n`` the number of simulated samples, plus ``alpha / 2 ||theta||^2``.

Examples
--------
>>> import numpy as np
>>> from symbolic.narx.regressors import RegressorSpec
>>> spec = RegressorSpec.from_lags([1], [1], [1])
>>> u = np.sin(0.1 * np.arange(200))[:, None]
>>> y = np.zeros((200, 1))
>>> for k in range(1, 200):
...     y[k] = 0.8 * y[k - 1] + 0.2 * u[k - 1]
>>> problem = SimulationError(spec, n_h=2, activation="tanh", linear=True).setup(u, y)
>>> theta = np.zeros(problem.n_parameters); theta[-2:] = [0.2, 0.8]   # L = [0.2, 0.8]: the true system
>>> value, grad = problem.loss_grad(theta)
>>> bool(value < 1e-20)
True
"""

from __future__ import annotations

import ctypes
import time
from dataclasses import dataclass, field

import numpy as np

from symbolic.narx.regressors import RegressorSpec
from symbolic.narx.simulation import freerun_function, freerun_loss_function, n_parameters

__all__ = ["SimulationError", "OptimisationResult", "minimise", "auto_horizons", "OPTIMISERS"]

OPTIMISERS = ("lbfgs", "adam", "lm")
_BLOWN_UP = 1e30


class _HeapCall:
    """A generated-C casadi Function called through ctypes with its work arrays on the heap.

    The batch drivers of :mod:`fmus.codegen` keep the work vector on the stack, which a loop over
    a whole record (megabytes of intermediate states) would overflow.
    """

    def __init__(self, function, prefix: str):
        import casadi as ca  # noqa: F401  (the Function's module; codegen below)

        from fmus.codegen import compiled_library, generate_sources

        name = function.name()
        lib = ctypes.CDLL(str(compiled_library(prefix, generate_sources([function], prefix))))
        sizes = [ctypes.c_longlong() for _ in range(4)]
        work = getattr(lib, f"{name}_work")
        work.argtypes = [ctypes.POINTER(ctypes.c_longlong)] * 4
        work(*[ctypes.byref(s) for s in sizes])
        n_arg, n_res, n_iw, n_w = (int(s.value) for s in sizes)
        self._iw = np.zeros(max(n_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(n_w, 1))
        self._arg = (ctypes.c_void_p * max(n_arg, 1))()
        self._res = (ctypes.c_void_p * max(n_res, 1))()
        self._f = getattr(lib, name)
        self._f.restype = ctypes.c_int
        self._f.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        self.name = name
        self.in_sizes = [function.nnz_in(i) for i in range(function.n_in())]
        self.out_sizes = [function.nnz_out(j) for j in range(function.n_out())]
        self._lib = lib

    def __call__(self, *inputs) -> list[np.ndarray]:
        """Inputs as flat float64 arrays in CasADi's column-major order; returns fresh output arrays."""
        keep = []
        for i, (x, size) in enumerate(zip(inputs, self.in_sizes)):
            a = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
            if a.size != size:
                raise ValueError(f"{self.name}: input {i} has {a.size} entries, expected {size}")
            keep.append(a)
            self._arg[i] = a.ctypes.data
        outs = [np.empty(s) for s in self.out_sizes]
        for j, o in enumerate(outs):
            self._res[j] = o.ctypes.data
        status = self._f(ctypes.cast(self._arg, ctypes.c_void_p), ctypes.cast(self._res, ctypes.c_void_p),
                         self._iw.ctypes.data, self._w.ctypes.data, 0)
        if status:
            raise RuntimeError(f"{self.name}: generated C returned status {status}")
        return outs


def _segments(spec: RegressorSpec, Us: np.ndarray, Ys: np.ndarray, horizon: int | None):
    """Windows (n_win, S) and data (n_d, m S), column-major flat, of the segments of one record."""
    k0 = spec.max_lag
    n_y, L_y = spec.n_outputs, spec.output_history
    Xu = spec.build_input_part(Us)
    T = Ys[k0:]
    n = len(T)
    m = n if horizon is None else min(int(horizon), n)
    S = -(-n // m)
    D = np.zeros((S * m, Xu.shape[1] + n_y + 1))
    D[:n, : Xu.shape[1]] = Xu
    D[:n, Xu.shape[1] : Xu.shape[1] + n_y] = T
    D[:n, -1] = 1.0
    starts = k0 + m * np.arange(S)
    W = np.zeros((S, n_y * L_y))
    for lag in range(1, L_y + 1):  # window of segment s: y(start-1), .., y(start-L_y), all channels per lag
        W[:, (lag - 1) * n_y : lag * n_y] = Ys[starts - lag]
    return W, D, m, S, n


@dataclass
class SimulationError:
    """The simulation-error objective of one network structure on one training record.

    Parameters
    ----------
    spec : RegressorSpec
    n_h : int
        Hidden neurons.
    activation : {"tanh", "rbf"}
    linear : bool
        With the linear bypass ``L x`` (:mod:`symbolic.narx.simulation`).
    horizon : int or None
        Segment length in samples; ``None`` simulates the whole record from its first ``k0``
        measured outputs (full free run). Shorter segments each start from the measured
        outputs before them (truncated simulation error).
    alpha : float
        Weight of ``alpha / 2 ||theta||^2``, >= 0.
    """

    spec: RegressorSpec
    n_h: int
    activation: str = "tanh"
    linear: bool = True
    horizon: int | None = None
    alpha: float = 0.0
    _call: _HeapCall | None = field(default=None, repr=False)

    @property
    def n_parameters(self) -> int:
        return n_parameters(self.spec, self.n_h, self.linear)

    def setup(self, Us: np.ndarray, Ys: np.ndarray) -> "SimulationError":
        """Prepare the segments of the scaled record ``Us`` (N, n_u), ``Ys`` (N, n_y) and compile the loss; returns self."""
        if self.horizon is not None and (isinstance(self.horizon, bool) or int(self.horizon) < 1):
            raise ValueError(f"horizon must be an int >= 1 or None, got {self.horizon!r}")
        if not self.alpha >= 0:
            raise ValueError(f"alpha must be >= 0, got {self.alpha!r}")
        W, D, m, S, n = _segments(self.spec, Us, Ys, self.horizon)
        self._windows = W.ravel()  # (S, n_win) row-major = (n_win, S) column-major
        self._data = D.ravel()
        self.n_samples = n
        spec = self.spec
        lags = "_".join(map(str, spec.input_lags + spec.input_delay + spec.output_lags))
        fn = freerun_loss_function(spec, int(self.n_h), m, S, self.activation, self.linear)
        tag = f"simerr_{self.activation}_{'lin' if self.linear else 'nn'}_{self.n_h}_{lags}_{m}x{S}"
        self._call = _HeapCall(fn, tag[:120])
        self._m, self._S = m, S
        self.horizon_ = m
        return self

    def loss_grad(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        """``E(theta)`` and its gradient (module docstring); ``inf`` and a zero gradient if the free run blows up."""
        sse, grad = self._call(theta, self._windows, self._data)
        n2 = 2.0 * self.n_samples
        value = float(sse[0]) / n2 + 0.5 * self.alpha * float(theta @ theta)
        grad = grad / n2 + self.alpha * theta
        if not (np.isfinite(value) and np.isfinite(grad).all()):
            # the free run blew up: a large finite value lets a line search step back (inf or NaN stop it)
            return _BLOWN_UP, np.zeros_like(theta)
        return value, grad

    def simulate(self, theta: np.ndarray, Us: np.ndarray, Ys: np.ndarray) -> np.ndarray:
        """Free run of the whole record ``Us``, ``Ys`` (scaled) from its first ``k0`` outputs, rows ``k0 ..`` (numpy, for checks)."""
        fn = freerun_function(self.spec, int(self.n_h), len(Us) - self.spec.max_lag, self.activation, self.linear)
        W, D, _, _, _ = _segments(self.spec, Us, Ys, None)
        return np.asarray(fn(theta, W[0], D.T)[1]).T


def auto_horizons(spec: RegressorSpec, L, n_rows: int) -> list:
    """A curriculum of simulation horizons: a few time constants of the linear part, growing 8-fold, then the record.

    The free-run loss over a long record of a lightly damped system is sharply curved in the
    autoregressive coefficients (a small change moves a pole near the unit circle); over
    segments of a few time constants it is not, and its minimiser is close. So training starts
    on segments of ``10 tau`` samples (``tau = -1 / ln max|pole|`` of the output lags of ``L``,
    the ARX initialisation in scaled units; 16 ``k0`` if it is unstable or absent), then 8 times
    longer ones, ending with one free run over all ``n_rows`` samples (``None``).
    """
    n_y, L_y = spec.n_outputs, spec.output_history
    tau = None
    if L is not None and L_y > 0:
        # block companion matrix of the output part: y(k) = sum_l A_l y(k-l) + ...
        n_xu = len(spec.input_columns)
        A = np.zeros((n_y * L_y, n_y * L_y))
        for col, (c, lag) in enumerate(spec.output_columns):
            A[:n_y, (lag - 1) * n_y + c] = np.asarray(L)[:, n_xu + col]
        A[n_y:, :-n_y] = np.eye(n_y * (L_y - 1))
        r = float(np.max(np.abs(np.linalg.eigvals(A))))
        if 0 < r < 1:
            tau = -1.0 / np.log(r)
    first = int(10 * tau) if tau is not None else 16 * max(spec.max_lag, 1)
    first = max(first, 4 * max(spec.max_lag, 1), 16)
    horizons = []
    h = first
    while h < n_rows // 2:
        horizons.append(h)
        h *= 8
    return horizons + [None]


@dataclass
class OptimisationResult:
    """What :func:`minimise` returns: the parameters, the objective per iteration, evaluations and wall time [s]."""

    theta: np.ndarray
    loss_curve: list
    n_evaluations: int
    seconds: float
    message: str = ""


def _budget_message(max_time, done: int, max_iter: int) -> str:
    return f"stopped at the time budget of {max_time:g} s after {done} of {int(max_iter)} iterations"


def minimise(problem: SimulationError, theta0: np.ndarray, *, optimiser: str = "lbfgs", max_iter: int = 1000,
             learning_rate: float = 1e-3, tol: float = 1e-12, progress=None,
             max_time: float | None = None) -> OptimisationResult:
    """Minimise ``problem.loss_grad`` from ``theta0``.

    Parameters
    ----------
    optimiser : {"lbfgs", "adam"}
        ``"lbfgs"``: ``scipy.optimize.minimize(method="L-BFGS-B")`` with the exact gradient,
        ``max_iter`` iterations. ``"adam"``: Adam (Kingma & Ba) with step ``learning_rate``,
        ``max_iter`` steps; the best iterate is returned.
    tol : float
        Relative decrease of the objective at which L-BFGS stops (``ftol``).
    progress : cosim.identification.progress.TrainingProgress, optional
        Told of every iteration (throttled log lines).
    max_time : float, optional
        A wall-clock budget in seconds: the optimiser stops after the first iteration that ends past it and
        returns that iterate (the result's message says so). None: no budget.
    """
    from scipy.optimize import minimize

    theta0 = np.asarray(theta0, dtype=float)
    curve: list[float] = []
    count = [0]
    stopped = [False]  # the time budget ended the run
    t0 = time.perf_counter()

    def fun(theta):
        count[0] += 1
        return problem.loss_grad(theta)

    if optimiser == "lbfgs":
        first, g0 = fun(theta0)
        curve.append(first)
        # L-BFGS-B's first step has unit length; on a free-run loss that is far too long (the run
        # blows up and the line search gives up), so the variables are scaled, z = (theta - theta0) / s,
        # with s the longest step along -g0 among 1, 0.1, .. that decreases the loss
        direction = -g0 / max(float(np.linalg.norm(g0)), 1e-300)
        s = 1.0
        while s > 1e-8 and not fun(theta0 + s * direction)[0] < first:
            s *= 0.1

        def scaled(z):
            value, grad = fun(theta0 + s * z)
            return value, s * grad

        def record(intermediate_result):
            curve.append(float(intermediate_result.fun))
            if progress is not None:
                progress.update(len(curve) - 1, curve[-1])
            if max_time is not None and len(curve) - 1 < int(max_iter) and time.perf_counter() - t0 > max_time:
                stopped[0] = True
                raise StopIteration  # scipy >= 1.11 ends the run and returns this iterate

        res = minimize(scaled, np.zeros_like(theta0), jac=True, method="L-BFGS-B", callback=record,
                       options={"maxiter": int(max_iter), "maxfun": 2 * int(max_iter) + 20, "ftol": tol,
                                "gtol": 0.0, "maxcor": 20})
        theta = theta0 + s * res.x if np.isfinite(res.fun) and res.fun <= first else theta0
        message = _budget_message(max_time, len(curve) - 1, max_iter) if stopped[0] else str(res.message)
        return OptimisationResult(theta, curve, count[0], time.perf_counter() - t0, message)
    if optimiser == "adam":
        b1, b2, eps = 0.9, 0.999, 1e-8
        m = np.zeros_like(theta0)
        v = np.zeros_like(theta0)
        theta = theta0.copy()
        best, best_theta = np.inf, theta0.copy()
        for k in range(1, int(max_iter) + 1):
            value, g = fun(theta)
            curve.append(value)
            if progress is not None:
                progress.update(k, value)
            if value < best:
                best, best_theta = value, theta.copy()
            if not np.isfinite(value):  # blown up: restart from the best point with a smaller step
                theta, m, v = best_theta.copy(), np.zeros_like(m), np.zeros_like(v)
                learning_rate *= 0.5
                continue
            m = b1 * m + (1 - b1) * g
            v = b2 * v + (1 - b2) * g * g
            theta = theta - learning_rate * (m / (1 - b1 ** k)) / (np.sqrt(v / (1 - b2 ** k)) + eps)
            if max_time is not None and time.perf_counter() - t0 > max_time and k < int(max_iter):
                stopped[0] = True
                break
        message = _budget_message(max_time, len(curve), max_iter) if stopped[0] else "adam: max_iter steps"
        return OptimisationResult(best_theta, curve, count[0], time.perf_counter() - t0, message)
    raise ValueError(f"optimiser must be one of ('lbfgs', 'adam'), got {optimiser!r}")
