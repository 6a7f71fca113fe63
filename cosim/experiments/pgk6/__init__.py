"""Scenarios a-c of the 6-PGK robot, one module each, on the one wiring of the 6-PGK FMUs (:mod:`~cosim.experiments.pgk6.wiring`).

- :mod:`~cosim.experiments.pgk6.inverse_dynamics_data` (a): the paper's trajectories through the inverse-dynamics FMU;
- :mod:`~cosim.experiments.pgk6.online_identification` (b): the on-line identifier learning in the PD loop;
- :mod:`~cosim.experiments.pgk6.model_based_control` (c): PD, computed torque, NARX and hybrid feedforward compared;
- :mod:`~cosim.experiments.pgk6.excitation`: the identification-grade excitation (``cosim model excitation``).

:mod:`~cosim.experiments.pgk6.model_info` holds what ``cosim model info`` reports about a parameter set.

Each writes CSV, PNG plots and ``summary.json`` / ``summary.md`` into ``out/<scenario>/`` by
default, all or nothing, and shows a tqdm progress bar.
"""

from cosim.experiments.pgk6.inverse_dynamics_data import inverse_dynamics_data
from cosim.experiments.pgk6.excitation import ExcitationOptions, write_excitation
from cosim.experiments.pgk6.model_based_control import (CONTROLLERS, VARIANTS, ControlOptions, ModelOptions,
                                                        model_based_control)
from cosim.experiments.pgk6.online_identification import IdentificationOptions, online_identification
from cosim.experiments.pgk6.wiring import pgk6_ports

__all__ = ["inverse_dynamics_data", "online_identification", "model_based_control", "pgk6_ports", "ControlOptions",
           "ModelOptions", "IdentificationOptions", "ExcitationOptions", "write_excitation", "CONTROLLERS", "VARIANTS"]
