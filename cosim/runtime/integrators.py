"""Integrators of the runtime's continuous blocks: the one fixed-step RK4 and SUNDIALS CVode with root finding.

:func:`rk4` is :func:`symbolic.integrators.rk4` (written once for casadi and numpy) with the
inputs held by the caller's closure; :class:`PythonBlock <cosim.runtime.blocks.PythonBlock>` and
:class:`ModelExchangeBlock <cosim.runtime.blocks.ModelExchangeBlock>` use it.

:class:`CVode` is the variable-step integrator: SUNDIALS CVODE (BDF, dense Newton, relative and
absolute tolerances) through the ctypes binding that fmpy maintains and ships
(``fmpy.sundials``), with CVODE's own root finding locating the zero crossings of event
indicators. A callback that raises is reported to CVODE as a failure and raised again once
CVODE returns, never lost in the C stack; a callback returning 1 asks CVODE to retry with a
smaller step (an FMU's Discard of a trial state).

>>> import numpy as np
>>> x = rk4(lambda t, x: -2.0 * x, 0.0, np.array([1.0]), 0.5, substeps=50)
>>> bool(abs(x[0] - np.exp(-1.0)) < 1e-9)
True
>>> ode = CVode(lambda t, x, dx: dx.__setitem__(0, -x[0]), np.array([1.0]), 0.0, rtol=1e-10, atol=1e-12,
...             indicators=(1, lambda t, x, z: z.__setitem__(0, x[0] - 0.5)))
>>> t, x, roots = ode.advance(2.0)
>>> round(t, 8), bool(roots[0])          # x(t) = exp(-t) crosses 0.5 at t = ln 2
(0.69314718, True)
>>> ode.close()
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable

import numpy as np

from symbolic.integrators import rk4

__all__ = ["rk4", "CVode", "CVodeError"]


class CVodeError(RuntimeError):
    """CVODE failed (too much work, error test or convergence failures); the message has its code and reason."""


class CVode:
    """SUNDIALS CVODE (BDF) on ``x' = f(t, x)`` with optional event indicators ``z(t, x)``.

    Parameters
    ----------
    rhs : callable
        ``rhs(t, x, dx) -> None or int``: write ``dx/dt`` into ``dx`` (numpy views of CVODE's
        vectors); return 1 to reject the trial point, so that CVODE retries with a smaller step.
    x0 : array_like
        Initial state; a model without states is integrated as one dummy state ``x' = 0``.
    t0 : float
        Initial time (s).
    rtol, atol : float or array_like
        Relative and absolute tolerances.
    indicators : (int, callable), optional
        ``(n_z, g)`` with ``g(t, x, z) -> None`` writing the event indicators into ``z``.
    max_step : float, optional
        Upper bound of the internal step (s).
    max_steps : int
        Internal steps allowed per :meth:`advance`.
    """

    def __init__(self, rhs: Callable, x0, t0: float, *, rtol: float = 1e-6, atol=1e-10,
                 indicators: tuple[int, Callable] | None = None, max_step: float | None = None,
                 max_steps: int = 100000):
        from fmpy.sundials import cvode, cvode_ls, nvector_serial as nv, sundials_context as ctx, sunlinsol_dense
        from fmpy.sundials import sunmatrix_dense
        from fmpy.sundials.libraries import sundials_core, sundials_cvode

        self._cv, self._nv = cvode, nv
        x0 = np.atleast_1d(np.asarray(x0, dtype=float))
        self.dummy = x0.size == 0
        self.n = 1 if self.dummy else x0.size
        self.n_z, self._g = indicators if indicators is not None else (0, None)
        self._rhs = rhs
        self._error: BaseException | None = None
        self._sunctx = ctx.SUNContext()
        self._ok(ctx.SUNContext_Create(ctx.SUN_COMM_NULL, ctypes.byref(self._sunctx)), "SUNContext_Create")
        self._y = nv.N_VNew_Serial(self.n, self._sunctx)
        self._abstol = nv.N_VNew_Serial(self.n, self._sunctx)
        self.x = np.ctypeslib.as_array(nv.NV_DATA_S(self._y), (self.n,))
        self.x[:] = 0.0 if self.dummy else x0
        tol = np.ctypeslib.as_array(nv.NV_DATA_S(self._abstol), (self.n,))
        tol[:] = 1.0 if self.dummy else np.broadcast_to(np.asarray(atol, dtype=float), (self.n,))
        self._mem = cvode.CVodeCreate(cvode.CV_BDF, self._sunctx)
        # the callbacks are kept on the instance: CVODE holds raw pointers to them
        self._f = cvode.CVRhsFn(self._f_c)
        self._gc = cvode.CVRootFn(self._g_c)
        self._ok(cvode.CVodeInit(self._mem, self._f, float(t0), self._y), "CVodeInit")
        self._ok(cvode.CVodeSVtolerances(self._mem, float(rtol), self._abstol), "CVodeSVtolerances")
        if self.n_z:
            self._ok(cvode.CVodeRootInit(self._mem, int(self.n_z), self._gc), "CVodeRootInit")
            self._ok(cvode.CVodeSetNoInactiveRootWarn(self._mem), "CVodeSetNoInactiveRootWarn")
        self._A = sunmatrix_dense.SUNDenseMatrix(self.n, self.n, self._sunctx)
        self._LS = sunlinsol_dense.SUNLinSol_Dense(self._y, self._A, self._sunctx)
        self._ok(cvode_ls.CVodeSetLinearSolver(self._mem, self._LS, self._A), "CVodeSetLinearSolver")
        if max_step is not None:
            self._ok(cvode.CVodeSetMaxStep(self._mem, float(max_step)), "CVodeSetMaxStep")
        self._ok(cvode.CVodeSetMaxNumSteps(self._mem, int(max_steps)), "CVodeSetMaxNumSteps")
        # not bound by fmpy: the stop time (never integrate past a time event) and the cleanup calls
        self._set_stop = sundials_cvode.CVodeSetStopTime
        self._set_stop.argtypes, self._set_stop.restype = [ctypes.c_void_p, ctypes.c_double], ctypes.c_int
        self._free_calls = (sundials_core, nv)
        self._t = ctypes.c_double(float(t0))
        self._roots = (ctypes.c_int * max(self.n_z, 1))()

    def _ok(self, flag, call):
        if flag is not None and flag < 0:
            raise CVodeError(f"{call} returned {flag}")

    def _f_c(self, t, y, ydot, user_data):
        try:
            dx = np.ctypeslib.as_array(self._nv.NV_DATA_S(ydot), (self.n,))
            if self.dummy:
                dx[:] = 0.0
                return 0
            x = np.ctypeslib.as_array(self._nv.NV_DATA_S(y), (self.n,))
            return int(self._rhs(t, x, dx) or 0)
        except BaseException as exc:  # an exception cannot cross the C stack: stop CVODE, raise it after
            self._error = exc
            return -1

    def _g_c(self, t, y, gout, user_data):
        try:
            z = np.ctypeslib.as_array(gout, (self.n_z,))
            x = np.ctypeslib.as_array(self._nv.NV_DATA_S(y), (self.n,))
            self._g(t, x[:0] if self.dummy else x, z)
            return 0
        except BaseException as exc:
            self._error = exc
            return -1

    def advance(self, t_stop: float):
        """Integrate towards ``t_stop``, never past it; stop earlier at the first root.

        Returns
        -------
        t : float
            The time reached (s): ``t_stop``, or the root's time.
        x : numpy.ndarray
            The state at ``t`` (a view of CVODE's vector; copy it to keep it).
        roots : numpy.ndarray of int
            Per indicator, +1 / -1 where a zero crossing upwards / downwards was found, else 0.
        """
        self._error = None
        self._ok(self._set_stop(self._mem, float(t_stop)), "CVodeSetStopTime")
        flag = self._cv.CVode(self._mem, float(t_stop), self._y, ctypes.byref(self._t), self._cv.CV_NORMAL)
        if self._error is not None:
            exc, self._error = self._error, None
            raise exc
        if flag < 0:
            raise CVodeError(f"CVode returned {flag} at t = {self._t.value:.9g} s (e.g. -1: too much work, -3: error "
                             "test failures, -4: convergence failures, -10: repeated recoverable right-hand side "
                             "errors)")
        roots = np.zeros(self.n_z, dtype=int)
        if flag == self._cv.CV_ROOT_RETURN:
            self._ok(self._cv.CVodeGetRootInfo(self._mem, self._roots), "CVodeGetRootInfo")
            roots[:] = self._roots[: self.n_z]
        return float(self._t.value), (self.x[:0] if self.dummy else self.x), roots

    def reset(self, t: float, x) -> None:
        """Restart at ``(t, x)`` after an event (CVODE forgets its history)."""
        if not self.dummy:
            self.x[:] = x
        self._ok(self._cv.CVodeReInit(self._mem, float(t), self._y), "CVodeReInit")

    def close(self) -> None:
        """Free CVODE's memory (safe to call more than once)."""
        if getattr(self, "_mem", None) is None:
            return
        core, nv = self._free_calls
        self._cv.CVodeFree(ctypes.byref(ctypes.c_void_p(self._mem)))
        self._mem = None
        for name, lib, arg in (("SUNLinSolFree", core, self._LS), ("SUNMatDestroy", core, self._A)):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.argtypes, fn.restype = [ctypes.c_void_p], ctypes.c_int
                fn(arg)
        nv.N_VDestroy_Serial(self._y)
        nv.N_VDestroy_Serial(self._abstol)
        free_ctx = getattr(core, "SUNContext_Free", None)
        if free_ctx is not None:
            free_ctx.argtypes, free_ctx.restype = [ctypes.POINTER(ctypes.c_void_p)], ctypes.c_int
            free_ctx(ctypes.byref(ctypes.c_void_p(self._sunctx.value if hasattr(self._sunctx, "value")
                                                   else self._sunctx)))

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
