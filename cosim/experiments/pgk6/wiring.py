"""The wiring of the 6-PGK FMUs, defined once: their ports, the plant block, the reference source, sensor noise and the closed loop.

Every 6-PGK scenario builds its :class:`~cosim.runtime.system.System` from these pieces:

``ref`` (:func:`reference_source`) -> ``ctrl`` (the PD block of :mod:`cosim.control.pd`) -> ``plant``
(:func:`plant_block`) -> [``sensor`` (:func:`noise_block`)] -> back to ``ctrl``, with an optional
feedforward into ``ctrl.ff`` (:func:`computed_torque_feedforward`, :func:`narx_feedforward`), an
optional on-line identifier listening to the measured pose and the applied forces, and an optional inverse model
in the loop (:class:`cosim.identification.adaptive.InverseModelBlock`) that learns from them and may be the
feedforward itself.
"""

from __future__ import annotations

import numpy as np

from cosim.control.pd import PDGains, pd_block
from cosim.runtime.blocks import Block, FMUBlock, Port, PythonBlock, TableSource
from cosim.runtime.system import System
from symbolic.conventions import ACC_UNITS, N_LEGS, POSE_NAMES, POSE_UNITS, VEL_UNITS

__all__ = ["pgk6_ports", "pgk6_fmus", "default_robot", "pick_trajectory", "reference_source", "plant_block",
           "noise_block", "computed_torque_feedforward", "narx_feedforward", "closed_loop"]

#: A feedforward into the PD block: the block, its (source signal, input port) links, its output port.
Feedforward = tuple[Block, list[tuple[str, str]], str]


def pgk6_ports(kind: str) -> dict[str, list[str]]:
    """Vector ports of the 6-PGK FMUs (``kind`` ``"plant"`` or ``"inverse_dynamics"``).

    >>> pgk6_ports("plant")["pose"]
    ['pose_X', 'pose_Y', 'pose_Z', 'pose_psi', 'pose_phi', 'pose_theta']
    """
    legs = range(1, N_LEGS + 1)
    pose = {prefix: [f"{prefix}_{n}" for n in POSE_NAMES] for prefix in ("pose", "vel", "acc")}
    if kind == "plant":
        return {"Qm": [f"Qm_{i}" for i in legs], "pose": pose["pose"], "vel": pose["vel"],
                "q": [f"q_{i}" for i in legs], "q_dot": [f"q_dot_{i}" for i in legs]}
    if kind == "inverse_dynamics":
        return {**pose, "Qm": [f"Qm_{i}" for i in legs], "q": [f"q_{i}" for i in legs]}
    raise ValueError(f"kind must be 'plant' or 'inverse_dynamics', got {kind!r}")


def pgk6_fmus(robot, fmi_version: int):
    """Paths of the (cached) ``PGK6_Plant`` and ``PGK6_InverseDynamics`` FMUs of ``robot`` for one FMI version."""
    from fmus.models.pgk6 import build_pgk6_fmus

    if fmi_version not in (2, 3):
        raise ValueError(f"fmi_version must be 2 or 3, got {fmi_version!r}")
    paths = build_pgk6_fmus(robot, fmi_versions=(fmi_version,))
    return paths[f"PGK6_Plant_fmi{fmi_version}"], paths[f"PGK6_InverseDynamics_fmi{fmi_version}"]


def default_robot(robot):
    """``robot``, or the shipped PGK-A when None."""
    if robot is None:
        from symbolic.pgk6 import Robot

        return Robot.default()
    return robot


def pick_trajectory(trajs, index, name: str):
    """``trajs[index]``, or a ValueError naming the option ``name`` when ``index`` is not an index of ``trajs``."""
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < len(trajs):
        raise ValueError(f"{name} must be a trajectory index in 0..{len(trajs) - 1}, got {index!r}")
    return trajs[index]


def reference_source(traj, t_end: float | None):
    """The trajectory as the source block ``ref`` (ports ``pose``, ``vel``, ``acc``, ``Qm`` and ``pose_vel``, the
    pose and velocity as one port) and the run length: ``t_end`` (s), or the whole trajectory when None.

    Raises
    ------
    ValueError
        ``t_end`` outside ``(0, trajectory length]``.
    """
    t_end = float(traj.t[-1]) if t_end is None else float(t_end)
    if not (0 < t_end <= traj.t[-1] + 1e-12):
        raise ValueError(f"t_end must be in (0, {traj.t[-1]}] s (the trajectory length), got {t_end}")
    # pose_vel: the channels of a NARX that takes the velocity too, as one port
    return TableSource("ref", traj.t, {"pose": traj.pose, "vel": traj.vel, "acc": traj.acc, "Qm": traj.Qm,
                                       "pose_vel": np.hstack([traj.pose, traj.vel])},
                       units={"pose": POSE_UNITS, "vel": VEL_UNITS, "acc": ACC_UNITS, "Qm": "N",
                              "pose_vel": POSE_UNITS + VEL_UNITS}), t_end


def plant_block(path, traj, payload: float, name: str = "plant") -> FMUBlock:
    """The ``PGK6_Plant`` FMU starting at the trajectory's first pose and velocity, with ``payload`` (kg)."""
    params = {"payload_mass": float(payload)}
    for j, n in enumerate(POSE_NAMES):
        params[f"pose_{n}"] = float(traj.pose[0, j])
        params[f"vel_{n}"] = float(traj.vel[0, j])
    return FMUBlock(path, name, ports=pgk6_ports("plant"), parameters=params)


def noise_block(name: str, std_pose: float, std_vel: float, n_steps: int, h: float, seed: int) -> PythonBlock:
    """White Gaussian sensor noise of ``std_pose`` (m, rad) and ``std_vel`` (m/s, rad/s) on the measured
    pose and velocity, drawn once for the ``n_steps`` base steps of ``h`` (s) of a run."""
    rng = np.random.default_rng(seed)
    noise = np.hstack([rng.normal(0.0, std_pose, (n_steps + 1, 6)), rng.normal(0.0, std_vel, (n_steps + 1, 6))])

    def out(t, x, u, p):
        k = int(round(t / h))
        return u + noise[min(k, n_steps)]

    return PythonBlock(name, outfcn=out, inputs=[Port("pose", 6, POSE_UNITS), Port("vel", 6, VEL_UNITS)],
                       outputs=[Port("pose_meas", 6, POSE_UNITS), Port("vel_meas", 6, VEL_UNITS)], feedthrough=True)


def computed_torque_feedforward(path, payload: float) -> Feedforward:
    """The ``PGK6_InverseDynamics`` FMU (model payload ``payload``, kg) fed by the reference: the motor
    forces of the reference motion, the computed-torque feedforward."""
    inv = FMUBlock(path, "invdyn", ports=pgk6_ports("inverse_dynamics"), parameters={"payload_mass": payload})
    return inv, [("ref.pose", "pose"), ("ref.vel", "vel"), ("ref.acc", "acc")], "Qm"


def narx_feedforward(onnx_path, traj, *, feedback: str, rate: int) -> Feedforward:
    """An identified NARX network (ONNX) fed by the reference pose (and velocity, if the network takes 12 channels):
    with ``feedback="measured"`` its force lags are the applied forces, with ``"free-run"`` its own estimates."""
    from cosim.identification.blocks import NarxOnnxBlock

    from cosim.identification.onnx import load_onnx

    with_vel = load_onnx(onnx_path).spec.n_inputs == 12  # a network that takes the velocity too
    u0 = np.concatenate([traj.pose[0], traj.vel[0]]) if with_vel else traj.pose[0]
    narx = NarxOnnxBlock(onnx_path, "narx", feedback=feedback, u0=u0, y0=traj.Qm[0], rate=rate)
    src = "ref.pose_vel" if with_vel else "ref.pose"
    return narx, [(src, "u")] + ([("ctrl.Qm", "y_meas")] if feedback == "measured" else []), "y_hat"


def closed_loop(plant: Block, gains: PDGains, ref: Block, *, ff: Feedforward | None = None,
                noise: Block | None = None, ident: Block | None = None, extra=(), learner: Block | None = None,
                learner_ff: bool = False) -> System:
    """The PD loop around ``plant`` tracking ``ref``: with ``ff`` a feedforward into the PD block,
    ``noise`` between the plant and the measured signals, ``ident`` an identifier whose input ``u``
    is the measured pose and output ``y`` the applied force.

    ``learner`` is an inverse model in the loop (:class:`cosim.identification.adaptive.InverseModelBlock`): its
    reference ports (``pose_ref``, ``vel_ref``) are fed by ``ref``, its measured ports (``pose_meas``,
    ``vel_meas``) by the measured signals and ``y`` by the applied force, where it has them; with
    ``learner_ff`` its ``y_hat`` is the feedforward (``ff`` must then be None)."""
    if learner_ff and (learner is None or ff is not None):
        raise ValueError("learner_ff needs a learner and no other feedforward")
    ctrl = pd_block("ctrl", gains, feedforward=ff is not None or learner_ff)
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
    if learner is not None:
        blocks.append(learner)
        have = {p.name for p in learner.inputs}
        sources = {"pose_ref": "ref.pose", "vel_ref": "ref.vel", "pose_meas": meas_pose, "vel_meas": meas_vel,
                   "y": "ctrl.Qm"}
        conns += [(src, f"{learner.name}.{port}") for port, src in sources.items() if port in have]
        if learner_ff:
            conns.append((f"{learner.name}.y_hat", "ctrl.ff"))
    return System(blocks, conns)
