"""Scenario c: PD + NARX-ONNX feedforward (with and without force lags) vs PD + exact inverse dynamics vs PD alone.

For a nominal plant, with measurement noise and with a payload mismatch (the exact model keeps
the nominal payload; the NARX models are identified on-line on the actual plant first), the
``PGK6_Plant`` FMU tracks the test trajectory under each controller of :data:`CONTROLLERS`;
the summary reports the tracking RMS error of each.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from cosim.control.pd import design_pd
from cosim.experiments.pgk6.online_identification import (IdentificationOptions, identification_summary,
                                                          identify_in_loop)
from cosim.experiments.pgk6.wiring import (closed_loop, computed_torque_feedforward, default_robot, narx_feedforward,
                                           noise_block, pgk6_fmus, pick_trajectory, plant_block, reference_source)
from cosim.io import atomic_output_dir, new_figure, output_path, save_figure, write_json, write_markdown
from cosim.runtime.results import tracking_rms

__all__ = ["ControlOptions", "CONTROLLERS", "VARIANTS", "model_based_control", "wiring"]

NAME = "model-based-control"
CONTROLLERS = ("pd", "pd+computed-torque", "pd+narx", "pd+narx-poses")
#: ``pd+narx`` uses the paper's regressor (7) with past measured forces; ``pd+narx-poses`` the same
#: network with pose lags only (n_Q = 0), a feedforward that depends on the reference alone.
_NARX_CONTROLLERS = {"pd+narx": "", "pd+narx-poses": "_poses"}
VARIANTS = ("nominal", "noise", "payload")


@dataclass(frozen=True)
class ControlOptions:
    """Scenario c: base step ``h`` (s), PD design ``method`` (``"lqr"`` / ``"place"``),
    ``payload_extra`` (kg) of the payload-mismatch variant, ``noise_std`` (m, rad) and
    ``velocity_noise_std`` (m/s, rad/s) of the white sensor noise of the measurement-noise variant,
    the ``train`` and ``test`` trajectory indices, and the NARX feedback mode (``"free-run"`` or
    ``"measured"``). ``noise_learning_rate`` replaces the identifier's gamma in the noise variant:
    noisy regressors call for a smaller learning rate (the README gives the SNR reached with each)."""

    h: float = 1e-3
    method: str = "lqr"
    payload_extra: float = 3.0
    noise_std: float = 2e-4
    velocity_noise_std: float = 2e-3
    train: int = 2
    test: int = 4
    feedback: str = "measured"
    noise_learning_rate: float = 0.05
    ident: IdentificationOptions = field(default_factory=IdentificationOptions)


def wiring(*, robot=None, fmi_version: int = 2, options: ControlOptions | None = None):
    """The system of scenario c's PD + computed-torque run (nominal variant, the test trajectory; the
    NARX runs need an identification first), its end time and macro step (s)."""
    from symbolic.pgk6.trajectories import paper_trajectories

    opts = ControlOptions() if options is None else options
    robot = default_robot(robot)
    test = pick_trajectory(paper_trajectories(robot), opts.test, "test")
    plant_path, id_path = pgk6_fmus(robot, fmi_version)
    ref, t_end = reference_source(test, None)
    ff = computed_torque_feedforward(id_path, float(robot.params.payload_mass))
    return (closed_loop(plant_block(plant_path, test, robot.params.payload_mass), design_pd(robot, method=opts.method),
                        ref, ff=ff), t_end, opts.h)


def model_based_control(out=None, *, robot=None, t_end=None, fmi_version: int = 2,
                        options: ControlOptions | None = None, variants=VARIANTS, progress: bool = True) -> dict:
    """Scenario c: PD + NARX-ONNX feedforward (with and without force lags) vs PD + exact inverse dynamics vs PD.

    Steps per variant: (1) identify the NARX inverse models on-line on the *actual* plant
    (payload and sensor noise of the variant) along the training trajectory, export them to
    ONNX; (2) track the test trajectory with each controller. The computed-torque feedforward
    always uses the nominal payload; in the NARX runs the on-line identifier keeps learning in
    the loop.

    Parameters
    ----------
    out : path-like, optional
        Output folder (default ``out/model-based-control``), written all or nothing.
    robot : symbolic.pgk6.Robot, optional
    t_end : float, optional
        Length (s) of the identification passes and of the tracking runs (default 20 s).
    fmi_version : {2, 3}
    options : ControlOptions, optional
    variants : sequence of {"nominal", "noise", "payload"}
    progress : bool

    Returns
    -------
    dict
        ``rms`` [variant][controller] -> position RMS (m) and orientation RMS (rad) of the
        tracking error, plus the identification SNR and the run statistics.
    """
    from cosim.identification.onnx import export_onnx
    from symbolic.pgk6.trajectories import paper_trajectories

    opts = ControlOptions() if options is None else options
    variants = list(variants)
    bad = [v for v in variants if v not in VARIANTS]
    if bad or not variants:
        raise ValueError(f"variants must be a non-empty subset of {list(VARIANTS)}, got {variants!r}")
    if opts.feedback not in ("free-run", "measured"):
        raise ValueError(f"feedback must be 'free-run' or 'measured', got {opts.feedback!r}")
    robot = default_robot(robot)
    trajs = paper_trajectories(robot)
    train, test = (pick_trajectory(trajs, getattr(opts, key), key) for key in ("train", "test"))
    plant_path, id_path = pgk6_fmus(robot, fmi_version)
    gains = design_pd(robot, method=opts.method)
    nominal = float(robot.params.payload_mass)
    h = opts.h
    summary = {"scenario": NAME, "h_s": h, "train": train.name, "test": test.name,
               "pd_design": {"method": opts.method, "poles_abs_min": float(np.min(np.abs(gains.poles))),
                             "poles_abs_max": float(np.max(np.abs(gains.poles)))},
               "rms": {}, "identification": {}, "runs": {}}
    ref_test, te = reference_source(test, t_end)
    n = int(round(te / h))
    plots = {}
    out = output_path(out, NAME)
    with atomic_output_dir(out) as tmp:
        for variant in variants:
            payload = nominal + (opts.payload_extra if variant == "payload" else 0.0)
            noise_std = (opts.noise_std, opts.velocity_noise_std) if variant == "noise" else None
            vdir = tmp / variant
            vdir.mkdir()
            iopts = opts.ident if noise_std is None else replace(opts.ident, learning_rate=opts.noise_learning_rate)
            identified = {}
            for ctrl, suffix in _NARX_CONTROLLERS.items():
                io = iopts if not suffix else replace(iopts, output_lags=0)
                ident, _ = identify_in_loop(plant_path, train, gains, io, h=h, t_end=t_end, payload=payload,
                                            noise_std=noise_std, progress=progress)
                summary["identification"][variant + suffix] = identification_summary(ident, io, h)
                model = ident.fitted_model()
                model.save(vdir / f"narx{suffix}.json")
                identified[ctrl] = (ident, export_onnx(model, vdir / f"model{suffix}.onnx"))
            summary["rms"][variant] = {}
            for ctrl in CONTROLLERS:
                noise = None if noise_std is None else noise_block("sensor", noise_std[0], noise_std[1], n, h, seed=7)
                ff, ident_live = None, None
                if ctrl == "pd+computed-torque":
                    ff = computed_torque_feedforward(id_path, nominal)
                elif ctrl in _NARX_CONTROLLERS:
                    ident_live, onnx_path = identified[ctrl]  # keeps identifying on-line during the tracking run
                    feedback = opts.feedback if ctrl == "pd+narx" else "free-run"  # no force lags to feed
                    ff = narx_feedforward(onnx_path, test, feedback=feedback, rate=opts.ident.rate)
                system = closed_loop(plant_block(plant_path, test, payload), gains, ref_test, ff=ff, noise=noise,
                                     ident=ident_live)
                record = ["ref.pose", "ref.vel", "plant.pose", "plant.vel", "ctrl.Qm"]
                if ff is not None:
                    record.append(f"{ff[0].name}.{ff[2]}")
                if ident_live is not None:
                    record.append("ident.y_hat")
                res = system.run(t_end=n * h, h=h, progress=f"{variant}: {ctrl}" if progress else False,
                                 profile=True, record=record)
                e = res["ref.pose"] - res["plant.pose"]
                summary["rms"][variant][ctrl] = {
                    "position_m": float(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1)))),
                    "orientation_rad": float(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1)))),
                    "per_coordinate": tracking_rms(res["ref.pose"], res["plant.pose"]).tolist()}
                summary["runs"][f"{variant}/{ctrl}"] = res.summary()
                res.to_csv(vdir / f"{ctrl.replace('+', '_')}.csv", every=10)  # written at 100 Hz
                plots.setdefault(variant, {})[ctrl] = (res.time, np.linalg.norm(e[:, :3], axis=1))
        _plot(tmp, plots)
        write_json(tmp / "summary.json", summary)
        write_markdown(tmp / "summary.md", "Scenario c: model-based control",
                       _summary_lines(summary, opts, variants, nominal))
    return summary


def _summary_lines(summary: dict, opts: ControlOptions, variants, nominal: float) -> list[str]:
    h = summary["h_s"]
    rms = summary["rms"]
    lines = [f"Training trajectory {summary['train']}, test trajectory {summary['test']}, base step {h * 1e3:g} ms, "
             f"PD by {opts.method.upper()} at home; NARX identified on-line on the actual plant "
             f"({opts.ident.passes} passes, {opts.ident.rate * h * 1e3:g} ms).", "",
             "Tracking RMS error (position in mm / orientation in mrad):", "",
             "| variant | " + " | ".join(CONTROLLERS) + " |", "|---|" + "---|" * len(CONTROLLERS)]
    for v in variants:
        cells = [f"{1e3 * rms[v][c]['position_m']:.3f} / {1e3 * rms[v][c]['orientation_rad']:.3f}"
                 for c in CONTROLLERS]
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    lines += ["", "Lowest RMS error, position / orientation: " + "; ".join(
        f"{v}: {min(CONTROLLERS, key=lambda c: rms[v][c]['position_m'])} / "
        f"{min(CONTROLLERS, key=lambda c: rms[v][c]['orientation_rad'])}" for v in variants) + "."]
    lines += ["", "Variants: nominal plant; `noise`: white sensor noise on pose "
              f"({opts.noise_std:g} m/rad) and velocity ({opts.velocity_noise_std:g} m/s, rad/s); `payload`: "
              f"actual payload {nominal + opts.payload_extra:g} kg while the exact model keeps {nominal:g} kg.", "",
              "On-line identification SNR_med (last pass), with force lags / pose lags only: " + ", ".join(
                  f"{v}: {summary['identification'][v]['snr_med_last_pass_db']:.1f} / "
                  f"{summary['identification'][v + '_poses']['snr_med_last_pass_db']:.1f} dB" for v in variants),
              "", "`pd+narx` feeds the network the past measured motor forces (the paper's eq. (7)); in closed loop "
              "they contain the controller's own command. `pd+narx-poses` uses pose lags only (n_Q = 0): a "
              "feedforward of the reference alone."]
    return lines


def _plot(out, plots: dict) -> None:
    fig, axes = new_figure(len(plots), 1, figsize=(8, 2.6 * len(plots)), sharex=True, squeeze=False)
    for ax, (variant, runs) in zip(axes[:, 0], plots.items()):
        for ctrl, (t, e) in runs.items():
            ax.semilogy(t, np.maximum(e, 1e-9) * 1e3, lw=0.8, label=ctrl)
        ax.set_ylabel(f"{variant}\n|position error| [mm]", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    save_figure(fig, out / "tracking_error.png", dpi=110)
