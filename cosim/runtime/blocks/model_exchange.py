"""Model-exchange FMU blocks: FMI 2.0 / 3.0 ME FMUs integrated by the master's integrator."""

from __future__ import annotations

import ctypes
from collections.abc import Mapping, Sequence

import numpy as np

from cosim.runtime.blocks.base import FMUCallError, Status
from cosim.runtime.blocks.fmi import _FMUBase
from cosim.runtime.integrators import rk4

__all__ = ["ModelExchangeBlock"]


class ModelExchangeBlock(_FMUBase):
    """An FMI 2.0 or 3.0 model-exchange FMU integrated by fixed-step RK4.

    Parameters
    ----------
    path : path-like
    name : str, optional
    ports, parameters, rate
        As for :class:`FMUBlock`.
    substeps : int
        RK4 steps per block step.

    Notes
    -----
    State events and time events are not handled: an FMU that declares event indicators is
    refused at construction. Rollback copies the continuous state vector.
    """

    can_rollback = True

    def __init__(self, path, name: str | None = None, *, ports: Mapping[str, Sequence[str]] | None = None,
                 parameters: Mapping[str, float] | None = None, rate: int = 1, substeps: int = 1):
        super().__init__(path, name, ports, parameters, rate, "me")
        self.can_rollback = True
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"block {self.name!r}: substeps must be an integer >= 1, got {substeps!r}")
        self.substeps = substeps
        md = self.model_description
        if md.numberOfEventIndicators:
            raise ValueError(f"block {self.name!r}: model-exchange FMU {md.modelName} declares "
                             f"{md.numberOfEventIndicators} event indicators; events are not supported, "
                             "use its co-simulation interface (FMUBlock)")
        self.n_x = len(md.derivatives)
        self._x_c = (ctypes.c_double * max(self.n_x, 1))()
        self._dx_c = (ctypes.c_double * max(self.n_x, 1))()
        self._x = np.ctypeslib.as_array(self._x_c)[: self.n_x]
        self._dx = np.ctypeslib.as_array(self._dx_c)[: self.n_x]
        self._saved = np.zeros(self.n_x)

    def setup(self, t0, h, n_steps):
        from fmpy.fmi2 import FMU2Model
        from fmpy.fmi3 import FMU3Model

        self._reset_inputs()
        calls = self.calls
        fmu = self._open({2: FMU2Model, 3: FMU3Model}[self.fmi_version])
        fn = fmu._functions
        self._instantiate(fmu)
        self._bind_io()
        self._set_time = fn[calls.name("SetTime")]
        self._set_x = fn[calls.name("SetContinuousStates")]
        self._get_dx = fn[calls.derivatives]
        self._completed = None if self.model_description.modelExchange.completedIntegratorStepNotNeeded \
            else fn[calls.name("CompletedIntegratorStep")]
        self._event_flags = (calls.boolean(), calls.boolean())
        self._set_parameters()
        calls.enter_initialization(fn, self._check, self._c, t0)
        self._initialized = True
        self._set_inputs()
        call = calls.name("ExitInitializationMode")
        self._check(call, fn[call](self._c))
        update = calls.update_discrete_states(fn, self._check, self._c)
        while update.again and not update.terminate:
            update = calls.update_discrete_states(fn, self._check, self._c)
        call = calls.name("EnterContinuousTimeMode")
        self._check(call, fn[call](self._c))
        if self.n_x:
            call = calls.name("GetContinuousStates")
            self._check(call, fn[call](self._c, self._x_c, self.n_x))
        self._get_outputs()

    def _deriv(self, t, x):
        self._check("SetTime", self._set_time(self._c, t))
        self._x[:] = x
        self._check("SetContinuousStates", self._set_x(self._c, self._x_c, self.n_x))
        self._check("GetDerivatives", self._get_dx(self._c, self._dx_c, self.n_x))
        return self._dx.copy()

    def step(self, t, h):
        self._set_inputs()
        if self.n_x:
            n = self.substeps
            dt = h / n
            x = self._x.copy()
            for j in range(n):
                x = rk4(self._deriv, t + j * dt, x, dt)
                self._x[:] = x
                self._check("SetTime", self._set_time(self._c, t + (j + 1) * dt))
                self._check("SetContinuousStates", self._set_x(self._c, self._x_c, self.n_x))
                self._completed_step(t + (j + 1) * dt)
        else:
            self._check("SetTime", self._set_time(self._c, t + h))
            self._completed_step(t + h)
        self._get_outputs()
        return Status.OK

    def _completed_step(self, t):
        """fmiCompletedIntegratorStep after an accepted integrator step, unless the FMU declares it not needed."""
        if self._completed is None:
            return
        event, terminate = self._event_flags
        call = self.calls.name("CompletedIntegratorStep")
        # the block restores x itself (SetContinuousStates), never an FMU state: no SetFMUstate follows
        self._check(call, self._completed(self._c, self.calls.boolean(True), ctypes.byref(event),
                                          ctypes.byref(terminate)))
        if terminate.value:
            raise FMUCallError(self.name, call, Status.ERROR, f"the FMU asked to terminate the simulation at "
                                                             f"t = {t:.6g} s")
        if event.value:
            raise FMUCallError(self.name, call, Status.ERROR, f"the FMU asks for event mode at t = {t:.6g} s; "
                                                             "model-exchange FMUs with events are not supported")

    def save(self):
        self._saved = self._x.copy()

    def restore(self):
        self._x[:] = self._saved
        if self.n_x:
            self._check("SetContinuousStates", self._set_x(self._c, self._x_c, self.n_x))
        self._get_outputs()
