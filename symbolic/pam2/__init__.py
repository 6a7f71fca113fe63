"""The 2-axis pneumatic-artificial-muscle arm of seed 001: parameters (TOML), the model as casadi Functions, :class:`PAMArm`."""

from symbolic.pam2.model import (
    INPUT_NAMES,
    INPUT_UNITS,
    OUTPUT_NAMES,
    OUTPUT_UNITS,
    PAMArm,
    PAMParameterError,
    PAMParameters,
    PAMSimulation,
    PARAMETER_KEYS,
    PARAMETER_MIN,
    PARAMETER_NAMES,
    PARAMETER_UNITS,
    STATE_NAMES,
    STATE_UNITS,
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
