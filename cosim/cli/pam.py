"""``cosim pam``: the 2-axis PAM arm of seed 001 - PRBS experiment, inverse NARX11 identification, report, FMU."""

from __future__ import annotations

from pathlib import Path

from cosim.cli._common import HelpFormatter, output_folder

__all__ = ["add_parser"]

_DEFAULT_OUT = Path("out") / "pam"


def add_parser(subparsers) -> None:
    pam = subparsers.add_parser("pam", help="the 2-axis PAM arm of seed 001: experiment, identify, report, fmu")
    sub = pam.add_subparsers(dest="pam_command", metavar="SUBCOMMAND", required=True)
    fmt = HelpFormatter

    exp = sub.add_parser("experiment", formatter_class=fmt,
                         help="simulate the PRBS experiment and write DIR/pam_experiment.{csv,npz}")
    exp.add_argument("--out", type=Path, default=_DEFAULT_OUT, help="output folder DIR")
    exp.add_argument("--params", type=Path, default=None, help="arm parameter TOML (default: the shipped PAM2-A)")
    exp.add_argument("--seed", type=int, default=0, help="PRBS seed")
    exp.add_argument("--signal", choices=("prbs", "aprbs"), default="prbs",
                     help="two-level PRBS (the paper) or amplitude-modulated APRBS")
    exp.add_argument("--duration", type=float, default=80.0, help="record length [s]")
    exp.add_argument("--dt", type=float, default=None,
                     help="sampling period [s] (default: 0.1, see cosim/experiments/pam/experiment.py)")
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
    fmu.add_argument("--params", type=Path, default=None, help="arm parameter TOML (default: the shipped PAM2-A)")
    fmu.add_argument("--fmi", type=int, nargs="+", choices=(2, 3), default=[2, 3], help="FMI versions")
    fmu.set_defaults(func=_fmu)


def _arm(path):
    from symbolic.pam2 import PAMArm

    return PAMArm.default() if path is None else PAMArm.from_toml(path)


def _experiment(args) -> int:
    from cosim.experiments import pam

    output_folder(args.out)
    if not args.duration > 0:
        raise ValueError(f"--duration must be a positive number of seconds, got {args.duration}")
    if args.dt is not None and not args.dt > 0:
        raise ValueError(f"--dt must be a positive number of seconds, got {args.dt}")
    noise = None if args.no_noise else pam.SensorNoise(seed=args.noise_seed)
    dt = pam.SAMPLING_PERIOD if args.dt is None else args.dt
    exp = pam.run_experiment(_arm(args.params), duration=args.duration, dt=dt, seed=args.seed, noise=noise,
                             amplitude="binary" if args.signal == "prbs" else "uniform")
    paths = pam.save_experiment(exp, args.out, plot=not args.no_plots)
    y = exp.y
    print(f"PAM experiment: {len(exp.t)} samples at {dt:g} s, {args.signal.upper()} seed {args.seed}, "
          f"noise {'off' if noise is None else 'on'}")
    print(f"  y1 in [{y[:, 0].min():.4f}, {y[:, 0].max():.4f}] rad, y2 in [{y[:, 1].min():.4f}, "
          f"{y[:, 1].max():.4f}] rad, yF in [{y[:, 2].min():.3f}, {y[:, 2].max():.3f}] N")
    for p in paths:
        print(f"  wrote {p}")
    return 0


def _identify(args) -> int:
    from cosim.experiments import pam

    if args.iterations < 1 or args.restarts < 1:
        raise ValueError(f"--iterations and --restarts must be >= 1, got {args.iterations} and {args.restarts}")
    output_folder(args.out)
    exp = pam.load_experiment(args.out)
    result = pam.identify(exp, method=args.method, restarts=args.restarts, seed=args.seed,
                          max_iter=args.iterations, compare=not args.no_compare)
    paths = pam.write_report(result, args.out, exp)
    print("\n".join(pam.summary_lines(result)))
    for p in paths:
        print(f"  wrote {p}")
    return 0


def _report(args) -> int:
    from cosim.experiments import pam

    result, exp = pam.rescore(args.out)
    paths = pam.write_report(result, args.out, exp)
    print(next(p for p in paths if p.name == "report.md").read_text())
    return 0


def _fmu(args) -> int:
    from cosim.io import atomic_output_dir, relocate
    from fmus.models.pam2 import build_pam2_fmus

    output_folder(args.out)
    arm = _arm(args.params)
    with atomic_output_dir(args.out, merge=True) as tmp:
        paths = relocate(build_pam2_fmus(arm, fmi_versions=tuple(args.fmi), out_dir=tmp).values(), tmp, args.out)
    for p in paths:
        print(f"wrote {p}")
    return 0
