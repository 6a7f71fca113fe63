"""Scenario c, the main job: feedforward models identified on excitation data, on-line in the loop and in batch, that
keep adapting on-line while they track; against PD alone and computed torque with the exact and the nominal model.

Per variant (nominal plant, sensor noise, a heavier payload than the models assume):

1. **Identification on excitation data.** The ``PGK6_Plant`` FMU tracks the excitation trajectories
   (:mod:`cosim.experiments.pgk6.excitation`: by default the Fourier series optimised for the condition number of
   the regression, then the random multisine) under PD alone. An
   :class:`~cosim.identification.adaptive.InverseModelBlock` listens and learns the inverse model from scratch by
   the paper's estimation-and-identification algorithm (on-line, one back-propagation step per sample); the
   motion and the applied forces are recorded (the measured motion, or the reference where the sensors are noisy:
   :attr:`ModelOptions.learn_from`).
2. **Batch identification** on the recorded samples (Levenberg-Marquardt): a NARX network of pose lags
   (``n_qp = 4``, ``n_Q = 0``: the lags carry velocity and acceleration, :class:`symbolic.pgk6.hybrid.MotionLayout`)
   and the hybrid model, the nominal physics plus a NARX residual (:class:`~cosim.identification.hybrid.HybridModel`).
   The NARX is also exported to ONNX, the drop-in block (:func:`~cosim.identification.physical.fold`).
3. **Tracking** the test trajectory with each controller of :data:`CONTROLLERS`: PD alone; PD + computed torque
   with the exact model (the actual payload) and with the nominal one (the wrong payload in the payload variant);
   PD + the on-line identified NARX, PD + the batch NARX and PD + the hybrid model, each of them still learning
   on-line during the run; and PD + the exported ONNX NARX, frozen.

The summary reports the position and orientation RMS of the tracking error of each, checks the targets of
:data:`TARGETS` from the measured values, and evaluates the batch models as simulators on the paper's five test
trajectories (free-run SNR of eq. (6)), beside the same models trained on trajectory 3 (the paper's protocol).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from cosim.control.pd import design_pd
from cosim.experiments.pgk6.excitation import ExcitationOptions, excitation_designs, excitation_trajectories
from cosim.experiments.pgk6.wiring import (closed_loop, computed_torque_feedforward, default_robot, narx_feedforward,
                                           noise_block, pgk6_fmus, pick_trajectory, plant_block, reference_source)
from cosim.io import atomic_output_dir, new_figure, output_path, save_figure, write_json, write_markdown
from cosim.io.plots import PALETTE
from cosim.runtime.results import tracking_rms

__all__ = ["ControlOptions", "ModelOptions", "CONTROLLERS", "CONTROLLER_COLOURS", "VARIANTS", "EXCITATIONS", "TARGETS",
           "model_based_control", "identify_feedforwards", "scenario_trajectories", "tracking_errors", "learn_source",
           "noise_gain", "LEARNING_CONTROLLERS", "wiring"]

NAME = "model-based-control"
CONTROLLERS = ("pd", "pd+ct", "pd+ct-nominal", "pd+narx-online", "pd+narx", "pd+narx-onnx", "pd+hybrid")
#: The controllers whose feedforward keeps identifying on-line during the tracking run.
LEARNING_CONTROLLERS = ("pd+narx-online", "pd+narx", "pd+hybrid")
#: The identified feedforwards that the targets are about.
_IDENTIFIED = ("pd+narx-online", "pd+narx", "pd+narx-onnx", "pd+hybrid")
VARIANTS = ("nominal", "noise", "payload")
#: The excitation the feedforwards are identified on: the optimised Fourier series, the random multisine, or both
#: (one run each, in turn).
EXCITATIONS = ("optimised", "multisine", "both")
#: The numbers to reach (issue 13): nominal, an identified feedforward with position and orientation RMS at most
#: 0.2 x PD's; payload mismatch, one that beats computed torque with the wrong (nominal) payload in both; sensor
#: noise, one no worse than PD in both; free-run SNR_med of eq. (6) at least the paper's 44.5 dB on each of the
#: five test trajectories.
TARGETS = {"nominal_ratio_to_pd": 0.2, "snr_threshold_db": 44.5}
#: One colour per controller in every figure (Okabe-Ito, :data:`cosim.io.plots.PALETTE`; its yellow is left out, too
#: faint for a line on white).
CONTROLLER_COLOURS = dict(zip(CONTROLLERS, (PALETTE[0], PALETTE[1], PALETTE[2], PALETTE[7], PALETTE[5], PALETTE[3],
                                            PALETTE[6])))
_DESCRIPTIONS = {
    "pd": "PD alone (the gravity-balancing forces at home as its constant feedforward)",
    "pd+ct": "computed torque, the exact model (the actual payload)",
    "pd+ct-nominal": "computed torque, the nominal model (its payload is wrong in the payload variant)",
    "pd+narx-online": "NARX identified on-line in the loop from scratch (the paper's algorithm), still learning",
    "pd+narx": "NARX batch-identified (Levenberg-Marquardt) on the excitation run, still learning on-line",
    "pd+narx-onnx": "the same batch NARX exported to ONNX (pose lags), frozen: the drop-in block",
    "pd+hybrid": "nominal physics + NARX residual (batch), still learning on-line",
}


@dataclass(frozen=True)
class ModelOptions:
    """The identified feedforward models of scenario c.

    ``pose_lags`` (``n_qp``) and ``velocity_lags`` (0: the pose lags carry the velocity; >= 1: the plant's
    measured velocity is a channel) fix the regressor (:class:`symbolic.pgk6.hybrid.MotionLayout`); ``rate`` is
    the models' sampling period in base steps (10 at 1 kHz = the paper's 10 ms). Batch fits: ``hidden`` neurons
    of the NARX and ``hybrid_hidden`` of the hybrid residual, ``max_iter`` Levenberg-Marquardt iterations on
    every ``decimate``-th regressor row. On-line: ``online_hidden`` neurons learning from scratch with
    ``online_learning_rate`` (gamma), and ``adapt_learning_rate`` for the batch models during the tracking run
    (0 freezes them). ``learn_from`` is where the identification regressor comes from: the measured motion, the
    reference (noise-free; it differs from the motion by the tracking error), or ``"auto"``: the measured motion
    where the sensors are noise-free and the reference where they are noisy, because the backward differences
    amplify the pose noise into the acceleration (:func:`noise_gain`) and a least-squares fit on noisy regressors
    is biased (errors in variables). ``passes`` over the excitation, ``seed`` of the initial weights.
    """

    pose_lags: int = 4
    velocity_lags: int = 0
    rate: int = 10
    hidden: int = 16
    hybrid_hidden: int = 6
    max_iter: int = 60
    decimate: int = 4
    online_hidden: int = 10
    online_learning_rate: float = 0.05
    adapt_learning_rate: float = 0.002
    learn_from: str = "auto"
    passes: int = 1
    seed: int = 1


@dataclass(frozen=True)
class ControlOptions:
    """Scenario c: base step ``h`` (s), PD design ``method`` (``"lqr"`` / ``"place"``), ``payload_extra`` (kg)
    of the payload variant, ``noise_std`` (m, rad) and ``velocity_noise_std`` (m/s, rad/s) of the white sensor
    noise of the noise variant, the ``test`` trajectory index, the ``excitation`` the models are identified on
    (``excitation_method``, one of :data:`EXCITATIONS`), the ``models``, and whether to evaluate them on the paper's
    test trajectories (``evaluate_snr``)."""

    h: float = 1e-3
    method: str = "lqr"
    payload_extra: float = 3.0
    noise_std: float = 2e-4
    velocity_noise_std: float = 2e-3
    test: int = 4
    excitation: ExcitationOptions = field(default_factory=ExcitationOptions)
    excitation_method: str = "both"
    models: ModelOptions = field(default_factory=ModelOptions)
    evaluate_snr: bool = True


def tracking_errors(ref_pose, pose) -> dict:
    """RMS of the position error norm [m] and of the orientation error norm [rad], and per coordinate."""
    e = np.asarray(ref_pose, float) - np.asarray(pose, float)
    return {"position_m": float(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1)))),
            "orientation_rad": float(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1)))),
            "per_coordinate": tracking_rms(ref_pose, pose).tolist()}


def scenario_trajectories(robot, opts: ControlOptions):
    """The excitation trajectories the models are identified on (designs from the build cache, or designed now) and
    the test trajectory: ``([excitation, ...], test)``."""
    from symbolic.pgk6.trajectories import paper_trajectories

    if opts.excitation_method not in EXCITATIONS:
        raise ValueError(f"excitation_method must be one of {list(EXCITATIONS)}, got {opts.excitation_method!r}")
    test = pick_trajectory(paper_trajectories(robot), opts.test, "test")
    methods = ("optimised", "multisine") if opts.excitation_method == "both" else (opts.excitation_method,)
    designs = excitation_designs(robot, opts.excitation, methods=methods)
    trajs = excitation_trajectories(robot, designs, opts.excitation.sample_time)
    return [trajs[m] for m in methods], test


def _layout(opts: ControlOptions):
    from symbolic.pgk6.hybrid import MotionLayout

    m = opts.models
    return MotionLayout(opts.h * m.rate, m.pose_lags, m.velocity_lags)


def _declared_ranges(excs, opts: ControlOptions):
    """Scaling of a fresh on-line network from declared ranges: the excitation's poses widened by a tenth of the box,
    its velocity and acceleration limits, and its nominal forces widened by half their span."""
    lim = opts.excitation.limits
    box, vmax, amax = (np.asarray(v, float) for v in (lim.box, lim.max_velocity, lim.max_acceleration))
    pose, Qm = np.vstack([e.pose for e in excs]), np.vstack([e.Qm for e in excs])
    lo = np.concatenate([pose.min(0) - 0.1 * box, -vmax, -amax])
    hi = np.concatenate([pose.max(0) + 0.1 * box, vmax, amax])
    span = np.maximum(Qm.max(0) - Qm.min(0), 1.0)
    return (lo, hi), (Qm.min(0) - 0.5 * span, Qm.max(0) + 0.5 * span)


def learn_source(opts: ControlOptions, noisy: bool) -> str:
    """``"measured"`` or ``"reference"``: where the identification regressor comes from (``ModelOptions.learn_from``)."""
    m = opts.models.learn_from
    return ("reference" if noisy else "measured") if m == "auto" else m


def noise_gain(layout) -> dict:
    """Standard deviation of the velocity and acceleration the layout's backward differences make of white pose
    noise of unit standard deviation (per second and per second squared): ``sqrt(sum w_j^2)``."""
    from symbolic.pgk6.hybrid import difference_weights

    T, n = layout.sample_time, layout.pose_lags
    return {"velocity_per_s": float(np.linalg.norm(difference_weights(n, 1, T))),
            "acceleration_per_s2": float(np.linalg.norm(difference_weights(n, 2, T))) if n >= 3 else None}


def identify_feedforwards(robot, plant_path, gains, excs, opts: ControlOptions, *, payload: float, noise_std=None,
                          progress=False) -> dict:
    """Steps 1-2 of the module docstring for one plant: the on-line block, the batch NARX and the hybrid model.

    ``excs`` are the excitation trajectories, tracked in turn (each ``opts.models.passes`` times).

    Returns
    -------
    dict
        ``online`` (the :class:`~cosim.identification.adaptive.InverseModelBlock` that learnt in the loop),
        ``narx`` (:class:`~cosim.identification.physical.PhysicalNarx`), ``hybrid``
        (:class:`~cosim.identification.hybrid.HybridModel`), ``data`` (the sampled channels and forces of the last
        pass, one segment per trajectory), ``online_snr_db`` (SNR of the on-line estimates over the last pass) and
        ``excitation_tracking`` (PD's tracking error on the last excitation run).
    """
    from cosim.identification.adaptive import InverseModelBlock
    from cosim.identification.hybrid import HybridModel
    from cosim.identification.metrics import snr
    from cosim.identification.physical import PhysicalNarx

    m = opts.models
    layout = _layout(opts)
    h = opts.h
    nominal = float(robot.params.payload_mass)
    source = learn_source(opts, noise_std is not None)
    feat, out = _declared_ranges(excs, opts)
    online = InverseModelBlock("online", layout, learning_rate=m.online_learning_rate, learn_from=source,
                               rate=m.rate, hidden=m.online_hidden, random_state=m.seed, feature_range=feat,
                               output_range=out)
    measured = ("plant.pose", "plant.vel") if noise_std is None else ("sensor.pose_meas", "sensor.vel_meas")
    record = ["ref.pose", "ref.vel", *measured, "ctrl.Qm", "plant.pose"]
    src = ("ref.pose", "ref.vel") if source == "reference" else measured
    U, Y = [], []
    n_before = 0
    for p in range(m.passes):
        if p == m.passes - 1:
            n_before = len(online.targets_)
        U, Y = [], []
        for j, exc in enumerate(excs):
            ref, te = reference_source(exc, None)
            n = int(round(te / h))
            seed = 100 + p * len(excs) + j
            noise = None if noise_std is None else noise_block("sensor", noise_std[0], noise_std[1], n, h, seed=seed)
            online.u0 = np.concatenate([exc.pose[0], exc.vel[0]])[: layout.n_channels]
            system = closed_loop(plant_block(plant_path, exc, payload), gains, ref, noise=noise, learner=online)
            label = f"identification {exc.name} {p + 1}/{m.passes}" if progress else False
            res = system.run(t_end=n * h, h=h, progress=label, record=record)
            k = np.arange(0, len(res), m.rate)  # the models' sampling instants t = j * rate * h
            U.append(np.hstack([res[src[0]][k], res[src[1]][k]])[:, : layout.n_channels])
            Y.append(res["ctrl.Qm"][k])
    rows = slice(None, None, m.decimate)
    common = dict(method="lm", max_iter=m.max_iter, random_state=m.seed)
    narx = PhysicalNarx(layout, hidden=m.hidden, **common).fit(U, Y, rows=rows)
    hybrid = HybridModel(robot, layout, payload_mass=nominal, hidden=m.hybrid_hidden, **common).fit(U, Y, rows=rows)
    est, tgt = online.estimates_[n_before:], online.targets_[n_before:]
    return {"online": online, "narx": narx, "hybrid": hybrid, "data": (U, Y), "learn_from": source,
            "online_snr_db": snr(tgt, est).tolist() if len(tgt) else [],
            "excitation_tracking": tracking_errors(res["ref.pose"], res["plant.pose"])}


def _controller(ctrl, ident, robot, opts, test, id_path, payload, nominal, tmp_dir):
    """The feedforward of controller ``ctrl``: ``(ff, learner)`` for :func:`closed_loop`."""
    from cosim.identification.adaptive import InverseModelBlock

    m = opts.models
    layout = _layout(opts)
    u0 = np.concatenate([test.pose[0], test.vel[0]])[: layout.n_channels]
    if ctrl == "pd":
        return None, None
    if ctrl == "pd+ct":
        return computed_torque_feedforward(id_path, payload), None
    if ctrl == "pd+ct-nominal":
        return computed_torque_feedforward(id_path, nominal), None
    if ctrl == "pd+narx-online":
        block = ident["online"]
        block.u0 = u0
        return None, block
    if ctrl == "pd+narx-onnx":
        return narx_feedforward(tmp_dir / "model.onnx", test, feedback="free-run", rate=m.rate), None
    gamma = m.adapt_learning_rate
    if ctrl == "pd+narx":
        return None, InverseModelBlock("narx", layout, network=ident["narx"].feature_model_, learning_rate=gamma,
                                       learn_from=ident["learn_from"], rate=m.rate, u0=u0)
    if ctrl == "pd+hybrid":
        return None, InverseModelBlock("hybrid", layout, network=ident["hybrid"].residual_,
                                       physics=(robot, nominal), learning_rate=gamma, learn_from=ident["learn_from"],
                                       rate=m.rate, u0=u0)
    raise ValueError(f"unknown controller {ctrl!r}; controllers are {list(CONTROLLERS)}")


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
                        options: ControlOptions | None = None, variants=VARIANTS, controllers=CONTROLLERS,
                        progress: bool = True) -> dict:
    """Scenario c (module docstring): identify the feedforwards on excitation data, then track the test trajectory.

    Parameters
    ----------
    out : path-like, optional
        Output folder (default ``out/model-based-control``), written all or nothing.
    robot : symbolic.pgk6.Robot, optional
    t_end : float, optional
        Length (s) of the tracking runs (default the whole test trajectory, 20 s).
    fmi_version : {2, 3}
    options : ControlOptions, optional
    variants : sequence of {"nominal", "noise", "payload"}
    controllers : sequence of the names in :data:`CONTROLLERS`
    progress : bool

    Returns
    -------
    dict
        ``rms[variant][controller]``: position (m) and orientation (rad) RMS of the tracking error; the
        identification figures, the target checks, the SNR evaluation and the run statistics.
    """
    from cosim.identification.onnx import export_onnx

    opts = ControlOptions() if options is None else options
    variants, controllers = list(variants), list(controllers)
    for what, given, known in (("variants", variants, VARIANTS), ("controllers", controllers, CONTROLLERS)):
        bad = [v for v in given if v not in known]
        if bad or not given:
            raise ValueError(f"{what} must be a non-empty subset of {list(known)}, got {given!r}")
    if opts.models.learn_from not in ("auto", "measured", "reference"):
        raise ValueError(f"models.learn_from must be 'auto', 'measured' or 'reference', got {opts.models.learn_from!r}")
    robot = default_robot(robot)
    excs, test = scenario_trajectories(robot, opts)
    plant_path, id_path = pgk6_fmus(robot, fmi_version)
    gains = design_pd(robot, method=opts.method)
    nominal = float(robot.params.payload_mass)
    h = opts.h
    ref_test, te = reference_source(test, t_end)
    n = int(round(te / h))
    conds = _conditions(robot, excs)
    summary = {"scenario": NAME, "h_s": h, "test": test.name, "t_end_s": n * h,
               "excitation": {"method": opts.excitation_method, "trajectories": [e.name for e in excs],
                              "duration_s": float(sum(e.t[-1] for e in excs)), "condition": conds,
                              "segments": opts.excitation.segments},
               "layout": {**_layout(opts).to_dict(), "noise_gain": noise_gain(_layout(opts))}, "options": asdict(opts),
               "pd_design": {"method": opts.method, "poles_abs_min": float(np.min(np.abs(gains.poles))),
                             "poles_abs_max": float(np.max(np.abs(gains.poles)))},
               "rms": {}, "identification": {}, "runs": {}, "controllers": controllers, "variants": variants}
    traces = {}
    nominal_models = None
    out = output_path(out, NAME)
    with atomic_output_dir(out) as tmp:
        for variant in variants:
            payload = nominal + (opts.payload_extra if variant == "payload" else 0.0)
            noise_std = (opts.noise_std, opts.velocity_noise_std) if variant == "noise" else None
            vdir = tmp / variant
            vdir.mkdir()
            ident = identify_feedforwards(robot, plant_path, gains, excs, opts, payload=payload, noise_std=noise_std,
                                          progress=progress)
            ident["narx"].model_.save(vdir / "narx.json")
            ident["narx"].feature_model_.save(vdir / "narx_physical.json")
            export_onnx(ident["narx"].model_, vdir / "model.onnx", dtype="float64")
            ident["hybrid"].save(vdir / "hybrid.json")
            summary["identification"][variant] = {
                "payload_kg": payload, "learn_from": ident["learn_from"], "online_snr_db": ident["online_snr_db"],
                "online_snr_med_db": float(np.mean(ident["online_snr_db"])) if ident["online_snr_db"] else None,
                "excitation_tracking_pd": ident["excitation_tracking"],
                "samples": int(sum(len(y) for y in ident["data"][1]))}
            if variant == "nominal":
                nominal_models = ident
            summary["rms"][variant] = {}
            for ctrl in controllers:
                noise = None if noise_std is None else noise_block("sensor", noise_std[0], noise_std[1], n, h, seed=7)
                ff, learner = _controller(ctrl, ident, robot, opts, test, id_path, payload, nominal, vdir)
                system = closed_loop(plant_block(plant_path, test, payload), gains, ref_test, ff=ff, noise=noise,
                                     learner=learner, learner_ff=learner is not None)
                record = ["ref.pose", "plant.pose", "ctrl.Qm"]
                res = system.run(t_end=n * h, h=h, progress=f"{variant}: {ctrl}" if progress else False,
                                 profile=True, record=record)
                summary["rms"][variant][ctrl] = tracking_errors(res["ref.pose"], res["plant.pose"])
                summary["runs"][f"{variant}/{ctrl}"] = res.summary()
                res.to_csv(vdir / f"{ctrl.replace('+', '_')}.csv", every=10)  # written at 100 Hz
                e = res["ref.pose"] - res["plant.pose"]
                traces.setdefault(variant, {})[ctrl] = (res.time, np.linalg.norm(e[:, :3], axis=1),
                                                        np.linalg.norm(e[:, 3:], axis=1))
        if opts.evaluate_snr:
            summary["snr"] = _snr_evaluation(robot, nominal_models, opts, progress) if nominal_models else None
        summary["targets"] = _check_targets(summary)
        _plot_errors(tmp, traces)
        _plot_rms(tmp, summary)
        if summary.get("snr"):
            _plot_snr(tmp, summary["snr"])
        write_json(tmp / "summary.json", summary)
        write_markdown(tmp / "summary.md", "Scenario c: model-based control", _summary_lines(summary, opts))
    return summary


# ---------------------------------------------------------------------------------------------------- evaluation
def _conditions(robot, excs) -> dict:
    """Condition number of the observation matrix of the base parameters per excitation trajectory and of all of
    them (every tenth sample)."""
    from symbolic.pgk6.excitation import BaseRegressor, condition_number

    reg = BaseRegressor(robot.params)
    W = {e.name: reg.observation_matrix(e.pose[::10], e.vel[::10], e.acc[::10]) for e in excs}
    out = {k: condition_number(w) for k, w in W.items()}
    if len(W) > 1:
        out["all"] = condition_number(np.vstack(list(W.values())))
    return out


def _snr_evaluation(robot, ident, opts: ControlOptions, progress) -> dict:
    """Free-run SNR (eq. (6)) of the models on the paper's test trajectories (inverse-dynamics data of the nominal
    robot), trained three ways: on the closed-loop excitation run (the feedforwards of the nominal variant), on the
    excitation's own inverse-dynamics data, and on trajectory 3 (the paper's protocol)."""
    from cosim.identification.hybrid import HybridModel
    from cosim.identification.metrics import snr
    from cosim.identification.physical import PhysicalNarx
    from symbolic.pgk6.trajectories import TRAINING_INDEX, paper_trajectories

    m = opts.models
    layout = _layout(opts)
    if abs(layout.sample_time - 0.01) > 1e-12:
        return None  # the paper's trajectories are sampled at 10 ms
    trajs = paper_trajectories(robot)
    tests = [t for k, t in enumerate(trajs) if k != TRAINING_INDEX]
    excs, _ = scenario_trajectories(robot, opts)
    common = dict(method="lm", max_iter=m.max_iter, random_state=m.seed)
    rows = slice(None, None, m.decimate)
    models = {"closed-loop excitation": (ident["narx"], ident["hybrid"])}
    for label, trs in (("excitation (inverse dynamics)", excs),
                       ("trajectory 3 (the paper's protocol)", [trajs[TRAINING_INDEX]])):
        U, Y = [t.pose for t in trs], [t.Qm for t in trs]
        models[label] = (PhysicalNarx(layout, hidden=m.hidden, **common).fit(U, Y, rows=rows),
                         HybridModel(robot, layout, hidden=m.hybrid_hidden, **common).fit(U, Y, rows=rows))
    out = {"tests": [t.name for t in tests], "threshold_db": TARGETS["snr_threshold_db"], "models": {}}
    k0 = layout.max_lag
    for label, (narx, hybrid) in models.items():
        for kind, model in (("narx", narx), ("hybrid", hybrid)):
            per = [snr(t.Qm[k0:], model.predict(t.pose)) for t in tests]
            out["models"][f"{kind} / {label}"] = {"snr_med_db": [float(np.mean(s)) for s in per],
                                                   "snr_db": [s.tolist() for s in per]}
    return out


def _best(rms: dict, names, key) -> str | None:
    names = [c for c in names if c in rms]
    return min(names, key=lambda c: rms[c][key]) if names else None


def _check_targets(s: dict) -> dict:
    """Each target of :data:`TARGETS` checked against the measured values (None where a variant was not run)."""
    rms = s["rms"]
    out = {}
    both = ("position_m", "orientation_rad")
    if "nominal" in rms and "pd" in rms["nominal"]:
        r = rms["nominal"]
        ratios = {c: {k: r[c][k] / r["pd"][k] for k in both} for c in _IDENTIFIED if c in r}
        best = min(ratios, key=lambda c: max(ratios[c].values())) if ratios else None
        out["nominal"] = {"ratios_to_pd": ratios, "best": best, "limit": TARGETS["nominal_ratio_to_pd"],
                          "met": bool(best and max(ratios[best].values()) <= TARGETS["nominal_ratio_to_pd"])}
    if "payload" in rms and "pd+ct-nominal" in rms["payload"]:
        r = rms["payload"]
        beat = [c for c in _IDENTIFIED if c in r and all(r[c][k] < r["pd+ct-nominal"][k] for k in both)]
        out["payload"] = {"beat_ct_nominal_in_both": beat, "met": bool(beat)}
    if "noise" in rms and "pd" in rms["noise"]:
        r = rms["noise"]
        ok = [c for c in _IDENTIFIED if c in r and all(r[c][k] <= r["pd"][k] for k in both)]
        out["noise"] = {"no_worse_than_pd_in_both": ok, "met": bool(ok)}
    snr_eval = s.get("snr")
    if snr_eval:
        thr = snr_eval["threshold_db"]
        out["snr"] = {label: {"min_snr_med_db": min(v["snr_med_db"]), "met": bool(min(v["snr_med_db"]) >= thr)}
                      for label, v in snr_eval["models"].items()}
    return out


# ---------------------------------------------------------------------------------------------------- report
def _cell(r: dict) -> str:
    return f"{1e3 * r['position_m']:.3f} / {1e3 * r['orientation_rad']:.3f}"


def _summary_lines(s: dict, opts: ControlOptions) -> list[str]:
    rms, ctrls = s["rms"], s["controllers"]
    m = opts.models
    lay = s["layout"]
    exc = s["excitation"]
    conds = ", ".join(f"{k} {v:.1f}" for k, v in exc["condition"].items())
    lines = [f"Test trajectory {s['test']} ({s['t_end_s']:g} s at {s['h_s'] * 1e3:g} ms), PD by "
             f"{opts.method.upper()} at home. Feedforwards identified on the excitation "
             f"({', '.join(exc['trajectories'])}: {exc['segments']} segments each, {exc['duration_s']:g} s in all; "
             f"condition numbers of the base-parameter regression {conds}) tracked "
             f"by PD alone on the actual plant of each variant: regressor of {lay['pose_lags']} pose lags"
             + (f" and {lay['velocity_lags']} measured-velocity lags" if lay["velocity_lags"] else "")
             + f" at {lay['sample_time'] * 1e3:g} ms, no force lags; identified from the "
             + ", ".join(f"{s['identification'][v]['learn_from']} motion ({v})" for v in s["variants"]) + ".",
             "", "Tracking RMS error, position [mm] / orientation [mrad]:", "",
             "| variant | " + " | ".join(ctrls) + " |", "|---|" + "---:|" * len(ctrls)]
    for v in s["variants"]:
        lines.append(f"| {v} | " + " | ".join(_cell(rms[v][c]) for c in ctrls) + " |")
    lines += ["", "Lowest RMS error, position / orientation: " + "; ".join(
        f"{v}: {_best(rms[v], ctrls, 'position_m')} / {_best(rms[v], ctrls, 'orientation_rad')}"
        for v in s["variants"]) + ".", "", "Controllers:", ""]
    lines += [f"- `{c}`: {_DESCRIPTIONS[c]}" for c in ctrls]
    lines += ["", f"Variants: `nominal` plant; `noise`: white sensor noise on the measured pose ({opts.noise_std:g} "
              f"m, rad) and velocity ({opts.velocity_noise_std:g} m/s, rad/s); `payload`: the actual payload is "
              f"{opts.payload_extra:g} kg heavier than the nominal models assume. The on-line learners use gamma = "
              f"{m.online_learning_rate:g} (from scratch) and {m.adapt_learning_rate:g} (the batch models, during "
              "the tracking run)."]
    g = lay["noise_gain"]
    if g["acceleration_per_s2"] is not None and "noise" in s["variants"] and m.learn_from == "auto":
        lines += ["", f"The regressor's backward differences turn the pose noise of {opts.noise_std:g} m into "
                  f"{opts.noise_std * g['velocity_per_s']:.3g} m/s of velocity and "
                  f"{opts.noise_std * g['acceleration_per_s2']:.3g} m/s2 of acceleration noise (standard deviations), "
                  "which is why `auto` identifies from the reference when the sensors are noisy."]
    lines += ["", "Targets (computed from the runs above):", ""]
    t = s["targets"]
    if "nominal" in t:
        best = t["nominal"]["best"]
        r = t["nominal"]["ratios_to_pd"].get(best, {})
        lines.append(f"- nominal, an identified feedforward with position and orientation RMS <= "
                     f"{t['nominal']['limit']:g} x PD: best {best} at {r.get('position_m', np.nan):.3f} x / "
                     f"{r.get('orientation_rad', np.nan):.3f} x PD: **{'met' if t['nominal']['met'] else 'missed'}**.")
    if "payload" in t:
        beat = t["payload"]["beat_ct_nominal_in_both"]
        lines.append("- payload mismatch, beating computed torque with the wrong payload in position and orientation: "
                     + (", ".join(beat) if beat else "none") + f": **{'met' if t['payload']['met'] else 'missed'}**.")
    if "noise" in t:
        ok = t["noise"]["no_worse_than_pd_in_both"]
        lines.append("- sensor noise, no worse than PD in position and orientation: " + (", ".join(ok) if ok else "none")
                     + f": **{'met' if t['noise']['met'] else 'missed'}**.")
    if s.get("snr"):
        ev = s["snr"]
        lines += ["", f"Free-run SNR_med (eq. (6), dB) on the paper's test trajectories (their inverse-dynamics data; "
                  f"no force lags, so free run and one-step are the same), threshold {ev['threshold_db']:g} dB:", "",
                  "| model / trained on | " + " | ".join(ev["tests"]) + " | all above |", "|---|"
                  + "---:|" * (len(ev["tests"]) + 1)]
        for label, v in ev["models"].items():
            ok = t["snr"][label]["met"]
            lines.append(f"| {label} | " + " | ".join(f"{x:.1f}" for x in v["snr_med_db"]) + f" | "
                         f"{'yes' if ok else 'no'} |")
    lines += ["", "On-line identification in the loop (the paper's algorithm, from scratch), SNR_med of the estimates "
              "over the excitation run: " + ", ".join(
                  f"{v}: {s['identification'][v]['online_snr_med_db']:.1f} dB" for v in s["variants"]
                  if s["identification"][v]["online_snr_med_db"] is not None) + "."]
    return lines


def _running_rms(e: np.ndarray, window: int) -> np.ndarray:
    """RMS of ``e`` over the last ``window`` samples (fewer at the start)."""
    c = np.concatenate([[0.0], np.cumsum(e * e)])
    k = np.arange(1, e.size + 1)
    lo = np.maximum(k - window, 0)
    return np.sqrt((c[k] - c[lo]) / (k - lo))


def _plot_errors(out, traces: dict, window_s: float = 0.1) -> None:
    """Running RMS (over ``window_s``) of the position and orientation error norms, one row per variant, one colour
    per controller: the RMS hides the 10 ms ripple of the sampled feedforwards and the sensor noise."""
    colours = CONTROLLER_COLOURS
    styles = {c: ("--" if c in ("pd+ct", "pd+ct-nominal") else "-") for c in CONTROLLERS}
    fig, axes = new_figure(len(traces), 2, figsize=(12, 2.9 * len(traces)), sharex=True, squeeze=False)
    for row, (variant, runs) in enumerate(traces.items()):
        for ctrl, (t, ep, eo) in runs.items():
            w = max(1, int(round(window_s / (t[1] - t[0])))) if t.size > 1 else 1
            kw = dict(lw=1.2, color=colours[ctrl], ls=styles[ctrl], label=ctrl)
            axes[row, 0].semilogy(t, np.maximum(_running_rms(ep, w), 1e-9) * 1e3, **kw)
            axes[row, 1].semilogy(t, np.maximum(_running_rms(eo, w), 1e-9) * 1e3, **kw)
        axes[row, 0].set_ylabel(f"{variant}\nposition error [mm]", fontsize=8)
        axes[row, 1].set_ylabel(f"{variant}\norientation error [mrad]", fontsize=8)
        for ax in axes[row]:
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.suptitle(f"Tracking error on the test trajectory: norm of the position and orientation error, RMS over "
                 f"{window_s * 1e3:g} ms")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    save_figure(fig, out / "tracking_error.png", dpi=110)


def _plot_rms(out, s: dict) -> None:
    """RMS per controller and variant: position and orientation side by side."""
    ctrls, variants = s["controllers"], s["variants"]
    fig, axes = new_figure(1, 2, figsize=(12, 4))
    x = np.arange(len(ctrls))
    width = 0.8 / len(variants)
    for ax, key, label in ((axes[0], "position_m", "position RMS [mm]"),
                           (axes[1], "orientation_rad", "orientation RMS [mrad]")):
        for i, v in enumerate(variants):
            vals = [1e3 * s["rms"][v][c][key] for c in ctrls]
            ax.bar(x + (i - (len(variants) - 1) / 2) * width, vals, width, color=PALETTE[(i + 1) % len(PALETTE)],
                   label=v)
        ax.set_xticks(x, ctrls, rotation=30, ha="right", fontsize=8)
        ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=8)
    fig.suptitle("Tracking RMS error per controller (log scale)")
    fig.tight_layout()
    save_figure(fig, out / "tracking_rms.png", dpi=110)


def _plot_snr(out, ev: dict) -> None:
    fig, ax = new_figure(figsize=(10, 5))
    x = np.arange(len(ev["tests"]))
    labels = list(ev["models"])
    width = 0.8 / len(labels)
    for i, label in enumerate(labels):
        ax.bar(x + (i - (len(labels) - 1) / 2) * width, ev["models"][label]["snr_med_db"], width,
               color=PALETTE[(i + 1) % len(PALETTE)], label=label)
    ax.axhline(ev["threshold_db"], color=PALETTE[0], lw=1, ls="--", label=f"threshold {ev['threshold_db']:g} dB")
    ax.set_xticks(x, ev["tests"])
    ax.set_ylabel("free-run SNR_med [dB]")
    ax.set_xlabel("test trajectory (the paper's, inverse-dynamics data)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.15), frameon=False)
    fig.tight_layout()
    save_figure(fig, out / "snr_test_trajectories.png", dpi=110)

