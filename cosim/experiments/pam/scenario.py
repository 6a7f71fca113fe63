"""Scenario d: the PAM arm tracking a smooth reference with its inverse NARX11 model as feedforward, against the PID alone.

:func:`scenario_d` prepares it (a reachable reference, the identified inverse model, its
feedforward voltages); :func:`pam_feedforward` runs the ``PAM2_Plant`` FMU through the master
under the three controllers and writes the results.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.control.pid import PIDGains, pid_block
from cosim.experiments.pam.experiment import SAMPLING_PERIOD, run_experiment
from cosim.experiments.pam.identification import identify
from cosim.identification.narx import NARX
from cosim.io import atomic_output_dir, new_figure, output_path, save_figure, write_json, write_markdown
from cosim.io.plots import PALETTE
from cosim.runtime.blocks import FMUBlock, TableSource
from cosim.runtime.results import tracking_rms
from cosim.runtime.system import System
from symbolic.pam2 import INPUT_NAMES, INPUT_UNITS, OUTPUT_NAMES, OUTPUT_UNITS, PAMArm

__all__ = ["PID_GAINS", "CONTROLLERS", "PAMReference", "pam_reference", "feedforward", "PAMScenario", "scenario_d",
           "pam_feedforward", "wiring"]

_log = logging.getLogger(__name__)

#: The joint PID of scenario d (V/rad, V/(rad s), V s/rad), picked on PAM2-A at h = 0.1 s from the grid
#: Kp in {2, 5, 10}, Ki in {0, 5, 20}, Kd in {0, 0.2} by the tracking error of the PID alone.
PID_GAINS = PIDGains(kp=(5.0, 5.0), ki=(20.0, 20.0), kd=(0.0, 0.0))
#: The controllers of scenario d: the feedforward alone, the PID alone (feedforward held at the
#: neutral 5 V), and both.
CONTROLLERS = ("feedforward", "pid", "feedforward+pid")
#: The arm's sensors y_1, y_2 (joint angles) and y_F (force); the PID acts on the two angles.
_SENSORS, _SENSOR_UNITS = OUTPUT_NAMES[:3], OUTPUT_UNITS[:3]
_NEUTRAL = 5.0  # V, the valve's centre position


@dataclass(frozen=True)
class PAMReference:
    """A reachable reference motion: ``y_ref[k] = [y1, y2, yF]`` at ``t[k] = k h`` and the
    voltages ``u_ideal`` that produce it on the nominal plant (the perfect feedforward)."""

    t: np.ndarray
    y_ref: np.ndarray
    u_ideal: np.ndarray
    dt: float


def pam_reference(arm: PAMArm | None = None, *, duration: float = 40.0, dt: float = SAMPLING_PERIOD,
                  periods=(16.0, 11.0), amplitudes=(0.5, 0.4), substeps: int = 20) -> PAMReference:
    """A smooth reference for tracking: the nominal plant's response to sinusoidal voltages
    ``u_j = 5 + a_j sin(2 pi t / T_j)`` (inside the PRBS ranges and band, where the inverse model
    was trained), so the reference is exactly reachable and ``u_ideal`` is known.

    Raises
    ------
    ValueError
        Amplitudes that leave the training ranges 4.4-5.6 V / 4.5-5.5 V, or non-positive periods.
    """
    arm = PAMArm.default() if arm is None else arm
    amplitudes = tuple(float(a) for a in amplitudes)
    periods = tuple(float(p) for p in periods)
    limits = (0.6, 0.5)
    for j in range(2):
        if not 0 <= amplitudes[j] <= limits[j]:
            raise ValueError(f"amplitudes[{j}] must be in [0, {limits[j]}] V (the PRBS range of joint {j + 1}), "
                             f"got {amplitudes[j]}")
        if not periods[j] > 0:
            raise ValueError(f"periods[{j}] must be > 0 s, got {periods[j]}")
    n = int(round(duration / dt))
    t = dt * np.arange(n)
    u = 5.0 + np.column_stack([amplitudes[j] * np.sin(2 * np.pi * t / periods[j]) for j in range(2)])
    sim = arm.simulate(u, dt, substeps=substeps)
    return PAMReference(t=t, y_ref=sim.y[:, :3], u_ideal=u, dt=float(dt))


def feedforward(model: NARX, reference: PAMReference, u0=(5.0, 5.0)) -> np.ndarray:
    """Feedforward voltages for a reference: the inverse model run free (its own previous
    voltage fed back), with ``Z[k] = y_ref[k+1]`` as in :func:`~cosim.experiments.pam.experiment.inverse_data`.

    Returns
    -------
    ndarray (N, 2)
        ``u_ff[k]`` to apply over ``[t_k, t_{k+1})``; the last sample repeats the one before,
        and the values are clipped to the valve range 0-10 V.
    """
    n = len(reference.t)
    Z = reference.y_ref[1:]
    U0 = np.tile(np.asarray(u0, dtype=float), (n - 1, 1))
    pred = model.predict(Z, U0, mode="free-run")
    k0 = model.max_lag_
    u = np.vstack([U0[:k0], pred])
    u = np.vstack([u, u[-1:]])
    return np.clip(u, 0.0, 10.0)


@dataclass(frozen=True)
class PAMScenario:
    """Everything co-simulation scenario d needs: the plant, a reference, the identified
    inverse model and its feedforward voltages for that reference."""

    arm: PAMArm
    reference: PAMReference
    model: NARX
    u_ff: np.ndarray


def scenario_d(model=None, arm: PAMArm | None = None, **reference_options) -> PAMScenario:
    """Build scenario d. ``model`` is a fitted :class:`NARX`, a path to ``model.json`` or a
    directory holding one (written by ``cosim pam identify``); None identifies one first on an
    APRBS experiment (``amplitude="uniform"``): a model trained on the paper's two-level PRBS has
    only seen two voltages per joint, and the smooth reference runs between them (the README
    compares the two). Remaining keywords go to :func:`pam_reference`."""
    arm = PAMArm.default() if arm is None else arm
    if model is None:
        _log.info("scenario d: identifying the inverse model on an APRBS experiment (no model given)")
        model = identify(run_experiment(arm, amplitude="uniform"), compare=False).model
    elif not isinstance(model, NARX):
        path = Path(model)
        model = NARX.load(path / "model.json" if path.is_dir() else path)
    reference = pam_reference(arm, **reference_options)
    return PAMScenario(arm=arm, reference=reference, model=model, u_ff=feedforward(model, reference))


def _system(path, reference: PAMReference, u_ff, gains: PIDGains | None, limits) -> System:
    """The wiring: the feedforward table, the arm FMU and, with ``gains``, the PID closing the loop."""
    ff = TableSource("ff", reference.t, {"u": u_ff, "y_ref": reference.y_ref},
                     units={"u": INPUT_UNITS[0], "y_ref": _SENSOR_UNITS})
    arm = FMUBlock(path, "arm", ports={"u": list(INPUT_NAMES), "y": list(_SENSORS)})
    if gains is None:
        return System([ff, arm], [("ff.u", "arm.u")])
    pid = pid_block("pid", gains, reference.dt, limits, measured_units=_SENSOR_UNITS, output_unit=INPUT_UNITS[0])
    return System([ff, arm, pid], [("arm.y", "pid.y"), ("ff.y_ref", "pid.y_ref"), ("ff.u", "pid.u_ff"),
                                   ("pid.u", "arm.u")])


def wiring(*, duration: float = 40.0):
    """The system of scenario d's PID-alone run (the feedforward runs need an identified model),
    its end time and macro step (s). The scenario runs it with ``method="jacobi"``."""
    from fmus.models.pam2 import build_pam2_fmus

    arm = PAMArm.default()
    ref = pam_reference(arm, duration=duration)
    path = build_pam2_fmus(fmi_versions=(2,))["PAM2_Plant_fmi2"]
    u_ff = np.full_like(ref.u_ideal, _NEUTRAL)
    return _system(path, ref, u_ff, PID_GAINS, arm.voltage_range), (len(ref.t) - 1) * ref.dt, ref.dt


def pam_feedforward(out=None, *, progress: bool = True, duration: float = 40.0) -> dict:
    """Scenario d: the PAM arm FMU tracking a reference with its inverse NARX11 model as feedforward.

    Three controllers (:data:`CONTROLLERS`) drive the ``PAM2_Plant`` FMU through the master: the
    identified inverse model's voltages alone (open loop, :func:`scenario_d`), the joint PID alone
    (:data:`PID_GAINS`, feedforward held at the neutral 5 V), and feedforward + PID. Reports the RMS
    error between the reached and the reference joint angles of each. Writes one CSV per controller,
    ``pam_feedforward.png`` and ``summary.json`` / ``summary.md`` into ``out`` (default
    ``out/pam-feedforward``), all or nothing.
    """
    from fmus.models.pam2 import build_pam2_fmus

    sc = scenario_d(duration=duration)
    _log.info("scenario d: the PAM2_Plant FMU (FMI 2.0)")
    path = build_pam2_fmus(fmi_versions=(2,))["PAM2_Plant_fmi2"]
    ref = sc.reference
    n = len(ref.t) - 1
    inputs = {"feedforward": (sc.u_ff, None), "pid": (np.full_like(sc.u_ff, _NEUTRAL), PID_GAINS),
              "feedforward+pid": (sc.u_ff, PID_GAINS)}
    out = output_path(out, "pam-feedforward")
    with atomic_output_dir(out) as tmp:
        rms, runs = {}, {}
        for k, label in enumerate(CONTROLLERS):
            _log.info(f"scenario d: run {k + 1}/{len(CONTROLLERS)}, {label}")
            u_ff, gains = inputs[label]
            # Jacobi: the voltage of t_k is held over [t_k, t_k+1) (Gauss-Seidel would hand the arm u_ff[k+1])
            res = _system(path, ref, u_ff, gains, sc.arm.voltage_range).run(
                t_end=n * ref.dt, h=ref.dt, method="jacobi", progress=progress, record=["ff.y_ref", "arm.y", "arm.u"])
            res.to_csv(tmp / f"pam_{label.replace('+', '_')}.csv")
            rms[label] = tracking_rms(res["ff.y_ref"][:, :2], res["arm.y"][:, :2])
            runs[label] = res
        summary = {"scenario": "pam-feedforward", "arm": sc.arm.params.name, "tracking_rms_rad": {k: v.tolist() for k, v in rms.items()},
                   "reference_span_rad": np.ptp(ref.y_ref[:, :2], axis=0).tolist(),
                   "run": runs["feedforward+pid"].summary()}
        _plot(runs, tmp / "pam_feedforward.png", sc.arm.params.name)
        write_json(tmp / "summary.json", summary)
        write_markdown(tmp / "summary.md", "Scenario d: PAM arm with inverse NARX11 feedforward",
                       _summary_lines(summary))
    return summary


def _plot(runs: dict, path: Path, arm_name: str) -> Path:
    """``pam_feedforward.png``: per joint, the reference and the reached angle [rad] under each controller, and
    the valve voltage [V] each applied; one quantity per axis."""
    colors = dict(zip(CONTROLLERS, (PALETTE[2], PALETTE[3], PALETTE[6])))
    fig, axes = new_figure(2, 2, figsize=(11, 7), sharex=True)
    first = runs[CONTROLLERS[0]]
    t = first["time"]
    for j in range(2):
        ax_y, ax_u = axes[0, j], axes[1, j]
        ax_y.plot(t, first["ff.y_ref"][:, j], color=PALETTE[0], lw=2.0, label="reference")
        for label in CONTROLLERS:
            ax_y.plot(t, runs[label]["arm.y"][:, j], color=colors[label], lw=1.0, ls="--" if label == "pid" else "-",
                      label=label)
            ax_u.plot(t, runs[label]["arm.u"][:, j], color=colors[label], lw=1.0, ls="--" if label == "pid" else "-",
                      label=label)
        ax_y.set_ylabel(f"joint angle {OUTPUT_NAMES[j]} [{_SENSOR_UNITS[j]}]")
        ax_u.set_ylabel(f"valve voltage {INPUT_NAMES[j]} [{INPUT_UNITS[j]}]")
        ax_y.set_title(f"joint {j + 1}")
        ax_u.set_xlabel("t [s]")
        for ax in (ax_y, ax_u):
            ax.grid(alpha=0.3)
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=4, fontsize=9, frameon=False)
    fig.suptitle(f"PAM arm {arm_name}: inverse NARX11 feedforward, PID alone, and both")
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    return save_figure(fig, path, dpi=110)


def _summary_lines(summary: dict) -> list[str]:
    rms = summary["tracking_rms_rad"]
    best = [min(rms, key=lambda c: rms[c][j]) for j in range(2)]
    return [f"PAM arm parameter set {summary['arm']!r}.", "", "RMS tracking error of joints 1, 2 [rad] (reference span "
            f"{', '.join(f'{v:.3f}' for v in summary['reference_span_rad'])} rad):", "",
            "| controller | joint 1 | joint 2 |", "|---|---|---|",
            *[f"| {k} | {v[0]:.4f} | {v[1]:.4f} |" for k, v in rms.items()], "",
            f"Lowest RMS error: {best[0]} on joint 1, {best[1]} on joint 2."]
