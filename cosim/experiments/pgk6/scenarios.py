"""The shipped co-simulation scenarios of the 6-PGK robot (and the PAM arm), each a :class:`~cosim.runtime.system.System`.

``inverse-dynamics-data`` (a)
    trajectory table -> ``PGK6_InverseDynamics`` FMU -> recorder, for the paper's six
    trajectories; checks the FMU forces against the Python model (``robot.inverse_dynamics``).
``online-identification`` (b)
    the ``PGK6_Plant`` FMU tracks the training trajectory under PD control; the on-line
    identifier (estimate, then identify, at each sample) learns the inverse model from the
    measured pose and motor forces; SNR (eq. (6)) is reported over time; the identified
    model is saved as ``narx.json`` and ``model.onnx``.
``model-based-control`` (c)
    PD + NARX-ONNX feedforward vs PD + exact inverse-dynamics FMU (computed-torque
    feedforward) vs PD alone, for a nominal plant, with measurement noise, and with a
    payload mismatch (the exact model keeps the nominal payload; the NARX model is
    identified on-line on the actual plant first). Reports the tracking RMS error of each.
``pam-feedforward`` (d)
    the PAM arm FMU driven by the voltages of its identified inverse NARX11 model.

Every scenario writes CSV, PNG plots and ``summary.json`` / ``summary.md`` into
``out/<scenario>/`` by default and shows a tqdm progress bar.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from cosim.runtime.blocks import FMUBlock, Port, PythonBlock, TableSource
from cosim.control.pd import POSE_UNITS, VEL_UNITS, design_pd, pd_block
from cosim.io import save_figure
from cosim.io.outputs import output_dir, write_json, write_markdown
from cosim.runtime.system import System
from cosim.runtime.results import tracking_rms

__all__ = ["inverse_dynamics_data", "online_identification", "model_based_control", "pgk6_ports", "ControlOptions",
           "IdentificationOptions"]

_POSE = ("X", "Y", "Z", "psi", "phi", "theta")


def pgk6_ports(kind: str) -> dict[str, list[str]]:
    """Vector ports of the 6-PGK FMUs (``kind`` ``"plant"`` or ``"inverse_dynamics"``)."""
    if kind == "plant":
        return {"Qm": [f"Qm_{i}" for i in range(1, 7)], "pose": [f"pose_{n}" for n in _POSE],
                "vel": [f"vel_{n}" for n in _POSE], "q": [f"q_{i}" for i in range(1, 7)],
                "q_dot": [f"q_dot_{i}" for i in range(1, 7)]}
    if kind == "inverse_dynamics":
        return {"pose": [f"pose_{n}" for n in _POSE], "vel": [f"vel_{n}" for n in _POSE],
                "acc": [f"acc_{n}" for n in _POSE], "Qm": [f"Qm_{i}" for i in range(1, 7)],
                "q": [f"q_{i}" for i in range(1, 7)]}
    raise ValueError(f"kind must be 'plant' or 'inverse_dynamics', got {kind!r}")


def _fmus(robot, fmi_version):
    from fmus.models.pgk6 import build_pgk6_fmus

    if fmi_version not in (2, 3):
        raise ValueError(f"fmi_version must be 2 or 3, got {fmi_version!r}")
    paths = build_pgk6_fmus(robot, fmi_versions=(fmi_version,))
    return paths[f"PGK6_Plant_fmi{fmi_version}"], paths[f"PGK6_InverseDynamics_fmi{fmi_version}"]


def _robot(robot):
    if robot is None:
        from symbolic.pgk6 import Robot

        return Robot.default()
    return robot


def _reference(traj, t_end):
    t_end = float(traj.t[-1]) if t_end is None else float(t_end)
    if not (0 < t_end <= traj.t[-1] + 1e-12):
        raise ValueError(f"t_end must be in (0, {traj.t[-1]}] s (the trajectory length), got {t_end}")
    return TableSource("ref", traj.t, {"pose": traj.pose, "vel": traj.vel, "acc": traj.acc, "Qm": traj.Qm},
                       units={"pose": POSE_UNITS, "vel": VEL_UNITS,
                              "acc": ("m/s2", "m/s2", "m/s2", "rad/s2", "rad/s2", "rad/s2"), "Qm": "N"}), t_end


# ---------------------------------------------------------------------------------------------
def inverse_dynamics_data(out=None, *, robot=None, trajectories=None, t_end=None, fmi_version: int = 2,
                          progress: bool = True) -> dict:
    """Scenario a: the paper's motor forces through the ``PGK6_InverseDynamics`` FMU.

    Parameters
    ----------
    out : path-like, optional
        Output folder (default ``out/inverse-dynamics-data``).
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

    out = output_dir(out, "inverse-dynamics-data")
    robot = _robot(robot)
    trajs = paper_trajectories(robot)
    idx = list(range(len(trajs))) if trajectories is None else list(trajectories)
    for i in idx:
        if not (isinstance(i, (int, np.integer)) and 0 <= i < len(trajs)):
            raise ValueError(f"trajectories must be indices in 0..{len(trajs) - 1}, got {i!r}")
    _, id_path = _fmus(robot, fmi_version)
    rows, summary = [], {"scenario": "inverse-dynamics-data", "fmi_version": fmi_version, "trajectories": {}}
    for i in idx:
        traj = trajs[i]
        ref, te = _reference(traj, t_end)
        h = float(traj.t[1] - traj.t[0])
        n = int(round(te / h))
        te = n * h
        inv = FMUBlock(id_path, "invdyn", ports=pgk6_ports("inverse_dynamics"))
        sys_ = System([ref, inv], [("ref.pose", "invdyn.pose"), ("ref.vel", "invdyn.vel"), ("ref.acc", "invdyn.acc")])
        res = sys_.run(t_end=te, h=h, progress=traj.name if progress else False,
                       record=["ref.pose", "ref.vel", "ref.acc", "ref.Qm", "invdyn.Qm"])
        res.to_csv(out / f"{traj.name}.csv")
        err = float(np.max(np.abs(res["invdyn.Qm"] - traj.Qm[: n + 1])))
        s = res.summary()
        summary["trajectories"][traj.name] = {"elevation_m": traj.elevation, "samples": n + 1,
                                              "max_abs_error_vs_python_N": err,
                                              "max_abs_Qm_N": float(np.max(np.abs(res["invdyn.Qm"]))),
                                              "real_time_factor": s["real_time_factor"]}
        rows.append(f"| {traj.name} | {traj.elevation:.2f} | {n + 1} | {err:.3e} | {s['real_time_factor']:.0f} |")
        if i == idx[0]:
            res.plot(out / f"{traj.name}_Qm.png", ["invdyn.Qm"], reference=["ref.Qm"],
                     title=f"{traj.name}: motor forces from the PGK6_InverseDynamics FMU")
    write_json(out / "summary.json", summary)
    write_markdown(out / "summary.md", "Scenario a: inverse-dynamics data through the FMU",
              ["| trajectory | Z [m] | samples | max abs(Qm_FMU - Qm_python) [N] | real-time factor |",
               "|---|---|---|---|---|", *rows])
    return summary


# ---------------------------------------------------------------------------------------------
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


@dataclass(frozen=True)
class ControlOptions:
    """Scenario c: base step ``h`` (s), PD design ``method`` (``"lqr"`` / ``"place"``),
    ``payload_extra`` (kg) of the payload-mismatch variant, ``noise_std`` (m, rad; velocities
    get ``noise_std / h_ident``-free white noise of ``velocity_noise_std`` in m/s, rad/s) of
    the measurement-noise variant, the ``train`` and ``test`` trajectory indices, and the NARX
    feedback mode (``"free-run"`` or ``"measured"``). ``noise_learning_rate`` replaces the
    identifier's gamma in the noise variant: with noisy regressors gamma = 0.25 drives the
    on-line estimates to SNR < 0 dB, gamma = 0.05 reaches ~10 dB (measured on PGK-A, the
    noise-free bound of the targets being ~14 dB)."""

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


def _ranges(traj, margin=0.25):
    lo, hi = traj.pose.min(0), traj.pose.max(0)
    span = np.maximum(hi - lo, 1e-3)
    ylo, yhi = traj.Qm.min(0), traj.Qm.max(0)
    yspan = np.maximum(yhi - ylo, 1.0)
    return (lo - margin * span, hi + margin * span), (ylo - margin * yspan, yhi + margin * yspan)


def _plant(path, traj, payload, name="plant"):
    params = {"payload_mass": float(payload)}
    for j, n in enumerate(_POSE):
        params[f"pose_{n}"] = float(traj.pose[0, j])
        params[f"vel_{n}"] = float(traj.vel[0, j])
    return FMUBlock(path, name, ports=pgk6_ports("plant"), parameters=params)


def _noise_block(name, std_pose, std_vel, n_steps, h, seed):
    rng = np.random.default_rng(seed)
    noise = np.hstack([rng.normal(0.0, std_pose, (n_steps + 1, 6)), rng.normal(0.0, std_vel, (n_steps + 1, 6))])
    t0 = [0.0]

    def out(t, x, u, p):
        k = int(round((t - t0[0]) / h))
        return u + noise[min(k, n_steps)]

    return PythonBlock(name, outfcn=out, inputs=[Port("pose", 6, POSE_UNITS), Port("vel", 6, VEL_UNITS)],
                       outputs=[Port("pose_meas", 6, POSE_UNITS), Port("vel_meas", 6, VEL_UNITS)], feedthrough=True)


def _closed_loop(plant, gains, ref, *, ff=None, noise=None, ident=None, extra=()):
    """Blocks and wiring of the PD loop; ``ff`` a (block, input port, output port) feedforward."""
    ctrl = pd_block("ctrl", gains, feedforward=ff is not None)
    blocks = [ref, plant, ctrl, *extra]
    conns = [("ref.pose", "ctrl.pose_ref"), ("ref.vel", "ctrl.vel_ref"), ("ctrl.Qm", "plant.Qm")]
    meas_pose, meas_vel = "plant.pose", "plant.vel"
    if noise is not None:
        blocks.append(noise)
        conns += [("plant.pose", f"{noise.name}.pose"), ("plant.vel", f"{noise.name}.vel")]
        meas_pose, meas_vel = f"{noise.name}.pose_meas", f"{noise.name}.vel_meas"
    conns += [(meas_pose, "ctrl.pose"), (meas_vel, "ctrl.vel")]
    if ff is not None:
        blk, conn_in, out_port = ff
        blocks.append(blk)
        conns += [(src, f"{blk.name}.{dst}") for src, dst in conn_in]
        conns.append((f"{blk.name}.{out_port}", "ctrl.ff"))
    if ident is not None:
        blocks.append(ident)
        conns += [(meas_pose, f"{ident.name}.u"), ("ctrl.Qm", f"{ident.name}.y")]
    return System(blocks, conns)


def _make_identifier(opts: IdentificationOptions, traj, rate=None):
    from cosim.identification.blocks import IdentifierBlock
    from cosim.identification.narx import NARX

    urange, yrange = _ranges(traj)
    est = NARX(input_lags=opts.input_lags, output_lags=opts.output_lags, input_delay=opts.input_delay,
               hidden=opts.hidden, learning_rate=opts.learning_rate, method="online", scaling="none",
               random_state=opts.seed)
    return IdentifierBlock("ident", est, input_range=urange, output_range=yrange, input_units=POSE_UNITS,
                           output_units="N", chunk=opts.chunk, rate=opts.rate if rate is None else rate)


def _windowed_snr(target, estimate, window):
    from cosim.identification.metrics import snr

    out = []
    for s in range(0, len(target) - window + 1, window):
        out.append(snr(target[s:s + window], estimate[s:s + window]))
    return np.array(out)


def _identify(plant_path, traj, gains, opts: IdentificationOptions, *, h, t_end, payload, noise_std=None,
              progress=True):
    """Run the PD loop ``passes`` times with the on-line identifier; return the block and the last results."""
    ident = _make_identifier(opts, traj)
    ref, te = _reference(traj, t_end)
    n = int(round(te / h))
    res = None
    for p in range(opts.passes):
        noise = None if noise_std is None else _noise_block("sensor", noise_std[0], noise_std[1], n, h, seed=100 + p)
        sys_ = _closed_loop(_plant(plant_path, traj, payload), gains, ref, noise=noise, ident=ident)
        res = sys_.run(t_end=n * h, h=h, progress=f"identification pass {p + 1}/{opts.passes}" if progress else False)
    return ident, res


def online_identification(out=None, *, robot=None, t_end=None, trajectory: int | None = None, fmi_version: int = 2,
                          options: IdentificationOptions | None = None, h: float = 1e-3, progress: bool = True) -> dict:
    """Scenario b: on-line identification of the inverse model in the closed loop.

    Parameters
    ----------
    out : path-like, optional
        Output folder (default ``out/online-identification``).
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
    out = output_dir(out, "online-identification")
    robot = _robot(robot)
    trajs = paper_trajectories(robot)
    traj = trajs[TRAINING_INDEX if trajectory is None else trajectory]
    plant_path, _ = _fmus(robot, fmi_version)
    gains = design_pd(robot)
    ident, res = _identify(plant_path, traj, gains, opts, h=h, t_end=t_end, payload=robot.params.payload_mass,
                           progress=progress)
    summary = _identification_summary(ident, opts, h)
    model = ident.fitted_model()
    model.save(out / "narx.json")
    export_onnx(model, out / "model.onnx", training_snr_db=summary["snr_last_pass_db"])
    res.to_csv(out / "closed_loop_last_pass.csv", every=10)  # written at 100 Hz
    _plot_identification(ident, out, opts, h)
    summary.update(scenario="online-identification", trajectory=traj.name, model_json="narx.json",
                   model_onnx="model.onnx", run=res.summary(),
                   tracking_rms_position_m=float(np.sqrt(np.mean(np.sum(
                       (res["ref.pose"][:, :3] - res["plant.pose"][:, :3]) ** 2, axis=1)))))
    write_json(out / "summary.json", summary)
    write_markdown(out / "summary.md", "Scenario b: on-line identification in the loop", [
        f"trajectory {traj.name}, {opts.passes} passes, identifier at {opts.rate * h * 1e3:.0f} ms, "
        f"n_h = {opts.hidden}, gamma = {opts.learning_rate}, n_qp = {opts.input_lags}, n_Q = {opts.output_lags}",
        "", "| channel | SNR last pass [dB] |", "|---|---|",
        *[f"| Qm_{i + 1} | {v:.2f} |" for i, v in enumerate(summary["snr_last_pass_db"])],
        "", f"SNR_med of the last pass: {summary['snr_med_last_pass_db']:.2f} dB"])
    return summary


def _identification_summary(ident, opts, h):
    from cosim.identification.metrics import snr

    est, tgt = ident.estimates_, ident.targets_
    per_pass = len(tgt) // max(opts.passes, 1)
    last = slice(len(tgt) - per_pass, len(tgt))
    window = max(1, int(round(1.0 / (opts.rate * h))))
    snr_last = snr(tgt[last], est[last])
    return {"samples": int(len(tgt)), "snr_last_pass_db": snr_last.tolist(),
            "snr_med_last_pass_db": float(np.mean(snr_last)),
            "snr_over_time_db": _windowed_snr(tgt, est, window).tolist(), "snr_window_s": window * opts.rate * h,
            "diverged": bool(getattr(ident.estimator, "diverged_", False))}


def _plot_identification(ident, out, opts, h):
    import matplotlib.pyplot as plt

    est, tgt = ident.estimates_, ident.targets_
    window = max(1, int(round(1.0 / (opts.rate * h))))
    s = _windowed_snr(tgt, est, window)
    fig, ax = plt.subplots(figsize=(8, 3))
    tw = (np.arange(len(s)) + 1) * window * opts.rate * h
    ax.plot(tw, s)
    ax.plot(tw, s.mean(axis=1), "k", lw=2, label="SNR_med")
    ax.set_xlabel("identification time [s] (passes concatenated)")
    ax.set_ylabel("SNR per 1 s window [dB]")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    save_figure(fig, out / "snr_over_time.png", dpi=110)
    n = min(len(tgt), int(round(20.0 / (opts.rate * h))))
    fig, axes = plt.subplots(6, 1, figsize=(8, 10), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(tgt[-n:, i], "k", lw=1, label="measured")
        ax.plot(est[-n:, i], "r--", lw=0.8, label="on-line estimate")
        ax.set_ylabel(f"Qm_{i + 1} [N]", fontsize=8)
    axes[0].legend(fontsize=7)
    axes[-1].set_xlabel(f"sample of the last pass ({opts.rate * h * 1e3:.0f} ms)")
    fig.tight_layout()
    save_figure(fig, out / "estimates_last_pass.png", dpi=110)


# ---------------------------------------------------------------------------------------------
CONTROLLERS = ("pd", "pd+computed-torque", "pd+narx", "pd+narx-poses")
#: ``pd+narx`` uses the paper's regressor (7) with past measured forces; ``pd+narx-poses`` the same
#: network with pose lags only (n_Q = 0), a feedforward that depends on the reference alone.
_NARX_CONTROLLERS = {"pd+narx": "", "pd+narx-poses": "_poses"}
VARIANTS = ("nominal", "noise", "payload")


def model_based_control(out=None, *, robot=None, t_end=None, fmi_version: int = 2, options: ControlOptions | None = None,
                        variants=VARIANTS, progress: bool = True) -> dict:
    """Scenario c: PD + NARX-ONNX feedforward (with and without force lags) vs PD + exact inverse dynamics vs PD.

    Steps per variant: (1) identify the NARX inverse model on-line on the *actual* plant
    (payload and sensor noise of the variant) along the training trajectory, export it to
    ONNX; (2) track the test trajectory with each of the three controllers. The computed-torque
    feedforward always uses the nominal payload; in the NARX run the on-line identifier keeps
    learning in the loop.

    Parameters
    ----------
    out : path-like, optional
        Output folder (default ``out/model-based-control``).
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
    from cosim.identification.blocks import NarxOnnxBlock
    from cosim.identification.onnx import export_onnx
    from symbolic.pgk6.trajectories import paper_trajectories

    opts = ControlOptions() if options is None else options
    variants = list(variants)
    bad = [v for v in variants if v not in VARIANTS]
    if bad or not variants:
        raise ValueError(f"variants must be a non-empty subset of {list(VARIANTS)}, got {variants!r}")
    if opts.feedback not in ("free-run", "measured"):
        raise ValueError(f"feedback must be 'free-run' or 'measured', got {opts.feedback!r}")
    out = output_dir(out, "model-based-control")
    robot = _robot(robot)
    trajs = paper_trajectories(robot)
    for key in ("train", "test"):
        i = getattr(opts, key)
        if not (0 <= i < len(trajs)):
            raise ValueError(f"{key} must be a trajectory index in 0..{len(trajs) - 1}, got {i!r}")
    train, test = trajs[opts.train], trajs[opts.test]
    plant_path, id_path = _fmus(robot, fmi_version)
    gains = design_pd(robot, method=opts.method)
    nominal = float(robot.params.payload_mass)
    h = opts.h
    summary = {"scenario": "model-based-control", "h_s": h, "train": train.name, "test": test.name,
               "pd_design": {"method": opts.method, "poles_abs_min": float(np.min(np.abs(gains.poles))),
                             "poles_abs_max": float(np.max(np.abs(gains.poles)))},
               "rms": {}, "identification": {}, "runs": {}}
    ref_test, te = _reference(test, t_end)
    n = int(round(te / h))
    plots = {}
    for variant in variants:
        payload = nominal + (opts.payload_extra if variant == "payload" else 0.0)
        noise_std = (opts.noise_std, opts.velocity_noise_std) if variant == "noise" else None
        vdir = out / variant
        vdir.mkdir(exist_ok=True)
        iopts = opts.ident if noise_std is None else replace(opts.ident, learning_rate=opts.noise_learning_rate)
        identified = {}
        for ctrl, suffix in _NARX_CONTROLLERS.items():
            io = iopts if not suffix else replace(iopts, output_lags=0)
            ident, _ = _identify(plant_path, train, gains, io, h=h, t_end=t_end, payload=payload,
                                 noise_std=noise_std, progress=progress)
            summary["identification"][variant + suffix] = _identification_summary(ident, io, h)
            model = ident.fitted_model()
            model.save(vdir / f"narx{suffix}.json")
            identified[ctrl] = (ident, export_onnx(model, vdir / f"model{suffix}.onnx"))
        summary["rms"][variant] = {}
        for ctrl in CONTROLLERS:
            noise = None if noise_std is None else _noise_block("sensor", noise_std[0], noise_std[1], n, h, seed=7)
            plant = _plant(plant_path, test, payload)
            ff, ident_live = None, None
            if ctrl == "pd+computed-torque":
                inv = FMUBlock(id_path, "invdyn", ports=pgk6_ports("inverse_dynamics"),
                               parameters={"payload_mass": nominal})
                ff = (inv, [("ref.pose", "pose"), ("ref.vel", "vel"), ("ref.acc", "acc")], "Qm")
            elif ctrl in _NARX_CONTROLLERS:
                ident_live, onnx_path = identified[ctrl]  # keeps identifying on-line during the tracking run
                feedback = opts.feedback if ctrl == "pd+narx" else "free-run"  # no force lags to feed
                narx = NarxOnnxBlock(onnx_path, "narx", feedback=feedback, u0=test.pose[0], y0=test.Qm[0],
                                     rate=opts.ident.rate)
                conn = [("ref.pose", "u")] + ([("ctrl.Qm", "y_meas")] if feedback == "measured" else [])
                ff = (narx, conn, "y_hat")
            sys_ = _closed_loop(plant, gains, ref_test, ff=ff, noise=noise, ident=ident_live)
            record = ["ref.pose", "ref.vel", "plant.pose", "plant.vel", "ctrl.Qm"]
            if ff is not None:
                record.append(f"{ff[0].name}.{ff[2]}")
            if ident_live is not None:
                record.append("ident.y_hat")
            res = sys_.run(t_end=n * h, h=h, progress=f"{variant}: {ctrl}" if progress else False, profile=True,
                           record=record)
            e = res["ref.pose"] - res["plant.pose"]
            rms_pos = float(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1))))
            rms_rot = float(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1))))
            summary["rms"][variant][ctrl] = {"position_m": rms_pos, "orientation_rad": rms_rot,
                                             "per_coordinate": tracking_rms(res["ref.pose"], res["plant.pose"]).tolist()}
            summary["runs"][f"{variant}/{ctrl}"] = res.summary()
            res.to_csv(vdir / f"{ctrl.replace('+', '_')}.csv", every=10)  # written at 100 Hz
            plots.setdefault(variant, {})[ctrl] = (res.time, np.linalg.norm(e[:, :3], axis=1))
    _plot_control(out, plots)
    write_json(out / "summary.json", summary)
    lines = [f"Training trajectory {train.name}, test trajectory {test.name}, base step {h * 1e3:g} ms, "
             f"PD by {opts.method.upper()} at home; NARX identified on-line on the actual plant "
             f"({opts.ident.passes} passes, {opts.ident.rate * h * 1e3:g} ms).", "",
             "Tracking RMS error (position in mm / orientation in mrad):", "",
             "| variant | " + " | ".join(CONTROLLERS) + " |", "|---|" + "---|" * len(CONTROLLERS)]
    for v in variants:
        cells = [f"{1e3 * summary['rms'][v][c]['position_m']:.3f} / {1e3 * summary['rms'][v][c]['orientation_rad']:.3f}"
                 for c in CONTROLLERS]
        lines.append(f"| {v} | " + " | ".join(cells) + " |")
    lines += ["", "Variants: nominal plant; `noise`: white sensor noise on pose "
              f"({opts.noise_std:g} m/rad) and velocity ({opts.velocity_noise_std:g} m/s, rad/s); `payload`: "
              f"actual payload {nominal + opts.payload_extra:g} kg while the exact model keeps {nominal:g} kg.", "",
              "On-line identification SNR_med (last pass), with force lags / pose lags only: " + ", ".join(
                  f"{v}: {summary['identification'][v]['snr_med_last_pass_db']:.1f} / "
                  f"{summary['identification'][v + '_poses']['snr_med_last_pass_db']:.1f} dB" for v in variants),
              "", "`pd+narx` feeds the network the past measured motor forces (the paper's eq. (7)); in closed loop "
              "they contain the controller's own command, so its estimate is largely a delayed echo of the applied "
              "force. `pd+narx-poses` uses pose lags only (n_Q = 0): a feedforward of the reference alone."]
    write_markdown(out / "summary.md", "Scenario c: model-based control", lines)
    return summary


def _plot_control(out, plots):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(plots), 1, figsize=(8, 2.6 * len(plots)), sharex=True, squeeze=False)
    for ax, (variant, runs) in zip(axes[:, 0], plots.items()):
        for ctrl, (t, e) in runs.items():
            ax.semilogy(t, np.maximum(e, 1e-9) * 1e3, lw=0.8, label=ctrl)
        ax.set_ylabel(f"{variant}\n|position error| [mm]", fontsize=8)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    save_figure(fig, out / "tracking_error.png", dpi=110)
