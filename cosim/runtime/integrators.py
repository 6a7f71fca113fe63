"""Integrators of the runtime's continuous blocks: the one fixed-step RK4 and a variable-step, event-locating CVode.

:func:`rk4` is :func:`symbolic.integrators.rk4` (written once for casadi and numpy) with the
inputs held by the caller's closure; :class:`PythonBlock <cosim.runtime.blocks.PythonBlock>` and
:class:`ModelExchangeBlock <cosim.runtime.blocks.ModelExchangeBlock>` use it.

>>> import numpy as np
>>> x = rk4(lambda t, x: -2.0 * x, 0.0, np.array([1.0]), 0.5, substeps=50)
>>> bool(abs(x[0] - np.exp(-1.0)) < 1e-9)
True
"""

from __future__ import annotations

from symbolic.integrators import rk4

__all__ = ["rk4"]
