"""ONNX export of a trained NARX network, loading with validation, and the streaming wrapper (delay line + network).

The exported graph maps a raw (SI-unit) regressor to the raw outputs, with the input and
output scaling folded into the weights::

    regressor [batch, n_x] --Sub(x_offset)--Mul(x_gain)--Gemm(W1, b1)--> hidden activation
        --Gemm(W2', b2')--> y_hat [batch, n_y]

The input normalisation stays two explicit nodes (``x_gain = 1 / scale_x``) rather than being
multiplied into ``W1``: subtracting the offset first keeps float32 exports accurate when a
channel moves little around a large mean (``Z`` around 0.55 m). The output scaling is folded
into the last layer, ``W2' = scale_y W2``, ``b2' = offset_y + scale_y b2``. The RBF
activation ``exp(-n^2)`` is ``Exp(Neg(Mul(n, n)))``. A network with the linear bypass adds
``Gemm(x_scaled, L')`` with ``L' = scale_y L`` to the output (node ``linear_bypass``).
The regressor column order is that of :mod:`symbolic.narx.regressors`. Metadata
(``metadata_props``; ``format``, ``activation`` and ``dtype`` are plain strings, the other values
JSON): ``format``, ``input_lags``, ``input_delay``, ``output_lags``, ``input_names``, ``output_names``,
``input_units``, ``output_units``, ``regressor_columns``, ``activation``, ``hidden``, ``linear``,
``training_snr_db``, ``training_snr_med_db``, ``dtype``, and for running the file with no other code,
``max_lag`` and ``sample_columns``.

Free run from the metadata alone: keep the stacked samples ``s(m) = [u(m), y(m)]`` (``input_names``
then ``output_names``); start with ``max_lag`` measured samples; for each next ``k`` write ``u(k)``
into ``s(k)`` and gather the regressor ``x_i = s(k - lag_i)[j_i]`` for ``(lag_i, j_i)`` in
``sample_columns`` (the regressor never reads ``y(k)``), run the graph, and store ``y_hat(k)`` as
``y(k)`` of ``s(k)``. ``tests/test_onnx_export.py`` does this with onnxruntime and numpy only.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from cosim.identification.onnx_interface import decode_metadata, encode_metadata
from cosim.io import atomic_write_bytes
from symbolic.narx.regressors import RegressorSpec
from symbolic.narx.schema import validate

__all__ = ["export_onnx", "load_onnx", "OnnxNarx", "DelayLine", "NarxStream", "ONNX_FORMAT", "OPSET"]

#: Format 2: ``format``, ``activation`` and ``dtype`` are plain strings. Format 1 (every value JSON) still loads.
ONNX_FORMAT = "pgk-cosim-narx-onnx/2"
_EARLIER_FORMATS = (json.dumps("pgk-cosim-narx-onnx/1"),)
OPSET = 17
_DTYPES = {"float32": (np.float32, TensorProto.FLOAT), "float64": (np.float64, TensorProto.DOUBLE)}


def _model_dict(model) -> dict:
    return model.to_dict() if hasattr(model, "to_dict") else model


def _folded(d: dict, spec: RegressorSpec):
    off, sc = spec.feature_affine(d["input_offset"], d["input_scale"], d["output_offset"], d["output_scale"])
    ys = np.asarray(d["output_scale"], float)
    W2 = ys[:, None] * np.asarray(d["W2"], float)
    b2 = np.asarray(d["output_offset"], float) + ys * np.asarray(d["b2"], float)
    return off, 1.0 / sc, np.asarray(d["W1"], float), np.asarray(d["b1"], float), W2, b2


def export_onnx(model, path, *, dtype: str = "float32", training_snr_db=None) -> Path:
    """Write ``model`` (a fitted :class:`cosim.identification.narx.NARX` or its dict) as an ONNX file.

    Parameters
    ----------
    model : NARX or dict
        The estimator or its model dict (:mod:`symbolic.narx.schema`, validated).
    path : path-like
        Output ``.onnx`` file.
    dtype : {"float32", "float64"}
        Element type of the weights, input and output.
    training_snr_db : sequence of float, optional
        Overrides the training SNR stored in the model dict for the metadata.

    Returns
    -------
    Path
        The file written (all or nothing), after ``onnx.checker.check_model`` passed.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from cosim.identification.narx import NARX
    >>> U = np.linspace(-1.0, 1.0, 50)[:, None]
    >>> net = NARX(2, 1, hidden=3, method="lm", max_iter=5, random_state=0).fit(U, U ** 2)
    >>> path = export_onnx(net, pathlib.Path(tempfile.mkdtemp()) / "m.onnx", dtype="float64")
    >>> onnx_net = load_onnx(path, expect=net)
    >>> onnx_net.meta["regressor_columns"]
    ['u1(k-1)', 'u1(k-2)', 'y1(k-1)']
    >>> X, _ = net.spec_.build(U, U ** 2)
    >>> bool(np.allclose(onnx_net.predict(X), net.predict(U, U ** 2), rtol=1e-12))
    True
    """
    if dtype not in _DTYPES:
        raise ValueError(f"dtype must be one of {tuple(_DTYPES)}, got {dtype!r}")
    np_t, onnx_t = _DTYPES[dtype]
    d = _model_dict(model)
    spec = validate(d, header=False).spec
    if (d.get("training") or {}).get("diverged"):
        raise ValueError("the model diverged during training; refusing to export NaN weights")
    x_off, x_gain, W1, b1, W2, b2 = _folded(d, spec)
    n_h, n_x = W1.shape
    n_y = W2.shape[0]
    linear = d.get("L") is not None
    inits = [
        numpy_helper.from_array(x_off.astype(np_t), "x_offset"),
        numpy_helper.from_array(x_gain.astype(np_t), "x_gain"),
        numpy_helper.from_array(W1.astype(np_t), "W1"),
        numpy_helper.from_array(b1.astype(np_t), "b1"),
        numpy_helper.from_array(W2.astype(np_t), "W2"),
        numpy_helper.from_array(b2.astype(np_t), "b2"),
    ]
    nodes = [
        helper.make_node("Sub", ["regressor", "x_offset"], ["x_centred"], name="input_offset"),
        helper.make_node("Mul", ["x_centred", "x_gain"], ["x_scaled"], name="input_scale"),
        helper.make_node("Gemm", ["x_scaled", "W1", "b1"], ["net"], transB=1, name="hidden_sum"),
    ]
    if d["activation"] == "tanh":
        nodes.append(helper.make_node("Tanh", ["net"], ["hidden"], name="htf"))
    else:  # "rbf", the only other activation the schema admits
        nodes += [
            helper.make_node("Mul", ["net", "net"], ["net_sq"], name="rbf_square"),
            helper.make_node("Neg", ["net_sq"], ["neg_net_sq"], name="rbf_neg"),
            helper.make_node("Exp", ["neg_net_sq"], ["hidden"], name="rbf_exp"),
        ]
    if linear:
        L = np.asarray(d["output_scale"], float)[:, None] * np.asarray(d["L"], float)
        inits.append(numpy_helper.from_array(L.astype(np_t), "L"))
        nodes += [
            helper.make_node("Gemm", ["hidden", "W2", "b2"], ["y_network"], transB=1, name="linear_output"),
            helper.make_node("Gemm", ["x_scaled", "L"], ["y_linear"], transB=1, name="linear_bypass"),
            helper.make_node("Add", ["y_network", "y_linear"], ["y_hat"], name="residual_sum"),
        ]
    else:
        nodes.append(helper.make_node("Gemm", ["hidden", "W2", "b2"], ["y_hat"], transB=1, name="linear_output"))
    graph = helper.make_graph(
        nodes,
        "narx",
        [helper.make_tensor_value_info("regressor", onnx_t, ["batch", n_x])],
        [helper.make_tensor_value_info("y_hat", onnx_t, ["batch", n_y])],
        initializer=inits,
    )
    onnx_model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                                   producer_name="pgk-cosim",
                                   doc_string="NARX network (eq. (5), 6-PGK paper): regressor [batch, n] -> y_hat "
                                              "[batch, n_y], raw SI units in and out; the column order is the "
                                              "metadata 'regressor_columns' (JSON values)")
    onnx_model.ir_version = 8
    in_names = list(d.get("input_names") or [f"u{i + 1}" for i in range(spec.n_inputs)])
    out_names = list(d.get("output_names") or [f"y{i + 1}" for i in range(spec.n_outputs)])
    snr = training_snr_db if training_snr_db is not None else d.get("training", {}).get("snr_db", [])
    snr = [float(v) for v in snr]
    meta = {
        "format": ONNX_FORMAT,
        "input_lags": list(spec.input_lags),
        "input_delay": list(spec.input_delay),
        "output_lags": list(spec.output_lags),
        "input_names": in_names,
        "output_names": out_names,
        "input_units": list(d.get("input_units") or [""] * spec.n_inputs),
        "output_units": list(d.get("output_units") or [""] * spec.n_outputs),
        "regressor_columns": spec.feature_names(in_names, out_names),
        "activation": d["activation"],
        "hidden": int(n_h),
        "linear": bool(linear),
        "max_lag": int(spec.max_lag),
        "sample_columns": [[int(lag), int(j)] for lag, j in spec.sample_columns],
        "training_snr_db": snr,
        "training_snr_med_db": float(np.mean(snr)) if snr else None,
        "dtype": dtype,
    }
    helper.set_model_props(onnx_model, encode_metadata(meta))
    onnx.checker.check_model(onnx_model, full_check=True)
    return atomic_write_bytes(Path(path), onnx_model.SerializeToString())


class OnnxNarx:
    """A loaded, validated NARX ONNX file: an onnxruntime session plus its metadata.

    Use :func:`load_onnx` to create one. ``predict(X)`` maps raw regressor rows (N, n_x) to
    raw outputs (N, n_y); ``meta`` holds the decoded metadata; ``spec`` the regressor layout.
    """

    def __init__(self, session, meta: dict, spec: RegressorSpec, dtype):
        self.session = session
        self.meta = meta
        self.spec = spec
        self.dtype = dtype

    def predict(self, X) -> np.ndarray:
        """Run the network on raw regressors ``X`` of shape (N, n_x) (or (n_x,))."""
        X = np.asarray(X, dtype=self.dtype)
        if X.ndim == 1:
            X = X[None]
        if X.ndim != 2 or X.shape[1] != self.spec.n_features:
            raise ValueError(f"regressor must have shape (N, {self.spec.n_features}), got {X.shape}")
        return self.session.run(["y_hat"], {"regressor": X})[0]


def load_onnx(path, *, expect=None) -> OnnxNarx:
    """Load and validate a NARX ONNX file written by :func:`export_onnx`.

    Parameters
    ----------
    path : path-like
    expect : NARX or dict, optional
        If given, the file's lags and channel counts must match this model.

    Raises
    ------
    FileNotFoundError
        The file does not exist.
    ValueError
        The file is not a valid ONNX model, fails ``onnx.checker``, lacks the NARX metadata, or
        its inputs/outputs/lags do not match the metadata or ``expect``.
    """
    import onnxruntime as ort

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"ONNX file {path} does not exist")
    try:
        m = onnx.load(str(path))
    except Exception as exc:  # protobuf raises DecodeError and friends
        raise ValueError(f"{path} is not a readable ONNX model (corrupt file?): {exc}") from None
    try:
        onnx.checker.check_model(m, full_check=True)
    except Exception as exc:
        raise ValueError(f"{path} fails onnx.checker: {exc}") from None
    props = {p.key: p.value for p in m.metadata_props}
    fmt = props.get("format")
    if fmt != ONNX_FORMAT and fmt not in _EARLIER_FORMATS:
        raise ValueError(f"{path} is not a NARX export: metadata 'format' is {props.get('format')!r}, "
                         f"expected {ONNX_FORMAT!r}")
    try:
        meta = decode_metadata(props)
        spec = RegressorSpec.from_lags(meta["input_lags"], meta["output_lags"], meta["input_delay"])
    except (KeyError, ValueError, TypeError) as exc:
        raise ValueError(f"{path} has broken NARX metadata: {exc}") from None
    ins, outs = m.graph.input, m.graph.output
    if [i.name for i in ins] != ["regressor"] or [o.name for o in outs] != ["y_hat"]:
        raise ValueError(f"{path}: expected input 'regressor' and output 'y_hat', got "
                         f"{[i.name for i in ins]} -> {[o.name for o in outs]}")
    n_x = ins[0].type.tensor_type.shape.dim[1].dim_value
    n_y = outs[0].type.tensor_type.shape.dim[1].dim_value
    if n_x != spec.n_features or n_y != spec.n_outputs:
        raise ValueError(f"{path}: graph has {n_x} regressor columns and {n_y} outputs but its lags imply "
                         f"{spec.n_features} and {spec.n_outputs}")
    if expect is not None:
        d = _model_dict(expect)
        for key in ("input_lags", "input_delay", "output_lags"):
            if list(d[key]) != list(meta[key]):
                raise ValueError(f"{path} does not match the expected model: {key} is {meta[key]}, expected "
                                 f"{list(d[key])}")
    elem = ins[0].type.tensor_type.elem_type
    dtype = np.float64 if elem == TensorProto.DOUBLE else np.float32
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    session = ort.InferenceSession(m.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    return OnnxNarx(session, meta, spec, dtype)


class DelayLine:
    """The regressor delay line of a NARX model in streaming use, the one the toolkit's streaming code shares.

    A ring of stacked samples ``s(m) = [u(m), y(m)]`` (``n_u + n_y`` entries): one row for the
    current sample ``k`` and ``max_lag`` rows for ``s(k-1) .. s(k-max_lag)``. The regressor of
    sample ``k`` is one gather through :attr:`~symbolic.narx.regressors.RegressorSpec.sample_columns`
    (eq. (7), columns of :mod:`symbolic.narx.regressors`); moving to the next sample moves an index,
    never the data. A predictor writes ``u(k)`` before it gathers (the regressor never reads
    ``y(k)``) and ``y(k)`` once it is known; a learner writes both and then gathers.

    Parameters
    ----------
    spec : RegressorSpec

    Examples
    --------
    >>> from symbolic.narx.regressors import RegressorSpec
    >>> line = DelayLine(RegressorSpec.from_lags([2], [1], [0]))   # x(k) = [u(k), u(k-1), y(k-1)]
    >>> for k in range(3):
    ...     line.push([10.0 * k], [k + 0.5])
    >>> line.set_input([30.0])
    >>> line.regressor().tolist(), line.past(1).tolist()
    ([30.0, 20.0, 2.5], [[20.0, 2.5]])
    """

    def __init__(self, spec: RegressorSpec):
        self.spec = spec
        n_u, n_y = spec.n_inputs, spec.n_outputs
        self.n_u, self.n_y = n_u, n_y
        n_s = n_u + n_y
        R = spec.max_lag + 1
        self._ring = np.zeros((R, n_s))
        self._flat = self._ring.reshape(-1)
        self._rows_u = [self._ring[r, :n_u] for r in range(R)]
        self._rows_y = [self._ring[r, n_u:] for r in range(R)]

        def flat_index(columns):
            return [np.array([((p - lag) % R) * n_s + j for lag, j in columns], dtype=np.intp) for p in range(R)]

        # per ring position of the current sample: where each regressor column and state entry sits
        self._gather = flat_index(spec.sample_columns)
        self._state_at = flat_index(spec.state_columns)
        self._R = R
        self._p = 0

    @property
    def n_state(self) -> int:
        """Length of :attr:`state`."""
        return len(self.spec.state_columns)

    @property
    def state(self) -> np.ndarray:
        """The past samples a predictor carries, in the layout of ``symbolic.narx.network.narx_step_function``."""
        return self._flat[self._state_at[self._p]]

    def set_state(self, state) -> None:
        """Set the past samples from a :attr:`state` vector."""
        state = np.asarray(state, dtype=float)
        if state.shape != (self.n_state,):
            raise ValueError(f"state must have shape ({self.n_state},), got {state.shape}")
        self._flat[self._state_at[self._p]] = state

    def reset(self, u=None, y=None) -> None:
        """Forget every sample; with ``u`` and ``y``, every past sample is ``[u, y]`` (e.g. a resting start)."""
        self._p = 0
        self._ring[:] = 0.0
        if u is not None:
            self._ring[:, : self.n_u] = u
        if y is not None:
            self._ring[:, self.n_u :] = y

    def set_input(self, u) -> None:
        """``u(k)``, the inputs of the current sample."""
        self._rows_u[self._p][:] = u

    def set_output(self, y) -> None:
        """``y(k)``, the outputs of the current sample."""
        self._rows_y[self._p][:] = y

    def set_previous_output(self, y) -> None:
        """``y(k-1)``, the outputs of the previous sample (a predictor receives them with ``u(k)``)."""
        self._rows_y[self._p - 1][:] = y

    def advance(self) -> None:
        """Move on to sample ``k + 1``."""
        p = self._p + 1
        self._p = p if p < self._R else 0

    def push(self, u, y) -> None:
        """Store the whole sample ``[u(k), y(k)]`` and move on to the next."""
        self._rows_u[self._p][:] = u
        self._rows_y[self._p][:] = y
        self.advance()

    def regressor(self, out=None) -> np.ndarray:
        """The regressor of the current sample, into ``out`` (1-D, e.g. a network's float32 input) if given."""
        return self._flat.take(self._gather[self._p], out=out)

    def past(self, n: int) -> np.ndarray:
        """The last ``n <= max_lag`` samples ``s(k-n) .. s(k-1)``, oldest first, shape (n, n_u + n_y)."""
        if not 0 <= n < self._R:
            raise ValueError(f"the line holds the last {self._R - 1} samples, asked for {n}")
        return self._ring[(self._p - np.arange(n, 0, -1)) % self._R]

    def load_past(self, samples) -> None:
        """Set the last samples from rows ``s(k-n) .. s(k-1)``, oldest first (at most ``max_lag`` rows)."""
        samples = np.asarray(samples, dtype=float)
        n = len(samples)
        if samples.ndim != 2 or samples.shape[1] != self.n_u + self.n_y or n > self._R - 1:
            raise ValueError(f"past samples must have shape (n <= {self._R - 1}, {self.n_u + self.n_y}), "
                             f"got {samples.shape}")
        self._ring[(self._p - np.arange(n, 0, -1)) % self._R] = samples

    def line(self) -> np.ndarray:
        """``[s(k-1), .., s(k-max_lag)]`` flat, the ``line`` of the generated on-line learner.

        The layout of :func:`symbolic.narx.network.narx_online_stream_function`.
        """
        return self.past(self._R - 1)[::-1].ravel()

    def load_line(self, line) -> None:
        """Set the past samples from a :meth:`line` vector."""
        n_s = self.n_u + self.n_y
        line = np.asarray(line, dtype=float)
        if line.shape != ((self._R - 1) * n_s,):
            raise ValueError(f"line must have shape ({(self._R - 1) * n_s},), got {line.shape}")
        self.load_past(line.reshape(self._R - 1, n_s)[::-1])


class NarxStream:
    """Step-by-step NARX prediction with an exported network: a :class:`DelayLine` feeding onnxruntime.

    The state layout and call convention are those of ``symbolic.narx.network.narx_step_function``: at
    the call for sample ``k`` pass ``u_new = u(k)`` and ``y_new = y(k-1)`` (measured, or the
    previous return value for free-run) and get ``y_hat(k)``. The delay line starts at zero;
    to start from measured history, call :meth:`step` over the past samples first (priming),
    or :meth:`reset` it with a state. The network's input and output are bound buffers, so one
    prediction is a gather and one ``run_with_iobinding``; :class:`cosim.identification.blocks.NarxOnnxBlock`
    drives :attr:`line` and :meth:`predict` directly.

    Parameters
    ----------
    source : path-like or OnnxNarx
        The ONNX file (loaded with :func:`load_onnx`) or a loaded model.

    Attributes
    ----------
    line : DelayLine
        The past samples.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from cosim.identification.narx import NARX
    >>> U = np.linspace(0.0, 1.0, 40)[:, None]
    >>> net = NARX(1, 1, hidden=2, method="lm", max_iter=5, random_state=0).fit(U, np.sin(U))
    >>> path = export_onnx(net, pathlib.Path(tempfile.mkdtemp()) / "m.onnx", dtype="float64")
    >>> stream = NarxStream(path)
    >>> y = [stream.step(U[k], np.sin(U[k - 1]) if k else [0.0]) for k in range(len(U))]
    >>> bool(np.allclose(y[1:], net.predict(U, np.sin(U)), rtol=1e-12))
    True
    """

    def __init__(self, source):
        import onnxruntime as ort

        self.model = source if isinstance(source, OnnxNarx) else load_onnx(source)
        spec = self.model.spec
        dtype = self.model.dtype
        self.n_u, self.n_y = spec.n_inputs, spec.n_outputs
        self.line = DelayLine(spec)
        self._x = np.zeros((1, spec.n_features), dtype=dtype)
        self._out = np.zeros((1, self.n_y), dtype=dtype)
        self._x0, self._out0 = self._x[0], self._out[0]
        self._binding = self.model.session.io_binding()
        self._binding.bind_ortvalue_input("regressor", ort.OrtValue.ortvalue_from_numpy(self._x))
        self._binding.bind_ortvalue_output("y_hat", ort.OrtValue.ortvalue_from_numpy(self._out))
        self._run = self.model.session.run_with_iobinding

    @property
    def n_state(self) -> int:
        """Length of :attr:`state`."""
        return self.line.n_state

    @property
    def state(self) -> np.ndarray:
        """The delay line in the layout of ``symbolic.narx.network`` (copy)."""
        return self.line.state

    def reset(self, state=None) -> None:
        """Clear the delay line, or set it from a ``state`` vector of length :attr:`n_state`."""
        if state is not None and np.shape(state) != (self.n_state,):
            raise ValueError(f"state must have shape ({self.n_state},), got {np.shape(state)}")
        self.line.reset()
        if state is not None:
            self.line.set_state(state)

    def predict(self) -> np.ndarray:
        """``y_hat`` of the line's current sample (a view of the bound output, overwritten by the next call)."""
        line = self.line  # DelayLine.regressor, inlined: this runs at every step of a co-simulation
        line._flat.take(line._gather[line._p], out=self._x0)
        self._run(self._binding)
        return self._out0

    def step(self, u_new, y_new) -> np.ndarray:
        """One prediction ``y_hat(k)`` from ``u(k)`` and ``y(k-1)``; then the line moves on to ``k + 1``."""
        u_new = np.asarray(u_new, dtype=float).reshape(-1)
        y_new = np.asarray(y_new, dtype=float).reshape(-1)
        if u_new.shape != (self.n_u,) or y_new.shape != (self.n_y,):
            raise ValueError(f"step needs u_new of shape ({self.n_u},) and y_new of shape ({self.n_y},), got "
                             f"{u_new.shape} and {y_new.shape}")
        self.line.set_input(u_new)
        self.line.set_previous_output(y_new)
        y_hat = self.predict().astype(float)
        self.line.advance()
        return y_hat
