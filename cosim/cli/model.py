"""``cosim model``: inspect a robot parameter set, write the paper's trajectories and design identification excitation."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["add_parser"]


def add_parser(subparsers) -> None:
    model = subparsers.add_parser("model", help="the 6-PGK robot model: info, trajectories and excitation")
    sub = model.add_subparsers(dest="model_command", metavar="SUBCOMMAND", required=True)

    info = sub.add_parser("info", help="print the robot's parameters and home-pose figures")
    info.add_argument("--robot", type=Path, default=None, help="robot TOML (default: shipped PGK-A)")
    info.add_argument("--json", action="store_true", help="machine-readable output")
    info.set_defaults(func=_info)

    traj = sub.add_parser(
        "trajectories",
        help="write the paper's six trajectories and their motor forces (CSV, NPZ, PNG)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    traj.add_argument("--robot", type=Path, default=None, help="robot TOML (default: shipped PGK-A)")
    traj.add_argument("--out", type=Path, default=Path("out") / "trajectories", help="output folder")
    traj.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    traj.set_defaults(func=_trajectories)

    exc = sub.add_parser(
        "excitation",
        help="design identification-grade excitation: Fourier series optimised for the condition number of the "
             "regression, and a random multisine (CSV, NPZ, design, report, PNG)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Design two excitation trajectories within the stroke, velocity, acceleration and cond(J) "
                    "limits: Fourier series optimised (SLSQP) for the condition number of the observation matrix of "
                    "the base parameters, and a random multisine (the baseline). They are written in the format of "
                    "the paper's trajectories, so `cosim identify` and the scenarios read them. Designs are kept "
                    "in the build cache by a hash of their settings.",
    )
    exc.add_argument("--robot", type=Path, default=None, help="robot TOML (default: shipped PGK-A)")
    exc.add_argument("--out", type=Path, default=Path("out") / "excitation", help="output folder")
    exc.add_argument("--segments", type=int, default=6, help="periods, each about its own centre")
    exc.add_argument("--period", type=float, default=10.0, help="length of one segment in s")
    exc.add_argument("--harmonics", type=int, default=10, help="harmonics per coordinate (highest: harmonics/period Hz)")
    exc.add_argument("--seed", type=int, default=0, help="seed of the random starts and of the multisine")
    exc.add_argument("--max-iter", type=int, default=15, help="SLSQP iterations per round")
    exc.add_argument("--rounds", type=int, default=2, help="SLSQP rounds per segment")
    exc.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    exc.add_argument("--no-cache", action="store_true", help="design again even if the build cache holds the designs")
    exc.set_defaults(func=_excitation)


def _robot(path):
    from symbolic.pgk6 import Robot

    return Robot.default() if path is None else Robot.from_toml(path)


def _info(args) -> int:
    from cosim.experiments.pgk6.model_info import robot_info, robot_info_lines

    robot = _robot(args.robot)
    info = robot_info(robot)
    print(json.dumps(info, indent=2) if args.json else "\n".join(robot_info_lines(robot, info)))
    return 0


def _trajectories(args) -> int:
    from cosim.io.trajectories import export_trajectories
    from symbolic.pgk6.trajectories import TRAINING_INDEX, paper_trajectories

    robot = _robot(args.robot)
    trajs = paper_trajectories(robot)
    files = export_trajectories(trajs, args.out, plots=not args.no_plots, highlight=TRAINING_INDEX)
    print(f"robot {robot.params.name!r}: {len(trajs)} trajectories x {trajs[0].t.size} samples "
          f"(T = {trajs[0].sampling_time * 1e3:g} ms), training trajectory: {trajs[TRAINING_INDEX].name}")
    for tr in trajs:
        print(f"  {tr.name}: Z = {tr.elevation:.3f} m, Qm in [{tr.Qm.min():.2f}, {tr.Qm.max():.2f}] N")
    for f in files:
        print(f"  wrote {f}")
    return 0


def _excitation(args) -> int:
    from cosim.experiments.pgk6.excitation import ExcitationOptions, write_excitation

    robot = _robot(args.robot)
    opts = ExcitationOptions(segments=args.segments, period=args.period, harmonics=args.harmonics, seed=args.seed,
                             max_iter=args.max_iter, rounds=args.rounds)
    s = write_excitation(args.out, robot=robot, options=opts, plots=not args.no_plots, cache=not args.no_cache)
    print(f"robot {robot.params.name!r}: {opts.segments} segments of {opts.period:g} s, harmonics up to "
          f"{opts.harmonics / opts.period:g} Hz")
    for method, d in s["designs"].items():
        print(f"  {method}: condition number {d['condition']:.2f} ({d['duration_s']:g} s)")
    print(f"  the paper's trajectories: {min(s['paper_condition'].values()):.1f} .. "
          f"{max(s['paper_condition'].values()):.1f}")
    for name in s["files"] + ["design.json", "report.md"]:
        print(f"  wrote {args.out / name}")
    return 0
