"""``cosim model``: inspect a robot parameter set and write the paper's trajectories."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

__all__ = ["add_parser"]


def add_parser(subparsers) -> None:
    model = subparsers.add_parser("model", help="the 6-PGK robot model: info and trajectories")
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
