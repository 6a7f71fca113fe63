"""Model-exchange FMU blocks: FMI 2.0 / 3.0 ME FMUs integrated by the master's integrator."""

from __future__ import annotations

import ctypes
from collections.abc import Mapping, Sequence

import numpy as np

from cosim.runtime.blocks.base import FMUCallError, Status
from cosim.runtime.blocks.fmi import _FMUBase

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
        from fmpy.fmi2 import FMU2Model, fmi2EventInfo
        from fmpy.fmi3 import FMU3Model

        self._reset_inputs()
        v2 = self.fmi_version == 2
        fmu = self._open(FMU2Model if v2 else FMU3Model)
        fn = fmu._functions
        self._instantiate(fmu)
        self._c = fmu.component
        p = "fmi2" if v2 else "fmi3"
        self._set = fn["fmi2SetReal" if v2 else "fmi3SetFloat64"]
        self._get = fn["fmi2GetReal" if v2 else "fmi3GetFloat64"]
        self._set_time = fn[p + "SetTime"]
        self._set_x = fn[p + "SetContinuousStates"]
        self._get_dx = fn[p + "GetDerivatives" if v2 else "fmi3GetContinuousStateDerivatives"]
        self._completed = None if self.model_description.modelExchange.completedIntegratorStepNotNeeded \
            else fn[p + "CompletedIntegratorStep"]
        self._event_flags = (ctypes.c_int(), ctypes.c_int()) if v2 else (ctypes.c_bool(), ctypes.c_bool())
        if v2:
            self._check("fmi2SetupExperiment", fn["fmi2SetupExperiment"](self._c, 0, 0.0, t0, 0, 0.0))
        self._set_parameters()
        if v2:
            self._check("fmi2EnterInitializationMode", fn["fmi2EnterInitializationMode"](self._c))
        else:
            self._check("fmi3EnterInitializationMode",
                        fn["fmi3EnterInitializationMode"](self._c, False, 0.0, t0, False, 0.0))
        self._initialized = True
        self._set_inputs()
        self._check(p + "ExitInitializationMode", fn[p + "ExitInitializationMode"](self._c))
        if v2:
            info = fmi2EventInfo()
            info.newDiscreteStatesNeeded = 1
            while info.newDiscreteStatesNeeded and not info.terminateSimulation:
                self._check("fmi2NewDiscreteStates", fn["fmi2NewDiscreteStates"](self._c, ctypes.byref(info)))
            self._check("fmi2EnterContinuousTimeMode", fn["fmi2EnterContinuousTimeMode"](self._c))
        else:
            flags = [ctypes.c_bool() for _ in range(5)]
            nxt = ctypes.c_double()
            flags[0].value = True
            while flags[0].value:
                self._check("fmi3UpdateDiscreteStates", fn["fmi3UpdateDiscreteStates"](
                    self._c, *[ctypes.byref(f) for f in flags], ctypes.byref(nxt)))
            self._check("fmi3EnterContinuousTimeMode", fn["fmi3EnterContinuousTimeMode"](self._c))
        if self.n_x:
            call = p + "GetContinuousStates"
            self._check(call, fn[call](self._c, self._x_c, self.n_x))
        self._get_outputs()

    def _set_inputs(self):
        if self.n_u:
            args = (self._c, self._in_vr_c, self.n_u, self._u_c) + (() if self.fmi_version == 2 else (self.n_u,))
            self._check("SetReal", self._set(*args))

    def _get_outputs(self):
        if self.n_y:
            args = (self._c, self._out_vr_c, self.n_y, self._y_c) + (() if self.fmi_version == 2 else (self.n_y,))
            self._check("GetReal", self._get(*args))

    def _deriv(self, t, x):
        self._check("SetTime", self._set_time(self._c, t))
        self._x[:] = x
        self._check("SetContinuousStates", self._set_x(self._c, self._x_c, self.n_x))
        self._check("GetDerivatives", self._get_dx(self._c, self._dx_c, self.n_x))
        return self._dx.copy()

    def evaluate(self, t):
        self._set_inputs()
        self._get_outputs()

    def step(self, t, h):
        self._set_inputs()
        if self.n_x:
            x = self._x.copy()
            n = self.substeps
            dt = h / n
            for j in range(n):
                tj = t + j * dt
                k1 = self._deriv(tj, x)
                k2 = self._deriv(tj + 0.5 * dt, x + 0.5 * dt * k1)
                k3 = self._deriv(tj + 0.5 * dt, x + 0.5 * dt * k2)
                k4 = self._deriv(tj + dt, x + dt * k3)
                x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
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
        call = "fmi2CompletedIntegratorStep" if self.fmi_version == 2 else "fmi3CompletedIntegratorStep"
        # the block restores x itself (SetContinuousStates), never an FMU state: no SetFMUstate follows
        self._check(call, self._completed(self._c, 1 if self.fmi_version == 2 else True,
                                          ctypes.byref(event), ctypes.byref(terminate)))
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
