"""Streaming on-line NARX learning, one sample per call: the 6-PGK paper's estimation-and-identification
algorithm evaluated in generated C.

At each sample ``k`` the learner makes one call of the generated C of
:func:`symbolic.narx.network.narx_online_stream_function`, which scales the new sample, gathers the
regressor of eq. (7) from it and from the delay line (layout of :class:`cosim.identification.onnx.DelayLine`,
columns of :mod:`symbolic.narx.regressors`),
and applies :func:`symbolic.narx.network.narx_online_update_function`: the *estimation* phase
``y_hat(k)`` with the current weights (eq. (5)), then the *identification* phase, one
back-propagation step ``w <- w - gamma dE(k)/dw`` with ``E(k) = 1/2 ||y(k) - y_hat(k)||^2``
in scaled units. The arithmetic is the same as :func:`cosim.identification.fann.online_run` (the engine of
:meth:`cosim.identification.narx.NARX.partial_fit`); what goes is its per-call overhead (history
concatenation, scaling, regressor matrix, stacking), which dominates at one sample per call. The
learner's own bookkeeping (the weight and line buffers used in turn, the stored estimates and
targets, the divergence test) is C too: one sample is one call of ``cosim_learner_learn``
(:mod:`cosim.runtime.native`), which is also the identifier block's step in the compiled run loop.

The learner writes its state back into the :class:`cosim.identification.narx.NARX` estimator on
:meth:`OnlineLearner.commit`, leaving the estimator exactly as :meth:`~cosim.identification.narx.NARX.partial_fit`
over the same samples would (weights, estimates, SNR, loss curve, history), so the learned
model is saved, exported to ONNX or continued with ``partial_fit`` as usual.

Divergence: when an update leaves a weight non-finite or above the estimator's
``divergence_limit`` in magnitude, the update is dropped, the learner stops learning and the
estimator is marked ``diverged_`` at the next commit; nothing is raised. A non-finite
measured sample is an error instead (bad data is not a training outcome).
"""

from __future__ import annotations

import functools

import numpy as np

from cosim.identification import fann
from cosim.identification.onnx import DelayLine

__all__ = ["OnlineLearner", "compile_online_update", "compile_online_stream"]


def compile_online_update(n_x: int, n_h: int, n_y: int, activation: str):
    """The compiled ``narx_online_update`` Function (:mod:`fmus.codegen` caches the library on disk).

    Returns
    -------
    fmus.codegen.CompiledFunction
        ``(weights[n_w], x[n_x], target[n_y], gamma) -> (y_hat[n_y], weights_next[n_w])``.
    """
    from fmus.codegen import compile_functions
    from symbolic.narx.network import narx_online_update_function

    f = narx_online_update_function(n_x, n_h, n_y, activation)
    return compile_functions({"update": f}, f"narx_online_update_{activation}")["update"]


def compile_online_stream(spec, n_h: int, activation: str):
    """The compiled ``narx_online_stream`` Function for the lags of ``spec`` (a :class:`RegressorSpec`).

    Loaded once per process and lag structure, so that building the Function and hashing its C do not
    count in every run that sets up a learner.

    Returns
    -------
    fmus.codegen.CompiledFunction
        ``(weights, line, sample, offset, scale, gamma, limit) -> (y_hat, y_out, weights_next, line_next,
        scaled, n_ok)`` (see :mod:`symbolic.narx.network`). The learner calls its C driver on its own
        buffers only, so one instance serves every learner.
    """
    return _stream(tuple(spec.input_lags), tuple(spec.input_delay), tuple(spec.output_lags), int(n_h), activation)


@functools.lru_cache(maxsize=16)
def _stream(input_lags, input_delay, output_lags, n_h, activation):
    from fmus.codegen import compile_functions
    from symbolic.narx.network import narx_online_stream_function

    f = narx_online_stream_function(input_lags, input_delay, output_lags, n_h, activation)
    return compile_functions({"stream": f}, f"narx_online_stream_{activation}")["stream"]


@functools.lru_cache(maxsize=16)
def _stream_entry(input_lags, input_delay, output_lags, n_h, activation):
    """The C entry ``narx_online_stream_batch`` of the same Function, for the native learner (same library cache)."""
    from cosim.runtime.native import casadi_entry

    f = _stream(input_lags, input_delay, output_lags, n_h, activation).function
    return casadi_entry({"stream": f}, f"narx_online_stream_{activation}")["stream"], f.nnz_in(0)


class OnlineLearner:
    """Per-sample on-line learning of a NARX estimator through compiled C.

    Parameters
    ----------
    estimator : cosim.identification.narx.NARX
        With ``method="online"``. An unfitted one needs ``scaling="none"`` and is set up
        here (initial weights from its ``random_state``); a fitted one continues from its
        weights and, after ``fit``/``partial_fit``, from its last samples.
    n_inputs, n_outputs : int
        Exogenous and output channels.
    offset, scale : array_like, shape (n_inputs + n_outputs,), optional
        Map of a sample ``[u, y]`` to the network's scaled units, ``(sample - offset) / scale``;
        default: the estimator's own scaling (samples in the estimator's raw units). With
        other values the estimator's scaling must be the identity (``scaling="none"``), and
        the estimator then works in the scaled units.
    capacity : int
        Initial number of samples the uncommitted segment holds (it grows if needed, :meth:`reserve`).

    Attributes
    ----------
    k0 : int
        Samples needed before the first estimate (the regressor's largest lag).
    diverged : bool
        Learning stopped because the weights diverged.
    n_pending : int
        Estimates made since the last :meth:`commit`.

    Notes
    -----
    One sample is one C call (``cosim_learner_learn`` of :mod:`cosim.runtime.native`): the
    generated update and its bookkeeping (the weights and delay-line buffers used in turn, the
    stored estimates and targets, the divergence test) live in one native struct, which
    :meth:`kernel` hands to the compiled run loop as the identifier block's step.
    """

    def __init__(self, estimator, n_inputs: int, n_outputs: int, *, offset=None, scale=None, capacity: int = 100):
        from cosim.runtime import native

        if (offset is None) != (scale is None):
            raise ValueError("offset and scale must be given together")
        if not isinstance(capacity, (int, np.integer)) or isinstance(capacity, bool) or capacity < 1:
            raise ValueError(f"capacity must be an int >= 1, got {capacity!r}")
        n_s = int(n_inputs) + int(n_outputs)
        if offset is not None:
            off = np.asarray(offset, dtype=float).ravel()
            sc = np.asarray(scale, dtype=float).ravel()
            if off.shape != (n_s,) or sc.shape != (n_s,):
                raise ValueError(f"offset and scale must have n_inputs + n_outputs = {n_s} values, "
                                 f"got {off.shape} and {sc.shape}")
            if not (np.all(np.isfinite(off)) and np.all(np.isfinite(sc)) and np.all(sc > 0)):
                raise ValueError(f"offset must be finite and scale finite and > 0, got offset={off}, scale={sc}")
        state = estimator.start_online(n_inputs, n_outputs)
        self.estimator = estimator
        spec = estimator.spec_
        n_u, n_y = spec.n_inputs, spec.n_outputs
        est_off = np.concatenate([estimator.input_offset_, estimator.output_offset_])
        est_sc = np.concatenate([estimator.input_scale_, estimator.output_scale_])
        if offset is None:
            off, sc = est_off, est_sc
        elif np.any(est_off != 0.0) or np.any(est_sc != 1.0):
            raise ValueError("a learner with its own offset and scale needs an estimator whose scaling is "
                             f"the identity (scaling='none'), got offsets {est_off} and scales {est_sc}")
        self._est_off, self._est_sc = est_off, est_sc
        self.n_inputs, self.n_outputs = n_u, n_y
        self.k0 = k0 = spec.max_lag
        n_x, n_h = spec.n_features, state["weights"]["W1"].shape[0]
        self._shape = (n_x, n_h, n_y)
        rate = float(estimator.learning_rate_)
        n_s = n_u + n_y
        stream, n_w = _stream_entry(tuple(spec.input_lags), tuple(spec.input_delay), tuple(spec.output_lags),
                                    int(n_h), estimator.activation)
        # fixed buffers; the weights and the delay line each have two, used in turn as input and output
        self._wbuf = (fann.flatten(state["weights"]), np.empty(n_w))
        # the C function shifts the line itself; DelayLine is the one definition of its layout
        self._line = DelayLine(spec)
        seen = 0
        if state["history"] is not None:
            hist = np.hstack(state["history"])  # estimator raw units, oldest first
            seen = m = min(len(hist), k0)
            self._line.load_past((hist[len(hist) - m :] - est_off) / est_sc)
        self._lines = (self._line.line(), np.zeros(k0 * n_s))  # [scaled(k-1), .., scaled(k-k0)]
        self._sample = np.empty(n_s)
        self._gamma = np.array([rate if seen >= k0 else 0.0])  # no learning while the line fills
        self._yhat, self._yout, self._scaled, self._ok = np.empty(n_y), np.empty(n_y), np.empty(n_s), np.empty(1)
        self._consts = (off.copy(), sc.copy(), np.array([float(estimator.divergence_limit)]))
        self._E = np.empty((capacity, n_y))
        self._T = np.empty((capacity, n_y))
        self._ysc, self._yoff = sc[n_u:].copy(), off[n_u:].copy()
        ffi, lib = native.library()
        ptr = native.pointer
        self._c = c = ffi.new("cosim_learner *", {
            "stream": stream, "sample": ptr(self._sample), "off": ptr(self._consts[0]), "sc": ptr(self._consts[1]),
            "gamma": ptr(self._gamma), "limit": ptr(self._consts[2]), "yhat": ptr(self._yhat),
            "yout": ptr(self._yout), "scaled": ptr(self._scaled), "ok": ptr(self._ok), "n_u": n_u, "n_y": n_y,
            "n_w": n_w, "k0": k0, "n_line": k0 * n_s, "a": 0, "b": 0, "diverged": bool(state["diverged"]),
            "diverged_here": 0, "seen": seen, "m": 0, "capacity": capacity, "rate": rate,
            "E": ptr(self._E), "T": ptr(self._T), "u_in": ptr(self._sample), "y": ptr(self._yout)})
        for i in (0, 1):
            c.w[i] = ptr(self._wbuf[i])
            c.line[i] = ptr(self._lines[i])
        self._learn = lib.cosim_learner_learn
        self._sample_ptr = c.sample
        self._codes = (lib.COSIM_LEARN_ESTIMATE, lib.COSIM_LEARN_FILLING, lib.COSIM_LEARN_FULL,
                       lib.COSIM_LEARN_NONFINITE)

    @property
    def n_pending(self) -> int:
        return int(self._c.m)

    @property
    def diverged(self) -> bool:
        return bool(self._c.diverged)

    @property
    def learning_rate(self) -> float:
        """The learning rate gamma of the updates (the estimator's effective ``learning_rate_``)."""
        return float(self._c.rate)

    def learn(self, sample) -> np.ndarray | None:
        """Estimate, then identify, on one sample.

        Parameters
        ----------
        sample : ndarray, shape (n_inputs + n_outputs,)
            The measured ``[u(k), y(k)]`` (units of ``offset``/``scale``).

        Returns
        -------
        ndarray of shape (n_outputs,) or None
            The estimate ``y_hat(k)`` made before the update, in the units of ``y`` (NaN once
            diverged; a buffer overwritten by the next call), or ``None`` while the delay
            line fills (the first ``k0`` samples).
        """
        self._sample[:] = sample
        code = self._learn(self._c, self._sample_ptr)
        if code == self._codes[0]:
            return self._yout
        if code == self._codes[1]:
            return None
        return self._resolve(code, self._sample_ptr)

    def _resolve(self, code, sample_ptr):
        """A learn call that did not make an estimate: grow the buffers and call again, or raise."""
        if code == self._codes[2]:
            self.reserve(2 * len(self._E))
            code = self._learn(self._c, sample_ptr)
            if code == self._codes[0]:
                return self._yout
            if code == self._codes[1]:
                return None
        if code == self._codes[3]:
            past = self._lines[1 - self._c.b]  # the line the last call read
            raise ValueError(f"the on-line learner got a non-finite sample: {self._sample.tolist()} "
                             f"(scaled {self._scaled.tolist()}; past samples {past.tolist()})")
        raise RuntimeError(f"the on-line learner's generated C returned code {code}")

    def reserve(self, capacity: int) -> None:
        """Room for at least ``capacity`` estimates since the last commit (the buffers grow, their data kept)."""
        if capacity <= len(self._E):
            return
        m = self._c.m
        for name in ("_E", "_T"):
            old = getattr(self, name)
            new = np.empty((capacity, old.shape[1]))
            new[:m] = old[:m]
            setattr(self, name, new)
        from cosim.runtime.native import pointer

        self._c.E, self._c.T, self._c.capacity = pointer(self._E), pointer(self._T), capacity

    def kernel(self, u, y):
        """The learner as the step of a block whose input ``u`` is the sample and output ``y`` the estimate.

        Returns the native struct's step (``cosim_learner_step``): one call learns from ``u`` and
        writes ``y_hat`` to ``y`` (left as it is while the line fills); a full buffer or a
        non-finite sample is a code the returned ``finish`` resolves (:class:`~cosim.runtime.native.NativeKernel`).
        """
        from cosim.runtime.native import NativeKernel, library, pointer

        _, lib = library()
        if not (u.size == len(self._sample) and y.size == self.n_outputs):
            raise ValueError(f"the learner's block buffers must hold {len(self._sample)} inputs and "
                             f"{self.n_outputs} outputs, got {u.size} and {y.size}")
        self._c.u_in, self._c.y = pointer(u), pointer(y)
        self._block_io = (u, y)

        def finish(phase, code, t, h):
            est = self._resolve(code, self._c.u_in)
            if est is not None:
                y[:] = est
            return 0

        return NativeKernel(self._c, step=lib.cosim_learner_step, finish=finish, keep=(self, u, y))

    def weights(self) -> dict[str, np.ndarray]:
        """The current weights (scaled units), as a dict of fresh arrays."""
        return fann.unflatten(self._wbuf[self._c.a], *self._shape)

    def pending(self) -> tuple[np.ndarray, np.ndarray]:
        """Estimates and targets since the last commit, in the units of ``y`` (fresh arrays)."""
        m = self._c.m
        return (self._yoff + self._ysc * self._E[:m], self._yoff + self._ysc * self._T[:m])

    def _history(self) -> np.ndarray:
        """The last ``min(k0, samples seen)`` samples, oldest first, in the estimator's raw units."""
        self._line.load_line(self._lines[self._c.b])
        return self._line.past(min(self._c.seen, self.k0)) * self._est_sc + self._est_off

    def commit(self) -> tuple[np.ndarray, np.ndarray]:
        """Write the segment since the last commit into the estimator, as ``partial_fit`` over it would.

        Returns
        -------
        (estimates, targets) : ndarrays, shape (n, n_outputs)
            Of the committed segment, in the units of ``y``.
        """
        m, n_u = self._c.m, self.n_inputs
        est, tgt = self.pending()
        hist = self._history()
        weights = None if self._c.diverged_here else self.weights()
        targets = self._T[:m] * self._est_sc[n_u:] + self._est_off[n_u:]
        self.estimator.record_online(weights, self._E[:m], targets, (hist[:, :n_u], hist[:, n_u:]))
        self._c.m = 0
        self._c.diverged_here = 0
        return est, tgt
