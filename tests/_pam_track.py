"""A plain Python loop of the PAM arm under feedforward and PID, the reference for scenario d's co-simulation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cosim.control.pid import PIDGains, pid_step


@dataclass(frozen=True)
class TrackingResult:
    """A tracking run: ``y[k]`` [rad] measured at ``t[k]``, ``u[k]`` [V] applied after it, and the
    RMS angle error per joint [rad]."""

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    rms: np.ndarray


def track(arm, reference, *, u_ff=None, gains: PIDGains | None, substeps: int = 20) -> TrackingResult:
    """Run the arm along ``reference`` with feedforward ``u_ff`` (N, 2) [V] (None: 5 V), PID
    feedback ``gains`` (None: open loop), or both, sample by sample with the arm's own RK4 step.
    The voltage is clipped to the valve range; the integrator stops while a joint is saturated."""
    n = len(reference.t)
    h = reference.dt
    ff = np.full((n, 2), 5.0) if u_ff is None else arm.check_voltages(u_ff, "u_ff")
    if ff.shape != (n, 2):
        raise ValueError(f"u_ff must have shape ({n}, 2) like the reference, got {ff.shape}")
    lo, hi = arm.voltage_range
    step = arm.step_function(substeps)
    out = arm.functions["outputs"]
    p = arm.parameter_vector
    x = arm.rest_state()
    integral = np.zeros(2)
    e_prev = np.zeros(2)
    ys, us = np.empty((n, 2)), np.empty((n, 2))
    for k in range(n):
        y = np.asarray(out(x, ff[k], p)).ravel()[:2]
        e = reference.y_ref[k, :2] - y
        u, integral = pid_step(ff[k], e, e_prev, integral, gains, h, (lo, hi), first=(k == 0))
        e_prev = e
        ys[k], us[k] = y, u
        x = np.asarray(step(x, u, p, h)).ravel()
    rms = np.sqrt(np.mean((ys - reference.y_ref[:, :2]) ** 2, axis=0))
    return TrackingResult(t=reference.t.copy(), y=ys, u=us, rms=rms)
