"""The grey-box 6-PGK inverse model (nominal physics plus a NARX residual) as one discrete-time FMU ``HYBRID_<name>``.

Built from a hybrid model dict (:mod:`symbolic.pgk6.hybrid`) and the robot it was made for, through
:func:`symbolic.pgk6.hybrid.hybrid_step_function`: the robot's casadi ``inverse_dynamics`` and the residual's
network, composed in one Function and generated as C by the generic pipeline (:class:`fmus.model.FmuModel`
with ``sample_period``):

- inputs: the newest channel sample, ``pose_X .. pose_theta`` [m, rad] (and ``vel_X .. vel_theta`` [m/s, rad/s]
  when the layout has a velocity channel);
- outputs: ``Qm_1 .. Qm_6`` [N], the hybrid estimate, and its two parts ``Qm_model_1 ..`` and
  ``Qm_residual_1 ..``: held discrete outputs, like those of every discrete-time FMU of :mod:`fmus.model`. The
  ``doStep`` from ``t_k`` computes the estimate of sample ``k`` from the inputs set at ``t_k``; it is read after
  that step. As a feedforward, feed the reference one sample ahead (it is known in advance) to cancel the delay;
- state: the delay line of the older samples (``pose_X_lag1`` ...), shifted once per sample instant
  ``t_k = t_start + k*Ts`` by ``doStep``; it starts at rest at the robot's home pose;
- tunable parameters of the physics part: ``payload_mass`` [kg] (start: the model's), ``viscous_i`` [N s/m]
  and ``coulomb_i`` [N] (start: the robot's).

The physics is eqs. (1)-(4) of the 6-PGK paper at the velocity and acceleration of the layout's backward
differences; the residual is eq. (5).
"""

from __future__ import annotations

import casadi as ca

from fmus.build import build_fmus
from fmus.model import FmuModel
from fmus.variables import Signal
from symbolic.conventions import N_LEGS, POSE_NAMES, POSE_UNITS, VEL_UNITS

__all__ = ["hybrid_model", "build_hybrid_fmus"]

_MAX_PAYLOAD = 1.0e3  # kg


def hybrid_model(robot, model: dict, name: str) -> FmuModel:
    """The :class:`FmuModel` ``HYBRID_<name>`` of a hybrid model dict for ``robot`` (checked by fingerprint).

    Parameters
    ----------
    robot : symbolic.pgk6.Robot
        The robot the model was made for: its Functions are the physics.
    model : dict
        The hybrid model dict.
    name : str
        Suffix of the model name (a C identifier).
    """
    from symbolic.pgk6.hybrid import hybrid_step_function, validate_hybrid

    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"name must be a C identifier, got {name!r}")
    layout, _ = validate_hybrid(model, params=robot.params)
    step = hybrid_step_function(robot.functions, model, params=robot.params)
    spec = layout.spec
    n_c, n_s = layout.n_channels, len(spec.state_columns)
    prm = robot.params
    chan = [f"pose_{n}" for n in POSE_NAMES] + ([f"vel_{n}" for n in POSE_NAMES] if layout.has_velocity else [])
    units = list(POSE_UNITS) + (list(VEL_UNITS) if layout.has_velocity else [])
    x, u, p = ca.SX.sym("x", n_s), ca.SX.sym("u", n_c), ca.SX.sym("p", 1 + 2 * N_LEGS)
    Qm, state_next, Qm_model, r = step(u, x, p[0], p[1:1 + N_LEGS], p[1 + N_LEGS:])
    # the line starts at rest at the robot's home pose (every past sample), as the trajectories do; set the
    # ``*_lag*`` states before initialisation to start elsewhere
    rest = [float(v) for v in prm.home_pose] + [0.0] * (n_c - 6)
    states = tuple(Signal(f"{chan[j]}_lag{lag}", units[j], rest[j], description=f"{chan[j]}(k-{lag}) in the delay line")
                   for lag, j in spec.state_columns)
    inputs = tuple(Signal(c, un, rest[j], description=f"newest sample of {c}") for j, (c, un) in
                   enumerate(zip(chan, units)))
    parameters = (Signal("payload_mass", "kg", float(model["payload_mass"]), 0.0, _MAX_PAYLOAD,
                         "payload mass mp of the physics part"),)
    parameters += tuple(Signal(f"viscous_{i + 1}", "N.s/m", float(prm.viscous[i]), 0.0, 1.0e6,
                               f"viscous friction of actuator {i + 1} (physics part)") for i in range(N_LEGS))
    parameters += tuple(Signal(f"coulomb_{i + 1}", "N", float(prm.coulomb[i]), 0.0, 1.0e6,
                               f"Coulomb friction of actuator {i + 1} (physics part)") for i in range(N_LEGS))
    legs = range(1, N_LEGS + 1)
    outputs = tuple(Signal(f"Qm_{i}", "N", description=f"hybrid estimate of motor force {i}") for i in legs)
    outputs += tuple(Signal(f"Qm_model_{i}", "N", description=f"nominal inverse dynamics (eqs. 1-4), motor {i}")
                     for i in legs)
    outputs += tuple(Signal(f"Qm_residual_{i}", "N", description=f"NARX residual (eq. 5), motor {i}") for i in legs)
    T = float(layout.sample_time)
    return FmuModel(
        name=f"HYBRID_{name}",
        f=ca.Function("hybrid_f", [x, u, p], [state_next]),
        g=ca.Function("hybrid_g", [x, u, p], [ca.vertcat(Qm, Qm_model, r)]),
        states=states, inputs=inputs, parameters=parameters, outputs=outputs,
        sample_period=T,
        description=f"6-PGK grey-box inverse model {name} ({prm.name}): nominal inverse dynamics plus a NARX residual "
                    f"({layout.pose_lags} pose lags{', measured velocity' if layout.has_velocity else ''})",
        default_experiment=(0.0, 10 * T, T),
    )


def build_hybrid_fmus(robot, model: dict, name: str, fmi_versions=(2, 3), out_dir=None) -> dict:
    """Build ``HYBRID_<name>`` (Co-Simulation) for each FMI version; returns ``{"HYBRID_<name>_fmi<v>": Path}``."""
    return build_fmus(hybrid_model(robot, model, name), fmi_versions, out_dir)
