"""``cosim pam``: the 2-axis PAM arm of seed 001 - PRBS experiment, inverse NARX11 identification, report, FMU."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["add_parser"]

_DEFAULT_OUT = Path("out") / "pam"


def add_parser(subparsers) -> None:
    pam = subparsers.add_parser("pam", help="the 2-axis PAM arm of seed 001: experiment, identify, report, fmu")
    sub = pam.add_subparsers(dest="pam_command", metavar="SUBCOMMAND", required=True)
    fmt = argparse.ArgumentDefaultsHelpFormatter

    exp = sub.add_parser("experiment", formatter_class=fmt,
                         help="simulate the PRBS experiment and write DIR/pam_experiment.{csv,npz}")
    exp.add_argument("--out", type=Path, default=_DEFAULT_OUT, help="output folder DIR")
    exp.add_argument("--params", type=Path, default=None, help="arm parameter TOML (default: shipped PAM2-A)")
    exp.add_argument("--seed", type=int, default=0, help="PRBS seed")
    exp.add_argument("--signal", choices=("prbs", "aprbs"), default="prbs",
                     help="two-level PRBS (the paper) or amplitude-modulated APRBS")
    exp.add_argument("--duration", type=float, default=80.0, help="record length [s]")
    exp.add_argument("--dt", type=float, default=None, help="sampling period [s] (default 0.1, see cosim/experiments/pam/pipeline.py)")
    exp.add_argument("--no-noise", action="store_true", help="record noise-free sensors")
    exp.add_argument("--noise-seed", type=int, default=1, help="seed of the sensor noise")
    exp.add_argument("--no-plots", action="store_true", help="skip DIR/pam_experiment.png")
    exp.set_defaults(func=_experiment)

    ident = sub.add_parser("identify", formatter_class=fmt,
                           help="train the inverse NARX11 model on DIR's data; write model.json, model.onnx, report")
    ident.add_argument("--out", type=Path, default=_DEFAULT_OUT, help="folder DIR holding the experiment")
    ident.add_argument("--method", choices=("bp", "lm"), default="bp",
                       help="batch back-propagation (the paper) or Levenberg-Marquardt")
    ident.add_argument("--iterations", type=int, default=100, help="training iterations")
    ident.add_argument("--restarts", type=int, default=5, help="initial weight sets (best training MSSE kept)")
    ident.add_argument("--seed", type=int, default=0, help="seed of the first initial weight set")
    ident.add_argument("--no-compare", action="store_true", help="skip training the other method for the report")
    ident.set_defaults(func=_identify)

    rep = sub.add_parser("report", formatter_class=fmt,
                         help="re-score DIR/model.json on DIR's data, rewrite the report and print it")
    rep.add_argument("--out", type=Path, default=_DEFAULT_OUT, help="folder DIR with model.json and the data")
    rep.set_defaults(func=_report)

    fmu = sub.add_parser("fmu", formatter_class=fmt, help="build the PAM2_Plant FMUs (FMI 2.0 and/or 3.0)")
    fmu.add_argument("--out", type=Path, default=Path("dist"), help="output folder")
    fmu.add_argument("--params", type=Path, default=None, help="arm parameter TOML (default: shipped PAM2-A)")
    fmu.add_argument("--fmi", type=int, nargs="+", choices=(2, 3), default=[2, 3], help="FMI versions")
    fmu.set_defaults(func=_fmu)


def _arm(path):
    from symbolic.pam2 import PAMArm

    return PAMArm.default() if path is None else PAMArm.from_toml(path)


def _experiment(args) -> int:
    from cosim.experiments.pam import pipeline as pam

    noise = None if args.no_noise else pam.SensorNoise(seed=args.noise_seed)
    dt = pam.SAMPLING_PERIOD if args.dt is None else args.dt
    exp = pam.run_experiment(_arm(args.params), duration=args.duration, dt=dt, seed=args.seed, noise=noise,
                             amplitude="binary" if args.signal == "prbs" else "uniform")
    paths = exp.save(args.out)
    if not args.no_plots:
        paths.append(_plot_experiment(exp, Path(args.out) / "pam_experiment.png"))
    y = exp.y
    print(f"PAM experiment: {len(exp.t)} samples at {dt:g} s, {args.signal.upper()} seed {args.seed}, "
          f"noise {'off' if noise is None else 'on'}")
    print(f"  y1 in [{y[:, 0].min():.4f}, {y[:, 0].max():.4f}] rad, y2 in [{y[:, 1].min():.4f}, "
          f"{y[:, 1].max():.4f}] rad, yF in [{y[:, 2].min():.3f}, {y[:, 2].max():.3f}] N")
    for p in paths:
        print(f"  wrote {p}")
    return 0


def _identify(args) -> int:
    from cosim.experiments.pam import pipeline as pam

    if args.iterations < 1 or args.restarts < 1:
        raise ValueError(f"--iterations and --restarts must be >= 1, got {args.iterations} and {args.restarts}")
    exp = pam.load_experiment(args.out)
    result = pam.identify(exp, method=args.method, restarts=args.restarts, seed=args.seed,
                          max_iter=args.iterations, compare=not args.no_compare)
    paths = pam.write_report(result, args.out, exp)
    _print_summary(result)
    for p in paths:
        print(f"  wrote {p}")
    return 0


def _report(args) -> int:
    from cosim.experiments.pam import pipeline as pam
    from cosim.identification.narx import NARX

    out = Path(args.out)
    model_path = out / "model.json"
    if not model_path.is_file():
        raise FileNotFoundError(f"no model in {out}: expected {model_path} (run 'cosim pam identify --out {out}')")
    exp = pam.load_experiment(out)
    result = pam.evaluate(NARX.load(model_path), exp)
    old = out / "report.json"
    if old.is_file():
        stored = json.loads(old.read_text())
        result.restarts = int(stored.get("restarts", result.restarts))
        result.chosen_seed = stored.get("chosen_seed", result.chosen_seed)
        result.comparison = stored.get("comparison", {}) or {}
    pam.write_report(result, out, exp)
    print((out / "report.md").read_text())
    return 0


def _fmu(args) -> int:
    from fmus.models.pam2 import build_pam2_fmus

    paths = build_pam2_fmus(_arm(args.params), fmi_versions=tuple(args.fmi), out_dir=args.out)
    for p in paths.values():
        print(f"wrote {p}")
    return 0


def _print_summary(result) -> None:
    from cosim.experiments.pam import pipeline as pam

    v = result.scores["validation"]
    me = result.max_error["validation"]
    print(f"inverse NARX11 ({result.model.n_weights_} weights, {result.method}, "
          f"{len(result.model.loss_curve_)} iterations, best of {result.restarts})")
    print(f"  training MSSE (scaled)     {result.model.loss_curve_[-1]:.6g}   (paper {pam.PAPER_MSSE})")
    print(f"  validation max error [V]   one-step {me['one_step'][0]:.4g}, {me['one_step'][1]:.4g}; "
          f"free-run {me['free_run'][0]:.4g}, {me['free_run'][1]:.4g}   (paper < {pam.PAPER_MAX_ERROR})")
    print(f"  validation SNR [dB]        one-step {v['one_step'].snr_db[0]:.2f}, {v['one_step'].snr_db[1]:.2f}; "
          f"free-run {v['free_run'].snr_db[0]:.2f}, {v['free_run'].snr_db[1]:.2f}")


def _plot_experiment(exp, path: Path) -> Path:
    from cosim.io import save_figure
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(5, 1, figsize=(9, 9), sharex=True)
    series = ((exp.u[:, 0], "u1 [V]"), (exp.u[:, 1], "u2 [V]"), (exp.y[:, 0], "y1 [rad]"),
              (exp.y[:, 1], "y2 [rad]"), (exp.y[:, 2], "yF [N]"))
    for ax, (data, label) in zip(axes, series):
        ax.plot(exp.t, data, lw=1)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_title("PRBS experiment on the simulated 2-axis PAM arm (seed 001, Fig. 6)")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)
