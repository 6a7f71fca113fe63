"""``cosim ssp``: export a system or a scenario's FMU wiring to SSP 1.0, and run an SSP file in an engine.

A system file (``cosim ssp export SYSTEM.py``) is a Python file that defines either a function
``system()`` returning a :class:`cosim.runtime.system.System`, or a module-level ``SYSTEM``; it
may also define ``STOP_TIME`` and ``STEP_SIZE`` (s), the experiment written into the archive.
"""

from __future__ import annotations

import json
import runpy
from pathlib import Path

__all__ = ["add_parser"]


def add_parser(subparsers) -> None:
    from cosim.experiments import SCENARIOS
    from cosim.runtime.engines import ENGINES

    ssp = subparsers.add_parser("ssp", help="SSP 1.0: export a system or a scenario's FMUs, run an SSP file")
    sub = ssp.add_subparsers(dest="ssp_command", metavar="SUBCOMMAND", required=True)

    export = sub.add_parser(
        "export", help="write a system (a Python file) or a shipped scenario's FMU wiring as an .ssp archive",
        description="Export SYSTEM.py (defining system() or SYSTEM, optionally STOP_TIME and STEP_SIZE) or the "
                    "FMU-only part of a scenario's wiring. SSP holds FMU components only: a scenario's other "
                    "blocks are left out and named, and the FMU inputs they fed keep their start values; a "
                    "system file with other blocks is refused unless --fmu-only is given.")
    what = export.add_mutually_exclusive_group(required=True)
    what.add_argument("system", nargs="?", type=Path, default=None, help="Python file defining the system")
    what.add_argument("--scenario", choices=SCENARIOS, default=None, help="a shipped scenario")
    export.add_argument("--out", type=Path, required=True, help="the .ssp file to write")
    export.add_argument("--fmu-only", action="store_true",
                        help="for a system file: leave out (and name) the blocks SSP cannot hold")
    export.add_argument("--stop-time", type=float, default=None, help="stop time in s (default: the system's)")
    export.add_argument("--step", type=float, default=None, help="macro step in s (default: the system's)")
    export.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                        help="FMI version of a 6-PGK scenario's FMUs (default 2)")
    export.set_defaults(func=_export)

    run = sub.add_parser(
        "run", help="run an .ssp file in this master, Ecos or libcosim; results as CSV",
        description="Run an SSP file (checked and unpacked first) and write every Real and Integer output of "
                    "every component to DIR/results.csv, with DIR/summary.json.")
    run.add_argument("ssp", type=Path, help="the .ssp file")
    run.add_argument("--engine", choices=ENGINES, default="cosim", help="co-simulation engine (default cosim, this toolkit's master)")
    run.add_argument("--out", type=Path, default=None, help="output folder (default: out/ssp-<file stem>-<engine>)")
    run.add_argument("--t-end", type=float, default=None, help="end time in s (default: the file's stop time)")
    run.add_argument("--step", type=float, default=None, help="macro step in s (default: the file's)")
    run.add_argument("--method", choices=("gauss-seidel", "jacobi"), default=None,
                     help="master algorithm of engine cosim (default gauss-seidel)")
    run.set_defaults(func=_run)


def _load_system(path: Path):
    """The System a system file defines, and its optional ``STOP_TIME`` and ``STEP_SIZE``."""
    from cosim.runtime.system import System

    if not path.is_file():
        raise FileNotFoundError(f"system file {str(path)!r} does not exist")
    names = runpy.run_path(str(path), run_name="__cosim_ssp__")
    if callable(names.get("system")):
        system = names["system"]()
    elif "SYSTEM" in names:
        system = names["SYSTEM"]
    else:
        raise ValueError(f"{str(path)!r} defines neither a function system() nor a module-level SYSTEM")
    if not isinstance(system, System):
        raise ValueError(f"{str(path)!r}: system() / SYSTEM must be a cosim.runtime.system.System, got "
                         f"{type(system).__name__}")
    return system, names.get("STOP_TIME"), names.get("STEP_SIZE")


def _export(args) -> int:
    from cosim.runtime.ssp import export_ssp, fmu_only

    if args.scenario is not None:
        from cosim.experiments import scenario_wiring

        opts = {} if args.scenario == "pam-feedforward" else {"fmi_version": args.fmi_version}
        system, stop, step = scenario_wiring(args.scenario, **opts)
        name, partial = args.scenario, True
    else:
        system, stop, step = _load_system(args.system)
        name, partial = args.system.stem, args.fmu_only
    left_out, dropped = [], []
    if partial:
        system, left_out, dropped = fmu_only(system)
        if not system.blocks:
            raise ValueError(f"{name}: no FMU block to export; SSP cannot hold {left_out}")
    stop = stop if args.stop_time is None else args.stop_time
    step = step if args.step is None else args.step
    path = export_ssp(system, args.out, name=name, stop_time=stop, step_size=step)
    print(f"wrote {path}: {len(system.blocks)} FMU component(s) ({', '.join(system.blocks)}), "
          f"{len(system.connections)} connection(s)")
    if left_out:
        print(f"left out, no SSP form: {', '.join(left_out)}")
        print("dropped connections (the FMU inputs among them keep their start values): "
              + ", ".join(f"{s} -> {d}" for s, d in dropped))
    return 0


def _run(args) -> int:
    from cosim.io import atomic_output_dir, output_path, write_json
    from cosim.runtime.engines import run_ssp

    if not args.ssp.is_file():
        raise FileNotFoundError(f"SSP file {str(args.ssp)!r} does not exist")
    if args.method is not None and args.engine != "cosim":
        raise ValueError(f"--method applies to --engine cosim only; {args.engine} has its own master algorithm")
    res = run_ssp(args.ssp, engine=args.engine, t_end=args.t_end, h=args.step,
                  method=args.method or "gauss-seidel")
    out = output_path(args.out, f"ssp-{args.ssp.stem}-{args.engine}")
    info = {k: v for k, v in res.info.items() if k in ("engine", "t0", "h", "n_steps", "wall_time_s", "completed")}
    with atomic_output_dir(out) as tmp:
        res.to_csv(tmp / "results.csv")
        write_json(tmp / "summary.json", {"ssp": str(args.ssp), **info, "signals": res.column_names})
    print(json.dumps(info))
    print(f"results written to {out}/")
    return 0
