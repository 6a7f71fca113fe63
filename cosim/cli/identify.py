"""``cosim identify`` (train a NARX network on a user's CSV/NPZ) and ``cosim study`` (the paper's algorithm):
argument parsing, calling :func:`cosim.identification.workflow.identify` and
:func:`cosim.identification.study.algorithm.run_study`.

Ranges (``--train-range``, ``--validate-range``) are half-open ``a:b``: in samples
(``0:1500``), or in seconds with an ``s`` suffix on both ends (``0s:15s``), which selects the
samples with ``a <= t < b`` of the time column (``--time-column``, default ``t``). Either end
may be left out (``:1500``, ``15s:``).
"""

from __future__ import annotations

import argparse
import logging
import re
import socket
import sys
from pathlib import Path

from cosim.cli._common import HelpFormatter, did_you_mean, output_folder, quiet

__all__ = ["add_parser", "run_identify", "run_study_command", "check_scheduler"]

_log = logging.getLogger(__name__)


def add_parser(subparsers) -> None:
    fmt = HelpFormatter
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
    p.add_argument("--model", choices=("narx", "ss"), default=None,
                   help="narx: the NARX network of eqs. (5), (7); ss: a neural state-space model (residual RNN) whose "
                        "linear core is the ARX model of the lags, balanced, with --hidden tanh units per residual "
                        "(None: ss for --training parallel, narx otherwise)")
    p.add_argument("--hidden", type=int, default=5, help="hidden neurons n_h")
    p.add_argument("--activation", choices=("tanh", "rbf"), default="tanh", help="hidden-layer function")
    p.add_argument("--method", choices=("online", "bp", "lm", "lbfgs", "adam"), default=None,
                   help="training method (None: lm for series-parallel, lbfgs for parallel training)")
    p.add_argument("--training", choices=("series-parallel", "parallel"), default="series-parallel",
                   help="batch methods: one-step (series-parallel) or free-run (parallel, simulation-error) training")
    p.add_argument("--linear", action=argparse.BooleanOptionalAction, default=None,
                   help="a linear ARX bypass beside the tanh units, initialised by least squares (None: on for "
                        "parallel training by lbfgs/adam)")
    p.add_argument("--horizon", default=None,
                   help="parallel training by lbfgs/adam: segment length in samples, 'auto' (growing horizons) or "
                        "'full' (one free run over the record); None: the default of --training parallel")
    p.add_argument("--alpha", type=float, default=None,
                   help="L2 regularisation of lbfgs/adam training (None: 0 for narx, 1e-6 for ss)")
    p.add_argument("--input-range", default=None,
                   help="declared ranges of the inputs, lo:hi or lo:hi,lo:hi,.. (raw units; --input-range=-1:1 for a "
                        "negative low end), scaled to [-1, 1] "
                        "instead of fitting the training data")
    p.add_argument("--output-range", default=None, help="declared ranges of the outputs, as --input-range")
    p.add_argument("--learning-rate", type=float, default=None,
                   help="gamma (online), batch BP step or Adam step (None: 0.25; Adam 1e-3)")
    p.add_argument("--max-iter", type=int, default=None,
                   help="passes (online; None: 1) or iterations (None: 100; NARX lbfgs 1000, adam 2000; the "
                        "state-space model 2000)")
    p.add_argument("--max-time", type=float, default=None,
                   help="wall-clock budget of the state-space training in seconds (None: 480; 0: no budget)")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial weights")
    p.add_argument("--train-range", default=None, help="training samples a:b or seconds as:bs (default: all)")
    p.add_argument("--validate-range", default=None, help="validation samples c:d or seconds cs:ds")
    p.add_argument("--time-column", default="t", help="time column for ranges in seconds")
    p.add_argument("--fmu", action="store_true",
                   help="also build the network as FMUs NARX_<data stem> (FMI 2.0 and 3.0; the delay line is FMU "
                        "state), generated C with no runtime")
    p.add_argument("--sample-period", type=float, default=None,
                   help="FMU sample period in s (default: the time column's step, rounded to the data's resolution)")
    p.add_argument("--out", type=Path, required=True, help="output folder (required)")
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
                   help="trajectories.npz from 'cosim model trajectories --robot ...' (default: computed from the "
                        "shipped PGK-A)")
    s.add_argument("--scheduler", default="local",
                   help="'local' (start a local Dask cluster), 'sync' (in-process) or a scheduler address "
                        "tcp://host:port")
    s.add_argument("--quick", action="store_true", help="a small configuration that runs in seconds")
    s.add_argument("--activations", default="tanh,rbf", help="hidden-layer types to study")
    s.add_argument("--weight-sets", type=int, default=None, help="number of initial weight sets (None: the paper's 20)")
    s.add_argument("--scaling", choices=("training", "envelope"), default="training",
                   help="min-max scaling from the training trajectory alone, or from all trajectories (the operating "
                        "envelope, test trajectories included: the earlier default, for reproducing it); Step 5 is "
                        "reported with both")
    s.add_argument("--no-progress", action="store_true", help="no progress bars (-q also hides them)")
    s.set_defaults(func=run_study_command)


_ADDRESS = re.compile(r"^(?P<scheme>tcp|tls)://(?P<host>\[[^\]]+\]|[^:/\s]+):(?P<port>\d{1,5})/?$")


def check_scheduler(text: str, timeout: float = 5.0) -> str:
    """``--scheduler`` checked before the study starts: ``local``, ``sync``, or a reachable ``tcp://host:port``.

    Raises
    ------
    ValueError
        Neither keyword nor an address of that form (with "did you mean" for a mistyped keyword).
    ConnectionError
        Nothing answers at the address within ``timeout`` seconds.
    """
    if text in ("local", "sync"):
        return text
    m = _ADDRESS.match(text)
    if not m:
        raise ValueError(f"--scheduler must be 'local', 'sync' or a Dask scheduler address tcp://HOST:PORT, got "
                         f"{text!r}" + did_you_mean(text, ("local", "sync")))
    host, port = m.group("host").strip("[]"), int(m.group("port"))
    if not 0 < port < 65536:
        raise ValueError(f"--scheduler {text!r}: the port must be in 1..65535, got {port}")
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except OSError as exc:
        raise ConnectionError(f"--scheduler {text!r}: no Dask scheduler answers there "
                              f"({exc.strerror or exc}); start one with 'dask scheduler', or use --scheduler local") \
            from None
    return text


def _ints(text: str, name: str) -> list[int] | int:
    try:
        vals = [int(v) for v in str(text).split(",")]
    except ValueError:
        raise ValueError(f"{name} must be an int or comma-separated ints, got {text!r}") from None
    return vals[0] if len(vals) == 1 else vals


def _names(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def _ranges(text, name: str):
    """``lo:hi`` or ``lo:hi,lo:hi,..`` as a list of (lo, hi) pairs (one for all channels if only one)."""
    if text is None:
        return None
    pairs = []
    for part in str(text).split(","):
        try:
            lo, hi = (float(v) for v in part.split(":"))
        except ValueError:
            raise ValueError(f"{name} must look like lo:hi or lo:hi,lo:hi,.., got {text!r}") from None
        pairs.append((lo, hi))
    return pairs[0] if len(pairs) == 1 else pairs


#: What ``--training parallel`` uses when --model, --method and --horizon are not given (benchmarks/bench_simerr.py).
PARALLEL_DEFAULTS = {"model": "ss", "method": "lbfgs", "horizon": "auto"}


def _horizon(text, training: str, method: str):
    if text is None:
        return PARALLEL_DEFAULTS["horizon"] if training == "parallel" and method in ("lbfgs", "adam") else None
    if text in ("auto", "full"):
        return None if text == "full" else "auto"
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"--horizon must be an int, 'auto' or 'full', got {text!r}") from None


def run_identify(args) -> int:
    """``cosim identify``: :func:`cosim.identification.workflow.identify` with the estimator of the arguments."""
    from cosim.identification.narx import NARX

    if not args.data.is_file():
        raise FileNotFoundError(f"data file not found: {args.data}")
    output_folder(args.out)
    method = args.method
    if method is None:
        method = PARALLEL_DEFAULTS["method"] if args.training == "parallel" else "lm"
    kind = args.model or (PARALLEL_DEFAULTS["model"] if args.training == "parallel" else "narx")
    ranges = dict(input_range=_ranges(args.input_range, "--input-range"),
                  output_range=_ranges(args.output_range, "--output-range"))
    if kind == "ss":
        from cosim.identification.statespace import NeuralStateSpace

        if args.training != "parallel":
            raise ValueError("--model ss trains on the free run: use --training parallel")
        if args.linear is not None or args.horizon is not None:
            raise ValueError("--linear and --horizon are NARX options; --model ss has a linear core and trains on "
                             "the whole record")
        estimator = NeuralStateSpace(
            input_lags=_ints(args.input_lags, "--input-lags"), output_lags=_ints(args.output_lags, "--output-lags"),
            input_delay=_ints(args.input_delay, "--input-delay"), hidden=args.hidden, method=method,
            max_iter=args.max_iter, learning_rate=args.learning_rate,
            **({} if args.alpha is None else {"alpha": args.alpha}), **ranges, random_state=args.seed,
            **({} if args.max_time is None else {"max_time": args.max_time or None}))
        return _run(args, estimator)
    if args.max_time is not None:
        raise ValueError("--max-time is an option of the state-space model (--training parallel, --model ss)")
    estimator = NARX(
        input_lags=_ints(args.input_lags, "--input-lags"), output_lags=_ints(args.output_lags, "--output-lags"),
        input_delay=_ints(args.input_delay, "--input-delay"), hidden=args.hidden, activation=args.activation,
        method=method, training=args.training, learning_rate=args.learning_rate, max_iter=args.max_iter,
        linear=args.linear, horizon=_horizon(args.horizon, args.training, method),
        alpha=0.0 if args.alpha is None else args.alpha, **ranges, random_state=args.seed,
    )
    return _run(args, estimator)


def _run(args, estimator) -> int:
    from cosim.identification.workflow import fmu_name, identify

    res = identify(args.data, _names(args.inputs), _names(args.outputs), args.out, estimator=estimator,
                   train_range=args.train_range, validate_range=args.validate_range, time_column=args.time_column,
                   fmu=args.fmu, sample_period=args.sample_period)
    last = res.scores[res.last_range]
    prefix = "NARX" if hasattr(res.model, "weights_") else "NSS"
    fmu_note = f", {prefix}_{fmu_name(args.data.stem)}_fmi2/3.fmu" if args.fmu else ""
    print(f"wrote {args.out}/model.json, model.npz, model.onnx, model_float64.onnx{fmu_note}, report.md; "
          f"{res.last_range} SNR_med one-step {last['one_step'].snr_med_db:.2f} dB, free-run "
          f"{last['free_run'].snr_med_db:.2f} dB")
    return 0


def run_study_command(args) -> int:
    """Run the study, then write the report into ``args.out``."""
    from dataclasses import replace

    from cosim.identification.study.algorithm import StudyConfig, load_paper_data, quick_config, run_study
    from cosim.identification.study.report import write_report

    scheduler = check_scheduler(args.scheduler)
    output_folder(args.out)
    if args.data is not None and not args.data.is_file():
        raise FileNotFoundError(f"--data: trajectory file not found: {args.data}")
    acts = tuple(a.strip() for a in args.activations.split(",") if a.strip())
    unknown = [a for a in acts if a not in ("tanh", "rbf")]
    if unknown or not acts:
        raise ValueError(f"--activations must list tanh and/or rbf, got {args.activations!r}"
                         + (did_you_mean(unknown[0], ("tanh", "rbf")) if unknown else ""))
    if args.weight_sets is not None and args.weight_sets < 1:
        raise ValueError(f"--weight-sets must be >= 1, got {args.weight_sets}")
    config = quick_config() if args.quick else StudyConfig()
    config = replace(config, activations=acts, scaling=args.scaling)
    if args.weight_sets is not None:
        config = replace(config, n_weight_sets=args.weight_sets)
    _log.info("study: the trajectories " + (f"of {args.data}" if args.data else "of the shipped PGK-A"))
    data = load_paper_data(args.data)
    _log.info(f"study: robot {data.robot}; {len(acts)} activation(s), scheduler {scheduler}")
    result = run_study(data, config, scheduler=scheduler, store=args.out,
                       progress=not (args.no_progress or quiet(args)))
    report = write_report(result, args.out)
    for act, r in result.results.items():
        c = r.chosen
        print(f"{act}: gamma = {c['gamma']:g}, n_h = {c['n_h']}, n_Q = {c['n_Q']}, n_qp = {c['n_qp']}; "
              f"success rate {r.lags.success_rate[r.lags.best]:.0f} %")
    print(f"study took {result.timings['total']:.2f} s ({result.tasks_computed} tasks computed, "
          f"{result.tasks_reused} reused); report: {report}", file=sys.stdout)
    return 0
