"""Scenarios a-c of the 6-PGK robot: inverse-dynamics data, on-line identification, model-based control."""

from cosim.experiments.pgk6.scenarios import (ControlOptions, IdentificationOptions, inverse_dynamics_data,
                                              model_based_control, online_identification, pgk6_ports)

__all__ = ["inverse_dynamics_data", "online_identification", "model_based_control", "pgk6_ports", "ControlOptions",
           "IdentificationOptions"]
