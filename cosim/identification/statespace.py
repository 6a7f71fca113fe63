"""The neural state-space estimator (residual RNN of :mod:`symbolic.narx.statespace`): ARX-initialised, balanced,
trained on the free-run (simulation) error by L-BFGS or Adam through generated C, with the NARX estimator's API.

``NeuralStateSpace(input_lags, output_lags, input_delay=.., hidden=..)`` takes the lags of a NARX
model: they set the least-squares ARX model whose balanced block observer-canonical form is the
linear core (``nx = n_y * max(input history, output history)`` states), and ``hidden`` tanh units in
each residual network. The free run of a record starts from the state that the linear core's
observer form gives for its first ``k0`` measured samples; in training that initial state is
optimised with the weights. Predictions are free runs (a simulator has no one-step predictor:
``mode="one-step"`` returns the same), aligned with ``Y[k0:]`` like :class:`cosim.identification.narx.NARX`.

Files: ``save``/``load`` (``.json`` or ``.npz``, the dict of :mod:`symbolic.narx.statespace`),
:func:`export_onnx_ss` (graph ``(u, state) -> (y_hat, state_next)`` with the metadata to run it
alone).

Examples
--------
>>> import numpy as np
>>> rng = np.random.default_rng(0)
>>> u = rng.uniform(-1, 1, (400, 1))
>>> y = np.zeros((400, 1))
>>> for k in range(1, 400):
...     y[k] = 0.7 * y[k - 1] + np.tanh(u[k - 1])
>>> m = NeuralStateSpace(1, 1, hidden=3, max_iter=30, random_state=0).fit(u, y)
>>> m.nx_, m.n_weights_, m.predict(u, y).shape
(1, 29, (399, 1))
>>> bool(m.loss_curve_[-1] < m.loss_curve_[0])     # from the ARX model, the free-run MSSE goes down
True
"""

from __future__ import annotations

import io
import json
import logging
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from cosim.identification.channels import setup_channels
from cosim.identification.metrics import score as _score
from cosim.identification.onnx_interface import decode_metadata, encode_metadata
from cosim.identification.progress import TrainingProgress
from cosim.io import atomic_write_bytes
from symbolic.narx.regressors import RegressorSpec
from symbolic.narx.statespace import (SS_FORMAT, SS_VERSION, arx_state_space, initial_state_map, ss_loss_function,
                                      ss_n_parameters, ss_parameter_blocks, validate_ss)

__all__ = ["NeuralStateSpace", "export_onnx_ss", "SS_ONNX_FORMAT"]

_log = logging.getLogger("cosim.identification")

#: Format 2: ``format`` and ``dtype`` are plain strings; format 1 (every value JSON) still runs.
SS_ONNX_FORMAT = "pgk-cosim-ss-onnx/2"
_SCALINGS = ("minmax", "standard", "none")


class NeuralStateSpace:
    """Residual RNN with a linear state-space core (module docstring); scikit-learn style like ``NARX``.

    Parameters
    ----------
    input_lags, output_lags, input_delay
        As for :class:`cosim.identification.narx.NARX`: the ARX model of the initialisation.
    hidden : int
        Tanh units of each residual network.
    method : {"lbfgs", "adam"}
        Optimiser of the free-run MSSE (:func:`cosim.identification.simerr.minimise`).
    max_iter : int, optional
        Iterations (None: 2000, for L-BFGS and Adam).
    learning_rate : float, optional
        Adam's step (None: 1e-3).
    alpha : float
        ``alpha / 2 ||theta||^2`` on the weights (not on the initial state), >= 0.
    scaling, input_range, output_range
        As for ``NARX``; the default scaling is ``"standard"`` (zero mean, unit deviation).
    random_state : int or None
        Seed of the residual networks' initial input weights (normal, std 0.1).
    training : str
        Always ``"parallel"``: accepted so that callers can pass it as to ``NARX``.
    segments : int or "auto"
        The training record is split into this many consecutive free runs, each from its own optimised initial
        state, evaluated on one thread each (up to the number of cores). ``"auto"``: 2 for 4000 samples or more,
        else 1. The result does not depend on the number of cores.
    max_time : float or None
        Wall-clock budget of the training in seconds (default 480, so that a whole ``cosim identify`` of
        about 10^5 samples stays within 10 minutes on a slow machine): the optimiser stops after the
        iteration that ends past it, with a warning, and the model is that iterate. On the shipped
        benchmark the 2000 iterations take about 450 s on 2 cores and the budget is not reached. None: no budget.
    """

    _PARAMS = ("input_lags", "output_lags", "input_delay", "hidden", "method", "max_iter", "learning_rate", "alpha",
               "scaling", "input_range", "output_range", "random_state", "training", "segments", "max_time")

    def __init__(self, input_lags=1, output_lags=1, *, input_delay=1, hidden: int = 5, method: str = "lbfgs",
                 max_iter: int | None = None, learning_rate: float | None = None, alpha: float = 1e-6,
                 scaling: str = "standard", input_range=None, output_range=None, random_state=None,
                 training: str = "parallel", segments="auto", max_time: float | None = 480.0):
        self.input_lags = input_lags
        self.output_lags = output_lags
        self.input_delay = input_delay
        self.hidden = hidden
        self.method = method
        self.max_iter = max_iter
        self.learning_rate = learning_rate
        self.alpha = alpha
        self.scaling = scaling
        self.input_range = input_range
        self.output_range = output_range
        self.random_state = random_state
        self.training = training
        self.segments = segments
        self.max_time = max_time

    def get_params(self, deep: bool = True) -> dict:
        return {k: getattr(self, k) for k in self._PARAMS}

    def __repr__(self) -> str:
        return f"NeuralStateSpace({', '.join(f'{k}={getattr(self, k)!r}' for k in self._PARAMS)})"

    def _validate(self) -> None:
        if isinstance(self.hidden, bool) or not isinstance(self.hidden, (int, np.integer)) or self.hidden < 1:
            raise ValueError(f"hidden must be an int >= 1, got {self.hidden!r}")
        if self.method not in ("lbfgs", "adam"):
            raise ValueError(f"method must be 'lbfgs' or 'adam' for the state-space model, got {self.method!r}")
        if self.training != "parallel":
            raise ValueError(f"the state-space model trains on the free run only (training='parallel'), got "
                             f"{self.training!r}")
        if self.scaling not in _SCALINGS:
            raise ValueError(f"scaling must be one of {_SCALINGS}, got {self.scaling!r}")
        if self.max_iter is not None and (not isinstance(self.max_iter, (int, np.integer)) or self.max_iter < 1):
            raise ValueError(f"max_iter must be an int >= 1 or None, got {self.max_iter!r}")
        if not (np.isfinite(self.alpha) and self.alpha >= 0):
            raise ValueError(f"alpha must be >= 0, got {self.alpha!r}")
        if self.segments != "auto" and (isinstance(self.segments, bool) or not isinstance(self.segments, (int, np.integer))
                                        or not 1 <= self.segments <= 64):
            raise ValueError(f"segments must be 'auto' or an int in [1, 64], got {self.segments!r}")
        if self.max_time is not None and (isinstance(self.max_time, bool) or not isinstance(self.max_time, (int, float))
                                          or not (np.isfinite(self.max_time) and self.max_time > 0)):
            raise ValueError(f"max_time must be None or a number of seconds > 0, got {self.max_time!r}")

    # ------------------------------------------------------------------ fitting
    def fit(self, U, Y, *, input_names=None, output_names=None, input_units=None, output_units=None):
        """Fit on channel series ``U`` (N, n_u) and ``Y`` (N, n_y); returns ``self``."""
        from cosim.identification.simerr import minimise

        self._validate()
        spec, U, Y = setup_channels(self, U, Y, input_names, output_names, input_units, output_units)
        n_u, n_y = spec.n_inputs, spec.n_outputs
        Us, Ys = self._scaled(U, Y)
        X, T = spec.build(Us, Ys)
        coef, *_ = np.linalg.lstsq(np.hstack([X, np.ones((len(X), 1))]), T, rcond=None)
        A, B, C, D, M = arx_state_space(spec, coef[:-1].T)
        radius = float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0
        if radius >= 1.0:  # an unstable least-squares core would blow the first free run up: start it stable
            A = A * (0.98 / radius)
        nx, n_h, k0 = A.shape[0], int(self.hidden), spec.max_lag
        rng = np.random.default_rng(self.random_state)
        p = {"A": A, "B": B, "C": C, "D": D, "c": coef[-1]}
        for name, shape in ss_parameter_blocks(nx, n_u, n_y, n_h):
            if name not in p:  # residuals: random input weights, zero output weights (start at the ARX model)
                p[name] = 0.1 * rng.standard_normal(shape) if name in ("Wx", "Wu", "Vx", "Vu") else np.zeros(shape)
        self.nx_ = nx
        self.initial_state_map_ = initial_state_map(M, n_u, n_y, k0)
        self.params_ = p
        segments = auto_segments(len(Us) - k0) if self.segments == "auto" else int(self.segments)
        problem = _FreeRun(nx, n_u, n_y, n_h, Us, Ys, k0, float(self.alpha), segments)
        theta0 = np.concatenate([self._theta(), *[self._x0(Us, Ys, start) for start in problem.starts]])
        iters = self.max_iter or 2000
        try:
            res = minimise(problem, theta0, optimiser=self.method, max_iter=int(iters),
                           learning_rate=1e-3 if self.learning_rate is None else float(self.learning_rate),
                           progress=TrainingProgress(f"state-space {self.method}", int(iters)),
                           max_time=None if self.max_time is None else float(self.max_time))
            final = problem.loss_grad(res.theta)[0]
        finally:
            problem.close()
        self.loss_curve_ = [float(v) for v in res.loss_curve]
        self.training_seconds_ = res.seconds
        self.segments_ = segments
        self.training_message_ = res.message
        if res.message.startswith("stopped at the time budget"):
            _log.warning("state-space %s: %s (max_time; the model is the last iterate)", self.method, res.message)
        self.diverged_ = not (np.isfinite(final) and final < 1e29)
        nw = res.theta.size - segments * nx
        self._set_theta(res.theta[:nw])
        self.training_x0_ = res.theta[nw : nw + nx].copy()
        if not self.diverged_:
            self.training_snr_ = _score(Y[k0:], self.predict(U, Y)).snr_db
        else:
            self.training_snr_ = np.full(n_y, np.nan)
        return self

    def _theta(self) -> np.ndarray:
        blocks = ss_parameter_blocks(self.nx_, self.spec_.n_inputs, self.spec_.n_outputs, int(self.hidden))
        return np.concatenate([np.asarray(self.params_[k], dtype=float).ravel() for k, _ in blocks])

    def _set_theta(self, theta) -> None:
        i, p = 0, {}
        for name, shape in ss_parameter_blocks(self.nx_, self.spec_.n_inputs, self.spec_.n_outputs, int(self.hidden)):
            size = int(np.prod(shape))
            p[name] = np.asarray(theta[i : i + size], dtype=float).reshape(shape).copy()
            i += size
        self.params_ = p

    def _x0(self, Us, Ys, start: int | None = None) -> np.ndarray:
        """The state at sample ``start`` (default ``k0``) from the scaled samples ``[s(start-1), .., s(start-k0)]``
        (observer form of the core)."""
        k0 = self.spec_.max_lag
        start = k0 if start is None else start
        past = np.hstack([Us[start - k0 : start], Ys[start - k0 : start]])[::-1].ravel()
        return self.initial_state_map_ @ past if k0 else np.zeros(self.nx_)

    def _scaled(self, U, Y):
        return (U - self.input_offset_) / self.input_scale_, (Y - self.output_offset_) / self.output_scale_

    def _check_fitted(self) -> None:
        if not hasattr(self, "params_"):
            from cosim.identification.narx import NotFittedError

            raise NotFittedError("this NeuralStateSpace is not fitted yet: call fit or NeuralStateSpace.load first")

    @property
    def max_lag_(self) -> int:
        self._check_fitted()
        return self.spec_.max_lag

    @property
    def n_weights_(self) -> int:
        self._check_fitted()
        return ss_n_parameters(self.nx_, self.spec_.n_inputs, self.spec_.n_outputs, int(self.hidden))

    # ------------------------------------------------------------------ prediction
    def simulate(self, U, x0) -> np.ndarray:
        """Free run of the raw inputs ``U`` (n, n_u) from the (scaled-unit) state ``x0``; raw outputs (n, n_y)."""
        self._check_fitted()
        p = self.params_
        Us = (np.asarray(U, dtype=float).reshape(len(U), -1) - self.input_offset_) / self.input_scale_
        x = np.asarray(x0, dtype=float).copy()
        out = np.empty((len(Us), self.spec_.n_outputs))
        with np.errstate(over="ignore", invalid="ignore"):
            for k, u in enumerate(Us):
                out[k] = p["C"] @ x + p["D"] @ u + p["G"] @ np.tanh(p["Vx"] @ x + p["Vu"] @ u + p["bv"]) + p["c"]
                x = p["A"] @ x + p["B"] @ u + p["F"] @ np.tanh(p["Wx"] @ x + p["Wu"] @ u + p["bw"])
        return self.output_offset_ + self.output_scale_ * out

    def predict(self, U, Y, mode: str = "free-run") -> np.ndarray:
        """Free run for samples ``k0 .. N-1`` from the state of the first ``k0`` measured samples (any ``mode``)."""
        self._check_fitted()
        if mode not in ("one-step", "free-run"):
            raise ValueError(f"mode must be 'one-step' or 'free-run', got {mode!r}")
        k0 = self.spec_.max_lag
        U, Y = self.spec_.check_data(U, Y, min_rows=k0 + 1)
        if len(Y) < k0:
            raise ValueError(f"the free run needs the first {k0} output samples, got {len(Y)}")
        if self.diverged_:
            return np.full((len(U) - k0, self.spec_.n_outputs), np.nan)
        Us, Ys = self._scaled(U[:k0], Y[:k0])
        return self.simulate(U[k0:], self._x0(Us, Ys))

    def score(self, U, Y) -> dict:
        """``{"one_step", "free_run"}`` scores on ``Y[k0:]`` (the same free run twice: the model has no one-step mode)."""
        self._check_fitted()
        k0 = self.spec_.max_lag
        U, Y = self.spec_.check_data(U, Y)
        s = _score(Y[k0:], self.predict(U, Y), self.output_names_)
        return {"one_step": s, "free_run": s}

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict:
        self._check_fitted()
        d = {"format": SS_FORMAT, "version": SS_VERSION, "nx": int(self.nx_), "hidden": int(self.hidden),
             "input_lags": list(self.spec_.input_lags), "input_delay": list(self.spec_.input_delay),
             "output_lags": list(self.spec_.output_lags), "input_names": list(self.input_names_),
             "output_names": list(self.output_names_), "input_units": list(self.input_units_),
             "output_units": list(self.output_units_), "input_offset": self.input_offset_,
             "input_scale": self.input_scale_, "output_offset": self.output_offset_,
             "output_scale": self.output_scale_, "initial_state_map": self.initial_state_map_,
             **{k: self.params_[k] for k in self.params_},
             "hyperparameters": {k: v for k, v in self.get_params().items() if _jsonable(v)},
             "training": {"diverged": bool(self.diverged_), "loss_curve": list(self.loss_curve_),
                          "snr_db": [float(v) for v in self.training_snr_],
                          "snr_med_db": float(np.mean(self.training_snr_))}}
        return d

    @classmethod
    def from_dict(cls, d: dict, *, source=None) -> "NeuralStateSpace":
        m = validate_ss(d, source=source)
        hp = {k: v for k, v in (d.get("hyperparameters") or {}).items() if k in cls._PARAMS}
        model = cls(**hp)
        model.spec_ = RegressorSpec.from_lags(d["input_lags"], d["output_lags"], d["input_delay"])
        model.hidden, model.nx_ = m.n_h, m.nx
        a = m.arrays
        model.input_offset_, model.input_scale_ = a["input_offset"], a["input_scale"]
        model.output_offset_, model.output_scale_ = a["output_offset"], a["output_scale"]
        model.initial_state_map_ = a["initial_state_map"]
        model.params_ = {k: a[k] for k, _ in ss_parameter_blocks(m.nx, m.n_u, m.n_y, m.n_h)}
        model.input_names_ = tuple(d.get("input_names") or (f"u{i + 1}" for i in range(m.n_u)))
        model.output_names_ = tuple(d.get("output_names") or (f"y{i + 1}" for i in range(m.n_y)))
        model.input_units_ = tuple(d.get("input_units") or ("",) * m.n_u)
        model.output_units_ = tuple(d.get("output_units") or ("",) * m.n_y)
        tr = d.get("training") or {}
        model.diverged_ = bool(tr.get("diverged", False))
        model.loss_curve_ = list(tr.get("loss_curve", []))
        model.training_snr_ = np.asarray(tr.get("snr_db") or [np.nan] * m.n_y, dtype=float)
        return model

    def save(self, path) -> Path:
        """Write ``.json`` or ``.npz`` (arrays as entries, the rest as ``meta``), all or nothing."""
        path = Path(path)
        d = self.to_dict()
        if path.suffix == ".json":
            data = json.dumps({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()},
                              indent=1).encode()
        elif path.suffix == ".npz":
            arrays = {k: v for k, v in d.items() if isinstance(v, np.ndarray)}
            meta = {k: v for k, v in d.items() if k not in arrays}
            buf = io.BytesIO()
            np.savez(buf, meta=np.array(json.dumps(meta)), **arrays)
            data = buf.getvalue()
        else:
            raise ValueError(f"model file must end in .json or .npz, got {path.name!r}")
        return atomic_write_bytes(path, data)

    @classmethod
    def load(cls, path) -> "NeuralStateSpace":
        path = Path(path)
        if path.suffix == ".json":
            try:
                d = json.loads(path.read_text(encoding="utf-8"))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path} is not valid JSON: {exc}") from None
        elif path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                if "meta" not in z:
                    raise ValueError(f"{path} has no 'meta' entry: not a {SS_FORMAT} file")
                d = json.loads(str(z["meta"]))
                d.update({k: z[k] for k in z.files if k != "meta"})
        else:
            raise ValueError(f"model file must end in .json or .npz, got {path.name!r}")
        return cls.from_dict(d, source=path)


def auto_segments(n: int) -> int:
    """``segments="auto"``: 2 free runs for a record of at least 4000 samples (each then holds 2000 or more,
    far more than the model's memory, so one more initial state changes the fit little), else 1."""
    return 2 if n >= 4000 else 1


class _FreeRun:
    """The state-space model's free-run MSSE and its gradient, through generated C.

    The record (samples ``k0 ..``) is split into ``segments`` consecutive free runs of equal length, each from
    its own initial state: ``theta = [parameters, x0_1, .., x0_S]``. The segments are evaluated on threads
    (ctypes releases the GIL), one per core up to ``segments``; the sums run in a fixed order, so the result
    does not depend on the number of threads. The last segment is padded with weight-0 copies of the last
    sample, which add nothing to the loss.
    """

    def __init__(self, nx, n_u, n_y, n_h, Us, Ys, k0, alpha, segments: int = 1):
        from cosim.identification.simerr import _HeapCall

        n = len(Us) - k0
        length = -(-n // segments)
        fn = ss_loss_function(nx, n_u, n_y, n_h, length)
        data = np.column_stack([Us[k0:], Ys[k0:], np.ones(n)])
        pad = segments * length - n
        if pad:
            data = np.vstack([data, np.repeat(data[-1:] * np.r_[np.ones(n_u + n_y), 0.0], pad, axis=0)])
        prefix = f"ss_simerr_{nx}_{n_u}_{n_y}_{n_h}_{length}"
        self._calls = [_HeapCall(fn, prefix) for _ in range(segments)]  # one set of work arrays per thread
        self._data = [data[s * length : (s + 1) * length].ravel() for s in range(segments)]
        self.starts = [k0 + s * length for s in range(segments)]
        self.n, self.nx, self.alpha, self.segments = n, nx, alpha, segments
        threads = min(segments, os.cpu_count() or 1)
        self._pool = ThreadPoolExecutor(threads) if threads > 1 else None

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def loss_grad(self, theta):
        nx, S = self.nx, self.segments
        nw = theta.size - S * nx
        w = theta[:nw]
        jobs = [(call, np.concatenate([w, theta[nw + s * nx : nw + (s + 1) * nx]]), d)
                for s, (call, d) in enumerate(zip(self._calls, self._data))]
        run = (lambda job: job[0](job[1], job[2]))
        outs = list(self._pool.map(run, jobs)) if self._pool is not None else [run(j) for j in jobs]
        sse = sum(float(o[0][0]) for o in outs)
        grad = np.concatenate([sum(o[1][:nw] for o in outs), *[o[1][nw:] for o in outs]])
        value = sse / (2 * self.n) + 0.5 * self.alpha * float(w @ w)
        grad = grad / (2 * self.n)
        grad[:nw] += self.alpha * w
        if not (np.isfinite(value) and np.isfinite(grad).all()):
            return 1e30, np.zeros_like(theta)
        return value, grad


def _jsonable(v) -> bool:
    try:
        json.dumps(v)
        return True
    except TypeError:
        return False


def export_onnx_ss(model, path, *, dtype: str = "float32") -> Path:
    """Write a fitted :class:`NeuralStateSpace` (or its dict) as ONNX: ``(u[1, n_u], state[1, nx]) -> (y_hat, state_next)``.

    Raw units at the ports (scaling folded in), the state in the model's scaled units. Metadata
    (``format`` and ``dtype`` plain strings, the rest JSON): ``format``, ``input_names``, ``output_names``, ``input_units``, ``output_units``,
    ``nx``, ``max_lag``, ``initial_state_map`` and ``initial_state_offset``, ``dtype``. Free run from the
    metadata alone: ``x = initial_state_map @ [s(k0-1), .., s(0)] + initial_state_offset`` with
    ``s = [u, y]`` the raw measured samples (``k0 = max_lag``); then for ``k = k0, ..``:
    ``y_hat(k), x = run(u(k), x)``.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    d = model.to_dict() if hasattr(model, "to_dict") else model
    m = validate_ss(d)
    if (d.get("training") or {}).get("diverged"):
        raise ValueError("the model diverged during training; refusing to export it")
    np_t, onnx_t = {"float32": (np.float32, TensorProto.FLOAT), "float64": (np.float64, TensorProto.DOUBLE)}[dtype]
    a = m.arrays
    inits = {"u_offset": a["input_offset"], "u_gain": 1.0 / a["input_scale"],
             "y_offset": a["output_offset"] + a["output_scale"] * a["c"], "y_scale": a["output_scale"]}
    for k in ("A", "B", "C", "D", "Wx", "Wu", "F", "Vx", "Vu", "G"):
        inits[k] = a[k].T  # row vectors times transposed matrices
    inits["bw"], inits["bv"] = a["bw"], a["bv"]
    node = helper.make_node
    nodes = [node("Sub", ["u", "u_offset"], ["u_c"]), node("Mul", ["u_c", "u_gain"], ["u_s"])]

    def affine(out, x_name, x_mat, u_mat, bias=None):
        nodes.append(node("MatMul", [x_name, x_mat], [f"{out}_x"]))
        nodes.append(node("MatMul", ["u_s", u_mat], [f"{out}_u"]))
        nodes.append(node("Add", [f"{out}_x", f"{out}_u"], [f"{out}_s" if bias else out]))
        if bias:
            nodes.append(node("Add", [f"{out}_s", bias], [out]))

    affine("hw", "state", "Wx", "Wu", "bw")
    nodes.append(node("Tanh", ["hw"], ["tw"]))
    affine("lin_x", "state", "A", "B")
    nodes += [node("MatMul", ["tw", "F"], ["res_x"]), node("Add", ["lin_x", "res_x"], ["state_next"])]
    affine("hv", "state", "Vx", "Vu", "bv")
    nodes.append(node("Tanh", ["hv"], ["tv"]))
    affine("lin_y", "state", "C", "D")
    nodes += [node("MatMul", ["tv", "G"], ["res_y"]), node("Add", ["lin_y", "res_y"], ["y_s"]),
              node("Mul", ["y_s", "y_scale"], ["y_sc"]), node("Add", ["y_sc", "y_offset"], ["y_hat"])]
    graph = helper.make_graph(
        nodes, "neural_state_space",
        [helper.make_tensor_value_info("u", onnx_t, [1, m.n_u]), helper.make_tensor_value_info("state", onnx_t, [1, m.nx])],
        [helper.make_tensor_value_info("y_hat", onnx_t, [1, m.n_y]),
         helper.make_tensor_value_info("state_next", onnx_t, [1, m.nx])],
        initializer=[numpy_helper.from_array(np.asarray(v, dtype=np_t), k) for k, v in inits.items()])
    onnx_model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="pgk-cosim",
                                   doc_string="neural state-space model (residual RNN): (u [1, n_u], state [1, nx]) -> "
                                              "(y_hat [1, n_y], state_next); raw SI units at u and y_hat; the "
                                              "initial state from the metadata 'initial_state_map' (JSON values)")
    onnx_model.ir_version = 8
    # the initial state on raw samples: x0 = M_s ((h - off) / sc) = M h + m0
    k0 = m.k0
    off = np.tile(np.concatenate([a["input_offset"], a["output_offset"]]), k0)
    sc = np.tile(np.concatenate([a["input_scale"], a["output_scale"]]), k0)
    M = a["initial_state_map"] / sc[None, :] if k0 else a["initial_state_map"]
    m0 = -M @ off if k0 else np.zeros(m.nx)
    meta = {"format": SS_ONNX_FORMAT, "input_names": list(d.get("input_names") or []),
            "output_names": list(d.get("output_names") or []), "input_units": list(d.get("input_units") or []),
            "output_units": list(d.get("output_units") or []), "nx": m.nx, "max_lag": k0,
            "initial_state_map": M.tolist(), "initial_state_offset": m0.tolist(), "dtype": dtype}
    helper.set_model_props(onnx_model, encode_metadata(meta))
    onnx.checker.check_model(onnx_model, full_check=True)
    return atomic_write_bytes(Path(path), onnx_model.SerializeToString())


def onnx_free_run_ss(path, U, Y) -> np.ndarray:
    """Free run of an exported state-space ONNX file with onnxruntime and its metadata only (:func:`export_onnx_ss`).

    ``U`` (N, n_u) and the first ``max_lag`` rows of ``Y`` (raw units); returns rows ``max_lag ..`` (N - k0, n_y).
    """
    import onnx
    import onnxruntime as ort

    meta = decode_metadata({p.key: p.value for p in onnx.load(str(path)).metadata_props})
    if meta.get("format") not in (SS_ONNX_FORMAT, "pgk-cosim-ss-onnx/1"):
        raise ValueError(f"{path} is not a state-space export: metadata 'format' is {meta.get('format')!r}")
    dtype = np.float64 if meta["dtype"] == "float64" else np.float32
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    k0 = meta["max_lag"]
    U = np.asarray(U, dtype=float).reshape(len(U), -1)
    Y = np.asarray(Y, dtype=float).reshape(len(Y), -1)
    past = np.hstack([U[:k0], Y[:k0]])[::-1].ravel()
    x = (np.asarray(meta["initial_state_map"]).reshape(meta["nx"], -1) @ past
         + np.asarray(meta["initial_state_offset"]))[None].astype(dtype)
    out = np.empty((len(U) - k0, len(meta["output_names"]) or Y.shape[1]))
    for k in range(k0, len(U)):
        y, x = session.run(["y_hat", "state_next"], {"u": U[k][None].astype(dtype), "state": x})
        out[k - k0] = y[0]
    return out


def ss_fmu_model(model: dict, name: str, sample_period: float):
    """The discrete-time co-simulation :class:`fmus.model.FmuModel` ``NSS_<name>`` of a state-space model dict.

    Built like ``fmus.models.narx`` from :func:`symbolic.narx.statespace.ss_step_function`: inputs the
    newest exogenous samples ``u(k)``, outputs ``<y>_hat`` (``y(k)``), states ``x_1 .. x_nx`` (the
    model's scaled-unit state, advanced once per sample). Start it from the state of the model's
    initial-state map, or from zero for a record that starts at rest.
    """
    import casadi as ca

    from fmus.model import FmuModel
    from fmus.variables import Signal
    from symbolic.narx.statespace import ss_step_function

    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"name must be a C identifier, got {name!r}")
    m = validate_ss(model)
    step = ss_step_function(model)

    def flat(s):
        out = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in str(s))
        return out if out and not out[0].isdigit() else f"v_{out}"

    un = [flat(n) for n in (model.get("input_names") or [f"u{i + 1}" for i in range(m.n_u)])]
    yn = [flat(n) for n in (model.get("output_names") or [f"y{i + 1}" for i in range(m.n_y)])]
    uu = list(model.get("input_units") or [""] * m.n_u)
    yu = list(model.get("output_units") or [""] * m.n_y)
    x, u, p = ca.SX.sym("x", m.nx), ca.SX.sym("u", m.n_u), ca.SX.sym("p", 0)
    y_hat, x_next = step(u, x)
    return FmuModel(
        name=f"NSS_{name}",
        f=ca.Function("nss_f", [x, u, p], [x_next]),
        g=ca.Function("nss_g", [x, u, p], [y_hat]),
        states=tuple(Signal(f"x_{i + 1}", None, description=f"state {i + 1} (scaled units)") for i in range(m.nx)),
        inputs=tuple(Signal(un[c], uu[c] or None, description=f"newest exogenous sample u(k) of {un[c]}")
                     for c in range(m.n_u)),
        outputs=tuple(Signal(f"{yn[c]}_hat", yu[c] or None, description=f"simulated output y(k) of {yn[c]}")
                      for c in range(m.n_y)),
        sample_period=float(sample_period),
        description=f"neural state-space model {name} ({m.nx} states, {m.n_h} tanh units per residual)",
        default_experiment=(0.0, 10 * float(sample_period), float(sample_period)),
    )
