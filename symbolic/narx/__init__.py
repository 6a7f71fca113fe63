"""NARX networks, pure: the regressor layout (eqs. (7)-(8)), the model-dict schema, and the trained network as
casadi Functions (eq. (5))."""

from symbolic.narx.network import (narx_dimensions, narx_online_stream_function, narx_online_update_function,
                                   narx_regressor_function, narx_state_names, narx_step_function)
from symbolic.narx.regressors import RegressorSpec, as_channel_ints
from symbolic.narx.schema import MODEL_FORMAT, MODEL_VERSION, ModelSchemaError, validate

__all__ = ["RegressorSpec", "as_channel_ints", "narx_regressor_function", "narx_step_function",
           "narx_online_update_function", "narx_online_stream_function", "narx_state_names", "narx_dimensions",
           "MODEL_FORMAT", "MODEL_VERSION", "ModelSchemaError", "validate"]
