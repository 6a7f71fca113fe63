"""Scenario a: the paper's trajectories through the ``PGK6_InverseDynamics`` FMU, checked against the Python model.

trajectory table -> ``PGK6_InverseDynamics`` FMU -> recorder, for the paper's six trajectories;
the FMU's motor forces are compared with ``robot.inverse_dynamics`` (the trajectories' ``Qm``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from cosim.experiments.pgk6.wiring import default_robot, pgk6_fmus, pgk6_ports, pick_trajectory, reference_source
from cosim.io import atomic_output_dir, new_figure, output_path, save_figure, write_json, write_markdown
from cosim.io.plots import series_colors
from cosim.runtime.blocks import FMUBlock
from cosim.runtime.system import System

__all__ = ["inverse_dynamics_data", "wiring"]

_log = logging.getLogger(__name__)

NAME = "inverse-dynamics-data"


def _system(id_path, ref) -> System:
    """The wiring: the reference's pose, velocity and acceleration into the inverse-dynamics FMU."""
    inv = FMUBlock(id_path, "invdyn", ports=pgk6_ports("inverse_dynamics"))
    return System([ref, inv], [("ref.pose", "invdyn.pose"), ("ref.vel", "invdyn.vel"), ("ref.acc", "invdyn.acc")])


def wiring(*, robot=None, trajectory: int = 0, fmi_version: int = 2) -> tuple[System, float, float]:
    """The system of one run of scenario a (paper trajectory ``trajectory``), its end time and macro step (s)."""
    from symbolic.pgk6.trajectories import paper_trajectories

    robot = default_robot(robot)
    traj = pick_trajectory(paper_trajectories(robot), trajectory, "trajectory")
    _, id_path = pgk6_fmus(robot, fmi_version)
    ref, t_end = reference_source(traj, None)
    return _system(id_path, ref), t_end, float(traj.t[1] - traj.t[0])


def inverse_dynamics_data(out=None, *, robot=None, trajectories=None, t_end=None, fmi_version: int = 2,
                          progress: bool = True) -> dict:
    """Scenario a: the paper's motor forces through the ``PGK6_InverseDynamics`` FMU.

    Parameters
    ----------
    out : path-like, optional
        Output folder (default ``out/inverse-dynamics-data``), written all or nothing.
    robot : symbolic.pgk6.Robot, optional
    trajectories : sequence of int, optional
        Indices (0-5) of the paper's trajectories; default all six.
    t_end : float, optional
        Simulated length (s) of each trajectory; default the whole trajectory.
    fmi_version : {2, 3}
    progress : bool

    Returns
    -------
    dict
        The summary (also in ``summary.json``): per trajectory the max |Qm_FMU - Qm_python| (N).
    """
    from symbolic.pgk6.trajectories import TRAINING_INDEX, paper_trajectories

    robot = default_robot(robot)
    trajs = paper_trajectories(robot)
    idx = list(range(len(trajs))) if trajectories is None else list(trajectories)
    for i in idx:
        if not (isinstance(i, (int, np.integer)) and 0 <= i < len(trajs)):
            raise ValueError(f"trajectories must be indices in 0..{len(trajs) - 1}, got {i!r}")
    _log.info(f"scenario a: the PGK6 FMUs (FMI {fmi_version}) of robot {robot.params.label}")
    _, id_path = pgk6_fmus(robot, fmi_version)
    summary = {"scenario": NAME, "robot": robot.params.label, "fmi_version": fmi_version, "trajectories": {}}
    out = output_path(out, NAME)
    runs = {}
    with atomic_output_dir(out) as tmp:
        for i in idx:
            traj = trajs[i]
            ref, te = reference_source(traj, t_end)
            h = float(traj.t[1] - traj.t[0])
            n = int(round(te / h))
            res = _system(id_path, ref).run(t_end=n * h, h=h, progress=traj.name if progress else False,
                                            record=["ref.pose", "ref.vel", "ref.acc", "ref.Qm", "invdyn.Qm"])
            res.to_csv(tmp / f"{traj.name}.csv")
            summary["trajectories"][traj.name] = {
                "elevation_m": traj.elevation, "samples": n + 1,
                "max_abs_error_vs_python_N": float(np.max(np.abs(res["invdyn.Qm"] - traj.Qm[: n + 1]))),
                "max_abs_Qm_N": float(np.max(np.abs(res["invdyn.Qm"]))),
                "real_time_factor": res.summary()["real_time_factor"]}
            runs[i] = (traj, res["time"], res["invdyn.Qm"], traj.Qm[: n + 1])
        _plot_forces(runs, tmp, highlight=TRAINING_INDEX)
        write_json(tmp / "summary.json", summary)
        write_markdown(tmp / "summary.md", "Scenario a: inverse-dynamics data through the FMU", _summary_lines(summary))
    return summary


def _plot_forces(runs: dict, out: Path, highlight: int) -> None:
    """``motor_forces.png``: the FMU's Qm_1..6 of every trajectory, one panel per motor (cf. Fig. 3 of the
    6-PGK paper); ``motor_force_error.png``: per motor and trajectory, the largest |Qm_FMU - Qm_python|."""
    keys = sorted(runs)
    colors = dict(zip(keys, series_colors(len(keys), keys.index(highlight) if highlight in keys else None)))

    def label(i, traj):
        return f"{traj.name} (Z = {traj.elevation:.2f} m)" + (", training" if i == highlight else "")

    fig, axes = new_figure(3, 2, figsize=(11, 8.5), sharex=True)
    for j, ax in enumerate(axes.T.ravel()):
        for i in keys:
            traj, t, qm, _ = runs[i]
            ax.plot(t, qm[:, j], color=colors[i], lw=1.8 if i == highlight else 1.0, label=label(i, traj))
        ax.set_ylabel(f"Qm_{j + 1} [N]")
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle("Motor forces from the PGK6_InverseDynamics FMU, every trajectory (cf. Fig. 3)")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    save_figure(fig, out / "motor_forces.png", dpi=110)

    fig, ax = new_figure(figsize=(9, 5))
    width = 0.8 / len(keys)
    motors = np.arange(runs[keys[0]][2].shape[1])
    for k, i in enumerate(keys):
        traj, _, qm, qm_py = runs[i]
        err = np.max(np.abs(qm - qm_py), axis=0)
        ax.bar(motors + (k - (len(keys) - 1) / 2) * width, err, width, color=colors[i], label=label(i, traj))
    ax.set_xticks(motors)
    ax.set_xticklabels([f"Qm_{j + 1}" for j in motors])
    ax.set_xlabel("motor")
    ax.set_ylabel("max over t of |Qm_FMU - Qm_Python| [N]")
    ax.set_title("The FMU's motor forces against the Python model's")
    ax.grid(alpha=0.3, axis="y")
    handles, names = ax.get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    save_figure(fig, out / "motor_force_error.png", dpi=110)


def _summary_lines(summary: dict) -> list[str]:
    return [f"Robot {summary['robot']}.", "", "| trajectory | Z [m] | samples | max abs(Qm_FMU - Qm_python) [N] | real-time factor |",
            "|---|---|---|---|---|",
            *[f"| {name} | {tr['elevation_m']:.2f} | {tr['samples']} | {tr['max_abs_error_vs_python_N']:.3e} | "
              f"{tr['real_time_factor']:.0f} |" for name, tr in summary["trajectories"].items()]]
