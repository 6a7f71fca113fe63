"""Scenario a: the paper's trajectories through the ``PGK6_InverseDynamics`` FMU, checked against the Python model.

trajectory table -> ``PGK6_InverseDynamics`` FMU -> recorder, for the paper's six trajectories;
the FMU's motor forces are compared with ``robot.inverse_dynamics`` (the trajectories' ``Qm``).
"""

from __future__ import annotations

import numpy as np

from cosim.experiments.pgk6.wiring import default_robot, pgk6_fmus, pgk6_ports, pick_trajectory, reference_source
from cosim.io import atomic_output_dir, output_path, write_json, write_markdown
from cosim.runtime.blocks import FMUBlock
from cosim.runtime.system import System

__all__ = ["inverse_dynamics_data", "wiring"]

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
    from symbolic.pgk6.trajectories import paper_trajectories

    robot = default_robot(robot)
    trajs = paper_trajectories(robot)
    idx = list(range(len(trajs))) if trajectories is None else list(trajectories)
    for i in idx:
        if not (isinstance(i, (int, np.integer)) and 0 <= i < len(trajs)):
            raise ValueError(f"trajectories must be indices in 0..{len(trajs) - 1}, got {i!r}")
    _, id_path = pgk6_fmus(robot, fmi_version)
    summary = {"scenario": NAME, "fmi_version": fmi_version, "trajectories": {}}
    out = output_path(out, NAME)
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
            if i == idx[0]:
                res.plot(tmp / f"{traj.name}_Qm.png", ["invdyn.Qm"], reference=["ref.Qm"],
                         title=f"{traj.name}: motor forces from the PGK6_InverseDynamics FMU")
        write_json(tmp / "summary.json", summary)
        write_markdown(tmp / "summary.md", "Scenario a: inverse-dynamics data through the FMU", _summary_lines(summary))
    return summary


def _summary_lines(summary: dict) -> list[str]:
    return ["| trajectory | Z [m] | samples | max abs(Qm_FMU - Qm_python) [N] | real-time factor |",
            "|---|---|---|---|---|",
            *[f"| {name} | {tr['elevation_m']:.2f} | {tr['samples']} | {tr['max_abs_error_vs_python_N']:.3e} | "
              f"{tr['real_time_factor']:.0f} |" for name, tr in summary["trajectories"].items()]]
