"""The papers' experiments as co-simulation scenarios: the 6-PGK (a-c, :mod:`cosim.experiments.pgk6`) and the PAM arm (d, :mod:`cosim.experiments.pam`)."""

from __future__ import annotations

from cosim.experiments.pam.scenario import pam_feedforward
from cosim.experiments.pam.scenario import wiring as _wiring_d
from cosim.experiments.pgk6 import inverse_dynamics_data, model_based_control, online_identification
from cosim.experiments.pgk6.inverse_dynamics_data import wiring as _wiring_a
from cosim.experiments.pgk6.model_based_control import wiring as _wiring_c
from cosim.experiments.pgk6.online_identification import wiring as _wiring_b
from cosim.experiments.pgk6.robustness import robustness_sweep

__all__ = ["SCENARIOS", "run_scenario", "scenario_wiring"]

#: Scenario name -> the function that runs it (``f(out=None, **options) -> summary dict``).
_FUNCTIONS = {
    "inverse-dynamics-data": inverse_dynamics_data,
    "online-identification": online_identification,
    "model-based-control": model_based_control,
    "robustness": robustness_sweep,
    "pam-feedforward": pam_feedforward,
}
SCENARIOS = tuple(_FUNCTIONS)
#: Scenario name -> the function that builds the system of its (first) run without running it.
_WIRINGS = {"inverse-dynamics-data": _wiring_a, "online-identification": _wiring_b,
            "model-based-control": _wiring_c, "pam-feedforward": _wiring_d}


def run_scenario(name: str, out=None, **options) -> dict:
    """Run a scenario by name (one of :data:`SCENARIOS`); keywords go to its function."""
    if name not in _FUNCTIONS:
        raise ValueError(f"unknown scenario {name!r}; scenarios are {list(SCENARIOS)}")
    return _FUNCTIONS[name](out, **options)


def scenario_wiring(name: str, **options):
    """The wiring of a scenario by name: ``(system, t_end, h)`` of its first run (s), built, not run."""
    if name not in _WIRINGS:
        raise ValueError(f"unknown scenario {name!r}; scenarios are {list(SCENARIOS)}")
    return _WIRINGS[name](**options)
