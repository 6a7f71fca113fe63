"""The 6-PGK model from Python: kinematics, inverse and forward dynamics, a user's own robot.

    python examples/pgk6_model.py [--robot my.toml]
"""

from __future__ import annotations

import argparse

import numpy as np

from symbolic.pgk6 import Robot
from symbolic.pgk6.trajectories import TRAINING_INDEX, paper_trajectories


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default=None, help="robot TOML (default: the shipped PGK-A)")
    args = ap.parse_args()
    robot = Robot.default() if args.robot is None else Robot.from_toml(args.robot)

    home = robot.params.home_pose
    print(f"{robot}: q_home = {np.round(robot.ik(home), 4)} m, cond(J) = {robot.condition(home):.1f}")

    pose = home + np.array([0.02, -0.01, 0.01, 0.05, 0.03, -0.02])
    q = robot.ik(pose)
    print("fk(ik(pose)) - pose =", np.abs(robot.fk(q) - pose).max())

    traj = paper_trajectories(robot)[TRAINING_INDEX]
    Qm = robot.inverse_dynamics(traj.pose, traj.vel, traj.acc)                 # batch, generated C
    heavy = robot.inverse_dynamics(traj.pose, traj.vel, traj.acc, payload_mass=3.0)
    print(f"{traj.name}: Qm in [{Qm.min():.2f}, {Qm.max():.2f}] N; +1 kg payload adds "
          f"{np.mean(heavy - Qm):.2f} N per motor on average")
    acc = robot.forward_dynamics(traj.pose, traj.vel, Qm)
    print("forward(inverse) error:", np.abs(acc - traj.acc).max())
    T, V = robot.energy(traj.pose, traj.vel)
    print(f"max kinetic energy {T.max():.4f} J, potential energy range {np.ptp(V):.3f} J")
    print("named casadi Functions:", ", ".join(robot.functions))


if __name__ == "__main__":
    main()
