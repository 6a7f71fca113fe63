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
  ``y(k-1)``.
"""

from __future__ import annotations

import numpy as np

from cosim.runtime.blocks import Block, Port, Status
from symbolic.narx.regressors import RegressorSpec

__all__ = ["IdentifierBlock", "NarxOnnxBlock", "ENGINES"]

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
        self._learn = None if self._learner is None else self._learner.learn

    def step(self, t, h):
        if self._learn is not None:
            est = self._learn(self.u)
            if est is not None:
                self.y[:] = est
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
        n_u, n_y = spec.n_inputs, spec.n_outputs
        uu = meta.get("input_units") or [""] * n_u
        yu = meta.get("output_units") or [""] * n_y
        uu = tuple(u or "" for u in uu)
        yu = tuple(u or "" for u in yu)
        ins = [Port("u", n_u, uu)]
        if feedback == "measured":
            ins.append(Port("y_meas", n_y, yu))
        zero_delay = any(lag == 0 for _, lag in spec.input_columns)
        super().__init__(name, ins, [Port("y_hat", n_y, yu)], feedthrough={"y_hat": ["u"]} if zero_delay else False,
                         rate=rate)
        self.samples_inputs = True
        self.feedback = feedback
        self.y0 = np.zeros(n_y) if y0 is None else np.asarray(y0, dtype=float).reshape(-1)
        if self.y0.shape != (n_y,):
            raise ValueError(f"block {name!r}: y0 must have {n_y} values, got {self.y0.shape}")
        self.u0 = np.zeros(n_u) if u0 is None else np.asarray(u0, dtype=float).reshape(-1)
        if self.u0.shape != (n_u,):
            raise ValueError(f"block {name!r}: u0 must have {n_u} values, got {self.u0.shape}")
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
