"""``cosim identify`` (train a NARX network on a user's CSV/NPZ) and ``cosim study`` (the paper's algorithm).

Ranges (``--train-range``, ``--validate-range``) are half-open ``a:b``: in samples
(``0:1500``), or in seconds with an ``s`` suffix on both ends (``0s:15s``), which selects the
samples with ``a <= t < b`` of the time column (``--time-column``, default ``t``). Either end
may be left out (``:1500``, ``15s:``).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["add_parser", "parse_range", "run_identify"]


def add_parser(subparsers) -> None:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = subparsers.add_parser(
        "identify", formatter_class=fmt,
        help="train a neural NARX model on columns of a CSV/NPZ file; write model.json/.npz, model.onnx, report.md",
        description="Train a neural NARX model (eqs. 5, 7-8 of the 6-PGK paper) on named columns of a CSV "
                    "('name [unit]' headers) or NPZ file. " + __doc__.split("\n\n", 1)[1].replace("``", "'"),
    )
    p.add_argument("data", type=Path, help="CSV or NPZ data file")
    p.add_argument("--inputs", required=True, help="comma-separated exogenous (input) columns, e.g. X,Y,Z")
    p.add_argument("--outputs", required=True, help="comma-separated output columns, e.g. Qm_1,Qm_2")
    p.add_argument("--input-lags", default="1", help="lags per input channel: N or N1,N2,..")
    p.add_argument("--output-lags", default="1", help="lags per output channel: N or N1,N2,..")
    p.add_argument("--input-delay", default="1", help="first input lag: 1 as eq. (7), 0 to use u(k); N or list")
    p.add_argument("--hidden", type=int, default=5, help="hidden neurons n_h")
    p.add_argument("--activation", choices=("tanh", "rbf"), default="tanh", help="hidden-layer function")
    p.add_argument("--method", choices=("online", "bp", "lm"), default="lm", help="training method")
    p.add_argument("--training", choices=("series-parallel", "parallel"), default="series-parallel",
                   help="batch methods: one-step (series-parallel) or free-run (parallel) training")
    p.add_argument("--learning-rate", type=float, default=0.25, help="gamma (online) or batch BP step")
    p.add_argument("--max-iter", type=int, default=None, help="passes (online; None: 1) or iterations (None: 100)")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial weights")
    p.add_argument("--train-range", default=None, help="training samples a:b or seconds as:bs (default: all)")
    p.add_argument("--validate-range", default=None, help="validation samples c:d or seconds cs:ds")
    p.add_argument("--time-column", default="t", help="time column for ranges in seconds")
    p.add_argument("--fmu", action="store_true",
                   help="also build the network as FMUs NARX_<data stem> (FMI 2.0 and 3.0; the delay line is FMU "
                        "state), generated C with no runtime")
    p.add_argument("--sample-period", type=float, default=None,
                   help="FMU sample period in s (default: the time column's step)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.set_defaults(func=run_identify)

    s = subparsers.add_parser(
        "study", formatter_class=fmt,
        help="the paper's optimal-parameter algorithm (Steps 0-5) on the shipped trajectories",
        description="Run the General Algorithm and Evaluation Algorithm of the 6-PGK paper (section 3.2) for HTF "
                    "and RBF networks, write report.md with figures like Figs. 4-7, tables like Tables 1-2, Step 5 "
                    "and an ARX baseline. Finished tasks are stored under OUT/tasks, so a rerun resumes.",
    )
    s.add_argument("--out", type=Path, default=Path("out") / "study", help="output folder")
    s.add_argument("--data", type=Path, default=None,
                   help="trajectories.npz from 'cosim model trajectories'; if omitted, computed from robot PGK-A")
    s.add_argument("--scheduler", default="local",
                   help="'local' (start a local Dask cluster), 'sync' (in-process) or a scheduler address "
                        "tcp://host:port")
    s.add_argument("--quick", action="store_true", help="a small configuration that runs in seconds")
    s.add_argument("--activations", default="tanh,rbf", help="hidden-layer types to study")
    s.add_argument("--weight-sets", type=int, default=None, help="number of initial weight sets (None: the paper's 20)")
    s.add_argument("--scaling", choices=("envelope", "training"), default="envelope",
                   help="min-max scaling from all trajectories (operating envelope) or the training one alone")
    s.add_argument("--no-progress", action="store_true", help="no progress bars")
    s.set_defaults(func=run_study_command)


def _sample_period(args, t) -> float:
    """The FMU sample period: ``--sample-period``, else the (uniform) step of the time column."""
    if args.sample_period is not None:
        if not (args.sample_period > 0 and np.isfinite(args.sample_period)):
            raise ValueError(f"--sample-period must be a positive number of seconds, got {args.sample_period!r}")
        return float(args.sample_period)
    if t is None or len(t) < 2:
        raise ValueError(f"--fmu needs --sample-period, or a time column {args.time_column!r} in the data")
    steps = np.diff(t)
    h = float(np.median(steps))
    if not h > 0 or np.max(np.abs(steps - h)) > 1e-6 * h:
        raise ValueError(f"time column {args.time_column!r} is not uniformly sampled (steps {steps.min():g} .. "
                         f"{steps.max():g} s); give --sample-period")
    return h


def _fmu_name(stem: str) -> str:
    name = "".join(ch if ch.isalnum() else "_" for ch in stem)
    return name if name and not name[0].isdigit() else f"m_{name}"


def _ints(text: str, name: str) -> list[int] | int:
    try:
        vals = [int(v) for v in str(text).split(",")]
    except ValueError:
        raise ValueError(f"{name} must be an int or comma-separated ints, got {text!r}") from None
    return vals[0] if len(vals) == 1 else vals


def parse_range(text: str | None, n: int, t: np.ndarray | None, name: str) -> slice:
    """Turn ``a:b`` (samples) or ``as:bs`` (seconds) into a slice of ``n`` samples.

    Raises
    ------
    ValueError
        Malformed text, mixed units, seconds without a time column, or an empty/out-of-range result.
    """
    if text is None:
        return slice(0, n)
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


def _columns(cols: dict, names: list[str], what: str) -> np.ndarray:
    missing = [c for c in names if c not in cols]
    if missing:
        raise ValueError(f"{what} column(s) {missing} not in the data; available: {sorted(cols)}")
    arrays = []
    for c in names:
        a = np.asarray(cols[c], dtype=float)
        if a.ndim != 1:
            raise ValueError(f"column {c!r} must be one-dimensional, got shape {a.shape}")
        arrays.append(a)
    lengths = {len(a) for a in arrays}
    if len(lengths) != 1:
        raise ValueError(f"{what} columns have different lengths {sorted(lengths)}")
    return np.column_stack(arrays)


def _split(text: str, what: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names:
        raise ValueError(f"{what} must name at least one column, got {text!r}")
    if len(set(names)) != len(names):
        raise ValueError(f"{what} names a column twice: {text!r}")
    return names


def run_identify(args) -> int:
    """Train, validate, export; write everything through a temporary folder (no partial files on error)."""
    from cosim.io import read_table
    from cosim.identification.metrics import side_by_side
    from cosim.identification.narx import NARX
    from cosim.identification.onnx import export_onnx, load_onnx

    cols, units = read_table(args.data)
    in_names = _split(args.inputs, "--inputs")
    out_names = _split(args.outputs, "--outputs")
    both = set(in_names) & set(out_names)
    if both:
        raise ValueError(f"columns {sorted(both)} are both inputs and outputs")
    U = _columns(cols, in_names, "input")
    Y = _columns(cols, out_names, "output")
    if len(U) != len(Y):
        raise ValueError(f"input and output columns have different lengths {len(U)} and {len(Y)}")
    for arr, names in ((U, in_names), (Y, out_names)):
        bad = ~np.isfinite(arr)
        if bad.any():
            r, c = np.argwhere(bad)[0]
            raise ValueError(f"column {names[c]!r} has {int(bad[:, c].sum())} NaN/inf values (first at sample {r})")
    t = np.asarray(cols[args.time_column], dtype=float) if args.time_column in cols else None
    n = len(U)
    tr = parse_range(args.train_range, n, t, "--train-range")
    va = parse_range(args.validate_range, n, t, "--validate-range") if args.validate_range else None
    model = NARX(
        input_lags=_ints(args.input_lags, "--input-lags"), output_lags=_ints(args.output_lags, "--output-lags"),
        input_delay=_ints(args.input_delay, "--input-delay"), hidden=args.hidden, activation=args.activation,
        method=args.method, training=args.training, learning_rate=args.learning_rate, max_iter=args.max_iter,
        random_state=args.seed,
    )
    model.fit(U[tr], Y[tr], input_names=in_names, output_names=out_names,
              input_units=[units.get(c, "") for c in in_names], output_units=[units.get(c, "") for c in out_names])
    if model.diverged_:
        raise RuntimeError("training diverged (NaN/inf or exploding weights); try a smaller --learning-rate or "
                           "another --method; nothing was written")
    ranges = [("training", tr)] + ([("validation", va)] if va is not None else [])
    scores = {name: model.score(U[sl], Y[sl]) for name, sl in ranges}
    sample_period = _sample_period(args, t) if args.fmu else None

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=out.parent))
    try:
        model.save(tmp / "model.json")
        model.save(tmp / "model.npz")
        export_onnx(model, tmp / "model.onnx", dtype="float32")
        export_onnx(model, tmp / "model_float64.onnx", dtype="float64")
        # validate the exported file: onnxruntime against the numpy network
        parity = {}
        sl = ranges[-1][1]
        X, _ = model.spec_.build(U[sl], Y[sl])
        ref = model.predict(U[sl], Y[sl])
        for fname in ("model.onnx", "model_float64.onnx"):
            got = load_onnx(tmp / fname, expect=model).predict(X)
            parity[fname] = float(np.max(np.abs(got - ref)) / max(np.max(np.abs(ref)), 1e-300))
        lines = [
            f"# NARX identification of `{args.data.name}`", "",
            f"Network: {model.spec_.n_features} regressor inputs, {model.weights_['W1'].shape[0]} "
            f"{'tanh' if args.activation == 'tanh' else 'RBF'} hidden neurons, {len(out_names)} linear outputs "
            f"({model.n_weights_} weights). Method: {args.method} ({args.training}). Inputs: "
            f"{', '.join(in_names)} (lags {model.spec_.input_lags}, first lag {model.spec_.input_delay}); outputs: "
            f"{', '.join(out_names)} (lags {model.spec_.output_lags}). Regressor: "
            f"{', '.join(model.spec_.feature_names(in_names, out_names))}.", "",
            f"Training samples {tr.start}:{tr.stop}" + (f", validation samples {va.start}:{va.stop}" if va else
                                                        ", no validation range given") + ".", "",
        ]
        for name, sc in scores.items():
            lines += [f"## {name.capitalize()} range: one-step-ahead and free-run", "",
                      side_by_side(sc["one_step"], sc["free_run"], [units.get(c, "") for c in out_names]), ""]
        lines += ["## Exported files", "",
                  "- `model.json`, `model.npz`: weights, scaling, lags and names (format in `cosim.identification.narx`).",
                  "- `model.onnx` (float32) and `model_float64.onnx`: checked by `onnx.checker` and run by "
                  "onnxruntime on the " + ranges[-1][0] + " regressors; max relative deviation from the numpy "
                  f"network: float32 {parity['model.onnx']:.2e}, float64 {parity['model_float64.onnx']:.2e}.", ""]
        if args.fmu:
            from fmus.models.narx import build_narx_fmus

            fmus_built = build_narx_fmus(model.to_dict(), _fmu_name(args.data.stem), sample_period, out_dir=tmp)
            lines += [f"- {', '.join(f'`{p.name}`' for p in fmus_built.values())}: the network as generated C in "
                      f"FMI 2.0 / 3.0 co-simulation FMUs, sample period {sample_period:g} s, delay line as FMU "
                      "state (`fmus.models.narx`).", ""]
        (tmp / "report.md").write_text("\n".join(lines), encoding="utf-8")
        out.mkdir(parents=True, exist_ok=True)
        for f in tmp.iterdir():
            os.replace(f, out / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    last = scores[ranges[-1][0]]
    fmu_note = f", NARX_{_fmu_name(args.data.stem)}_fmi2/3.fmu" if args.fmu else ""
    print(f"wrote {out}/model.json, model.npz, model.onnx, model_float64.onnx{fmu_note}, report.md; {ranges[-1][0]} SNR_med "
          f"one-step {last['one_step'].snr_med_db:.2f} dB, free-run {last['free_run'].snr_med_db:.2f} dB")
    return 0


def run_study_command(args) -> int:
    """Run the study, then write the report into ``args.out``."""
    from dataclasses import replace

    from cosim.identification.study.algorithm import StudyConfig, load_paper_data, quick_config, run_study
    from cosim.identification.study.report import write_report

    acts = tuple(a.strip() for a in args.activations.split(",") if a.strip())
    config = quick_config() if args.quick else StudyConfig()
    config = replace(config, activations=acts, scaling=args.scaling)
    if args.weight_sets is not None:
        config = replace(config, n_weight_sets=args.weight_sets)
    data = load_paper_data(args.data)
    result = run_study(data, config, scheduler=args.scheduler, store=args.out, progress=not args.no_progress)
    report = write_report(result, args.out)
    for act, r in result.results.items():
        c = r.chosen
        print(f"{act}: gamma = {c['gamma']:g}, n_h = {c['n_h']}, n_Q = {c['n_Q']}, n_qp = {c['n_qp']}; "
              f"success rate {r.lags.success_rate[r.lags.best]:.0f} %")
    print(f"study took {result.timings['total']:.2f} s ({result.tasks_computed} tasks computed, "
          f"{result.tasks_reused} reused); report: {report}", file=sys.stdout)
    return 0
