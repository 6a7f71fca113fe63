"""The robustness sweep of scenario c: tracking RMS against the actual payload, at several sensor-noise levels, for each
controller, run as independent tasks on Dask and resumable.

Each task is one plant (payload ``mp`` in kg, sensor noise of ``level`` times the base standard deviations): it
identifies the feedforwards on the excitation run of that plant (:func:`~cosim.experiments.pgk6.model_based_control.
identify_feedforwards`) and tracks the test trajectory with every controller; the models' nominal payload stays the
robot's, so computed torque with the nominal model is the wrong-payload reference everywhere but at the nominal
payload. Tasks run on a local Dask cluster by default, on an existing scheduler (``tcp://host:port``) or in this
process (``"sync"``), through :class:`cosim.identification.study.runner.Runner`; each result is stored under
``<out>/tasks/<key>.npz`` as it arrives, so an interrupted sweep resumes where it stopped and the report folder is
replaced all or nothing around that store.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from cosim.experiments.pgk6.excitation import ExcitationOptions
from cosim.experiments.pgk6.model_based_control import CONTROLLER_COLOURS, CONTROLLERS, ControlOptions, ModelOptions
from cosim.io import atomic_output_dir, new_figure, output_path, save_figure, write_json, write_markdown

__all__ = ["SweepOptions", "robustness_sweep", "sweep_task", "SWEEP_CONTROLLERS"]

NAME = "robustness"
#: The controllers of the sweep: PD, computed torque with the exact and the nominal payload, and the identified
#: feedforwards (batch NARX and hybrid, both still learning on-line).
SWEEP_CONTROLLERS = ("pd", "pd+ct", "pd+ct-nominal", "pd+narx", "pd+hybrid")


def _light_control() -> ControlOptions:
    """Scenario c's options cut down for the many tasks of the sweep: three excitation segments, smaller networks on
    every fourth regressor row, no SNR evaluation."""
    return ControlOptions(excitation=ExcitationOptions(segments=3), evaluate_snr=False,
                          models=ModelOptions(hidden=10, hybrid_hidden=6, max_iter=30, decimate=4))


@dataclass(frozen=True)
class SweepOptions:
    """The grid: actual ``payloads`` [kg], sensor-noise ``levels`` (multiples of ``control.noise_std`` and
    ``control.velocity_noise_std``), the ``controllers`` (of :data:`~cosim.experiments.pgk6.model_based_control.
    CONTROLLERS`), the test run length ``t_end`` [s] and scenario c's ``control`` options for each task."""

    payloads: tuple = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    levels: tuple = (0.0, 1.0, 2.0)
    controllers: tuple = SWEEP_CONTROLLERS
    t_end: float = 10.0
    control: ControlOptions = field(default_factory=_light_control)


def _task_key(task: dict, _scaling=None) -> str:
    return hashlib.sha256(json.dumps(task, sort_keys=True, default=list).encode()).hexdigest()[:24]


def _control_from_dict(d: dict) -> ControlOptions:
    from cosim.identification.excitation import ExcitationLimits

    exc = dict(d["excitation"])
    exc["limits"] = ExcitationLimits(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in exc["limits"].items()})
    return ControlOptions(**{**d, "excitation": ExcitationOptions(**exc), "models": ModelOptions(**d["models"])})


def sweep_task(task: dict, _scaling=None) -> dict:
    """One cell of the grid (module docstring): RMS position [m] and orientation [rad] per controller, in the order of
    ``task["controllers"]``. A module-level function, so that Dask workers import it."""
    from cosim.control.pd import design_pd
    from cosim.identification.onnx import export_onnx
    from cosim.experiments.pgk6.model_based_control import (_controller, identify_feedforwards, scenario_trajectories,
                                                            tracking_errors)
    from cosim.experiments.pgk6.wiring import closed_loop, noise_block, pgk6_fmus, plant_block, reference_source
    from symbolic.pgk6 import Robot

    robot = Robot.default() if task["robot"] is None else Robot.from_toml(task["robot"])
    opts = _control_from_dict(task["control"])
    excs, test = scenario_trajectories(robot, opts)
    plant_path, id_path = pgk6_fmus(robot, 2)
    gains = design_pd(robot, method=opts.method)
    nominal, payload, level = float(robot.params.payload_mass), float(task["payload"]), float(task["level"])
    noise_std = (level * opts.noise_std, level * opts.velocity_noise_std) if level > 0 else None
    ident = identify_feedforwards(robot, plant_path, gains, excs, opts, payload=payload, noise_std=noise_std)
    ref, te = reference_source(test, task["t_end"])
    h = opts.h
    n = int(round(te / h))
    pos, ori = [], []
    with tempfile.TemporaryDirectory() as tmp:
        if "pd+narx-onnx" in task["controllers"]:
            export_onnx(ident["narx"].model_, Path(tmp) / "model.onnx", dtype="float64")
        for ctrl in task["controllers"]:
            noise = None if noise_std is None else noise_block("sensor", noise_std[0], noise_std[1], n, h, seed=7)
            ff, learner = _controller(ctrl, ident, robot, opts, test, id_path, payload, nominal, Path(tmp))
            system = closed_loop(plant_block(plant_path, test, payload), gains, ref, ff=ff, noise=noise,
                                 learner=learner, learner_ff=learner is not None)
            res = system.run(t_end=n * h, h=h, record=["ref.pose", "plant.pose"])
            e = tracking_errors(res["ref.pose"], res["plant.pose"])
            pos.append(e["position_m"])
            ori.append(e["orientation_rad"])
    return {"position_m": np.array(pos), "orientation_rad": np.array(ori)}


def _warm_up():
    """Import the heavy modules once per worker before the first task."""
    import cosim.experiments.pgk6.model_based_control  # noqa: F401
    import fmpy  # noqa: F401


def robustness_sweep(out=None, *, robot_path=None, options: SweepOptions | None = None, scheduler="local",
                     progress: bool = True) -> dict:
    """Run the grid of :class:`SweepOptions` (resumable, module docstring) and write its table, figure and summary.

    Parameters
    ----------
    out : path-like, optional
        Output folder (default ``out/robustness``); ``<out>/tasks`` keeps the finished tasks.
    robot_path : path-like, optional
        Robot TOML (default the shipped PGK-A); a path, so that the workers load it themselves.
    options : SweepOptions, optional
    scheduler : {"local", "sync"} or str
        A local Dask cluster (2 workers), this process, or the address of a running scheduler.
    progress : bool

    Returns
    -------
    dict
        ``rms[level][controller]``: lists over the payloads of position (m) and orientation (rad) RMS, and the run
        statistics (tasks computed and reused).
    """
    from cosim.experiments.pgk6.model_based_control import scenario_trajectories
    from cosim.experiments.pgk6.wiring import default_robot, pgk6_fmus
    from cosim.identification.study.runner import Runner, TaskStore
    from symbolic.pgk6 import Robot

    opts = SweepOptions() if options is None else options
    bad = [c for c in opts.controllers if c not in CONTROLLERS]
    if bad or not opts.controllers:
        raise ValueError(f"controllers must be a non-empty subset of {list(CONTROLLERS)}, got {list(opts.controllers)}")
    for what, vals, lo in (("payloads", opts.payloads, 0.0), ("levels", opts.levels, 0.0)):
        if not vals or any(not (np.isfinite(v) and v >= lo) for v in vals):
            raise ValueError(f"{what} must be a non-empty list of finite values >= {lo:g}, got {list(vals)}")
    robot = default_robot(None if robot_path is None else Robot.from_toml(robot_path))
    # the excitation design and the FMUs once here: the workers then find them in the build cache
    scenario_trajectories(robot, opts.control)
    pgk6_fmus(robot, 2)
    base = {"robot": None if robot_path is None else str(robot_path), "fingerprint": robot.params.fingerprint(),
            "controllers": list(opts.controllers), "t_end": float(opts.t_end), "control": asdict(opts.control)}
    tasks = [dict(base, payload=float(p), level=float(v)) for v in opts.levels for p in opts.payloads]
    out = output_path(out, NAME)
    store = TaskStore(out)
    with Runner(sweep_task, (), None, _task_key, scheduler=scheduler, store=store, progress=progress,
                warm_up=_warm_up) as runner:
        results = runner.run(tasks, "robustness sweep")
        computed, reused = runner.computed, runner.reused
    rms = {}
    for task, res in zip(tasks, results):
        lvl = rms.setdefault(f"{task['level']:g}", {c: {"position_m": [], "orientation_rad": []}
                                                     for c in opts.controllers})
        for i, c in enumerate(opts.controllers):
            lvl[c]["position_m"].append(float(res["position_m"][i]))
            lvl[c]["orientation_rad"].append(float(res["orientation_rad"][i]))
    summary = {"scenario": NAME, "payloads_kg": list(map(float, opts.payloads)), "levels": list(map(float, opts.levels)),
               "noise_std": [opts.control.noise_std, opts.control.velocity_noise_std],
               "nominal_payload_kg": float(robot.params.payload_mass), "controllers": list(opts.controllers),
               "t_end_s": opts.t_end, "rms": rms, "tasks": {"computed": computed, "reused": reused}}
    with atomic_output_dir(out, keep=("tasks",)) as tmp:
        _write_table(tmp, summary)
        _plot(tmp, summary)
        write_json(tmp / "summary.json", summary)
        write_markdown(tmp / "summary.md", "Robustness sweep of scenario c", _lines(summary))
    return summary


def _write_table(tmp, s: dict) -> None:
    from cosim.io import write_csv

    rows = [(float(lvl), p, k, c) for lvl, per in s["rms"].items() for k, c in enumerate(s["controllers"])
            for p in range(len(s["payloads_kg"]))]
    cols = {"noise_level": np.array([r[0] for r in rows]),
            "payload": np.array([s["payloads_kg"][r[1]] for r in rows]),
            "controller": np.array([r[2] for r in rows], dtype=float),
            "position_rms": np.array([s["rms"][f"{r[0]:g}"][r[3]]["position_m"][r[1]] for r in rows]),
            "orientation_rms": np.array([s["rms"][f"{r[0]:g}"][r[3]]["orientation_rad"][r[1]] for r in rows])}
    write_csv(tmp / "robustness.csv", cols, {"noise_level": "1", "payload": "kg", "controller": "1",
                                             "position_rms": "m", "orientation_rms": "rad"})


def _lines(s: dict) -> list[str]:
    ctrls, pays = s["controllers"], s["payloads_kg"]
    lines = [f"Actual payload {', '.join(f'{p:g}' for p in pays)} kg (the models assume {s['nominal_payload_kg']:g} "
             f"kg) x sensor-noise levels {', '.join(f'{v:g}' for v in s['levels'])} (x {s['noise_std'][0]:g} m, rad "
             f"on the pose and {s['noise_std'][1]:g} m/s, rad/s on the velocity); {s['t_end_s']:g} s of the test "
             f"trajectory per run. Tasks computed {s['tasks']['computed']}, reused from the store "
             f"{s['tasks']['reused']}.", "", "`robustness.csv` lists every run; the controller column is the index in: "
             + ", ".join(f"{i} = {c}" for i, c in enumerate(ctrls)) + "."]
    for lvl, per in s["rms"].items():
        lines += ["", f"Noise level {lvl}: tracking RMS, position [mm] / orientation [mrad]:", "",
                  "| payload [kg] | " + " | ".join(ctrls) + " | lowest (position / orientation) |",
                  "|---:|" + "---:|" * (len(ctrls) + 1)]
        for i, p in enumerate(pays):
            cells = [f"{1e3 * per[c]['position_m'][i]:.3f} / {1e3 * per[c]['orientation_rad'][i]:.3f}" for c in ctrls]
            best_p = min(ctrls, key=lambda c: per[c]["position_m"][i])
            best_o = min(ctrls, key=lambda c: per[c]["orientation_rad"][i])
            lines.append(f"| {p:g} | " + " | ".join(cells) + f" | {best_p} / {best_o} |")
    return lines


def _plot(tmp, s: dict) -> None:
    """RMS against the payload: position and orientation, one row per noise level, one colour per controller."""
    ctrls, pays, levels = s["controllers"], np.asarray(s["payloads_kg"]), list(s["rms"])
    colours = CONTROLLER_COLOURS
    markers = dict(zip(CONTROLLERS, "os^vDPX"))
    fig, axes = new_figure(len(levels), 2, figsize=(11, 3.0 * len(levels)), sharex=True, squeeze=False)
    for row, lvl in enumerate(levels):
        for c in ctrls:
            for col, key, scale in ((0, "position_m", 1e3), (1, "orientation_rad", 1e3)):
                axes[row, col].semilogy(pays, np.maximum(np.asarray(s["rms"][lvl][c][key]) * scale, 1e-6),
                                        marker=markers[c], ms=4, lw=1, color=colours[c], label=c,
                                        ls="--" if c.startswith("pd+ct") else "-")
        noise = f"noise x{lvl}" if float(lvl) else "no noise"
        axes[row, 0].set_ylabel(f"{noise}\nposition RMS [mm]", fontsize=8)
        axes[row, 1].set_ylabel(f"{noise}\norientation RMS [mrad]", fontsize=8)
        for ax in axes[row]:
            ax.axvline(s["nominal_payload_kg"], color="0.6", lw=0.8, ls=":")
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("actual payload [kg] (dotted: the models' nominal payload)")
    axes[0, 1].legend(fontsize=7, ncol=2)
    fig.suptitle("Tracking RMS against the payload")
    fig.tight_layout()
    save_figure(fig, tmp / "robustness.png", dpi=110)

