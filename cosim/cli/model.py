"""``cosim model``: inspect a robot parameter set and write the paper's trajectories."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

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
    robot = _robot(args.robot)
    p = robot.params
    home = p.home_pose
    q = robot.ik(home)
    T, V = robot.energy(home, np.zeros(6))
    Q_static = robot.inverse_dynamics(home, np.zeros(6), np.zeros(6))
    info = {
        "name": p.name,
        "source": p.source,
        "description": p.description,
        "total_mass_kg": p.total_mass,
        "slider_masses_kg": p.slider_masses.tolist(),
        "rod_masses_kg": p.rod_masses.tolist(),
        "rail_angles_deg": np.degrees(p.rail_angles).round(6).tolist(),
        "stroke_m": p.stroke.tolist(),
        "home_pose": home.tolist(),
        "q_home_m": q.tolist(),
        "cond_J_home": robot.condition(home),
        "static_motor_forces_home_N": Q_static.tolist(),
        "potential_energy_home_J": V,
        "workspace_violations_home": robot.workspace_violations(home),
    }
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"robot {p.name!r}  ({p.source})")
    if p.description:
        print(f"  {p.description}")
    print(f"  M = m0 + mp = {p.platform_mass:g} + {p.payload_mass:g} kg;  sliders {p.slider_masses.tolist()} kg")
    print(f"  rail angles lambda_i = {np.degrees(p.rail_angles).round(3).tolist()} deg")
    print(f"  stroke = {p.stroke.tolist()} m;  home pose = {home.tolist()}")
    print(f"  q_home = {np.round(q, 6).tolist()} m")
    print(f"  cond(J) at home = {info['cond_J_home']:.4g} (bound {p.max_condition:g})")
    print(f"  static motor forces at home = {np.round(Q_static, 4).tolist()} N")
    bad = info["workspace_violations_home"]
    print("  home pose is inside the workspace" if not bad else f"  home pose violates: {bad[0]}")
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
