"""A trained NARX network as a discrete-time FMU ``NARX_<name>`` whose regressor delay line is FMU state.

Built from the weights dict (``cosim.identification.narx.NARX.to_dict()`` or the saved file) through
:func:`symbolic.narx.network.narx_step_function` and the generic pipeline (:class:`fmus.model.FmuModel`
with ``sample_period``):

- inputs: the newest exogenous sample ``u(k)`` (names ``<input_name>``) and the newest output
  sample ``y(k-1)`` (names ``<output_name>_prev``: measured for one-step-ahead prediction, or the
  previous prediction fed back for free run);
- output: ``y_hat(k)`` (names ``<output_name>_hat``), direct feedthrough of both input groups;
- state: the delay line of :func:`symbolic.narx.network.narx_state_names` (flat names ``<name>_lag<j>``),
  shifted once per sample instant ``t_k = t_start + k*Ts`` by ``doStep``.

Eq. (5) of the 6-PGK paper (the NARX model) is evaluated by the CasADi-generated C.
"""

from __future__ import annotations

import casadi as ca

from fmus.build import build_fmus
from fmus.model import FmuModel
from fmus.variables import Signal

__all__ = ["narx_model", "build_narx_fmus"]


def _unit(units, i):
    """The unit of channel ``i`` as the weights dict states it (any unit string, :mod:`symbolic.units`)."""
    return None if units is None or i >= len(units) else units[i]


def _flat(name: str) -> str:
    out = "".join(ch if ch.isalnum() or ch == "_" else "_" for ch in str(name))
    return out if out and not out[0].isdigit() else f"v_{out}"


def narx_model(model: dict, name: str, sample_period: float) -> FmuModel:
    """The :class:`FmuModel` ``NARX_<name>`` of a NARX weights dict.

    Parameters
    ----------
    model : dict
        The NARX weights dict (schema of :mod:`symbolic.narx.schema`, validated here).
    name : str
        Suffix of the model name (a C identifier).
    sample_period : float
        Ts [s] of the network (the sampling of its training data).
    """
    from symbolic.narx.network import narx_dimensions, narx_step_function
    from symbolic.narx.schema import validate

    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"name must be a C identifier, got {name!r}")
    validate(model, header=False)
    dims = narx_dimensions(model)
    step = narx_step_function(model)
    n_u, n_y, n_s = dims["n_u"], dims["n_y"], dims["n_state"]
    un = [_flat(n) for n in (model.get("input_names") or [f"u{i + 1}" for i in range(n_u)])]
    yn = [_flat(n) for n in (model.get("output_names") or [f"y{i + 1}" for i in range(n_y)])]
    uu, yu = model.get("input_units"), model.get("output_units")
    x, u, p = ca.SX.sym("x", n_s), ca.SX.sym("u", n_u + n_y), ca.SX.sym("p", 0)
    y_hat, state_next = step(u[:n_u], u[n_u:], x)
    states = tuple(Signal(f"{un[c]}_lag{j}", _unit(uu, c), description=f"{un[c]}(k-{j}) in the delay line")
                   for j in range(1, dims["L_u"] + 1) for c in range(n_u))
    states += tuple(Signal(f"{yn[c]}_lag{j}", _unit(yu, c), description=f"{yn[c]}(k-{j}) in the delay line")
                    for j in range(2, dims["L_y"] + 1) for c in range(n_y))
    inputs = tuple(Signal(un[c], _unit(uu, c), description=f"newest exogenous sample u(k) of {un[c]}")
                   for c in range(n_u))
    inputs += tuple(Signal(f"{yn[c]}_prev", _unit(yu, c), description=f"newest output sample y(k-1) of {yn[c]}")
                    for c in range(n_y))
    outputs = tuple(Signal(f"{yn[c]}_hat", _unit(yu, c), description=f"NARX prediction y_hat(k) of {yn[c]} (eq. 5)")
                    for c in range(n_y))
    return FmuModel(
        name=f"NARX_{name}",
        f=ca.Function("narx_f", [x, u, p], [state_next]),
        g=ca.Function("narx_g", [x, u, p], [y_hat]),
        states=states, inputs=inputs, outputs=outputs,
        sample_period=float(sample_period),
        description=f"NARX network {name} ({model.get('activation', '?')}, {dims['n_h']} hidden units), "
                    f"delay line as FMU state",
        default_experiment=(0.0, 10 * float(sample_period), float(sample_period)),
    )


def build_narx_fmus(model: dict, name: str, sample_period: float, fmi_versions=(2, 3), out_dir=None) -> dict:
    """Build ``NARX_<name>`` (Co-Simulation) for each FMI version; returns ``{"NARX_<name>_fmi<v>": Path}``."""
    return build_fmus(narx_model(model, name, sample_period), fmi_versions, out_dir)
