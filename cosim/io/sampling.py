"""The sample period of a time column: checked for uniform steps and rounded to the resolution of the data.

A time column written as ``t = t0 + k h`` in floating point and read back gives steps such as
0.009999999999999787 s; :func:`sample_period` returns 0.01 s, the shortest decimal that
regenerates every time stamp to the resolution the column was written with. A column whose steps
differ (a dropped or repeated sample, a clock jump) is an error that names the sample.

>>> import numpy as np
>>> t = np.arange(6001) * 0.01                       # 60 s at 10 ms, as a CSV gives it back
>>> float(np.diff(t)[-1]), sample_period(t)
(0.00999999999999801, 0.01)
>>> sample_period(np.array([0.0, 0.1, 0.2, 0.4, 0.5]), name="time")
Traceback (most recent call last):
...
ValueError: time column 'time' is not uniformly sampled: the step from sample 2 (t = 0.2 s) to sample 3 (t = 0.4 s) is 0.2 s, the column's sample period is 0.1 s (steps may differ from it by 1e-06 of it)
"""

from __future__ import annotations

import numpy as np

__all__ = ["sample_period"]

_MAX_SCALE = 1e9  # t * 10^d must stay far below 2^53 for the decimal-resolution test to mean anything


def _decimal_quantum(t: np.ndarray) -> float:
    """The coarsest ``10^-d`` (d = 0, 1, ...) on whose grid every time stamp lies, or 0 if there is none."""
    top = float(np.max(np.abs(t)))
    d = 0
    while top * 10.0 ** d <= _MAX_SCALE:
        scaled = t * 10.0 ** d
        if np.max(np.abs(scaled - np.round(scaled))) <= 1e-6:
            return 10.0 ** -d
        d += 1
    return 0.0


def sample_period(t, *, name: str = "t", rtol: float = 1e-6) -> float:
    """The uniform step [s] of the time column ``t``, rounded to the data's resolution.

    Parameters
    ----------
    t : array_like, shape (N,)
        Time stamps [s], N >= 2, finite and strictly increasing.
    name : str
        The column's name, for the messages.
    rtol : float
        How far a single step may differ from the sample period, relative to it (beyond the
        floating-point spacing of the time stamps).

    Returns
    -------
    float
        ``h`` with the fewest significant digits such that ``t[0] + k h`` reproduces every
        ``t[k]`` to the resolution of the column: the decimal grid its values lie on (half a
        step of that grid), or else their floating-point spacing; ``(t[-1] - t[0]) / (N - 1)``
        when no shorter decimal does.

    Raises
    ------
    ValueError
        Fewer than two samples, a NaN/inf, a step that is not positive, or a step that differs
        from the median step by more than ``rtol`` of it; the message names the column and the
        sample.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"time column {name!r} needs at least two samples to give a sample period, got shape "
                         f"{t.shape}")
    bad = ~np.isfinite(t)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"time column {name!r} has a NaN/inf at sample {k}")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise ValueError(f"time column {name!r} is not strictly increasing: sample {k} (t = {t[k]:.10g} s) to "
                         f"sample {k + 1} (t = {t[k + 1]:.10g} s)")
    h_med = float(np.median(steps))
    spacing = 8.0 * float(np.spacing(np.max(np.abs(t))))
    dev = np.abs(steps - h_med)
    k = int(np.argmax(dev))
    if dev[k] > rtol * h_med + spacing:
        raise ValueError(f"time column {name!r} is not uniformly sampled: the step from sample {k} (t = "
                         f"{t[k]:.10g} s) to sample {k + 1} (t = {t[k + 1]:.10g} s) is {steps[k]:.6g} s, the column's "
                         f"sample period is {h_med:.6g} s (steps may differ from it by {rtol:g} of it)")
    n = t.size - 1
    h = (t[-1] - t[0]) / n
    k_all = np.arange(t.size)
    fit = float(np.max(np.abs(t[0] + k_all * h - t)))
    tol = max(0.5 * _decimal_quantum(t), 1.01 * fit, spacing)
    for digits in range(1, 16):
        candidate = float(f"{h:.{digits}g}")
        if candidate > 0 and np.max(np.abs(t[0] + k_all * candidate - t)) <= tol:
            return candidate
    return float(h)
