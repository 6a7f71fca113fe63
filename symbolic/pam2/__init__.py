"""The 2-axis pneumatic-artificial-muscle arm of seed 001: parameters (TOML), casadi Functions, :class:`PAMArm`.

- :mod:`symbolic.pam2.parameters`: the schema, :class:`PAMParameters`, loading and validation;
- :mod:`symbolic.pam2.model`: the physics as named casadi Functions, and the sampled RK4 step;
- :mod:`symbolic.pam2.arm`: :class:`PAMArm` and :class:`PAMSimulation`.
"""

from symbolic.pam2.arm import PAMArm, PAMSimulation
from symbolic.pam2.model import INPUT_NAMES, INPUT_UNITS, OUTPUT_NAMES, OUTPUT_UNITS, STATE_NAMES, STATE_UNITS
from symbolic.pam2.parameters import (
    PARAMETER_KEYS,
    PARAMETER_MIN,
    PARAMETER_NAMES,
    PARAMETER_UNITS,
    PAMParameterError,
    PAMParameters,
    default_parameters_path,
    load_parameters,
)

__all__ = [
    "INPUT_NAMES",
    "INPUT_UNITS",
    "OUTPUT_NAMES",
    "OUTPUT_UNITS",
    "PAMArm",
    "PAMParameterError",
    "PAMParameters",
    "PAMSimulation",
    "PARAMETER_KEYS",
    "PARAMETER_MIN",
    "PARAMETER_NAMES",
    "PARAMETER_UNITS",
    "STATE_NAMES",
    "STATE_UNITS",
    "default_parameters_path",
    "load_parameters",
]
