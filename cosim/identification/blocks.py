"""Blocks around the NARX inverse model: the on-line identifier and the ONNX feedforward, both on the one delay line
(:class:`cosim.identification.onnx.DelayLine`).

* :class:`IdentifierBlock` runs the paper's estimation-and-identification algorithm in the
  loop: at every sample it *estimates* ``y_hat(k)`` with the current weights, then
  *identifies* (one back-propagation step on the measured ``y(k)``). The default engine,
  ``"compiled"``, does both per sample in generated C (:class:`cosim.identification.online.OnlineLearner`,
  whose line has the layout of :class:`~cosim.identification.onnx.DelayLine`) and hands the learned state
  to the estimator every ``chunk`` samples; the ``"partial_fit"``
  engine buffers ``chunk`` samples and calls :meth:`cosim.identification.narx.NARX.partial_fit` on them. The
  NARX contract makes chunked feeding equal to feeding sample by sample, so both engines
  learn the same weights and make the same estimates.
* :class:`NarxOnnxBlock` evaluates an exported NARX network with onnxruntime at every
  communication point through the streaming wrapper :class:`cosim.identification.onnx.NarxStream`
  (its delay line and bound buffers): at sample ``k`` the regressor holds ``u(k)`` and
  ``y(k-1)``. It is the block for a network users embed as ONNX.
* :class:`NarxCBlock` evaluates the same network, with the same ports and timing, as its generated
  C (:func:`symbolic.narx.network.narx_step_function`), one C call per evaluation and step.

The compiled engine of the identifier and :class:`NarxCBlock` hand their C to the compiled run
loop (:meth:`~cosim.runtime.blocks.Block.native_kernel`), so that a 1 kHz step makes no Python call for them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cosim.runtime.blocks import Block, Port, Status
from symbolic.narx.regressors import RegressorSpec

__all__ = ["IdentifierBlock", "NarxOnnxBlock", "NarxCBlock", "ENGINES"]

#: The identifier block's learning engines.
ENGINES = ("compiled", "partial_fit")


class IdentifierBlock(Block):
    """On-line NARX identification as a block (a sampling block: it learns the pair ``u(t_k), y(t_k)``).

    Parameters
    ----------
    name : str
    estimator : cosim.identification.narx.NARX
        An unfitted estimator with ``method="online"`` and ``scaling="none"`` (the block
        scales the channels with the ranges below, so that the first samples do not fix the
        scaling).
    input_range, output_range : (array_like, array_like)
        ``(low, high)`` per input channel (e.g. the pose, m / rad) and per output channel
        (motor forces, N) of the expected operating range; channels are mapped to [-1, 1].
    input_units, output_units : str or tuple of str
        Port units.
    chunk : int
        Samples per ``partial_fit`` call of the ``"partial_fit"`` engine (>= 1); with
        ``"compiled"``, the initial size of the buffer of estimates.
    rate : int
        Multiple of the base step at which samples are taken.
    engine : {"compiled", "partial_fit"}
        Per-sample generated C (fast), or buffered calls of ``partial_fit`` (the reference).
        The compiled engine hands the learned state to the estimator (``weights_``,
        ``online_estimates_``, ``training_snr_``, ``loss_curve_``, ``diverged_``) at the end of
        each run, in :meth:`fitted_model` and in :meth:`sync`, as one ``partial_fit`` over the
        samples since the previous hand-over would: one ``loss_curve_`` entry per run (pass).

    Ports
    -----
    inputs ``u`` (measured exogenous channels), ``y`` (measured outputs); output ``y_hat``:
    the latest on-line estimate (made before the update); NaN until the first estimate and
    once training diverged. ``"compiled"`` refreshes it at every sample, ``"partial_fit"``
    at the end of each chunk.

    Attributes
    ----------
    estimates_ : numpy.ndarray, shape (n_samples, n_y)
        Every estimate since the block was made (over all runs), aligned with ``targets_``
        (raw units).
    targets_ : numpy.ndarray
        The measured outputs the estimates were made for.
    diverged_ : bool
        Training diverged: learning stopped, the estimates are NaN from then on.
    """

    def __init__(self, name: str, estimator, *, input_range, output_range, input_units="", output_units="",
                 chunk: int = 100, rate: int = 1, engine: str = "compiled"):
        lo_u, hi_u = (np.asarray(v, dtype=float).ravel() for v in input_range)
        lo_y, hi_y = (np.asarray(v, dtype=float).ravel() for v in output_range)
        for what, lo, hi in (("input_range", lo_u, hi_u), ("output_range", lo_y, hi_y)):
            finite = np.all(np.isfinite(lo) & np.isfinite(hi)) if lo.shape == hi.shape else False
            if lo.shape != hi.shape or lo.size == 0 or not finite or np.any(hi <= lo):
                raise ValueError(f"block {name!r}: {what} must be (low, high) arrays of equal size with high > low, "
                                 f"got low={lo}, high={hi}")
        if getattr(estimator, "method", None) != "online" or getattr(estimator, "scaling", None) != "none":
            raise ValueError(f"block {name!r}: estimator must be a NARX with method='online' and scaling='none', got "
                             f"method={getattr(estimator, 'method', None)!r}, "
                             f"scaling={getattr(estimator, 'scaling', None)!r}")
        if not isinstance(chunk, int) or chunk < 1:
            raise ValueError(f"block {name!r}: chunk must be an integer >= 1, got {chunk!r}")
        if engine not in ENGINES:
            raise ValueError(f"block {name!r}: engine must be one of {ENGINES}, got {engine!r}")
        n_u, n_y = lo_u.size, lo_y.size
        self.samples_inputs = True
        super().__init__(name, [Port("u", n_u, input_units), Port("y", n_y, output_units)],
                         [Port("y_hat", n_y, output_units)], feedthrough=False, rate=rate)
        self.estimator = estimator
        self.engine = engine
        self._u_off, self._u_sc = (hi_u + lo_u) / 2, (hi_u - lo_u) / 2
        self._y_off, self._y_sc = (hi_y + lo_y) / 2, (hi_y - lo_y) / 2
        self.chunk = chunk
        # the first partial_fit call needs k0 + 1 samples, so a short chunk waits for them
        self._k0 = RegressorSpec.create(n_u, n_y, estimator.input_lags, estimator.output_lags,
                                        estimator.input_delay).max_lag
        self._U = np.zeros((max(chunk, self._k0 + 1), n_u))
        self._Y = np.zeros((max(chunk, self._k0 + 1), n_y))
        self._n = 0
        self._learner = None  # the compiled engine's OnlineLearner, made at the first setup
        self._kernel = None
        self._est: list[np.ndarray] = []
        self._tgt: list[np.ndarray] = []

    def setup(self, t0, h, n_steps):
        # the estimator and the record of estimates carry over from run to run (passes)
        self._reset_inputs()
        self._n = 0
        self.y[:] = np.nan
        if self.engine == "compiled" and self._learner is None:
            from cosim.identification.online import OnlineLearner

            self._learner = OnlineLearner(self.estimator, self._u_off.size, self._y_off.size,
                                          offset=np.concatenate([self._u_off, self._y_off]),
                                          scale=np.concatenate([self._u_sc, self._y_sc]), capacity=self.chunk)
        self._kernel = None
        if self._learner is not None:
            # room for every estimate of the run: the C step never has to hand back a full buffer
            self._learner.reserve(self._learner.n_pending + n_steps // self.rate + 2)
            self._kernel = self._learner.kernel(self.u, self.y)
            self._kstep, self._kctx = self._kernel.step, self._kernel.ctx

    def native_kernel(self):
        """The compiled engine's learner as a native step (one C call per sample); None for ``"partial_fit"``."""
        return self._kernel

    def step(self, t, h):
        if self._kernel is not None:
            code = self._kstep(self._kctx, t, h)
            if code:
                self._kernel.finish("step", code, t, h)
            return Status.OK
        i = self._n
        self._U[i] = (self.u[: self._U.shape[1]] - self._u_off) / self._u_sc
        self._Y[i] = (self.u[self._U.shape[1]:] - self._y_off) / self._y_sc
        self._n = i + 1
        if self._n >= self.chunk:
            self._flush()
        return Status.OK

    def sync(self) -> None:
        """Hand the compiled engine's learned state to the estimator now (no-op for ``"partial_fit"``)."""
        if self._learner is not None:
            self._commit()

    def _commit(self):
        est, tgt = self._learner.commit()
        if len(est):
            self._est.append(est)
            self._tgt.append(tgt)

    def _flush(self):
        n = self._n
        if n == 0 or (n <= self._k0 and not hasattr(self.estimator, "weights_")):
            return
        # copies: the estimator keeps the last samples as history, and the buffers are reused
        self.estimator.partial_fit(self._U[:n].copy(), self._Y[:n].copy())
        est = self.estimator.online_estimates_
        if est is not None and len(est):
            est = self._y_off + self._y_sc * est
            k = len(est)
            tgt = self._y_off + self._y_sc * self._Y[n - k:n]
            self._est.append(est.copy())
            self._tgt.append(tgt.copy())
            self.y[:] = est[-1]
        self._n = 0

    def _records(self):
        est, tgt = list(self._est), list(self._tgt)
        if self._learner is not None and self._learner.n_pending:
            e, g = self._learner.pending()
            est.append(e)
            tgt.append(g)
        return est, tgt

    @property
    def estimates_(self) -> np.ndarray:
        est, _ = self._records()
        return np.vstack(est) if est else np.zeros((0, self.n_y))

    @property
    def targets_(self) -> np.ndarray:
        _, tgt = self._records()
        return np.vstack(tgt) if tgt else np.zeros((0, self.n_y))

    @property
    def diverged_(self) -> bool:
        """Training diverged (the estimator is marked at the next hand-over)."""
        if self._learner is not None and self._learner.diverged:
            return True
        return bool(getattr(self.estimator, "diverged_", False))

    def close(self):
        # the samples of an incomplete chunk are learned too
        if self._learner is not None:
            self._commit()
        elif self._n and hasattr(self, "estimator"):
            self._flush()

    def fitted_model(self):
        """The identified model in raw units (the block's scaling folded into the saved-model format).

        Returns
        -------
        cosim.identification.narx.NARX
            A new estimator, ready for ``save`` and ``cosim.identification.onnx.export_onnx``.
        """
        from cosim.identification.narx import NARX

        self.sync()
        d = self.estimator.to_dict()
        d["input_offset"] = [float(v) for v in self._u_off]
        d["input_scale"] = [float(v) for v in self._u_sc]
        d["output_offset"] = [float(v) for v in self._y_off]
        d["output_scale"] = [float(v) for v in self._y_sc]
        return NARX.from_dict(d)


def _narx_ports(spec, input_units, output_units, feedback: str):
    """Inputs, outputs and feedthrough of a NARX block (``u``, with ``feedback="measured"`` also ``y_meas``; ``y_hat``)."""
    n_u, n_y = spec.n_inputs, spec.n_outputs
    uu = tuple(u or "" for u in (input_units or [""] * n_u))
    yu = tuple(u or "" for u in (output_units or [""] * n_y))
    ins = [Port("u", n_u, uu)] + ([Port("y_meas", n_y, yu)] if feedback == "measured" else [])
    zero_delay = any(lag == 0 for _, lag in spec.input_columns)
    return ins, [Port("y_hat", n_y, yu)], {"y_hat": ["u"]} if zero_delay else False


def _start_values(name: str, what: str, value, n: int) -> np.ndarray:
    out = np.zeros(n) if value is None else np.asarray(value, dtype=float).reshape(-1)
    if out.shape != (n,):
        raise ValueError(f"block {name!r}: {what} must have {n} values, got {out.shape}")
    return out


class NarxOnnxBlock(Block):
    """A NARX network exported to ONNX, evaluated in the loop (e.g. as feedforward).

    Parameters
    ----------
    path : path-like
        ONNX file written by :func:`cosim.identification.onnx.export_onnx` (validated on load).
    name : str
    feedback : {"free-run", "measured"}
        Where ``y(k-1)`` of the regressor comes from: the block's own previous output
        (free-run / parallel), or the input port ``y_meas`` (series-parallel).
    u0, y0 : array_like, optional
        Values of the past inputs and outputs before the start (default zeros), e.g. the
        start pose and the forces that hold the robot there.

    Ports
    -----
    inputs ``u`` (n_u, the model's input units) and, with ``feedback="measured"``, ``y_meas``;
    output ``y_hat`` (n_y). ``y_hat`` depends directly on ``u`` only when the model's input
    delay is 0 on some channel.
    """

    def __init__(self, path, name: str, *, feedback: str = "free-run", u0=None, y0=None, rate: int = 1):
        from cosim.identification.onnx import NarxStream

        if feedback not in ("free-run", "measured"):
            raise ValueError(f"block {name!r}: feedback must be 'free-run' or 'measured', got {feedback!r}")
        self.stream = NarxStream(path)
        self.model = self.stream.model
        spec, meta = self.model.spec, self.model.meta
        ins, outs, ft = _narx_ports(spec, meta.get("input_units"), meta.get("output_units"), feedback)
        super().__init__(name, ins, outs, feedthrough=ft, rate=rate)
        self.samples_inputs = True
        self.feedback = feedback
        self.y0 = _start_values(name, "y0", y0, spec.n_outputs)
        self.u0 = _start_values(name, "u0", u0, spec.n_inputs)
        self._line = self.stream.line
        self._push, self._predict = self._line.push, self.stream.predict  # bound once: called at every step
        self._ft = self.has_feedthrough  # a property that scans the ports: read once, not every step
        self._free = feedback == "free-run"

    def setup(self, t0, h, n_steps):
        self._reset_inputs()
        self._line.reset(self.u0, self.y0)
        n_u = self.u0.size
        self._u_in = self.u[:n_u]  # views of the input vector, which the master updates in place
        self._y_in = self.u[n_u:]
        if self._ft:
            self.y[:] = self.y0
        else:
            self.y[:] = self.stream.predict()

    def evaluate(self, t):
        self._line.set_input(self._u_in)
        self.y[:] = self._predict()

    def step(self, t, h):
        # the current sample is complete with y(k): the block's own estimate (free-run) or the measured output
        self._push(self._u_in, self.y if self._free else self._y_in)
        if not self._ft:
            self.y[:] = self._predict()  # y_hat(k+1) uses u(k), y(k) and older samples only
        return Status.OK


class NarxCBlock(Block):
    """A NARX network evaluated in the loop as its generated C, with the ports and timing of :class:`NarxOnnxBlock`.

    The network is the streaming predictor ``narx_step(u_new, y_new, state) -> (y_hat, state_next)``
    of :func:`symbolic.narx.network.narx_step_function` (float64 weights, the scaling explicit),
    generated and compiled once through :mod:`fmus.codegen`; the delay line is its ``state``. One
    evaluation or step is one C call (``cosim_narx_*`` of :mod:`cosim.runtime.native`), which the
    compiled run loop makes without Python. It predicts what the float64 ONNX export of the same
    model predicts; the default float32 export differs by the rounding of its weights.

    Parameters
    ----------
    model : cosim.identification.narx.NARX, dict or path-like
        A fitted estimator, its model dict (:mod:`symbolic.narx.schema`) or a saved model file
        (``.json`` / ``.npz``, :meth:`cosim.identification.narx.NARX.load`).
    name : str
    feedback : {"free-run", "measured"}
        Where ``y(k-1)`` of the regressor comes from: the block's own previous output, or the
        input port ``y_meas``.
    u0, y0 : array_like, optional
        The past inputs and outputs before the start (default zeros).
    rate : int

    Ports
    -----
    As :class:`NarxOnnxBlock`: inputs ``u`` (and ``y_meas``), output ``y_hat``.
    """

    def __init__(self, model, name: str, *, feedback: str = "free-run", u0=None, y0=None, rate: int = 1):
        from cosim.identification.narx import NARX
        from cosim.identification.onnx import DelayLine
        from cosim.runtime.native import casadi_entry
        from symbolic.narx.network import narx_step_function
        from symbolic.narx.schema import validate

        if feedback not in ("free-run", "measured"):
            raise ValueError(f"block {name!r}: feedback must be 'free-run' or 'measured', got {feedback!r}")
        if isinstance(model, (str, Path)):
            model = NARX.load(model)
        d = model.to_dict() if hasattr(model, "to_dict") else dict(model)
        spec = validate(d, header=False).spec
        self.spec = spec
        ins, outs, ft = _narx_ports(spec, d.get("input_units"), d.get("output_units"), feedback)
        super().__init__(name, ins, outs, feedthrough=ft, rate=rate)
        self.samples_inputs = True
        self.feedback = feedback
        n_u, n_y = spec.n_inputs, spec.n_outputs
        self.y0 = _start_values(name, "y0", y0, n_y)
        self.u0 = _start_values(name, "u0", u0, n_u)
        self.function = narx_step_function(d)
        entry = casadi_entry({"step": self.function}, "narx_step")["step"]
        # the start: every past sample is [u0, y0], in the state layout of narx_step (DelayLine's)
        line = DelayLine(spec)
        line.reset(self.u0, self.y0)
        self._state0 = line.state.copy()
        n_s = self._state0.size
        self._state, self._state_next = np.zeros(max(n_s, 1)), np.zeros(max(n_s, 1))
        self._y_last, self._y_scratch = np.zeros(n_y), np.zeros(n_y)
        self._entry, self._n_s = entry, n_s
        self._ctx = None

    def _bind(self):
        from cosim.runtime.native import library, pointer

        ffi, lib = library()
        n_u = self.spec.n_inputs
        feedback = self.y if self.feedback == "free-run" else self.u[n_u:]
        self._ctx = ffi.new("cosim_narx *", {
            "narx_step": self._entry, "n_u": n_u, "n_y": self.spec.n_outputs, "n_s": self._n_s,
            "state": pointer(self._state), "state_next": pointer(self._state_next), "y_last": pointer(self._y_last),
            "y_scratch": pointer(self._y_scratch), "u_in": pointer(self.u), "y_feedback": pointer(feedback),
            "y": pointer(self.y), "feedthrough": bool(self.has_feedthrough)})
        self._evaluate, self._step, self._predict = lib.cosim_narx_evaluate, lib.cosim_narx_step, lib.cosim_narx_predict

    def setup(self, t0, h, n_steps):
        self._reset_inputs()
        if self._ctx is None:
            self._bind()
        self._state[: self._n_s] = self._state0
        self._y_last[:] = self.y0
        if self.has_feedthrough:
            self.y[:] = self.y0
        else:
            self._check(self._predict(self._ctx))

    def _check(self, code):
        if code:
            raise RuntimeError(f"block {self.name!r}: the generated NARX C returned code {code}")

    def evaluate(self, t):
        self._check(self._evaluate(self._ctx, t))

    def step(self, t, h):
        self._check(self._step(self._ctx, t, h))
        return Status.OK

    def native_kernel(self):
        """The network's C calls for the compiled run loop (the same struct the Python methods call); None before setup."""
        from cosim.runtime.native import NativeKernel

        if self._ctx is None:
            return None

        def finish(phase, code, t, h):
            self._check(code)

        return NativeKernel(self._ctx, evaluate=self._evaluate, step=self._step, finish=finish,
                            keep=(self._state, self._state_next, self._y_last, self._y_scratch))
