"""The paper's trajectories as files: CSV and NPZ tables, and PNG figures laid out like Figs. 2 and 3."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cosim.io import read_table, save_figure, write_csv, write_npz
from symbolic.conventions import POSE_NAMES, POSE_UNITS
from symbolic.pgk6.trajectories import Trajectory

__all__ = ["trajectory_columns", "write_trajectories", "plot_trajectories", "load_trajectory"]

_RATE_UNITS = {"m": ("m/s", "m/s^2"), "rad": ("rad/s", "rad/s^2")}


def trajectory_columns(traj: Trajectory) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Named columns and units of one trajectory: t, pose, rates, accelerations, q_1..6, Qm_1..6."""
    cols: dict[str, np.ndarray] = {"t": traj.t}
    units = {"t": "s"}
    for j, (n, u) in enumerate(zip(POSE_NAMES, POSE_UNITS)):
        cols[n], units[n] = traj.pose[:, j], u
    for j, (n, u) in enumerate(zip(POSE_NAMES, POSE_UNITS)):
        cols[f"{n}_dot"], units[f"{n}_dot"] = traj.vel[:, j], _RATE_UNITS[u][0]
    for j, (n, u) in enumerate(zip(POSE_NAMES, POSE_UNITS)):
        cols[f"{n}_ddot"], units[f"{n}_ddot"] = traj.acc[:, j], _RATE_UNITS[u][1]
    for i in range(6):
        cols[f"q_{i + 1}"], units[f"q_{i + 1}"] = traj.q[:, i], "m"
    for i in range(6):
        cols[f"Qm_{i + 1}"], units[f"Qm_{i + 1}"] = traj.Qm[:, i], "N"
    return cols, units


def write_trajectories(trajs: list[Trajectory], out_dir: str | Path) -> list[Path]:
    """Write ``<name>.csv`` per trajectory and one ``trajectories.npz`` (arrays stacked ``(6, N, ...)``)."""
    out_dir = Path(out_dir)
    written = []
    for tr in trajs:
        cols, units = trajectory_columns(tr)
        written.append(write_csv(out_dir / f"{tr.name}.csv", cols, units))
    stacked = {
        "t": trajs[0].t,
        "elevation": np.array([tr.elevation for tr in trajs]),
        "pose": np.stack([tr.pose for tr in trajs]),
        "vel": np.stack([tr.vel for tr in trajs]),
        "acc": np.stack([tr.acc for tr in trajs]),
        "q": np.stack([tr.q for tr in trajs]),
        "Qm": np.stack([tr.Qm for tr in trajs]),
    }
    units = {"t": "s", "elevation": "m", "pose": "m,m,m,rad,rad,rad", "vel": "m/s,rad/s", "acc": "m/s^2,rad/s^2",
             "q": "m", "Qm": "N"}
    written.append(write_npz(out_dir / "trajectories.npz", stacked, units))
    return written


def load_trajectory(path: str | Path) -> Trajectory:
    """Read back one trajectory CSV written by :func:`write_trajectories`."""
    cols, _ = read_table(path)
    missing = [c for c in ["t", *POSE_NAMES, *[f"Qm_{i}" for i in range(1, 7)]] if c not in cols]
    if missing:
        raise ValueError(f"{path}: missing trajectory column(s) {missing}")

    def stack(names):
        return np.column_stack([cols[n] for n in names])

    return Trajectory(
        name=Path(path).stem,
        elevation=float(cols["Z"][0]),
        t=cols["t"],
        pose=stack(POSE_NAMES),
        vel=stack([f"{n}_dot" for n in POSE_NAMES]),
        acc=stack([f"{n}_ddot" for n in POSE_NAMES]),
        q=stack([f"q_{i}" for i in range(1, 7)]),
        Qm=stack([f"Qm_{i}" for i in range(1, 7)]),
    )


def plot_trajectories(trajs: list[Trajectory], out_dir: str | Path, highlight: int = 2) -> list[Path]:
    """PNG figures: ``fig2_pose.png`` (q_p per coordinate, like Fig. 2), ``fig3_motor_forces.png``
    (Q_m per motor, like Fig. 3) and ``fig2_path3d.png`` (the six parallel 3-D paths).
    The trajectory ``highlight`` (the training one) is drawn in red, as in the paper."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    colors = ["0.55"] * len(trajs)
    colors[highlight] = "tab:red"

    def grid(title, data, labels, fname):
        fig, axes = plt.subplots(3, 2, figsize=(10, 8), sharex=True)
        for j, ax in enumerate(axes.T.ravel()):
            for k, tr in enumerate(trajs):
                ax.plot(tr.t, data(tr)[:, j], color=colors[k], lw=1.6 if k == highlight else 0.9)
            ax.set_ylabel(labels[j])
            ax.grid(alpha=0.3)
        for ax in axes[-1]:
            ax.set_xlabel("t [s]")
        fig.suptitle(title)
        fig.tight_layout()
        p = out_dir / fname
        save_figure(fig, p, dpi=110)
        paths.append(p)

    grid("Generalized coordinates of the manipulated object (cf. Fig. 2)", lambda tr: tr.pose,
         [f"{n} [{u}]" for n, u in zip(POSE_NAMES, POSE_UNITS)], "fig2_pose.png")
    grid("Generalized motor forces (cf. Fig. 3)", lambda tr: tr.Qm,
         [f"Qm_{i} [N]" for i in range(1, 7)], "fig3_motor_forces.png")

    fig = plt.figure(figsize=(6, 6))
    ax = fig.add_subplot(projection="3d")
    for k, tr in enumerate(trajs):
        ax.plot(tr.pose[:, 0], tr.pose[:, 1], tr.pose[:, 2], color=colors[k], lw=1.5 if k == highlight else 0.9)
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_zlabel("Z [m]")
    ax.set_title("Platform paths on six parallel surfaces")
    p = out_dir / "fig2_path3d.png"
    save_figure(fig, p, dpi=110)
    paths.append(p)
    return paths
