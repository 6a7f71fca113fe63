"""The paper's trajectories as files: CSV and NPZ tables of the one dialect, and PNG figures laid out like Figs. 2 and 3."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cosim.io.outputs import atomic_output_dir, relocate
from cosim.io.plots import new_figure, save_figure, series_colors
from cosim.io.tables import read_table, write_csv, write_npz
from symbolic.conventions import ACC_UNITS, N_LEGS, POSE_NAMES, POSE_UNITS, VEL_UNITS
from symbolic.pgk6.trajectories import Trajectory

__all__ = ["trajectory_columns", "write_trajectories", "export_trajectories", "plot_trajectories", "load_trajectory"]

_LEGS = range(1, N_LEGS + 1)
#: Column -> unit of a trajectory CSV, in file order: t, pose, its rates and accelerations, q_1..6, Qm_1..6.
_COLUMN_UNITS = {"t": "s", **dict(zip(POSE_NAMES, POSE_UNITS)),
                 **{f"{n}_dot": u for n, u in zip(POSE_NAMES, VEL_UNITS)},
                 **{f"{n}_ddot": u for n, u in zip(POSE_NAMES, ACC_UNITS)},
                 **{f"q_{i}": "m" for i in _LEGS}, **{f"Qm_{i}": "N" for i in _LEGS}}
#: Units of the stacked arrays of ``trajectories.npz``; a six-column array lists one unit per column.
_STACKED_UNITS = {"t": "s", "elevation": "m", "pose": ",".join(POSE_UNITS), "vel": ",".join(VEL_UNITS),
                  "acc": ",".join(ACC_UNITS), "q": "m", "Qm": "N"}


def _groups(traj: Trajectory) -> tuple[np.ndarray, ...]:
    return traj.pose, traj.vel, traj.acc, traj.q, traj.Qm


def trajectory_columns(traj: Trajectory) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Named columns and units of one trajectory: t, pose, rates, accelerations, q_1..6, Qm_1..6."""
    data = np.column_stack([traj.t, *_groups(traj)])
    cols = {name: data[:, j] for j, name in enumerate(_COLUMN_UNITS)}
    return cols, dict(_COLUMN_UNITS)


def write_trajectories(trajs: list[Trajectory], out_dir: str | Path, robot=None) -> list[Path]:
    """Write ``<name>.csv`` per trajectory and one ``trajectories.npz`` (arrays stacked ``(6, N, ...)``).

    ``robot`` (the :class:`~symbolic.pgk6.RobotParameters` the trajectories were computed for) is
    recorded in the NPZ's metadata as ``robot`` (its name and fingerprint), ``robot_name`` and
    ``robot_fingerprint``, so that a study run on the file names the robot."""
    out_dir = Path(out_dir)
    written = []
    for tr in trajs:
        cols, units = trajectory_columns(tr)
        written.append(write_csv(out_dir / f"{tr.name}.csv", cols, units))
    stacked = {"t": trajs[0].t, "elevation": np.array([tr.elevation for tr in trajs]),
               **{key: np.stack([g[k] for g in map(_groups, trajs)])
                  for k, key in enumerate(("pose", "vel", "acc", "q", "Qm"))}}
    meta = None if robot is None else {"robot": robot.label, "robot_name": robot.name,
                                       "robot_fingerprint": robot.digest()}
    written.append(write_npz(out_dir / "trajectories.npz", stacked, _STACKED_UNITS, meta=meta))
    return written


def export_trajectories(trajs: list[Trajectory], out: str | Path, *, plots: bool = True,
                        highlight: int = 2, robot=None) -> list[Path]:
    """Write the tables of :func:`write_trajectories` and, with ``plots``, the figures of
    :func:`plot_trajectories` into ``out``, all or nothing (:func:`cosim.io.atomic_output_dir`)."""
    with atomic_output_dir(out) as tmp:
        files = write_trajectories(trajs, tmp, robot=robot)
        if plots:
            files += plot_trajectories(trajs, tmp, highlight=highlight)
    return relocate(files, tmp, out)


def load_trajectory(path: str | Path) -> Trajectory:
    """Read back one trajectory CSV written by :func:`write_trajectories`.

    Raises
    ------
    ValueError
        A column is missing or carries another unit than the one it is written with.
    """
    cols, units = read_table(path)
    missing = [c for c in _COLUMN_UNITS if c not in cols]
    if missing:
        raise ValueError(f"{path}: missing trajectory column(s) {missing}")
    wrong = [f"{c} [{units[c]}] (expected [{u}])" for c, u in _COLUMN_UNITS.items() if units[c] != u]
    if wrong:
        raise ValueError(f"{path}: column unit(s) {', '.join(wrong)}")

    def stack(suffix=""):
        return np.column_stack([cols[f"{n}{suffix}"] for n in POSE_NAMES])

    return Trajectory(
        name=Path(path).stem,
        elevation=float(cols["Z"][0]),
        t=cols["t"],
        pose=stack(),
        vel=stack("_dot"),
        acc=stack("_ddot"),
        q=np.column_stack([cols[f"q_{i}"] for i in _LEGS]),
        Qm=np.column_stack([cols[f"Qm_{i}"] for i in _LEGS]),
    )


def plot_trajectories(trajs: list[Trajectory], out_dir: str | Path, highlight: int = 2) -> list[Path]:
    """PNG figures: ``fig2_pose.png`` (q_p per coordinate, like Fig. 2), ``fig3_motor_forces.png``
    (Q_m per motor, like Fig. 3) and ``fig2_path3d.png`` (the six parallel 3-D paths).

    Every trajectory has its own colour (:func:`cosim.io.plots.series_colors`) and a legend entry
    with its elevation; the trajectory ``highlight`` (the training one) is drawn in vermillion and
    thicker, as the paper draws it in red."""
    out_dir = Path(out_dir)
    colors = series_colors(len(trajs), highlight)

    def label(k, tr):
        return f"{tr.name} (Z = {tr.elevation:.2f} m)" + (", training" if k == highlight else "")

    def grid(title, data, labels, fname):
        fig, axes = new_figure(3, 2, figsize=(11, 8.5), sharex=True)
        for j, ax in enumerate(axes.T.ravel()):
            for k, tr in enumerate(trajs):
                ax.plot(tr.t, data(tr)[:, j], color=colors[k], lw=1.8 if k == highlight else 1.0,
                        label=label(k, tr), zorder=3 if k == highlight else 2)
            ax.set_ylabel(labels[j])
            ax.grid(alpha=0.3)
        for ax in axes[-1]:
            ax.set_xlabel("t [s]")
        handles, names = axes[0, 0].get_legend_handles_labels()
        fig.legend(handles, names, loc="lower center", ncol=3, fontsize=8, frameon=False)
        fig.suptitle(title)
        fig.tight_layout(rect=(0, 0.07, 1, 1))
        return save_figure(fig, out_dir / fname, dpi=110)

    paths = [grid("Generalized coordinates of the manipulated object (cf. Fig. 2)", lambda tr: tr.pose,
                  [f"{n} [{u}]" for n, u in zip(POSE_NAMES, POSE_UNITS)], "fig2_pose.png"),
             grid("Generalized motor forces (cf. Fig. 3)", lambda tr: tr.Qm,
                  [f"Qm_{i} [N]" for i in _LEGS], "fig3_motor_forces.png")]
    fig, ax = new_figure(figsize=(7, 6.5), subplot_kw={"projection": "3d"})
    for k, tr in enumerate(trajs):
        ax.plot(tr.pose[:, 0], tr.pose[:, 1], tr.pose[:, 2], color=colors[k], lw=1.8 if k == highlight else 1.0,
                label=label(k, tr))
    ax.set_xlabel(f"X [{POSE_UNITS[0]}]")
    ax.set_ylabel(f"Y [{POSE_UNITS[1]}]")
    ax.set_zlabel(f"Z [{POSE_UNITS[2]}]")
    ax.set_title("Platform paths on six parallel surfaces")
    ax.legend(fontsize=7, loc="upper left")
    paths.append(save_figure(fig, out_dir / "fig2_path3d.png", dpi=110))
    return paths
