"""``cosim run <scenario>``: run a shipped co-simulation scenario and write its CSV, plots and summary."""

from __future__ import annotations

import json
from pathlib import Path

from cosim.cli._common import HelpFormatter, output_folder, quiet

__all__ = ["add_parser"]

_CONTROL = "model-based-control"
_SWEEP = "robustness"


def add_parser(subparsers) -> None:
    from cosim.experiments import SCENARIOS

    run = subparsers.add_parser(
        "run", help="run a co-simulation scenario (" + ", ".join(SCENARIOS) + ")",
        formatter_class=HelpFormatter,
        description="Run a co-simulation scenario; results go to out/<scenario>/ unless --out is given.",
    )
    run.add_argument("scenario", choices=SCENARIOS, help="scenario name")
    run.add_argument("--out", type=Path, default=None, help="output folder (default: out/<scenario>)")
    run.add_argument("--robot", type=Path, default=None, help="robot TOML, 6-PGK scenarios (default: the shipped PGK-A)")
    run.add_argument("--t-end", type=float, default=None, help="simulated length per run in s (default: whole trajectory)")
    run.add_argument("--fmi-version", type=int, choices=(2, 3), default=2, help="FMI version of the 6-PGK FMUs")
    run.add_argument("--passes", type=int, default=None,
                     help="identification passes, scenarios b and c (default: the scenario's own, 3)")
    run.add_argument("--variants", default=None,
                     help="comma-separated variants of model-based-control (default: all of nominal,noise,payload)")
    run.add_argument("--controllers", default=None,
                     help="comma-separated controllers of model-based-control and robustness")
    run.add_argument("--excitation", choices=("optimised", "multisine"), default=None,
                     help="model-based-control, robustness: the excitation the feedforwards are identified on "
                          "(default optimised)")
    run.add_argument("--learn-from", choices=("auto", "measured", "reference"), default=None,
                     help="model-based-control, robustness: identify from the measured motion or the reference "
                          "(default auto: the reference where the sensors are noisy)")
    run.add_argument("--velocity-lags", type=int, default=None,
                     help="model-based-control, robustness: lags of the plant's measured velocity as a model input "
                          "(default 0: the pose lags carry the velocity)")
    run.add_argument("--no-snr", action="store_true",
                     help="model-based-control: skip the SNR evaluation on the paper's test trajectories")
    run.add_argument("--payloads", default=None, help="robustness: comma-separated actual payloads in kg")
    run.add_argument("--noise-levels", default=None,
                     help="robustness: comma-separated sensor-noise levels (multiples of the noise variant's)")
    run.add_argument("--scheduler", default="local",
                     help="robustness: 'local' (a Dask cluster of 2 workers), 'sync' (in this process) or the "
                          "address of a running scheduler (tcp://host:port)")
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar (-q also hides it)")
    run.set_defaults(func=_run)


def _numbers(text: str, flag: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"{flag} must be comma-separated numbers, got {text!r}") from None
    if not vals:
        raise ValueError(f"{flag} must list at least one number, got {text!r}")
    return vals


def _names(text: str) -> list[str]:
    return [v.strip() for v in text.split(",") if v.strip()]


def _control_options(args, base):
    """``base`` (ControlOptions) with the model-based-control flags applied."""
    from dataclasses import replace

    models = base.models
    if args.passes is not None:
        models = replace(models, passes=args.passes)
    if args.learn_from is not None:
        models = replace(models, learn_from=args.learn_from)
    if args.velocity_lags is not None:
        if args.velocity_lags < 0:
            raise ValueError(f"--velocity-lags must be >= 0, got {args.velocity_lags}")
        models = replace(models, velocity_lags=args.velocity_lags)
    opts = replace(base, models=models)
    if args.excitation is not None:
        opts = replace(opts, excitation_method=args.excitation)
    if args.no_snr:
        opts = replace(opts, evaluate_snr=False)
    return opts


def _run(args) -> int:
    from dataclasses import replace

    from cosim.experiments import run_scenario
    from cosim.experiments.pgk6 import ControlOptions, IdentificationOptions
    from cosim.io import output_path

    if args.out is not None:
        output_folder(args.out)
    kw = {"progress": not (args.no_progress or quiet(args))}
    name = args.scenario
    if args.passes is not None and args.passes < 1:
        raise ValueError(f"--passes must be >= 1, got {args.passes}")
    both = (_CONTROL, _SWEEP)
    own = {"--controllers": (args.controllers, both), "--excitation": (args.excitation, both),
           "--learn-from": (args.learn_from, both), "--velocity-lags": (args.velocity_lags, both),
           "--no-snr": (args.no_snr or None, (_CONTROL,)), "--variants": (args.variants, (_CONTROL,)),
           "--payloads": (args.payloads, (_SWEEP,)), "--noise-levels": (args.noise_levels, (_SWEEP,)),
           "--scheduler": (None if args.scheduler == "local" else args.scheduler, (_SWEEP,)),
           "--passes": (args.passes, ("online-identification", _CONTROL, _SWEEP))}
    for flag, (val, scenarios) in own.items():
        if val is not None and name not in scenarios:
            raise ValueError(f"{flag} does not apply to {name}: it is an option of {', '.join(scenarios)}")
    if name == "pam-feedforward":
        for flag, val in (("--robot", args.robot), ("--t-end", args.t_end)):
            if val is not None:
                raise ValueError(f"{flag} does not apply to scenario pam-feedforward")
    elif name == _SWEEP:
        from cosim.experiments.pgk6.robustness import SweepOptions

        sweep = SweepOptions()
        changes = {"control": _control_options(args, sweep.control)}
        if args.payloads is not None:
            changes["payloads"] = _numbers(args.payloads, "--payloads")
        if args.noise_levels is not None:
            changes["levels"] = _numbers(args.noise_levels, "--noise-levels")
        if args.controllers is not None:
            changes["controllers"] = tuple(_names(args.controllers))
        if args.t_end is not None:
            changes["t_end"] = args.t_end
        kw.update(robot_path=args.robot, options=replace(sweep, **changes), scheduler=args.scheduler)
    else:
        if args.t_end is not None and not args.t_end > 0:
            raise ValueError(f"--t-end must be a positive number of seconds, got {args.t_end}")
        if args.robot is not None:
            from symbolic.pgk6 import Robot

            kw["robot"] = Robot.from_toml(args.robot)
        kw["t_end"] = args.t_end
        kw["fmi_version"] = args.fmi_version
    if name == "online-identification" and args.passes is not None:
        kw["options"] = replace(IdentificationOptions(), passes=args.passes)
    if name == _CONTROL:
        kw["options"] = _control_options(args, ControlOptions())
        if args.variants is not None:
            from cosim.cli._common import did_you_mean
            from cosim.experiments.pgk6 import VARIANTS

            kw["variants"] = _names(args.variants)
            for v in kw["variants"]:
                if v not in VARIANTS:
                    raise ValueError(f"--variants: unknown variant {v!r}; expected some of {', '.join(VARIANTS)}"
                                     + did_you_mean(v, VARIANTS))
        if args.controllers is not None:
            kw["controllers"] = _names(args.controllers)
    summary = run_scenario(name, args.out, **kw)
    out = output_path(args.out, name)
    md = out / "summary.md"
    print(md.read_text() if md.is_file() else json.dumps(summary, indent=2))
    print(f"results written to {out}/")
    return 0
