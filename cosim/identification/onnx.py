"""ONNX export of a trained NARX network, loading with validation, and a streaming wrapper for controllers.

The exported graph maps a raw (SI-unit) regressor to the raw outputs, with the input and
output scaling folded into the weights::

    regressor [batch, n_x] --Sub(x_offset)--Mul(x_gain)--Gemm(W1, b1)--> hidden activation
        --Gemm(W2', b2')--> y_hat [batch, n_y]

The input normalisation stays two explicit nodes (``x_gain = 1 / scale_x``) rather than being
multiplied into ``W1``: subtracting the offset first keeps float32 exports accurate when a
channel moves little around a large mean (``Z`` around 0.55 m). The output scaling is folded
into the last layer, ``W2' = scale_y W2``, ``b2' = offset_y + scale_y b2``. The RBF
activation ``exp(-n^2)`` is ``Exp(Neg(Mul(n, n)))``.
The regressor column order is that of :mod:`symbolic.narx.regressors`. Metadata (``metadata_props``,
JSON values): ``format``, ``input_lags``, ``input_delay``, ``output_lags``, ``input_names``,
``output_names``, ``input_units``, ``output_units``, ``regressor_columns``, ``activation``,
``hidden``, ``training_snr_db``, ``training_snr_med_db``, ``dtype``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from symbolic.narx.regressors import RegressorSpec

__all__ = ["export_onnx", "load_onnx", "OnnxNarx", "NarxStream", "ONNX_FORMAT", "OPSET"]

ONNX_FORMAT = "pgk-cosim-narx-onnx/1"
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
    path : path-like
        Output ``.onnx`` file.
    dtype : {"float32", "float64"}
        Element type of the weights, input and output.
    training_snr_db : sequence of float, optional
        Overrides the training SNR stored in the model dict for the metadata.

    Returns
    -------
    Path
        The file written, after ``onnx.checker.check_model`` passed.
    """
    if dtype not in _DTYPES:
        raise ValueError(f"dtype must be one of {tuple(_DTYPES)}, got {dtype!r}")
    np_t, onnx_t = _DTYPES[dtype]
    d = _model_dict(model)
    if d.get("training", {}).get("diverged"):
        raise ValueError("the model diverged during training; refusing to export NaN weights")
    spec = RegressorSpec.create(len(d["input_lags"]), len(d["output_lags"]), list(d["input_lags"]),
                                list(d["output_lags"]), list(d["input_delay"]))
    x_off, x_gain, W1, b1, W2, b2 = _folded(d, spec)
    n_h, n_x = W1.shape
    n_y = W2.shape[0]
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
    elif d["activation"] == "rbf":
        nodes += [
            helper.make_node("Mul", ["net", "net"], ["net_sq"], name="rbf_square"),
            helper.make_node("Neg", ["net_sq"], ["neg_net_sq"], name="rbf_neg"),
            helper.make_node("Exp", ["neg_net_sq"], ["hidden"], name="rbf_exp"),
        ]
    else:
        raise ValueError(f"activation must be 'tanh' or 'rbf', got {d['activation']!r}")
    nodes.append(helper.make_node("Gemm", ["hidden", "W2", "b2"], ["y_hat"], transB=1, name="linear_output"))
    graph = helper.make_graph(
        nodes,
        "narx",
        [helper.make_tensor_value_info("regressor", onnx_t, ["batch", n_x])],
        [helper.make_tensor_value_info("y_hat", onnx_t, ["batch", n_y])],
        initializer=inits,
    )
    onnx_model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                                   producer_name="pgk-cosim", doc_string="NARX network (eq. (5), 6-PGK paper)")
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
        "training_snr_db": snr,
        "training_snr_med_db": float(np.mean(snr)) if snr else None,
        "dtype": dtype,
    }
    helper.set_model_props(onnx_model, {k: json.dumps(v) for k, v in meta.items()})
    onnx.checker.check_model(onnx_model, full_check=True)
    path = Path(path)
    with open(path, "wb") as fh:
        fh.write(onnx_model.SerializeToString())
    return path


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
    if props.get("format") is None or json.loads(props["format"]) != ONNX_FORMAT:
        raise ValueError(f"{path} is not a NARX export: metadata 'format' is {props.get('format')!r}, "
                         f"expected {ONNX_FORMAT!r}")
    try:
        meta = {k: json.loads(v) for k, v in props.items()}
        spec = RegressorSpec.create(len(meta["input_lags"]), len(meta["output_lags"]), meta["input_lags"],
                                    meta["output_lags"], meta["input_delay"])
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


class NarxStream:
    """Step-by-step NARX prediction for a controller: keeps the regressor delay line between calls.

    The state layout and call convention are those of ``symbolic.narx.network.narx_step_function``: at
    the call for sample ``k`` pass ``u_new = u(k)`` and ``y_new = y(k-1)`` (measured, or the
    previous return value for free-run) and get ``y_hat(k)``. The delay line starts at zero;
    to start from measured history, call :meth:`step` over the past samples first (priming).

    Parameters
    ----------
    source : path-like or OnnxNarx
        The ONNX file (loaded with :func:`load_onnx`) or a loaded model.

    Examples
    --------
    >>> stream = NarxStream("model.onnx")            # doctest: +SKIP
    >>> y_hat = stream.step(pose_now, forces_prev)   # doctest: +SKIP
    """

    def __init__(self, source):
        self.model = source if isinstance(source, OnnxNarx) else load_onnx(source)
        spec = self.model.spec
        self._ucols = spec.input_columns
        self._ycols = spec.output_columns
        self.L_u = spec.input_history
        self.L_y = spec.output_history
        self.n_u, self.n_y = spec.n_inputs, spec.n_outputs
        self.reset()

    @property
    def n_state(self) -> int:
        """Length of :attr:`state`."""
        return self.n_u * self.L_u + self.n_y * max(self.L_y - 1, 0)

    @property
    def state(self) -> np.ndarray:
        """The delay line in the layout of ``symbolic.narx.network`` (copy)."""
        return np.concatenate([self._u.ravel(), self._y[1:].ravel()])

    def reset(self, state=None) -> None:
        """Clear the delay line, or set it from a ``state`` vector of length :attr:`n_state`."""
        self._u = np.zeros((self.L_u, self.n_u))  # row j-1 = u(k-j)
        self._y = np.zeros((max(self.L_y, 1), self.n_y))  # row j-1 = y(k-j); row 0 is filled by step
        if state is not None:
            state = np.asarray(state, dtype=float)
            if state.shape != (self.n_state,):
                raise ValueError(f"state must have shape ({self.n_state},), got {state.shape}")
            nu = self.n_u * self.L_u
            self._u[:] = state[:nu].reshape(self.L_u, self.n_u)
            self._y[1:] = state[nu:].reshape(-1, self.n_y)

    def step(self, u_new, y_new) -> np.ndarray:
        """One prediction ``y_hat(k)`` from ``u(k)`` and ``y(k-1)``; then shifts the delay line."""
        u_new = np.asarray(u_new, dtype=float).reshape(-1)
        y_new = np.asarray(y_new, dtype=float).reshape(-1)
        if u_new.shape != (self.n_u,) or y_new.shape != (self.n_y,):
            raise ValueError(f"step needs u_new of shape ({self.n_u},) and y_new of shape ({self.n_y},), got "
                             f"{u_new.shape} and {y_new.shape}")
        u_line = np.vstack([u_new[None], self._u])  # row j = u(k-j)
        self._y[0] = y_new
        x = np.array([u_line[j, c] for c, j in self._ucols] + [self._y[j - 1, c] for c, j in self._ycols])
        y_hat = self.model.predict(x[None])[0].astype(float)
        self._u = u_line[: self.L_u].copy()
        self._y = np.vstack([np.zeros((1, self.n_y)), self._y[:-1]]) if self.L_y > 1 else self._y
        return y_hat
