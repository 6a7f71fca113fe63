"""``cosim run <scenario>``: run a shipped co-simulation scenario and write its CSV, plots and summary."""

from __future__ import annotations

import json
from pathlib import Path

from cosim.cli._common import HelpFormatter, output_folder, quiet

__all__ = ["add_parser"]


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
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar (-q also hides it)")
    run.set_defaults(func=_run)


def _run(args) -> int:
    from dataclasses import replace

    from cosim.experiments import run_scenario
    from cosim.experiments.pgk6 import ControlOptions, IdentificationOptions
    from cosim.io import output_path

    if args.out is not None:
        output_folder(args.out)
    kw = {"progress": not (args.no_progress or quiet(args))}
    six = args.scenario != "pam-feedforward"
    if not six:
        for flag, val in (("--robot", args.robot), ("--t-end", args.t_end), ("--passes", args.passes),
                          ("--variants", args.variants)):
            if val is not None:
                raise ValueError(f"{flag} does not apply to scenario pam-feedforward")
    else:
        if args.t_end is not None and not args.t_end > 0:
            raise ValueError(f"--t-end must be a positive number of seconds, got {args.t_end}")
        if args.robot is not None:
            from symbolic.pgk6 import Robot

            kw["robot"] = Robot.from_toml(args.robot)
        kw["t_end"] = args.t_end
        kw["fmi_version"] = args.fmi_version
    if args.passes is not None and args.passes < 1:
        raise ValueError(f"--passes must be >= 1, got {args.passes}")
    if args.scenario in ("online-identification",) and args.passes is not None:
        kw["options"] = replace(IdentificationOptions(), passes=args.passes)
    if args.scenario == "model-based-control":
        if args.passes is not None:
            kw["options"] = replace(ControlOptions(), ident=replace(IdentificationOptions(), passes=args.passes))
        if args.variants is not None:
            from cosim.cli._common import did_you_mean
            from cosim.experiments.pgk6 import VARIANTS

            kw["variants"] = [v.strip() for v in args.variants.split(",") if v.strip()]
            for v in kw["variants"]:
                if v not in VARIANTS:
                    raise ValueError(f"--variants: unknown variant {v!r}; expected some of {', '.join(VARIANTS)}"
                                     + did_you_mean(v, VARIANTS))
    elif args.variants is not None:
        raise ValueError("--variants applies to model-based-control only")
    if args.scenario == "inverse-dynamics-data" and args.passes is not None:
        raise ValueError("--passes does not apply to inverse-dynamics-data")
    summary = run_scenario(args.scenario, args.out, **kw)
    out = output_path(args.out, args.scenario)
    md = out / "summary.md"
    print(md.read_text() if md.is_file() else json.dumps(summary, indent=2))
    print(f"results written to {out}/")
    return 0
