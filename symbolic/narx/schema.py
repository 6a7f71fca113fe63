"""The NARX model dict: its format name and version, its fields with their types and shapes, and their validation.

A trained network leaves :mod:`cosim` as this dict (``NARX.to_dict()``), saved as a ``.json``
file or as an ``.npz`` file whose arrays are the eight array fields and whose ``meta`` entry is
the rest as a JSON string. Every reader checks it with :func:`validate`::

    {
      "format": "pgk-cosim-narx", "version": 2,                # 1 is read too (it has no "L")
      "activation": "tanh" | "rbf",
      "input_lags": [n_u ints >= 0], "input_delay": [n_u ints >= 0], "output_lags": [n_y ints >= 0],
      "input_names": [n_u str], "output_names": [n_y str],     # optional
      "input_units": [n_u str], "output_units": [n_y str],     # optional
      "input_offset": [n_u], "input_scale": [n_u],             # scaled = (raw - offset) / scale, scale > 0
      "output_offset": [n_y], "output_scale": [n_y],
      "W1": [[n_x floats] x n_h], "b1": [n_h], "W2": [[n_h floats] x n_y], "b2": [n_y],
      "L": [[n_x floats] x n_y],                               # optional: the linear bypass
      "hyperparameters": {...},                                # optional: the estimator's arguments
      "training": {"diverged": bool, "snr_db": [...], "snr_med_db": float | null, "loss_curve": [...]}
    }

``n_x`` is the regressor length of the lags (:class:`symbolic.narx.regressors.RegressorSpec`,
whose column order the weights use) and ``n_h`` the number of hidden neurons. The network acts on
scaled regressors, ``y_s = W2 F(W1 x_s + b1) + b2`` (eq. (5) of the 6-PGK paper), plus ``L x_s``
when the linear bypass ``L`` is present (a residual structure, :mod:`symbolic.narx.simulation`), and
``y = offset + scale * y_s``. Fields not listed here are ignored; a version-1 reader, which would
ignore ``L``, refuses version 2.

Examples
--------
>>> d = {"activation": "tanh", "input_lags": [1], "input_delay": [1], "output_lags": [1],
...      "input_offset": [0.0], "input_scale": [1.0], "output_offset": [0.0], "output_scale": [2.0],
...      "W1": [[0.5, -0.5]], "b1": [0.0], "W2": [[1.0]], "b2": [0.0]}
>>> m = validate(d, header=False)
>>> m.spec.n_features, m.n_hidden
(2, 1)
>>> validate(dict(d, W1=[[0.5]]), header=False)
Traceback (most recent call last):
...
symbolic.narx.schema.ModelSchemaError: model dict: field 'W1' has shape (1, 1), expected (n_h, 2) for the stored lags
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from symbolic.narx.regressors import RegressorSpec, as_channel_ints

__all__ = ["MODEL_FORMAT", "MODEL_VERSION", "READ_VERSIONS", "ACTIVATIONS", "ARRAY_FIELDS", "OPTIONAL_ARRAY_FIELDS",
           "REQUIRED_FIELDS", "ModelSchemaError", "CheckedModel", "validate"]

MODEL_FORMAT = "pgk-cosim-narx"
#: The version written; version 2 added the optional linear bypass ``L``.
MODEL_VERSION = 2
#: The versions read.
READ_VERSIONS = (1, 2)
#: Hidden-layer functions of eq. (5): ``tanh(n)`` (HTF) and ``exp(-n**2)`` (RBF).
ACTIVATIONS = ("tanh", "rbf")
#: The fields stored as arrays (the ``.npz`` entries).
ARRAY_FIELDS = ("input_offset", "input_scale", "output_offset", "output_scale", "W1", "b1", "W2", "b2")
#: Array fields a model may have (also ``.npz`` entries when present): the linear bypass.
OPTIONAL_ARRAY_FIELDS = ("L",)
#: The fields the network needs; ``format`` and ``version`` come on top in a file.
REQUIRED_FIELDS = ("activation", "input_lags", "input_delay", "output_lags") + ARRAY_FIELDS


class ModelSchemaError(ValueError):
    """A model dict or file that does not follow the schema; the message names the source and the field."""


@dataclass(frozen=True)
class CheckedModel:
    """What :func:`validate` returns: the regressor layout and the network arrays, checked.

    Attributes
    ----------
    spec : RegressorSpec
        The lags of the dict.
    activation : {"tanh", "rbf"}
    n_hidden : int
        ``n_h``, the rows of ``W1``.
    arrays : dict of str to ndarray
        The :data:`ARRAY_FIELDS` (and those of :data:`OPTIONAL_ARRAY_FIELDS` present) as float
        arrays of the documented shapes.
    """

    spec: RegressorSpec
    activation: str
    n_hidden: int
    arrays: dict


def _where(source) -> str:
    return "model dict" if source is None else f"model file {source}"


def validate(model, *, source=None, header: bool = True) -> CheckedModel:
    """Check a model dict against the schema of this module.

    Parameters
    ----------
    model : mapping
        The dict (lists or numpy arrays for the array fields).
    source : path-like, optional
        The file it was read from, named in the errors.
    header : bool
        Require ``format`` and ``version`` (a saved model); without it they are checked only if present
        (a dict built in memory for the casadi network).

    Raises
    ------
    ModelSchemaError
        A missing field, a wrong format or version, a field of the wrong type, length or shape, a
        non-finite array entry or a scale that is not > 0; the message names the source and the field.
    """
    where = _where(source)
    if not isinstance(model, Mapping):
        raise ModelSchemaError(f"{where} must be a dict of weights and lags, got {type(model).__name__}")
    if (header or "format" in model) and model.get("format") != MODEL_FORMAT:
        raise ModelSchemaError(f"{where} is not a {MODEL_FORMAT} model: field 'format' is {model.get('format')!r}")
    if (header or "version" in model) and model.get("version") not in READ_VERSIONS:
        raise ModelSchemaError(f"{where}: unsupported model version {model.get('version')!r} (field 'version'), "
                               f"expected one of {list(READ_VERSIONS)}")
    if model.get("version") == 1 and "L" in model:
        raise ModelSchemaError(f"{where}: field 'L' (the linear bypass) needs version 2, the file says 1")
    missing = [k for k in REQUIRED_FIELDS if k not in model]
    if missing:
        raise ModelSchemaError(f"{where} lacks the entries {missing}")
    if model["activation"] not in ACTIVATIONS:
        raise ModelSchemaError(f"{where}: field 'activation' must be one of {ACTIVATIONS}, got {model['activation']!r}")
    lags = {}
    for k in ("input_lags", "input_delay", "output_lags"):
        v = model[k]
        if isinstance(v, (str, bytes, Mapping)) or not hasattr(v, "__len__"):
            raise ModelSchemaError(f"{where}: field {k!r} must be a list of ints, got {v!r}")
        try:
            lags[k] = as_channel_ints(list(v), len(v), k)
        except ValueError as exc:
            raise ModelSchemaError(f"{where}: field {k!r}: {exc}") from None
    try:
        spec = RegressorSpec.from_lags(lags["input_lags"], lags["output_lags"], lags["input_delay"])
    except ValueError as exc:
        raise ModelSchemaError(f"{where}: fields 'input_lags', 'input_delay', 'output_lags': {exc}") from None
    arrays = {}
    for k in ARRAY_FIELDS + tuple(f for f in OPTIONAL_ARRAY_FIELDS if model.get(f) is not None):
        try:
            arrays[k] = np.array(model[k], dtype=float)
        except (TypeError, ValueError):
            raise ModelSchemaError(f"{where}: field {k!r} must be an array of numbers, got {model[k]!r}") from None
    W1 = arrays["W1"]
    n_h = W1.shape[0] if W1.ndim == 2 else -1
    n_u, n_y, n_x = spec.n_inputs, spec.n_outputs, spec.n_features
    expect = {"input_offset": ((n_u,), f"({n_u},)"), "input_scale": ((n_u,), f"({n_u},)"),
              "output_offset": ((n_y,), f"({n_y},)"), "output_scale": ((n_y,), f"({n_y},)"),
              "W1": ((n_h, n_x), f"(n_h, {n_x})"), "b1": ((n_h,), f"({n_h},)"),
              "W2": ((n_y, n_h), f"({n_y}, {n_h})"), "b2": ((n_y,), f"({n_y},)")}
    if "L" in arrays:
        expect["L"] = ((n_y, n_x), f"({n_y}, {n_x})")
    for k, (shape, text) in expect.items():
        a = arrays[k]
        if a.shape != shape or (k == "W1" and n_h < 1):
            raise ModelSchemaError(f"{where}: field {k!r} has shape {a.shape}, expected {text} for the stored lags")
        if not np.isfinite(a).all():
            raise ModelSchemaError(f"{where}: field {k!r} has non-finite entries: {a.tolist()}")
    for k in ("input_scale", "output_scale"):
        if not (arrays[k] > 0).all():
            raise ModelSchemaError(f"{where}: field {k!r} must be > 0, got {arrays[k].tolist()}")
    for k, n in (("input_names", n_u), ("output_names", n_y), ("input_units", n_u), ("output_units", n_y)):
        v = model.get(k)
        if v is None or (hasattr(v, "__len__") and not isinstance(v, str) and len(v) == 0):
            continue
        if isinstance(v, str) or not hasattr(v, "__len__") or len(v) != n or not all(isinstance(s, str) for s in v):
            raise ModelSchemaError(f"{where}: field {k!r} must be a list of {n} strings, got {v!r}")
    for k in ("hyperparameters", "training"):
        if model.get(k) is not None and not isinstance(model[k], Mapping):
            raise ModelSchemaError(f"{where}: field {k!r} must be a dict, got {type(model[k]).__name__}")
    _check_training(model.get("training") or {}, where)
    return CheckedModel(spec, str(model["activation"]), int(n_h), arrays)


def _check_training(tr: Mapping, where: str) -> None:
    if not isinstance(tr.get("diverged", False), (bool, np.bool_)):
        raise ModelSchemaError(f"{where}: field 'training.diverged' must be true or false, got {tr['diverged']!r}")
    for k in ("snr_db", "loss_curve"):
        v = tr.get(k, [])
        try:
            np.asarray(v, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ModelSchemaError(f"{where}: field 'training.{k}' must be a list of numbers, got {v!r}") from None
    v = tr.get("snr_med_db")
    if v is not None and not isinstance(v, (int, float, np.floating, np.integer)):
        raise ModelSchemaError(f"{where}: field 'training.snr_med_db' must be a number or null, got {v!r}")
