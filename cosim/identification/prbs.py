"""Seedable pseudo-random binary sequences (PRBS) of valve voltages, as the excitation of seed 001.

Seed 001 (section 3, Fig. 6) drives both joints of the PAM arm simultaneously with PRBS
voltages: 4.4-5.6 V on joint 1, 4.5-5.5 V on joint 2, "in the range of (0.025 - 0.2) [Hz]",
for 80 s. This module turns those four numbers into a signal:

* **Band -> clock and order.** A binary signal that dwells ``d`` seconds on a level is, over
  that pulse, half a period of a square wave of frequency ``1 / (2 d)``. The band
  ``[f_lo, f_hi]`` therefore fixes the shortest pulse, the clock period
  ``T_c = 1 / (2 f_hi)`` (2.5 s for 0.2 Hz), and the longest one, ``1 / (2 f_lo)`` (20 s for
  0.025 Hz). A maximum-length shift-register sequence of order ``n`` has runs of at most
  ``n`` equal bits, so the order is ``n = floor(f_hi / f_lo)`` (8): every pulse lasts an
  integer number of clock periods between ``T_c`` and ``n T_c = 1 / (2 f_lo)``.
* **Spectrum.** The power of such a signal follows ``sinc^2(f T_c)``: a share
  ``int_0^(1/2) sinc^2 / int_0^inf sinc^2`` (77 %) of it lies below ``f_hi``, the rest in the
  decaying side lobes of the edges. Runs of equal pulses also put power below ``f_lo``, so the
  band is that of the pulses, not a brick-wall filter (the measured shares are in the README);
  an 80 s record resolves down to ``1 / 80 s``. ``tests/test_pam_prbs.py`` checks the levels,
  the pulse lengths and the spectral shares.
* **Seed.** The seed draws the initial register state of each channel (distinct states, so
  the joints are excited by different stretches of the sequence and are not correlated).
* **Amplitudes.** ``amplitude="binary"`` (the default, seed 001's PRBS) switches between
  the two levels. ``amplitude="uniform"`` gives the amplitude-modulated APRBS (Nelles,
  *Nonlinear System Identification*, 2001, section 19.7): the same switching instants, but
  each pulse holds a level drawn uniformly in [low, high]. A binary signal excites a
  nonlinear plant at two amplitudes only, so an inverse model trained on it has never seen
  the voltages in between; scenario d (:mod:`cosim.experiments.pam.scenario`) trains on the APRBS.
* **Sampling.** Samples are at ``t_k = t0 + k dt``; ``T_c`` must be a whole number of
  samples so every pulse has its nominal length (the default ``dt = 0.05 s`` gives 50 per clock
  period). The experiment of :mod:`cosim.experiments.pam.experiment` chooses its own sampling
  period and justifies it there.

Examples
--------
>>> sig = prbs(seed=1)
>>> sig.u.shape, sig.clock_period, sig.order
((1600, 2), 2.5, 8)
>>> sorted(set(sig.u[:, 0].tolist()))
[4.4, 5.6]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PRBSSignal", "prbs", "mls", "PRIMITIVE_TAPS", "PAPER_LEVELS", "PAPER_BAND", "PAPER_DURATION"]

#: Voltage levels of seed 001, section 3: (low, high) per joint [V].
PAPER_LEVELS = ((4.4, 5.6), (4.5, 5.5))
#: Frequency band of seed 001, section 3 [Hz].
PAPER_BAND = (0.025, 0.2)
#: Length of the experiment of seed 001, Fig. 6 [s].
PAPER_DURATION = 80.0

#: Feedback taps of a maximum-length Fibonacci LFSR per order (exponents of a primitive
#: polynomial over GF(2)); ``tests/test_pam_prbs.py`` checks that each has period 2^n - 1.
PRIMITIVE_TAPS: dict[int, tuple[int, ...]] = {
    2: (2, 1), 3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4),
    9: (9, 5), 10: (10, 7), 11: (11, 9), 12: (12, 11, 10, 4), 13: (13, 12, 11, 8),
    14: (14, 13, 12, 2), 15: (15, 14), 16: (16, 15, 13, 4),
}


@dataclass(frozen=True)
class PRBSSignal:
    """A sampled multi-channel PRBS.

    Attributes
    ----------
    t : ndarray (N,)
        Sample times ``t0 + k dt`` [s].
    u : ndarray (N, n_channels)
        The voltages [V], held over ``[t[k], t[k+1])``.
    bits : ndarray (n_clock, n_channels) of int
        The binary sequence, one bit per clock period (1 = high level).
    clock_period : float
        ``T_c`` [s]; every pulse lasts a whole number of clock periods.
    order : int
        Shift-register order ``n``; pulses last at most ``n T_c``.
    levels, band, seed, dt, amplitude
        The arguments that generated the signal.
    """

    t: np.ndarray
    u: np.ndarray
    bits: np.ndarray
    clock_period: float
    order: int
    levels: tuple[tuple[float, float], ...]
    band: tuple[float, float]
    seed: int | None
    dt: float
    amplitude: str = "binary"

    def __iter__(self):
        return iter((self.t, self.u))


def mls(order: int, state: int, length: int) -> np.ndarray:
    """``length`` bits of the maximum-length sequence of ``order`` from a nonzero register ``state``.

    Raises
    ------
    ValueError
        An order without a tap set in :data:`PRIMITIVE_TAPS`, or a state outside [1, 2^n - 1].
    """
    if order not in PRIMITIVE_TAPS:
        raise ValueError(f"order must be one of {sorted(PRIMITIVE_TAPS)}, got {order!r}")
    if not 1 <= int(state) < 2 ** order:
        raise ValueError(f"state must be in [1, {2 ** order - 1}] for order {order}, got {state!r}")
    taps = PRIMITIVE_TAPS[order]
    reg = int(state)
    out = np.empty(int(length), dtype=np.int8)
    for i in range(int(length)):
        out[i] = reg & 1
        feedback = 0
        for tap in taps:
            feedback ^= (reg >> (order - tap)) & 1
        reg = (reg >> 1) | (feedback << (order - 1))
    return out


def prbs(
    duration: float = PAPER_DURATION,
    dt: float = 0.05,
    *,
    levels=PAPER_LEVELS,
    band=PAPER_BAND,
    seed: int | None = 0,
    t0: float = 0.0,
    amplitude: str = "binary",
) -> PRBSSignal:
    """A seedable PRBS with the given levels and band (see the module docstring).

    Parameters
    ----------
    duration : float
        Length of the record [s] (80 s in seed 001); ``N = round(duration / dt)`` samples.
    dt : float
        Sampling period [s]; the clock period ``1 / (2 f_hi)`` must be a whole number of samples.
    levels : sequence of (low, high)
        One pair of levels per channel [V]; low < high.
    band : (f_lo, f_hi)
        Band of the pulse frequencies [Hz], 0 < f_lo, 2 f_lo <= f_hi.
    seed : int or None
        Seed of the initial register states.
    t0 : float
        Time of the first sample [s].
    amplitude : {"binary", "uniform"}
        Two-level PRBS, or APRBS with a uniform random level per pulse (same seed, same
        switching instants).

    Raises
    ------
    ValueError
        A non-positive duration or dt, malformed levels, a band outside the rules above or
        needing an order above 16, or a clock period that is not a whole number of samples.
    """
    if amplitude not in ("binary", "uniform"):
        raise ValueError(f"amplitude must be 'binary' or 'uniform', got {amplitude!r}")
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0 s, got {duration!r}")
    if not (np.isfinite(dt) and 0 < dt <= duration):
        raise ValueError(f"dt must be in (0, duration = {duration}] s, got {dt!r}")
    try:
        levels = tuple((float(lo), float(hi)) for lo, hi in levels)
    except (TypeError, ValueError):
        raise ValueError(f"levels must be a sequence of (low, high) pairs in V, got {levels!r}") from None
    if not levels:
        raise ValueError("levels must name at least one channel, got an empty sequence")
    for j, (lo, hi) in enumerate(levels):
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"levels[{j}] must be (low, high) with low < high, got {(lo, hi)}")
    try:
        f_lo, f_hi = (float(f) for f in band)
    except (TypeError, ValueError):
        raise ValueError(f"band must be (f_lo, f_hi) in Hz, got {band!r}") from None
    if not (f_lo > 0 and f_hi >= 2 * f_lo):
        raise ValueError(f"band must satisfy 0 < f_lo and 2 f_lo <= f_hi (Hz), got ({f_lo}, {f_hi})")
    order = int(math.floor(f_hi / f_lo + 1e-9))
    if order > max(PRIMITIVE_TAPS):
        raise ValueError(f"band ({f_lo}, {f_hi}) Hz needs a register of order {order} > {max(PRIMITIVE_TAPS)}")
    clock = 1.0 / (2.0 * f_hi)
    per_clock = clock / dt
    if abs(per_clock - round(per_clock)) > 1e-9 * max(1.0, per_clock) or round(per_clock) < 1:
        raise ValueError(
            f"the clock period 1/(2 f_hi) = {clock} s must be a whole number of samples of dt = {dt} s "
            f"(got {per_clock:.6g} samples)")
    per_clock = int(round(per_clock))
    n = int(round(duration / dt))
    n_clock = -(-n // per_clock)
    rng = np.random.default_rng(seed)
    states = rng.choice(np.arange(1, 2 ** order), size=len(levels), replace=False)
    bits = np.stack([mls(order, int(s), n_clock) for s in states], axis=1)
    k = np.arange(n)
    held = bits[k // per_clock]
    lo = np.array([lv[0] for lv in levels])
    hi = np.array([lv[1] for lv in levels])
    if amplitude == "binary":
        u = np.where(held == 1, hi, lo)
    else:
        # one level per pulse: a pulse starts at every bit change
        pulse = np.cumsum(np.vstack([np.zeros((1, len(levels)), int), np.diff(bits, axis=0) != 0]), axis=0)
        draws = lo + (hi - lo) * rng.uniform(size=(n_clock, len(levels)))
        u = np.take_along_axis(draws, pulse, axis=0)[k // per_clock]
    return PRBSSignal(t=t0 + dt * k, u=u, bits=bits, clock_period=clock, order=order, levels=levels,
                      band=(f_lo, f_hi), seed=seed, dt=float(dt), amplitude=amplitude)
