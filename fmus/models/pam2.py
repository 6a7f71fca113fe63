"""The ``PAM2_Plant`` FMU: the 2-axis PAM arm of :mod:`symbolic.pam2` through the generic FMU pipeline.

Variables (flat names, SI units)
--------------------------------
* inputs ``u_1``, ``u_2``: valve voltages [V], start 5 V, ``min = voltage_min``,
  ``max = voltage_max`` of the parameter set (0-10 V). **Out-of-range voltages are rejected**:
  ``fmi2SetReal``/``fmi3SetFloat64`` returns ``fmi2Error``/``fmi3Error`` and logs
  ``variable u_1 = 12 is outside its range [0, 10]`` (the range check of the shared C core).
  Clipping was not chosen, because a silently clipped command hides a controller fault
  from the master, and a real MPYE-5 would saturate anyway.
* states ``q_1 .. z_2`` (:data:`symbolic.pam2.STATE_NAMES`), start = the rest state at 5 V;
  angles, rates and pressures are also outputs;
* outputs ``y_1``, ``y_2`` [rad] (encoders), ``y_F`` [N] (force sensor);
* parameters: every entry of the parameter vector (:data:`symbolic.pam2.PARAMETER_NAMES`),
  start values from the TOML used at build time; geometry and muscle constants are fixed,
  valve, friction, hysteresis and contact are tunable;
* validity: the Tondu-Lopez law holds while each muscle contraction stays below ``1/k``;
  leaving it is an FMI error naming the muscle;
* state events (the default, ``events=True``): the contact of the tip with the pad and the force
  sensor, the pull-only muscle forces and ``|q_dot|`` of the Dahl elements are the exact switches of
  :func:`symbolic.pam2.model.model_functions` ``(events=True)``, with the event indicators
  ``contact_depth``, ``contact_push``, ``force_1a`` .. ``force_2b``, ``rate_1``, ``rate_2``: Model
  Exchange offers them to the importer, Co-Simulation locates them inside ``doStep``, so the contact
  onset does not depend on the step size. The smoothing widths stay parameters but the event form
  does not use them. ``events=False`` exports the smooth form, the one :class:`~symbolic.pam2.PAMArm`
  simulates (how the two relate: :mod:`symbolic.pam2.model`).
"""

from __future__ import annotations

import math

import casadi as ca

from fmus.model import FmuModel, SolverDefaults
from fmus.variables import Signal
from symbolic.pam2 import (PARAMETER_KEYS, PARAMETER_MIN, PARAMETER_NAMES, PARAMETER_UNITS, STATE_NAMES,
                           STATE_UNITS, PAMArm)
from symbolic.pam2.model import INDICATOR_NAMES, INDICATOR_UNITS, model_functions

__all__ = ["pam2_model", "build_pam2_fmus", "MODEL_NAME"]

MODEL_NAME = "PAM2_Plant"

_FIXED_SECTIONS = ("muscle", "links")
_OUTPUT_STATES = STATE_NAMES[:8]


_SMOOTHING = {"muscle_force_smoothing", "joints_velocity_smoothing", "contact_smoothing"}
_INDICATOR_TEXT = {
    "contact_depth": "penetration of the tip into the pad: contact while > 0",
    "contact_push": "1 + damping * penetration rate: the pad pushes while > 0",
    "force_1a": "Tondu-Lopez force law of muscle 1a: it pulls while > 0",
    "force_1b": "Tondu-Lopez force law of muscle 1b: it pulls while > 0",
    "force_2a": "Tondu-Lopez force law of muscle 2a: it pulls while > 0",
    "force_2b": "Tondu-Lopez force law of muscle 2b: it pulls while > 0",
    "rate_1": "joint 1 rate: the sign of |q_dot_1| in the Dahl element",
    "rate_2": "joint 2 rate: the sign of |q_dot_2| in the Dahl element",
}


def pam2_model(arm: PAMArm | None = None, solver: SolverDefaults | None = None, events: bool = True) -> FmuModel:
    """The :class:`~fmus.model.FmuModel` of the arm (default parameter set PAM2-A).

    Parameters
    ----------
    arm : PAMArm, optional
    solver : SolverDefaults, optional
        doStep solver defaults; RK4 with 10 sub-steps by default (5 ms at a 50 ms step).
    events : bool
        The exact switches as state events (default), or the smooth form of ``arm.functions``.
    """
    arm = PAMArm.default() if arm is None else arm
    fns = model_functions(events=True) if events else arm.functions
    pvec = arm.parameter_vector
    x0 = arm.rest_state()
    lo_v, hi_v = arm.voltage_range
    x, u, p = ca.SX.sym("x", len(STATE_NAMES)), ca.SX.sym("u", 2), ca.SX.sym("p", len(PARAMETER_NAMES))
    m = ca.SX.sym("m", len(INDICATOR_NAMES))
    xup = [x, u, p, m] if events else [x, u, p]
    y = fns["outputs"](*xup)[:3]
    g = ca.Function("g", xup, [y])
    # validity: contraction of each muscle below 1/k (index of p by name)
    ix = {n: i for i, n in enumerate(PARAMETER_NAMES)}
    k, eps0, l0 = p[ix["muscle_end_correction"]], p[ix["muscle_precontraction"]], p[ix["muscle_nominal_length"]]
    r = [p[ix["joints_pulley_radius_1"]], p[ix["joints_pulley_radius_2"]]]
    margins = []
    for j in range(2):
        for sign in (1, -1):
            margins.append(1.0 / k - (eps0 + sign * r[j] * x[j] / l0))
    valid = ca.Function("valid", xup, [ca.vertcat(*margins)])

    state_desc = {
        "q_1": "joint 1 angle from the downward vertical", "q_2": "joint 2 angle relative to link 1",
        "q_dot_1": "joint 1 rate", "q_dot_2": "joint 2 rate",
        "p_1a": "gauge pressure, agonist muscle of joint 1", "p_1b": "gauge pressure, antagonist muscle of joint 1",
        "p_2a": "gauge pressure, agonist muscle of joint 2", "p_2b": "gauge pressure, antagonist muscle of joint 2",
        "z_1": "Dahl hysteresis state of joint 1 (|z| <= 1)", "z_2": "Dahl hysteresis state of joint 2 (|z| <= 1)",
    }
    p_s = arm.params.valve["supply_pressure"]
    states = []
    for name, unit, start in zip(STATE_NAMES, STATE_UNITS, x0):
        lo, hi = (-math.inf, math.inf)
        if name.startswith("p_"):
            lo, hi = -0.01 * p_s, 1.01 * p_s
        states.append(Signal(name, unit, start=float(start), min=lo, max=hi, description=state_desc[name]))
    inputs = tuple(Signal(f"u_{j + 1}", "V", start=float(arm.params.valve["neutral_voltage"]),
                          min=float(lo_v), max=float(hi_v),
                          description=f"valve voltage of joint {j + 1} [V] (FESTO MPYE-5 set-point)")
                   for j in range(2))
    params, fixed = [], []
    for name, unit, value, lower, (section, key, _) in zip(PARAMETER_NAMES, PARAMETER_UNITS, pvec, PARAMETER_MIN,
                                                            PARAMETER_KEYS):
        lo = lower if math.isfinite(lower) else -math.inf
        unused = " (unused: the event form switches exactly)" if events and name in _SMOOTHING else ""
        params.append(Signal(name, unit, start=float(value), min=lo,
                             description=f"{section}.{key} [{unit}]{unused}"))
        if section in _FIXED_SECTIONS:
            fixed.append(name)
    outputs = (Signal("y_1", "rad", description="joint 1 encoder angle"),
               Signal("y_2", "rad", description="joint 2 encoder angle"),
               Signal("y_F", "N", description="end-effector force sensor (compliant pad)"))
    indicators = {}
    if events:
        indicators = dict(indicator=fns["indicators"], event_indicators=tuple(
            Signal(n, unit, description=_INDICATOR_TEXT[n]) for n, unit in zip(INDICATOR_NAMES, INDICATOR_UNITS)))
    return FmuModel(
        name=MODEL_NAME,
        f=fns["ode"],
        **indicators,
        g=g,
        states=tuple(states),
        inputs=inputs,
        parameters=tuple(params),
        outputs=outputs,
        state_outputs=_OUTPUT_STATES,
        fixed_parameters=tuple(fixed),
        valid=valid,
        valid_labels=("muscle 1a: 1/k - contraction", "muscle 1b: 1/k - contraction",
                      "muscle 2a: 1/k - contraction", "muscle 2b: 1/k - contraction"),
        valid_message="a muscle is contracted beyond the validity of the Tondu-Lopez force law",
        solver=solver or SolverDefaults(method="rk4", n_substeps=10),
        description=f"2-axis PAM arm of seed 001 ({arm.params.name}): antagonistic MAS-10 pairs, MPYE-5 valves, "
                    "2-link arm, Dahl hysteresis, compliant contact with force sensor"
                    + (" (switches as state events)" if events else " (smoothed switches)"),
        default_experiment=(0.0, 2.0, 0.05),
    )


def build_pam2_fmus(arm: PAMArm | None = None, fmi_versions=(2, 3), out_dir=None, events: bool = True) -> dict:
    """Build ``PAM2_Plant`` for each FMI version; returns ``{"PAM2_Plant_fmi<v>": path}`` (``events``: see
    :func:`pam2_model`)."""
    from fmus.build import build_fmus

    return build_fmus(pam2_model(arm, events=events), fmi_versions=fmi_versions, out_dir=out_dir)
