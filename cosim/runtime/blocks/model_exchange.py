"""Model-exchange FMU blocks: FMI 2.0 / 3.0 ME FMUs integrated by the master, following the spec's state machine.

One block step from ``t`` to ``t + h``:

1. inputs: continuous inputs are set in continuous-time mode; when a discrete input (or a
   tunable parameter) changed, the FMU enters event mode at ``t``, gets its new values and
   iterates its discrete states;
2. integration by CVODE (variable step, tolerances, zero crossings of the event indicators
   located by CVODE's root finding) or fixed-step RK4 (a sign change of an indicator at the end
   of an RK4 step is an event at that step's end), never past the FMU's next time event;
3. at a state event, a time event, or a step event (``completedIntegratorStep``), event mode:
   ``newDiscreteStates`` / ``updateDiscreteStates`` until stable, new continuous states when
   the FMU changed them, the integrator re-initialised; a terminate request ends the step there
   and the block returns :attr:`Status.TERMINATED`.
"""

from __future__ import annotations

import ctypes
from collections.abc import Mapping, Sequence

import numpy as np

from cosim.runtime.blocks.base import FMUCallError, Status
from cosim.runtime.blocks.fmi import _FMUBase
from cosim.runtime.integrators import CVode, rk4

__all__ = ["ModelExchangeBlock"]

_INTEGRATORS = ("rk4", "cvode")


class _Discarded(Exception):
    """An FMU call returned Discard inside the integration (a trial state outside the domain)."""


class ModelExchangeBlock(_FMUBase):
    """An FMI 2.0 or 3.0 model-exchange FMU with state, time and step events.

    Parameters
    ----------
    path : path-like
    name : str, optional
    ports, parameters, rate
        As for :class:`FMUBlock`.
    integrator : {"rk4", "cvode"}
        Fixed-step RK4 (``substeps`` steps per block step) or SUNDIALS CVODE (variable step,
        ``rtol`` / ``atol``, zero crossings located by its root finding).
    substeps : int
        RK4 steps per block step.
    rtol, atol : float
        CVODE's relative tolerance, and its absolute tolerance relative to the states' nominal
        values (``atol * nominal``).
    max_step : float, optional
        CVODE's largest internal step (s).

    Notes
    -----
    ``completedIntegratorStep`` is called after every RK4 step, and after every CVODE segment (to
    the end of the block step, to a time event or to a root), unless the FMU declares it not
    needed. An FMU call that returns Discard makes CVODE retry with a smaller step; with RK4 the
    block returns DISCARD with its state unchanged, so that the master's Discard retry
    (``System.run(discard_retries=...)``) applies. Rollback uses the FMU state when the FMU can
    get and set it, else the continuous states (an FMU without events or discrete states).
    """

    can_rollback = True

    def __init__(self, path, name: str | None = None, *, ports: Mapping[str, Sequence[str]] | None = None,
                 parameters: Mapping | None = None, rate: int = 1, integrator: str = "rk4", substeps: int = 1,
                 rtol: float = 1e-6, atol: float = 1e-10, max_step: float | None = None):
        super().__init__(path, name, ports, parameters, rate, "me")
        if integrator not in _INTEGRATORS:
            raise ValueError(f"block {self.name!r}: integrator must be one of {list(_INTEGRATORS)}, got {integrator!r}")
        if not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"block {self.name!r}: substeps must be an integer >= 1, got {substeps!r}")
        for key, val in (("rtol", rtol), ("atol", atol)):
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"block {self.name!r}: {key} must be a finite number > 0, got {val!r}")
        if max_step is not None and not (np.isfinite(max_step) and max_step > 0):
            raise ValueError(f"block {self.name!r}: max_step must be > 0 s, got {max_step!r}")
        self.integrator, self.substeps = integrator, substeps
        self.rtol, self.atol, self.max_step = float(rtol), float(atol), max_step
        md = self.model_description
        self.n_x = sum(self._sizes[d.variable.name] for d in md.derivatives)
        self.n_z = int(md.numberOfEventIndicators or 0)
        self._discrete_ports = self._discrete_inputs()
        self._state_kind = "fmu" if self._kind.canGetAndSetFMUstate else "x"
        self.can_rollback = self._state_kind == "fmu" or (self.n_z == 0 and not self._discrete_ports)
        self._x_c = (ctypes.c_double * max(self.n_x, 1))()
        self._dx_c = (ctypes.c_double * max(self.n_x, 1))()
        self._z_c = (ctypes.c_double * max(self.n_z, 1))()
        self._x = np.ctypeslib.as_array(self._x_c)[: self.n_x]
        self._dx = np.ctypeslib.as_array(self._dx_c)[: self.n_x]
        self._z = np.ctypeslib.as_array(self._z_c)[: self.n_z]
        self._saved = None
        self._fmu_state = ctypes.c_void_p()
        self._solver = None
        self.terminated_at: float | None = None
        self.terminate_reason = ""
        #: events handled in the last run, by kind
        self.events = {"state": 0, "time": 0, "step": 0, "input": 0}

    def _discrete_inputs(self):
        """Input ports that may only change in event mode (variability discrete, or not floating-point)."""
        out = []
        for port, members in self._io_vars["in"]:
            if port.family != "float" or any(v.variability == "discrete" for v, _ in members):
                out.append(port)
        return out

    # -- set-up ---------------------------------------------------------------------------------
    def setup(self, t0, h, n_steps):
        from fmpy.fmi2 import FMU2Model
        from fmpy.fmi3 import FMU3Model

        self._reset_inputs()
        self.terminated_at, self.terminate_reason = None, ""
        self.events = dict.fromkeys(self.events, 0)
        calls = self.calls
        fmu = self._open({2: FMU2Model, 3: FMU3Model}[self.fmi_version])
        fn = self._fn = fmu._functions
        self._instantiate(fmu)
        self._bind_io()
        self._set_time = fn[calls.name("SetTime")]
        self._set_x = fn[calls.name("SetContinuousStates")]
        self._get_x = fn[calls.name("GetContinuousStates")]
        self._get_dx = fn[calls.derivatives]
        self._get_z = fn[calls.name("GetEventIndicators")]
        needs = getattr(self._kind, "needsCompletedIntegratorStep", None)
        if needs is None:
            needs = not getattr(self._kind, "completedIntegratorStepNotNeeded", False)
        self._completed = fn[calls.name("CompletedIntegratorStep")] if needs else None
        self._event_flags = (calls.boolean(), calls.boolean())
        self._configure()
        self._set_parameters()
        calls.enter_initialization(fn, self._check, self._c, t0)
        self._initialized = True
        self._set_inputs()
        self._last_discrete = self._discrete_snapshot()
        call = calls.name("ExitInitializationMode")
        self._check(call, fn[call](self._c))
        self._pending_params = []
        # after initialisation the FMU is in event mode: settle its discrete states
        self._next_time = None
        if self._event_iteration(t0):
            raise FMUCallError(self.name, calls.update_discrete, Status.ERROR,
                               "the FMU asked to terminate during its initial event iteration")
        self._enter_continuous()
        self._read_states()
        self._t = t0
        self._new_solver(t0)
        self._get_outputs()

    def _nominals(self):
        if not self.n_x:
            return np.ones(0)
        nom = (ctypes.c_double * self.n_x)()
        call = self.calls.nominals
        self._check(call, self._fn[call](self._c, nom, self.n_x))
        return np.array(nom[:], dtype=float)

    def _new_solver(self, t):
        if self._solver is not None:
            self._solver.close()
            self._solver = None
        if self.integrator != "cvode":
            return
        self._solver = CVode(self._rhs, self._x.copy(), t, rtol=self.rtol, atol=self.atol * np.abs(self._nominals()),
                             indicators=(self.n_z, self._indicators) if self.n_z else None, max_step=self.max_step)

    # -- FMU calls of the continuous-time mode ---------------------------------------------------------
    def _call(self, name, status):
        """Status check inside the integration: a Discard rejects the trial point."""
        if status == Status.DISCARD:
            raise _Discarded(name)
        self._check(name, status)

    def _put_state(self, t, x):
        self._call("SetTime", self._set_time(self._c, t))
        if self.n_x:
            self._x[:] = x
            self._call("SetContinuousStates", self._set_x(self._c, self._x_c, self.n_x))

    def _rhs(self, t, x, dx):
        try:
            self._put_state(t, x)
            self._call("GetDerivatives", self._get_dx(self._c, self._dx_c, self.n_x))
        except _Discarded:
            return 1  # recoverable: CVODE tries a smaller step
        dx[:] = self._dx
        return 0

    def _deriv(self, t, x):
        self._put_state(t, x)
        self._call("GetDerivatives", self._get_dx(self._c, self._dx_c, self.n_x))
        return self._dx.copy()

    def _indicators(self, t, x, z):
        self._put_state(t, x)
        self._check("GetEventIndicators", self._get_z(self._c, self._z_c, self.n_z))
        z[:] = self._z

    def _read_states(self):
        if self.n_x:
            call = self.calls.name("GetContinuousStates")
            self._check(call, self._get_x(self._c, self._x_c, self.n_x))
        if self.n_z:
            self._check("GetEventIndicators", self._get_z(self._c, self._z_c, self.n_z))
        self._z_prev = self._z.copy()

    # -- event mode -----------------------------------------------------------------------------------
    def _enter_event_mode(self):
        call = self.calls.name("EnterEventMode")
        self._check(call, self._fn[call](self._c))

    def _enter_continuous(self):
        call = self.calls.name("EnterContinuousTimeMode")
        self._check(call, self._fn[call](self._c))

    def _event_iteration(self, t) -> bool:
        """Update the discrete states until stable; True when the FMU asks to terminate."""
        for _ in range(1000):
            update = self.calls.update_discrete_states(self._fn, self._check, self._c)
            self._next_time = update.next_time
            if update.terminate:
                self.terminated_at, self.terminate_reason = t, f"terminateSimulation in the event at t = {t:.9g} s"
                return True
            if not update.again:
                return False
        raise FMUCallError(self.name, self.calls.update_discrete, Status.ERROR,
                           f"the discrete states did not settle after 1000 event iterations at t = {t:.6g} s")

    def _handle_event(self, t, *, set_inputs=False) -> bool:
        """Event mode at ``t``: (new discrete inputs), event iteration, back to continuous time; True: terminate."""
        self._check("SetTime", self._set_time(self._c, t))
        self._enter_event_mode()
        if set_inputs:
            self._set_inputs()
            self._last_discrete = self._discrete_snapshot()
        if self._pending_params:
            self._put(self._pending_params)
            self._pending_params = []
        if self._event_iteration(t):
            return True
        self._enter_continuous()
        self._read_states()
        if self._solver is not None:
            self._solver.reset(t, self._x)
        return False

    def _discrete_snapshot(self):
        return [(self.in_buffer(p.name)[self.in_slices[p.name]]).tolist() for p in self._discrete_ports]

    def _apply_tunable(self, items) -> None:
        # tunable parameters change in event mode only: at the start of the next step
        self._pending_params.extend(items)

    # -- the step --------------------------------------------------------------------------------------
    def step(self, t, h):
        end = t + h
        try:
            if self._discrete_snapshot() != self._last_discrete or self._pending_params:
                self.events["input"] += 1
                if self._handle_event(t, set_inputs=True):
                    return self._terminated()
            self._set_continuous_inputs()
            t_now = t
            x0 = self._x.copy()
            while end - t_now > 1e-12 * max(1.0, abs(end)):
                t_stop = end
                if self._next_time is not None and t_now < self._next_time < end - 1e-12 * max(1.0, abs(end)):
                    t_stop = self._next_time
                if self.integrator == "cvode":
                    t_now, state_event = self._cvode_segment(t_stop)
                    step_event = self._completed_step()
                else:
                    t_now, state_event, step_event = self._rk4_segment(t_now, t_stop, h)
                time_event = self._next_time is not None and t_now >= self._next_time - 1e-12 * max(1.0, abs(t_now))
                if step_event is None:  # completedIntegratorStep asked to terminate
                    self.terminated_at, self.terminate_reason = t_now, "terminateSimulation in completedIntegratorStep"
                    return self._terminated()
                if state_event or time_event or step_event:
                    for kind, flag in (("state", state_event), ("time", time_event), ("step", step_event)):
                        self.events[kind] += bool(flag)
                    if self._handle_event(t_now):
                        return self._terminated()
        except _Discarded:
            self._x[:] = x0
            self._put_state(t, x0)
            return Status.DISCARD
        self._t = end
        self._get_outputs()
        return Status.OK

    def _terminated(self):
        self._get_outputs()
        return Status.TERMINATED

    def _bind_io(self):
        super()._bind_io()
        from cosim.runtime.blocks.fmi import _Channel

        # the continuous inputs (floating-point, variability continuous) may be set in continuous-time
        # mode; the discrete ones only in event mode (by _set_inputs, which sets every input)
        members, positions = [], []
        for port, vs in self._io_vars["in"]:
            if port not in self._discrete_ports and port.type in ("Real", "Float64"):
                members.extend(vs)
                positions.extend(range(self.in_slices[port.name].start, self.in_slices[port.name].stop))
        real = self.calls.types["Real" if self.fmi_version == 2 else "Float64"]
        self._continuous_in = _Channel(self.calls, real, members, self.u, positions, self._c, self._fmu._functions,
                                       setter=True) if members else None
        self._other_continuous = [ch for ch in self._in_channels
                                  if ch.vt.kind == "float" and all(not self._is_discrete_vr(v) for v in ch.vr)]

    def _is_discrete_vr(self, vr):
        return any(v.valueReference == vr for p in self._discrete_ports for v, _ in
                   next(vs for q, vs in self._io_vars["in"] if q is p))

    def _set_continuous_inputs(self):
        if self._continuous_in is not None:
            st = self._continuous_in.put()
            if st > 1:
                self._check(self._continuous_in.name, st)
        for ch in self._other_continuous:
            st = ch.put()
            if st > 1:
                self._check(ch.name, st)

    def _cvode_segment(self, t_stop):
        t_now, x, roots = self._solver.advance(t_stop)
        self._put_state(t_now, x)
        return t_now, bool(np.any(roots))

    def _rk4_segment(self, t0, t_stop, h):
        """RK4 steps of ``h / substeps`` from ``t0`` to ``t_stop`` (shorter last step); stop after a step whose end
        shows a sign change of an indicator or a step event."""
        dt = h / self.substeps
        n = max(1, int(np.ceil((t_stop - t0) / dt - 1e-9)))
        x = self._x.copy()
        for j in range(n):
            tj, tn = t0 + j * dt, (t_stop if j == n - 1 else t0 + (j + 1) * dt)
            if self.n_x:
                x = rk4(self._deriv, tj, x, tn - tj)
            self._put_state(tn, x)
            step_event = self._completed_step()
            if step_event is None:
                return tn, False, None
            state_event = False
            if self.n_z:
                self._check("GetEventIndicators", self._get_z(self._c, self._z_c, self.n_z))
                state_event = bool(np.any((self._z_prev > 0) != (self._z > 0)))
                self._z_prev = self._z.copy()
            if state_event or step_event:
                return tn, state_event, step_event
        return t_stop, False, False

    def _completed_step(self):
        """fmiCompletedIntegratorStep unless not needed: the step-event flag, or None for a terminate request."""
        if self._completed is None:
            return False
        event, terminate = self._event_flags
        call = self.calls.name("CompletedIntegratorStep")
        # the block never sets an FMU state back to before this point during the step
        self._check(call, self._completed(self._c, self.calls.boolean(True), ctypes.byref(event),
                                          ctypes.byref(terminate)))
        if terminate.value:
            return None
        return bool(event.value)

    def evaluate(self, t):
        # continuous inputs may be set in continuous-time mode; discrete ones wait for event mode
        self._set_continuous_inputs()
        self._get_outputs()

    # -- rollback --------------------------------------------------------------------------------------
    def save(self):
        if self._state_kind == "fmu":
            call = self.calls.get_state
            self._check(call, self._fn[call](self._c, ctypes.byref(self._fmu_state)))
        else:
            if not self.can_rollback:
                super().save()
        self._saved = (self._x.copy(), self._t, self._next_time, self._last_discrete)

    def restore(self):
        if self._saved is None:
            raise FMUCallError(self.name, "restore", Status.ERROR, "no saved state")
        x, t, self._next_time, self._last_discrete = self._saved
        if self._state_kind == "fmu":
            call = self.calls.set_state
            self._check(call, self._fn[call](self._c, self._fmu_state))
            self._read_states()
        else:
            self._x[:] = x
            if self.n_x:
                self._check("SetContinuousStates", self._set_x(self._c, self._x_c, self.n_x))
        self._t = t
        if self._solver is not None:
            self._solver.reset(t, self._x)
        self._get_outputs()

    def close(self):
        if self._solver is not None:
            self._solver.close()
            self._solver = None
        if self._fmu is not None and self._fmu_state.value and not self._fatal:
            try:
                self._fmu._functions[self.calls.free_state](self._c, ctypes.byref(self._fmu_state))
            except Exception:
                pass
        self._fmu_state = ctypes.c_void_p()
        super().close()

