"""The interface of an exported ONNX model, read from the file alone: its tensors, its metadata and how to run it.

A user who embeds an exported model in a controller needs four facts: the input and output tensors
(name, element type, shape), the order and units of their columns, what one call means in time, and
how to start it. They are all in the file (graph inputs and outputs, ``metadata_props``: plain
strings for :data:`STRING_KEYS`, JSON for the rest); :func:`describe_onnx` reads them back and
writes them out as Markdown, for ``report.md`` of ``cosim identify`` and for ``cosim onnx info``. It reads nothing but the file, so it describes a
file written by another version as well.
"""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["onnx_interface", "describe_onnx", "encode_metadata", "decode_metadata", "STRING_KEYS"]

#: The ``format`` metadata of the two exports (:mod:`cosim.identification.onnx`,
#: :mod:`cosim.identification.statespace`).
_NARX = "pgk-cosim-narx-onnx/"
_SS = "pgk-cosim-ss-onnx/"


#: The metadata keys whose values are plain strings (a consumer reads them as they are); every other value is JSON.
STRING_KEYS = ("format", "activation", "dtype")


def encode_metadata(meta: dict) -> dict:
    """``metadata_props`` of an export: the values of :data:`STRING_KEYS` as plain strings, the others as JSON."""
    out = {}
    for k, v in meta.items():
        if k in STRING_KEYS:
            if not isinstance(v, str):
                raise TypeError(f"metadata {k!r} must be a string, got {v!r}")
            out[k] = v
        else:
            out[k] = json.dumps(v)
    return out


def decode_metadata(props: dict) -> dict:
    """The inverse of :func:`encode_metadata`; also reads files whose string values are JSON (earlier exports).

    Raises
    ------
    ValueError
        A value that should be JSON is not, naming the key.
    """
    meta = {}
    for k, v in props.items():
        if k in STRING_KEYS and not v.startswith('"'):
            meta[k] = v
            continue
        try:
            meta[k] = json.loads(v)
        except ValueError:
            raise ValueError(f"metadata {k!r} is not JSON: {v[:80]!r}") from None
    return meta


def _tensor(v) -> dict:
    from onnx import TensorProto

    t = v.type.tensor_type
    shape = [d.dim_param or d.dim_value for d in t.shape.dim]
    return {"name": v.name, "type": TensorProto.DataType.Name(t.elem_type).lower(), "shape": shape}


def onnx_interface(path) -> dict:
    """The interface of an ONNX file as a dict: ``inputs`` and ``outputs`` (name, type, shape) and ``metadata``.

    Parameters
    ----------
    path : path-like
        An ONNX file; any ONNX model is read, the metadata of this toolkit's exports is decoded (JSON).

    Returns
    -------
    dict
        ``{"path", "inputs", "outputs", "metadata", "format", "doc"}``; ``format`` is the ``format``
        metadata (None for a file this toolkit did not write).

    Raises
    ------
    ValueError
        The file is missing or is not an ONNX model.
    """
    import onnx

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"ONNX file {str(path)!r} does not exist")
    try:
        m = onnx.load(str(path), load_external_data=False)
    except Exception as exc:  # onnx raises DecodeError and others for non-ONNX bytes
        raise ValueError(f"{path} is not an ONNX model: {exc}") from None
    meta = {}
    for p in m.metadata_props:  # any model: a value that is no JSON is shown as it is
        try:
            meta.update(decode_metadata({p.key: p.value}))
        except ValueError:
            meta[p.key] = p.value
    return {"path": str(path), "inputs": [_tensor(v) for v in m.graph.input],
            "outputs": [_tensor(v) for v in m.graph.output], "metadata": meta,
            "format": meta.get("format") if isinstance(meta.get("format"), str) else None,
            "doc": m.graph.doc_string or m.doc_string}


def _columns(names, units) -> str:
    units = list(units or [""] * len(names))
    return ", ".join(f"`{n}` [{u or '-'}]" for n, u in zip(names, units))


def describe_onnx(path, *, title: str = "ONNX interface", level: int = 2) -> str:
    """A Markdown section that says how to call the model in ``path`` without opening it.

    Parameters
    ----------
    path : path-like
        The ONNX file (a NARX export of :func:`cosim.identification.onnx.export_onnx`, a state-space export of
        :func:`cosim.identification.statespace.export_onnx_ss`, or any ONNX model: then the tensors only).
    title : str
        The section heading.
    level : int
        The heading level (number of ``#``).

    Returns
    -------
    str
        Markdown: a table of the tensors, the columns with their units, the timing of one call and the start.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> import numpy as np
    >>> from cosim.identification.narx import NARX
    >>> from cosim.identification.onnx import export_onnx
    >>> U = np.linspace(-1.0, 1.0, 40)[:, None]
    >>> net = NARX(2, 1, hidden=2, method="lm", max_iter=3, random_state=0).fit(U, U ** 2)
    >>> text = describe_onnx(export_onnx(net, pathlib.Path(tempfile.mkdtemp()) / "m.onnx"))
    >>> "| `regressor` | input | float | batch x 3 |" in text
    True
    """
    info = onnx_interface(path)
    meta, fmt = info["metadata"], info["format"] or ""
    lines = [f"{'#' * level} {title}", "", f"`{Path(info['path']).name}`:", "",
             "| tensor | direction | element type | shape |", "|---|---|---|---|"]
    for direction in ("inputs", "outputs"):
        for t in info[direction]:
            shape = " x ".join(str(d) for d in t["shape"]) or "scalar"
            lines.append(f"| `{t['name']}` | {direction[:-1]} | {t['type']} | {shape} |")
    lines.append("")
    u_names, y_names = meta.get("input_names") or [], meta.get("output_names") or []
    u_units, y_units = meta.get("input_units"), meta.get("output_units")
    if fmt.startswith(_NARX):
        cols = meta.get("regressor_columns") or []
        lines += [
            "Raw SI values in, raw SI values out: the scaling of the training is folded into the graph.",
            f"Inputs u: {_columns(u_names, u_units)}. Outputs y: {_columns(y_names, y_units)}.",
            "",
            f"The `regressor` row has {len(cols)} columns, in this order (metadata `regressor_columns`): "
            + ", ".join(f"`{c}`" for c in cols) + ".",
            "",
            "Timing: one call for sample k reads the samples its columns name (never y(k)) and returns "
            "`y_hat` = y(k). In a loop (`cosim.identification.onnx.NarxStream`): pass u(k) and "
            "y(k-1), get y_hat(k). Series-parallel (one step ahead) feeds the measured y back; free run feeds "
            "y_hat back.",
            "",
            f"Start: the regressor reaches {meta.get('max_lag', '?')} samples into the past (metadata `max_lag`); "
            "start with that many measured samples. Metadata `sample_columns` lists, per regressor column, "
            "(lag, index into the stacked sample [u, y]): enough to run the model with onnxruntime and numpy alone.",
        ]
        snr = meta.get("training_snr_db")
        if snr:
            lines += ["", "Training SNR per output (eq. (6), dB): " + ", ".join(f"{v:.1f}" for v in snr) + "."]
    elif fmt.startswith(_SS):
        lines += [
            "Raw SI values at `u` and `y_hat`; the `state` is in the model's scaled units.",
            f"Inputs u: {_columns(u_names, u_units)}. Outputs y: {_columns(y_names, y_units)}.",
            "",
            "Timing: one call per sample, `y_hat(k), state(k+1) = run(u(k), state(k))`; feed `state_next` back as "
            "`state` for the next call.",
            "",
            f"Start: the state has {meta.get('nx', '?')} entries. From the last {meta.get('max_lag', '?')} measured "
            "samples s = [u, y], newest first, the initial state is `initial_state_map @ s + initial_state_offset` "
            "(metadata); with no history, start from zeros.",
        ]
    else:
        lines.append("Not an export of this toolkit: the tensors above are all the file says." if not meta else
                     "Metadata: " + ", ".join(f"`{k}`" for k in meta) + ".")
    if meta:
        lines += ["", "Metadata keys (`metadata_props`; "
                  + ", ".join(f"`{k}`" for k in STRING_KEYS if k in meta)
                  + " are plain strings, the others JSON): " + ", ".join(f"`{k}`" for k in meta) + "."]
    return "\n".join(lines) + "\n"
