"""The one discrete PID: per-channel gains on top of a feedforward, output limits with anti-windup, as a step and as a block.

Each sample ``k`` (period ``h``) of channel ``j``,

``u = clip(u_ff + Kp e(k) + Ki h (e(0) + ... + e(k)) + Kd (e(k) - e(k-1)) / h, limits)``,

with ``e = y_ref - y``; the derivative term is zero at the first sample, and the integral holds
while a channel is saturated (conditional-integration anti-windup).

>>> gains = PIDGains(kp=(2.0,), ki=(1.0,), kd=(0.0,))
>>> u, integral = pid_step([5.0], [0.5], [0.0], [0.0], gains, h=0.5, limits=(0.0, 10.0), first=True)
>>> float(u[0]), float(integral[0])              # 5 + 2 * 0.5 + 1 * 0.5 * 0.5
(6.25, 0.25)
>>> u, integral = pid_step([9.0], [0.5], [0.5], integral, gains, h=0.5, limits=(0.0, 10.0))
>>> float(u[0]), float(integral[0])              # 10.5 is clipped to 10: the integral holds
(10.0, 0.25)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cosim.runtime.blocks import Port, PythonBlock

__all__ = ["PIDGains", "pid_step", "pid_block"]


@dataclass(frozen=True)
class PIDGains:
    """Per-channel gains of :func:`pid_step`: ``kp`` (output unit per error unit), ``ki`` (per
    error unit and second), ``kd`` (output unit s per error unit), one value per channel.

    Raises
    ------
    ValueError
        Gains of different lengths, none, or a value that is not finite.
    """

    kp: tuple[float, ...]
    ki: tuple[float, ...]
    kd: tuple[float, ...]

    def __post_init__(self):
        sizes = {name: np.size(getattr(self, name)) for name in ("kp", "ki", "kd")}
        if len(set(sizes.values())) != 1 or sizes["kp"] == 0:
            raise ValueError(f"PIDGains: kp, ki and kd need one value per channel each, got sizes {sizes}")
        for name in sizes:
            if not np.all(np.isfinite(np.asarray(getattr(self, name), dtype=float))):
                raise ValueError(f"PIDGains.{name} must be finite, got {getattr(self, name)!r}")

    @property
    def channels(self) -> int:
        """Number of controlled channels."""
        return int(np.size(self.kp))


def pid_step(u_ff, e, e_prev, integral, gains: PIDGains | None, h: float, limits, first: bool = False):
    """One sample of the PID on top of the feedforward ``u_ff``.

    Parameters
    ----------
    u_ff : array_like
        Feedforward (output unit), one value per channel.
    e, e_prev : array_like
        Error ``y_ref - y`` now and one sample earlier (error unit).
    integral : array_like
        Sum of the past ``e h`` (error unit s).
    gains : PIDGains or None
        None is no feedback: the clipped feedforward.
    h : float
        Sampling period (s).
    limits : (low, high)
        Output range.
    first : bool
        The first sample: no derivative term.

    Returns
    -------
    u : numpy.ndarray
        The clipped output.
    integral : numpy.ndarray
        The integral for the next sample (unchanged on a channel whose output is clipped).
    """
    u_ff, e, e_prev, integral = (np.asarray(a, dtype=float) for a in (u_ff, e, e_prev, integral))
    if gains is None:
        return np.clip(u_ff, *limits), integral
    kp, ki, kd = (np.asarray(g, dtype=float) for g in (gains.kp, gains.ki, gains.kd))
    d = np.zeros_like(e) if first else (e - e_prev) / h
    raw = u_ff + kp * e + ki * (integral + e * h) + kd * d
    u = np.clip(raw, *limits)
    return u, np.where(raw == u, integral + e * h, integral)


def pid_block(name: str, gains: PIDGains, h: float, limits, *, measured_units: Sequence[str],
              output_unit: str, controlled: Sequence[int] | None = None) -> PythonBlock:
    """:func:`pid_step` as a discrete block, one step per sample ``h``.

    Inputs ``y`` (measured) and ``y_ref`` (its reference), each with ``measured_units`` (one unit
    per signal), and ``u_ff`` (``gains.channels`` values, ``output_unit``); output ``u``. The PID
    acts on the signals ``controlled`` of ``y`` (indices, default the first ``gains.channels``);
    the others pass unused, so a sensor vector can be wired as it is. State: the integral, the
    previous error and a started flag.

    Raises
    ------
    ValueError
        ``controlled`` does not name ``gains.channels`` signals of ``y``, or ``h`` is not > 0.
    """
    n = gains.channels
    n_y = len(measured_units)
    idx = np.arange(n) if controlled is None else np.asarray(controlled, dtype=int)
    if idx.shape != (n,) or np.any(idx < 0) or np.any(idx >= n_y):
        raise ValueError(f"pid block {name!r}: controlled must be {n} indices into the {n_y} measured signals, "
                         f"got {None if controlled is None else list(controlled)!r}")
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"pid block {name!r}: h must be a sampling period > 0 s, got {h!r}")

    def law(x, u):
        y, y_ref, u_ff = u[idx], u[n_y + idx], u[2 * n_y:2 * n_y + n]
        e = y_ref - y
        v, integral = pid_step(u_ff, e, x[n:2 * n], x[0:n], gains, h, limits, first=x[2 * n] == 0.0)
        return v, np.concatenate([integral, e, [1.0]])

    return PythonBlock(
        name, kind="discrete", x0=np.zeros(2 * n + 1),
        outfcn=lambda t, x, u, p: law(x, u)[0], updfcn=lambda t, x, u, p: law(x, u)[1],
        inputs=[Port("y", n_y, tuple(measured_units)), Port("y_ref", n_y, tuple(measured_units)),
                Port("u_ff", n, output_unit)],
        outputs=[Port("u", n, output_unit)])
