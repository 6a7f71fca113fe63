"""Scenario b: the ``PGK6_Plant`` FMU under PD control while the on-line identifier learns the inverse model in the loop.

The identifier (estimate, then identify, at each of its samples) learns the inverse model from
the measured pose and the applied motor forces; SNR (eq. (6)) is reported over time, and the
identified model is saved as ``narx.json`` and ``model.onnx``. Scenario c identifies its
feedforward networks with the same loop (:func:`identify_in_loop`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from cosim.control.pd import design_pd
from cosim.experiments.pgk6.wiring import (closed_loop, default_robot, noise_block, pgk6_fmus, pick_trajectory,
                                           plant_block, reference_source)
from cosim.io import atomic_output_dir, new_figure, output_path, save_figure, write_json, write_markdown
from cosim.io.plots import PALETTE, series_colors
from symbolic.conventions import POSE_UNITS

__all__ = ["IdentificationOptions", "signal_ranges", "identifier_block", "identify_in_loop", "identification_summary",
           "online_identification", "wiring"]

_log = logging.getLogger(__name__)

NAME = "online-identification"


@dataclass(frozen=True)
class IdentificationOptions:
    """The on-line NARX identifier of scenarios b and c.

    ``hidden``, ``learning_rate`` (gamma), ``input_lags`` (n_qp), ``output_lags`` (n_Q) and
    ``input_delay`` are the NARX hyper-parameters (eq. (7)); ``rate`` is the identifier's
    sampling period in base steps (10 at 1 kHz = the paper's 10 ms); ``chunk`` the samples per
    ``partial_fit``; ``passes`` the number of runs over the trajectory; ``seed`` the initial
    weights.
    """

    hidden: int = 7
    learning_rate: float = 0.25
    input_lags: int = 3
    output_lags: int = 2
    input_delay: int = 0
    rate: int = 10
    chunk: int = 50
    passes: int = 3
    seed: int = 1


def signal_ranges(traj, margin: float = 0.25):
    """Scaling ranges of the identifier: the trajectory's pose and force ranges widened by ``margin`` of their span."""
    lo, hi = traj.pose.min(0), traj.pose.max(0)
    span = np.maximum(hi - lo, 1e-3)
    ylo, yhi = traj.Qm.min(0), traj.Qm.max(0)
    yspan = np.maximum(yhi - ylo, 1.0)
    return (lo - margin * span, hi + margin * span), (ylo - margin * yspan, yhi + margin * yspan)


def identifier_block(opts: IdentificationOptions, traj, rate: int | None = None):
    """The on-line identifier block ``ident`` (input ``u`` the pose, ``y`` the motor forces) of ``opts``."""
    from cosim.identification.blocks import IdentifierBlock
    from cosim.identification.narx import NARX

    urange, yrange = signal_ranges(traj)
    est = NARX(input_lags=opts.input_lags, output_lags=opts.output_lags, input_delay=opts.input_delay,
               hidden=opts.hidden, learning_rate=opts.learning_rate, method="online", scaling="none",
               random_state=opts.seed)
    return IdentifierBlock("ident", est, input_range=urange, output_range=yrange, input_units=POSE_UNITS,
                           output_units="N", chunk=opts.chunk, rate=opts.rate if rate is None else rate)


def identify_in_loop(plant_path, traj, gains, opts: IdentificationOptions, *, h: float, t_end, payload: float,
                     noise_std=None, progress=True):
    """Run the PD loop along ``traj`` ``opts.passes`` times with the on-line identifier listening.

    ``noise_std`` is None or ``(pose std, velocity std)`` of the sensor noise (a new draw per pass).
    Returns the identifier block (it keeps what it learnt) and the results of the last pass.
    """
    ident = identifier_block(opts, traj)
    ref, te = reference_source(traj, t_end)
    n = int(round(te / h))
    res = None
    for p in range(opts.passes):
        noise = None if noise_std is None else noise_block("sensor", noise_std[0], noise_std[1], n, h, seed=100 + p)
        system = closed_loop(plant_block(plant_path, traj, payload), gains, ref, noise=noise, ident=ident)
        res = system.run(t_end=n * h, h=h, progress=f"identification pass {p + 1}/{opts.passes}" if progress else False)
    return ident, res


def _windowed_snr(target, estimate, window):
    from cosim.identification.metrics import snr

    return np.array([snr(target[s:s + window], estimate[s:s + window])
                     for s in range(0, len(target) - window + 1, window)])


def _window(opts: IdentificationOptions, h: float) -> int:
    """Identifier samples per second of simulated time."""
    return max(1, int(round(1.0 / (opts.rate * h))))


def identification_summary(ident, opts: IdentificationOptions, h: float) -> dict:
    """SNR per channel and SNR_med (dB) of the on-line estimates of the last pass, and SNR per 1 s window."""
    from cosim.identification.metrics import snr

    est, tgt = ident.estimates_, ident.targets_
    per_pass = len(tgt) // max(opts.passes, 1)
    last = slice(len(tgt) - per_pass, len(tgt))
    window = _window(opts, h)
    snr_last = snr(tgt[last], est[last])
    return {"samples": int(len(tgt)), "snr_last_pass_db": snr_last.tolist(),
            "snr_med_last_pass_db": float(np.mean(snr_last)),
            "snr_over_time_db": _windowed_snr(tgt, est, window).tolist(), "snr_window_s": window * opts.rate * h,
            "diverged": bool(getattr(ident.estimator, "diverged_", False))}


def wiring(*, robot=None, trajectory: int | None = None, fmi_version: int = 2,
           options: IdentificationOptions | None = None, h: float = 1e-3):
    """The system of one identification pass of scenario b, its end time and macro step (s)."""
    from symbolic.pgk6.trajectories import TRAINING_INDEX, paper_trajectories

    opts = IdentificationOptions() if options is None else options
    robot = default_robot(robot)
    traj = pick_trajectory(paper_trajectories(robot), TRAINING_INDEX if trajectory is None else trajectory,
                           "trajectory")
    plant_path, _ = pgk6_fmus(robot, fmi_version)
    ref, t_end = reference_source(traj, None)
    return (closed_loop(plant_block(plant_path, traj, robot.params.payload_mass), design_pd(robot), ref,
                        ident=identifier_block(opts, traj)), t_end, h)


def online_identification(out=None, *, robot=None, t_end=None, trajectory: int | None = None, fmi_version: int = 2,
                          options: IdentificationOptions | None = None, h: float = 1e-3, progress: bool = True) -> dict:
    """Scenario b: on-line identification of the inverse model in the closed loop.

    Parameters
    ----------
    out : path-like, optional
        Output folder (default ``out/online-identification``), written all or nothing.
    robot : symbolic.pgk6.Robot, optional
    t_end : float, optional
        Simulated length (s) of one pass; default the whole trajectory (20 s).
    trajectory : int, optional
        Index of the paper trajectory (default its training trajectory).
    fmi_version : {2, 3}
    options : IdentificationOptions, optional
    h : float
        Base step (s).
    progress : bool

    Returns
    -------
    dict
        Summary: SNR per channel and SNR_med (dB) of the on-line estimates of the last pass,
        SNR over time (per window of 1 s), the model files.
    """
    from cosim.identification.onnx import export_onnx
    from symbolic.pgk6.trajectories import TRAINING_INDEX, paper_trajectories

    opts = IdentificationOptions() if options is None else options
    robot = default_robot(robot)
    index = TRAINING_INDEX if trajectory is None else trajectory
    traj = pick_trajectory(paper_trajectories(robot), index, "trajectory")
    _log.info(f"scenario b: the PGK6 FMUs (FMI {fmi_version}) of robot {robot.params.label}")
    plant_path, _ = pgk6_fmus(robot, fmi_version)
    gains = design_pd(robot)
    out = output_path(out, NAME)
    with atomic_output_dir(out) as tmp:
        ident, res = identify_in_loop(plant_path, traj, gains, opts, h=h, t_end=t_end,
                                      payload=robot.params.payload_mass, progress=progress)
        summary = identification_summary(ident, opts, h)
        model = ident.fitted_model()
        model.save(tmp / "narx.json")
        export_onnx(model, tmp / "model.onnx", training_snr_db=summary["snr_last_pass_db"])
        res.to_csv(tmp / "closed_loop_last_pass.csv", every=10)  # written at 100 Hz
        _plot(ident, tmp, opts, h)
        summary.update(scenario=NAME, robot=robot.params.label, trajectory=traj.name, model_json="narx.json", model_onnx="model.onnx",
                       run=res.summary(), tracking_rms_position_m=float(np.sqrt(np.mean(np.sum(
                           (res["ref.pose"][:, :3] - res["plant.pose"][:, :3]) ** 2, axis=1)))))
        write_json(tmp / "summary.json", summary)
        write_markdown(tmp / "summary.md", "Scenario b: on-line identification in the loop",
                       _summary_lines(summary, opts, h))
    return summary


def _summary_lines(summary: dict, opts: IdentificationOptions, h: float) -> list[str]:
    return [f"Robot {summary['robot']}.", "",
            f"trajectory {summary['trajectory']}, {opts.passes} passes, identifier at {opts.rate * h * 1e3:.0f} ms, "
            f"n_h = {opts.hidden}, gamma = {opts.learning_rate}, n_qp = {opts.input_lags}, n_Q = {opts.output_lags}",
            "", "| channel | SNR last pass [dB] |", "|---|---|",
            *[f"| Qm_{i + 1} | {v:.2f} |" for i, v in enumerate(summary["snr_last_pass_db"])],
            "", f"SNR_med of the last pass: {summary['snr_med_last_pass_db']:.2f} dB"]


def _plot(ident, out, opts: IdentificationOptions, h: float) -> None:
    """``snr_over_time.png`` (SNR per motor channel and SNR_med per window, one panel per pass boundary marked)
    and ``estimates_last_pass.png`` (measured and estimated motor forces over the last pass)."""
    est, tgt = ident.estimates_, ident.targets_
    window = _window(opts, h)
    s = _windowed_snr(tgt, est, window)
    window_s = window * opts.rate * h
    tw = (np.arange(len(s)) + 0.5) * window_s
    colors = series_colors(s.shape[1])
    fig, (ax_ch, ax_med) = new_figure(2, 1, figsize=(10, 6.5), sharex=True)
    for j in range(s.shape[1]):
        ax_ch.plot(tw, s[:, j], color=colors[j], lw=1.1, marker=".", ms=3, label=f"Qm_{j + 1}")
    ax_med.plot(tw, s.mean(axis=1), color=PALETTE[6], lw=2, marker=".", label="SNR_med (mean of the six)")
    per_pass = len(tgt) * opts.rate * h / max(opts.passes, 1)
    for ax in (ax_ch, ax_med):
        for p in range(1, opts.passes):
            ax.axvline(p * per_pass, color="0.5", lw=0.8, ls=":")
        ax.grid(alpha=0.3)
    ax_ch.set_ylabel(f"SNR per {window_s:g} s window [dB]")
    ax_ch.set_title(f"On-line identification: SNR (eq. 6) per motor channel ({opts.passes} passes, dotted: a new "
                    "pass starts)")
    ax_ch.legend(fontsize=8, ncol=6, loc="lower right")
    ax_med.set_ylabel(f"SNR_med per {window_s:g} s window [dB]")
    ax_med.set_xlabel("identification time [s] (passes concatenated)")
    ax_med.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    save_figure(fig, out / "snr_over_time.png", dpi=110)

    n = min(len(tgt), int(round(20.0 / (opts.rate * h))))
    t_last = np.arange(n) * opts.rate * h
    fig, axes = new_figure(3, 2, figsize=(11, 8.5), sharex=True)
    for i, ax in enumerate(axes.T.ravel()):
        ax.plot(t_last, tgt[-n:, i], color=PALETTE[0], lw=1.2, label="measured (applied) force")
        ax.plot(t_last, est[-n:, i], color=PALETTE[6], lw=1.0, ls="--", label="on-line estimate, before its update")
        ax.set_ylabel(f"Qm_{i + 1} [N]")
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel(f"t in the last pass [s] (identifier samples every {opts.rate * h * 1e3:.0f} ms)")
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=2, fontsize=9, frameon=False)
    fig.suptitle("Motor forces and their on-line NARX estimates, last pass")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    save_figure(fig, out / "estimates_last_pass.png", dpi=110)
