"""``cosim run <scenario>``: run a shipped co-simulation scenario and write its CSV, plots and summary."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["add_parser"]


def add_parser(subparsers) -> None:
    from cosim.experiments import SCENARIOS

    run = subparsers.add_parser(
        "run", help="run a co-simulation scenario (" + ", ".join(SCENARIOS) + ")",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Run a co-simulation scenario; results go to out/<scenario>/ unless --out is given.",
    )
    run.add_argument("scenario", choices=SCENARIOS, help="scenario name")
    run.add_argument("--out", type=Path, default=None, help="output folder (default: out/<scenario>)")
    run.add_argument("--robot", type=Path, default=None, help="robot TOML (default: shipped PGK-A; 6-PGK scenarios)")
    run.add_argument("--t-end", type=float, default=None, help="simulated length per run in s (default: whole trajectory)")
    run.add_argument("--fmi-version", type=int, choices=(2, 3), default=2, help="FMI version of the 6-PGK FMUs")
    run.add_argument("--passes", type=int, default=None, help="identification passes (scenarios b and c)")
    run.add_argument("--variants", default=None,
                     help="comma-separated variants of model-based-control (nominal,noise,payload)")
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    run.set_defaults(func=_run)


def _run(args) -> int:
    from dataclasses import replace

    from cosim.experiments import run_scenario
    from cosim.experiments.pgk6 import ControlOptions, IdentificationOptions
    from cosim.io import output_path

    kw = {"progress": not args.no_progress}
    six = args.scenario != "pam-feedforward"
    if not six:
        for flag, val in (("--robot", args.robot), ("--t-end", args.t_end), ("--passes", args.passes),
                          ("--variants", args.variants)):
            if val is not None:
                raise ValueError(f"{flag} does not apply to scenario pam-feedforward")
    else:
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
            kw["variants"] = [v.strip() for v in args.variants.split(",") if v.strip()]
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
