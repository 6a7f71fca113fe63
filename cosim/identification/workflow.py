"""What ``cosim identify`` does, as a library function: named columns of a data file -> a fitted NARX network, its
one-step and free-run scores, its exported files and a report, written all or nothing.

Ranges are half-open ``a:b``: in samples (``0:1500``), or in seconds with an ``s`` suffix on both
ends (``0s:15s``), which selects the samples with ``a <= t < b`` of the time column. Either end may
be left out (``:1500``, ``15s:``). A ``slice`` is taken as it is.

Examples
--------
>>> import numpy as np
>>> parse_range("1s:3s", 10, 0.5 * np.arange(10), "train_range")
slice(2, 6, None)
>>> parse_range(":4", 10, None, "train_range")
slice(0, 4, None)
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.identification.metrics import side_by_side
from cosim.identification.narx import NARX
from cosim.identification.onnx import export_onnx, load_onnx
from cosim.identification.onnx_interface import describe_onnx
from cosim.io import atomic_output_dir, read_table
from cosim.io import sample_period as _period_of

__all__ = ["identify", "IdentifyResult", "parse_range", "read_columns", "fmu_name"]


@dataclass(frozen=True)
class IdentifyResult:
    """What :func:`identify` made.

    Attributes
    ----------
    model : NARX
        The fitted estimator (also saved as ``model.json`` / ``model.npz``).
    ranges : dict of str to slice
        ``"training"`` and, if given, ``"validation"``: the samples used.
    scores : dict of str to dict
        Per range, ``{"one_step": Scores, "free_run": Scores}`` (:mod:`cosim.identification.metrics`).
    parity : dict of str to float
        Per ONNX file, the largest deviation of onnxruntime from the numpy network on the last range's
        regressors, relative to the largest output.
    files : tuple of Path
        Everything written into ``out``.
    """

    model: NARX
    ranges: dict
    scores: dict
    parity: dict
    files: tuple = field(default=())

    @property
    def last_range(self) -> str:
        """The range the exported files were checked on: validation if given, else training."""
        return list(self.ranges)[-1]


def parse_range(text, n: int, t: np.ndarray | None, name: str) -> slice:
    """Turn ``a:b`` (samples) or ``as:bs`` (seconds) into a slice of ``n`` samples (``None``: all of them).

    Raises
    ------
    ValueError
        Malformed text, mixed units, seconds without a time column, or an empty/out-of-range result;
        the message starts with ``name``.
    """
    if text is None:
        return slice(0, n)
    if isinstance(text, slice):
        start, stop, _ = text.indices(n)
        if text.step not in (None, 1) or not 0 <= start < stop <= n:
            raise ValueError(f"{name} {text!r} must be a slice a:b with 0 <= a < b <= {n} (the number of samples)")
        return slice(start, stop)
    if text.count(":") != 1:
        raise ValueError(f"{name} must look like a:b (samples) or as:bs (seconds), got {text!r}")
    a, b = (part.strip() for part in text.split(":"))
    secs = [p.endswith("s") for p in (a, b) if p]
    if secs and any(secs) != all(secs):
        raise ValueError(f"{name} mixes samples and seconds: {text!r}; suffix both ends with 's' or neither")
    try:
        if secs and all(secs):
            if t is None:
                raise ValueError(f"{name} is given in seconds but the data has no time column")
            lo = float(a[:-1]) if a else -np.inf
            hi = float(b[:-1]) if b else np.inf
            idx = np.flatnonzero((t >= lo) & (t < hi))
            if len(idx) == 0:
                raise ValueError(f"{name} {text!r} selects no samples (time spans {t[0]:g} .. {t[-1]:g} s)")
            start, stop = int(idx[0]), int(idx[-1]) + 1
            _warn_clipped(name, text, lo, hi, t, start, stop)
        else:
            start = int(a) if a else 0
            stop = int(b) if b else n
    except ValueError as exc:
        if "selects no" in str(exc) or "no time column" in str(exc):
            raise
        raise ValueError(f"{name} must look like a:b (samples) or as:bs (seconds), got {text!r}") from None
    if not 0 <= start < stop <= n:
        raise ValueError(f"{name} {text!r} must satisfy 0 <= a < b <= {n} (the number of samples)")
    return slice(start, stop)


def _warn_clipped(name: str, text: str, lo: float, hi: float, t: np.ndarray, start: int, stop: int) -> None:
    """Log a warning when a range in seconds reaches beyond the time column (it is clipped to the data)."""
    step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    if (np.isfinite(lo) and lo < t[0] - step) or (np.isfinite(hi) and hi > t[-1] + step):
        logging.getLogger(__name__).warning(
            f"{name} {text!r} reaches beyond the data ({t[0]:g} .. {t[-1]:g} s): clipped to samples {start}:{stop} "
            f"({t[start]:g} .. {t[stop - 1]:g} s)")


def _stack(cols: dict, names: list[str], what: str) -> np.ndarray:
    missing = [c for c in names if c not in cols]
    if missing:
        raise ValueError(f"{what} column(s) {missing} not in the data; available: {sorted(cols)}")
    arrays = []
    for c in names:
        a = np.asarray(cols[c], dtype=float)
        if a.ndim != 1:
            raise ValueError(f"column {c!r} must be one-dimensional, got shape {a.shape}")
        bad = ~np.isfinite(a)
        if bad.any():
            raise ValueError(f"column {c!r} has {int(bad.sum())} NaN/inf values (first at sample "
                             f"{int(np.argmax(bad))})")
        arrays.append(a)
    lengths = {len(a) for a in arrays}
    if len(lengths) != 1:
        raise ValueError(f"{what} columns have different lengths {sorted(lengths)}")
    return np.column_stack(arrays)


def read_columns(data, inputs, outputs, time_column: str = "t"):
    """The input and output columns of a CSV/NPZ file (:func:`cosim.io.read_table`), checked.

    Returns
    -------
    U : ndarray, shape (N, n_inputs)
    Y : ndarray, shape (N, n_outputs)
    t : ndarray, shape (N,), or None
        The time column [s], if the file has one.
    units : dict of str to str
        The unit of every column of the file.

    Raises
    ------
    ValueError
        No input or output names, a name given twice or as both input and output, a missing column,
        columns of different lengths, or a NaN/inf value (the message names the column and the sample).
    """
    inputs, outputs = list(inputs), list(outputs)
    for names, what in ((inputs, "inputs"), (outputs, "outputs")):
        if not names:
            raise ValueError(f"{what} must name at least one column, got {names!r}")
        if len(set(names)) != len(names):
            raise ValueError(f"{what} names a column twice: {names!r}")
    both = set(inputs) & set(outputs)
    if both:
        raise ValueError(f"columns {sorted(both)} are both inputs and outputs")
    cols, units = read_table(data)
    U = _stack(cols, inputs, "input")
    Y = _stack(cols, outputs, "output")
    if len(U) != len(Y):
        raise ValueError(f"input and output columns have different lengths {len(U)} and {len(Y)}")
    t = np.asarray(cols[time_column], dtype=float) if time_column in cols else None
    return U, Y, t, units


def _sample_period(sample_period, t, time_column: str) -> float:
    """The FMU sample period: ``sample_period``, else the (uniform) step of the time column."""
    if sample_period is not None:
        if not (sample_period > 0 and np.isfinite(sample_period)):
            raise ValueError(f"sample_period must be a positive number of seconds, got {sample_period!r}")
        return float(sample_period)
    if t is None or len(t) < 2:
        raise ValueError(f"the FMU needs a sample_period, or a time column {time_column!r} in the data")
    try:
        return _period_of(t, name=time_column)
    except ValueError as exc:
        raise ValueError(f"{exc}; give a sample_period") from None


def fmu_name(stem: str) -> str:
    """A C identifier from a file stem: the ``<name>`` of the ``NARX_<name>`` FMU."""
    name = "".join(ch if ch.isalnum() else "_" for ch in stem)
    return name if name and not name[0].isdigit() else f"m_{name}"


def identify(data, inputs, outputs, out, *, estimator: NARX | None = None, train_range=None, validate_range=None,
             time_column: str = "t", fmu: bool = False, sample_period: float | None = None) -> IdentifyResult:
    """Fit a NARX network on named columns of a data file and write the model, its exports and a report.

    Parameters
    ----------
    data : path-like
        CSV (``name [unit]`` headers) or NPZ file (:mod:`cosim.io.tables`).
    inputs, outputs : sequence of str
        The exogenous and the output columns.
    out : path-like
        Output folder, replaced all or nothing (:func:`cosim.io.atomic_output_dir`): ``model.json``,
        ``model.npz``, ``model.onnx`` (float32), ``model_float64.onnx``, ``report.md`` and, with ``fmu``,
        ``NARX_<data stem>_fmi2.fmu`` and ``_fmi3.fmu``.
    estimator : NARX, optional
        The unfitted estimator (lags, hidden neurons, method, seed...); default ``NARX(method="lm",
        random_state=0)``. It is fitted here.
    train_range, validate_range : str or slice, optional
        The samples to train on (default all) and to validate on (default none); see the module docstring.
    time_column : str
        The time column [s], for ranges in seconds and the FMU sample period.
    fmu : bool
        Also build the network as FMUs (:func:`fmus.models.narx.build_narx_fmus`).
    sample_period : float, optional
        The FMU sample period [s]; default the time column's (uniform) step.

    Returns
    -------
    IdentifyResult

    Raises
    ------
    ValueError
        Bad columns, ranges or lags, or an output folder that holds the data file (before anything is written).
    RuntimeError
        The training diverged; nothing is written.
    """
    data = Path(data)
    if Path(out).resolve() in data.resolve().parents:
        raise ValueError(f"the output folder {str(out)!r} holds the data file {str(data)!r} and would be replaced; "
                         "choose another output folder")
    U, Y, t, units = read_columns(data, inputs, outputs, time_column)
    inputs, outputs = list(inputs), list(outputs)
    n = len(U)
    ranges = {"training": parse_range(train_range, n, t, "train_range")}
    if validate_range is not None:
        ranges["validation"] = parse_range(validate_range, n, t, "validate_range")
    period = _sample_period(sample_period, t, time_column) if fmu else None
    model = NARX(method="lm", random_state=0) if estimator is None else estimator
    tr = ranges["training"]
    model.fit(U[tr], Y[tr], input_names=inputs, output_names=outputs,
              input_units=[units.get(c, "") for c in inputs], output_units=[units.get(c, "") for c in outputs])
    if model.diverged_:
        raise RuntimeError("training diverged (NaN/inf or exploding weights); try a smaller learning rate or "
                           "another method; nothing was written")
    scores = {name: model.score(U[sl], Y[sl]) for name, sl in ranges.items()}
    last = list(ranges)[-1]
    from cosim.identification.statespace import NeuralStateSpace

    if isinstance(model, NeuralStateSpace):
        return _identify_state_space(data, model, U, Y, ranges, scores, units, out, fmu, period)
    with atomic_output_dir(out) as tmp:
        model.save(tmp / "model.json")
        model.save(tmp / "model.npz")
        export_onnx(model, tmp / "model.onnx", dtype="float32")
        export_onnx(model, tmp / "model_float64.onnx", dtype="float64")
        # the exported files, checked: onnxruntime against the numpy network
        sl = ranges[last]
        X, _ = model.spec_.build(U[sl], Y[sl])
        ref = model.predict(U[sl], Y[sl])
        parity = {}
        for fname in ("model.onnx", "model_float64.onnx"):
            got = load_onnx(tmp / fname, expect=model).predict(X)
            parity[fname] = float(np.max(np.abs(got - ref)) / max(np.max(np.abs(ref)), 1e-300))
        fmus_built = {}
        if fmu:
            from fmus.models.narx import build_narx_fmus

            fmus_built = build_narx_fmus(model.to_dict(), fmu_name(data.stem), period, out_dir=tmp)
        report = _report(data, model, ranges, scores, parity, units, fmus_built, period)
        report = report.rstrip("\n") + "\n\n" + describe_onnx(tmp / "model.onnx")
        (tmp / "report.md").write_text(report, encoding="utf-8")
        files = tuple(sorted(p.name for p in tmp.iterdir()))
    out = Path(out)
    return IdentifyResult(model, ranges, scores, parity, tuple(out / f for f in files))


def _identify_state_space(data, model, U, Y, ranges, scores, units, out, fmu, period) -> IdentifyResult:
    """The files of a :class:`cosim.identification.statespace.NeuralStateSpace`: model, ONNX (checked by a free
    run from its metadata against the numpy model), optional ``NSS_<stem>`` FMUs, report."""
    from cosim.identification.statespace import export_onnx_ss, onnx_free_run_ss, ss_fmu_model

    last = list(ranges)[-1]
    sl = ranges[last]
    with atomic_output_dir(out) as tmp:
        model.save(tmp / "model.json")
        model.save(tmp / "model.npz")
        ref = model.predict(U[sl], Y[sl])
        parity = {}
        for fname, dtype in (("model.onnx", "float32"), ("model_float64.onnx", "float64")):
            export_onnx_ss(model, tmp / fname, dtype=dtype)
            got = onnx_free_run_ss(tmp / fname, U[sl], Y[sl])
            parity[fname] = float(np.max(np.abs(got - ref)) / max(np.max(np.abs(ref)), 1e-300))
        fmus_built = {}
        if fmu:
            from fmus.build import build_fmus

            fmus_built = build_fmus(ss_fmu_model(model.to_dict(), fmu_name(data.stem), period), (2, 3), tmp)
        spec = model.spec_
        ins, outs = list(model.input_names_), list(model.output_names_)
        tr, va = ranges["training"], ranges.get("validation")
        lines = [f"# Neural state-space identification of `{data.name}`", "",
                 f"Model: a residual RNN, {model.nx_} states, a linear core from least-squares ARX (input lags "
                 f"{spec.input_lags}, first lag {spec.input_delay}, output lags {spec.output_lags}) in balanced "
                 f"form, and {model.hidden} tanh units in each of the state and output residuals "
                 f"({model.n_weights_} weights). Trained by {model.method} on the free-run error of the training "
                 f"range ({len(model.loss_curve_) - 1} iterations), its initial state optimised. Inputs: "
                 f"{', '.join(ins)}; outputs: {', '.join(outs)}.", "",
                 f"Training samples {tr.start}:{tr.stop}" + (f", validation samples {va.start}:{va.stop}" if va else
                                                             ", no validation range given") + ". Each range is "
                 f"simulated from the state of its first {spec.max_lag} measured samples; the model has no "
                 "one-step predictor, so both columns show the free run.", ""]
        for name, sc in scores.items():
            lines += [f"## {name.capitalize()} range: free run", "",
                      side_by_side(sc["one_step"], sc["free_run"], [units.get(c, "") for c in outs]), ""]
        lines += ["## Exported files", "",
                  "- `model.json`, `model.npz`: the state-space model (schema in `symbolic.narx.statespace`).",
                  "- `model.onnx` (float32) and `model_float64.onnx`: `(u, state) -> (y_hat, state_next)`, run "
                  f"in free run by onnxruntime from their metadata on the {last} range; max relative deviation "
                  f"from the numpy model: float32 {parity['model.onnx']:.2e}, float64 "
                  f"{parity['model_float64.onnx']:.2e}.", ""]
        if fmus_built:
            lines += [f"- {', '.join(f'`{p.name}`' for p in fmus_built.values())}: the model as generated C in "
                      f"FMI 2.0 / 3.0 co-simulation FMUs, sample period {period:g} s, the state as FMU state.", ""]
        lines.append(describe_onnx(tmp / "model.onnx"))
        (tmp / "report.md").write_text("\n".join(lines), encoding="utf-8")
        files = tuple(sorted(p.name for p in tmp.iterdir()))
    out = Path(out)
    return IdentifyResult(model, ranges, scores, parity, tuple(out / f for f in files))


def _report(data: Path, model: NARX, ranges, scores, parity, units, fmus_built, period) -> str:
    spec = model.spec_
    ins, outs = list(model.input_names_), list(model.output_names_)
    tr, va = ranges["training"], ranges.get("validation")
    structure = " plus a linear ARX bypass initialised by least squares" if "L" in model.weights_ else ""
    declared = [n for n, r in (("inputs", model.input_range), ("outputs", model.output_range)) if r is not None]
    scaling = (f"Scaling: declared ranges for the {' and '.join(declared)}, the rest fitted on the training range."
               if declared else f"Scaling: {model.scaling}, fitted on the training range.")
    stages = getattr(model, "horizons_", None) or []
    if stages:
        scaling += " Simulation-error stages (horizon in samples, iterations, seconds): " + ", ".join(
            f"{s['horizon']} / {s['iterations']} / {s['seconds']:.1f}" for s in stages) + "."
    lines = [
        f"# NARX identification of `{data.name}`", "",
        f"Network: {spec.n_features} regressor inputs, {model.weights_['W1'].shape[0]} "
        f"{'tanh' if model.activation == 'tanh' else 'RBF'} hidden neurons, {len(outs)} linear outputs "
        f"({model.n_weights_} weights){structure}. Method: {model.method} ({model.training}). Inputs: "
        f"{', '.join(ins)} (lags {spec.input_lags}, first lag {spec.input_delay}); outputs: "
        f"{', '.join(outs)} (lags {spec.output_lags}). Regressor: {', '.join(spec.feature_names(ins, outs))}.", "",
        scaling, "",
        f"Training samples {tr.start}:{tr.stop}" + (f", validation samples {va.start}:{va.stop}" if va else
                                                    ", no validation range given") + ".", "",
    ]
    for name, sc in scores.items():
        lines += [f"## {name.capitalize()} range: one-step-ahead and free-run", "",
                  side_by_side(sc["one_step"], sc["free_run"], [units.get(c, "") for c in outs]), ""]
    last = list(ranges)[-1]
    lines += ["## Exported files", "",
              "- `model.json`, `model.npz`: weights, scaling, lags and names (schema in `symbolic.narx.schema`).",
              "- `model.onnx` (float32) and `model_float64.onnx`: checked by `onnx.checker` and run by "
              f"onnxruntime on the {last} regressors; max relative deviation from the numpy network: "
              f"float32 {parity['model.onnx']:.2e}, float64 {parity['model_float64.onnx']:.2e}.", ""]
    if fmus_built:
        lines += [f"- {', '.join(f'`{p.name}`' for p in fmus_built.values())}: the network as generated C in "
                  f"FMI 2.0 / 3.0 co-simulation FMUs, sample period {period:g} s, delay line as FMU "
                  "state (`fmus.models.narx`).", ""]
    return "\n".join(lines)
