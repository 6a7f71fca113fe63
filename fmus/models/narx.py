"""A trained NARX network as a discrete-time FMU ``NARX_<name>`` whose regressor delay line is FMU state.

Built from the weights dict (``cosim.identification.narx.NARX.to_dict()`` or the saved file) through
:func:`symbolic.narx.network.narx_step_function` and the generic pipeline (:class:`fmus.model.FmuModel`
with ``sample_period``). Its semantics (also in the FMU's ``documentation/index.html``):

- sample ``k`` is processed by the ``doStep`` whose interval holds ``t_k = t_start + k*Ts``, from the
  inputs as set before that call: the newest exogenous sample ``u(k)`` (``<input_name>``) and the
  measured output ``y(k)`` (``<output_name>``), which the FMU keeps as ``y(k-1)`` for sample ``k+1``;
- it computes ``y_hat(k)`` (eq. (5) of the 6-PGK paper, the CasADi-generated C) from ``u(k)`` and the
  delay line ``[u(k-1) ..., y(k-1) ...]``, shifts the line and *holds* ``y_hat(k)`` as
  ``<output_name>_hat``: no output depends directly on an input, and an importer that records the
  outputs after each step (``fmpy.simulate_fmu``) shows ``y_hat(k)`` at ``t_(k+1)``;
- free run: with the Integer parameter ``free_run = 1`` the FMU stores its own ``y_hat(k)`` in place of
  the measured ``y(k)``; starting it from measured history means setting the delay-line states
  (``<name>_lag<j>``) before the first step.

The state is the delay line ``<u>_lag1 .. <u>_lag<L_u>`` (lag-major) then ``<y>_lag1 .. <y>_lag<L_y>``.
"""

from __future__ import annotations

import casadi as ca

from fmus.build import build_fmus
from fmus.model import FmuModel
from fmus.variables import Signal
from symbolic.narx.regressors import MAX_LAG  # the longest delay line per channel [samples], the one bound

__all__ = ["narx_model", "build_narx_fmus", "MAX_LAG"]


def _unit(units, i):
    """The unit of channel ``i`` as the weights dict states it (any unit string, :mod:`symbolic.units`)."""
    return None if units is None or i >= len(units) else units[i]


def _flat(name: str) -> str:
    out = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in str(name))
    return out if out and not out[0].isdigit() else f"v_{out}"


def narx_model(model: dict, name: str, sample_period: float) -> FmuModel:
    """The :class:`FmuModel` ``NARX_<name>`` of a NARX weights dict (semantics: the module docstring).

    Parameters
    ----------
    model : dict
        The NARX weights dict (schema of :mod:`symbolic.narx.schema`, validated here).
    name : str
        Suffix of the model name (a C identifier).
    sample_period : float
        Ts [s] of the network (the sampling of its training data), in
        :data:`fmus.model.SAMPLE_PERIOD_RANGE`.

    Raises
    ------
    ValueError
        A bad name, sample period or model dict, or lags beyond :data:`MAX_LAG`.
    """
    from symbolic.narx.network import narx_dimensions, narx_step_function
    from symbolic.narx.schema import validate

    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"name must be a C identifier, got {name!r}")
    if isinstance(sample_period, bool) or not isinstance(sample_period, (int, float)):
        raise ValueError(f"NARX_{name}: sample_period must be a number of seconds, got {sample_period!r}")
    validate(model, header=False)
    dims = narx_dimensions(model)
    n_u, n_y, L_u, L_y = dims["n_u"], dims["n_y"], dims["L_u"], dims["L_y"]
    for what, lag in (("input", L_u), ("output", L_y)):
        if lag > MAX_LAG:
            raise ValueError(f"NARX_{name}: the {what} lags reach {lag} samples, more than the FMU's delay line "
                             f"holds (MAX_LAG = {MAX_LAG})")
    step = narx_step_function(model)
    un = [_flat(n) for n in (model.get("input_names") or [f"u{i + 1}" for i in range(n_u)])]
    yn = [_flat(n) for n in (model.get("output_names") or [f"y{i + 1}" for i in range(n_y)])]
    uu, yu = model.get("input_units"), model.get("output_units")
    measured = L_y >= 1  # the measured outputs are inputs only when the network looks at past outputs
    n_line_u = n_u * L_u
    n_y1 = n_y if measured else 0
    x = ca.SX.sym("x", dims["n_state"] + n_y1)
    u = ca.SX.sym("u", n_u + n_y1)
    p = ca.SX.sym("p", 0)
    # the FMU's line = narx_step's state with y(k-1) (narx_step's input y_new) kept after the input lags
    y_prev = x[n_line_u:n_line_u + n_y1] if measured else ca.SX.zeros(n_y)
    line = ca.vertcat(x[:n_line_u], x[n_line_u + n_y1:])
    y_hat, line_next = step(u[:n_u], y_prev, line)
    x_next = ca.vertcat(line_next[:n_line_u], u[n_u:], line_next[n_line_u:])
    states = tuple(Signal(f"{un[c]}_lag{j}", _unit(uu, c), description=f"{un[c]}(k-{j}) in the delay line")
                   for j in range(1, L_u + 1) for c in range(n_u))
    states += tuple(Signal(f"{yn[c]}_lag1", _unit(yu, c), description=f"{yn[c]}(k-1) in the delay line: the "
                           "measured (or, in free run, estimated) output of the previous sample")
                    for c in range(n_y1))
    states += tuple(Signal(f"{yn[c]}_lag{j}", _unit(yu, c), description=f"{yn[c]}(k-{j}) in the delay line")
                    for j in range(2, L_y + 1) for c in range(n_y))
    inputs = tuple(Signal(un[c], _unit(uu, c), description=f"newest exogenous sample u(k) of {un[c]}")
                   for c in range(n_u))
    inputs += tuple(Signal(yn[c], _unit(yu, c), description=f"measured output y(k) of {yn[c]} at the step's start: "
                           "it becomes y(k-1) of the next sample (ignored when free_run = 1)")
                    for c in range(n_y1))
    outputs = tuple(Signal(f"{yn[c]}_hat", _unit(yu, c), description=f"NARX estimate y_hat(k) of {yn[c]} (eq. 5) "
                           "of the last processed sample k, held until the next")
                    for c in range(n_y))
    ts = float(sample_period)
    notes = (
        f"NARX network {name}: sample k is processed by the doStep whose interval holds t_k = t_start + k*Ts. "
        f"From the inputs set before that call it reads u(k) ({', '.join(un)})"
        + (f" and the measured output y(k) ({', '.join(yn[:n_y1])}), kept as y(k-1) for the next sample" if measured
           else "")
        + f"; it computes y_hat(k) from u(k) and its delay line, shifts the line and holds y_hat(k) in "
        f"{', '.join(y + '_hat' for y in yn)}. Under fmpy.simulate_fmu the row at t_(k+1) therefore holds y_hat(k): "
        "the recorded estimate, shifted back by one sample, is NARX.predict's one-step-ahead prediction.",
    )
    if measured:
        notes += ("Free run: with free_run = 1 the FMU stores y_hat(k) instead of the measured y(k), which it "
                  "then ignores. To reproduce NARX.predict(mode='free-run') from the measured history of the first "
                  "k0 samples (k0 = the largest lag), set the delay-line states to that history (start values, or "
                  "in initialization mode) and feed the inputs from sample k0 on.",)
    return FmuModel(
        name=f"NARX_{name}",
        f=ca.Function("narx_f", [x, u, p], [x_next]),
        g=ca.Function("narx_g", [x, u, p], [y_hat]),
        states=states, inputs=inputs, outputs=outputs,
        sample_period=ts,
        feedback=tuple((f"{yn[c]}_hat", yn[c]) for c in range(n_y1)),
        notes=notes,
        description=f"NARX network {name} ({model.get('activation', '?')}, {dims['n_h']} hidden units), "
                    f"delay line as FMU state",
        default_experiment=(0.0, 10 * ts, ts),
    )


def build_narx_fmus(model: dict, name: str, sample_period: float, fmi_versions=(2, 3), out_dir=None) -> dict:
    """Build ``NARX_<name>`` (Co-Simulation) for each FMI version; returns ``{"NARX_<name>_fmi<v>": Path}``."""
    return build_fmus(narx_model(model, name, sample_period), fmi_versions, out_dir)
