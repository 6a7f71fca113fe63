"""The channels of a fit: their names and units, and their scaling, from the data or from declared ranges.

The estimators of :mod:`cosim.identification` (NARX, neural state space) and the study scale every
channel as ``scaled = (raw - offset) / scale``. The scaling is fitted on the training data (min-max,
standard) unless a range is declared (the robot's workspace and stroke, an FMU's min/max), which then
maps to [-1, 1]: a model is never scaled on the data it is tested on.
"""

from __future__ import annotations

import numpy as np

from symbolic.narx.regressors import RegressorSpec

__all__ = ["setup_channels", "channel_names", "fit_scaling", "declared_ranges"]


def setup_channels(est, U, Y, input_names=None, output_names=None, input_units=None, output_units=None):
    """Check the data of ``est`` (a NARX or state-space estimator) and set its channel attributes.

    Sets ``spec_``, ``input_names_``, ``output_names_``, ``input_units_``, ``output_units_``,
    ``input_offset_``, ``input_scale_``, ``output_offset_`` and ``output_scale_`` from the estimator's
    lags, ``scaling``, ``input_range`` and ``output_range``; returns ``(spec, U, Y)`` as float arrays.
    """
    spec, U, Y = RegressorSpec.for_data(U, Y, est.input_lags, est.output_lags, est.input_delay)
    n_u, n_y = spec.n_inputs, spec.n_outputs
    est.spec_ = spec
    est.input_names_ = channel_names(input_names, n_u, "u", "input_names")
    est.output_names_ = channel_names(output_names, n_y, "y", "output_names")
    est.input_units_ = channel_names(input_units, n_u, None, "input_units")
    est.output_units_ = channel_names(output_units, n_y, None, "output_units")
    est.input_offset_, est.input_scale_ = fit_scaling(U, est.scaling, est.input_range, "input_range")
    est.output_offset_, est.output_scale_ = fit_scaling(Y, est.scaling, est.output_range, "output_range")
    return spec, U, Y


def channel_names(names, n: int, prefix, what: str) -> tuple[str, ...]:
    """``n`` channel names (or units): ``names`` checked for length, or ``prefix1 ..`` (``""`` without a prefix)."""
    if names is None:
        return tuple(f"{prefix}{i + 1}" for i in range(n)) if prefix else ("",) * n
    names = tuple(str(s) for s in names)
    if len(names) != n:
        raise ValueError(f"{what} must have {n} entries, got {len(names)}: {list(names)}")
    return names


def fit_scaling(A: np.ndarray, scaling: str, declared=None, what: str = "range") -> tuple[np.ndarray, np.ndarray]:
    """Per-channel ``offset, scale`` with ``scaled = (raw - offset) / scale``; a constant channel gets scale 1.

    ``declared`` (one ``(low, high)`` pair, or one pair or ``None`` per channel) maps the declared
    range of a channel to [-1, 1] instead of fitting it on ``A``.
    """
    if scaling == "minmax":
        lo, hi = A.min(axis=0), A.max(axis=0)
        off, sc = (hi + lo) / 2.0, (hi - lo) / 2.0
    elif scaling == "standard":
        off, sc = A.mean(axis=0), A.std(axis=0)
    else:
        off, sc = np.zeros(A.shape[1]), np.ones(A.shape[1])
    sc = np.where(sc > 0, sc, 1.0)
    for c, pair in enumerate(declared_ranges(declared, A.shape[1], what)):
        if pair is not None:
            off[c], sc[c] = (pair[1] + pair[0]) / 2.0, (pair[1] - pair[0]) / 2.0
    return off, sc


def declared_ranges(declared, n: int, what: str) -> list:
    """``declared`` as one ``(low, high)`` float pair or ``None`` per channel, validated."""
    if declared is None:
        return [None] * n
    items = list(declared)
    if len(items) == 2 and all(isinstance(v, (int, float, np.integer, np.floating)) for v in items):
        items = [tuple(items)] * n  # one pair for every channel
    if len(items) != n:
        raise ValueError(f"{what} must be one (low, high) pair or one per channel ({n}), got {declared!r}")
    out = []
    for c, pair in enumerate(items):
        if pair is None:
            out.append(None)
            continue
        try:
            lo, hi = (float(v) for v in pair)
        except (TypeError, ValueError):
            raise ValueError(f"{what}[{c}] must be a (low, high) pair of numbers, got {pair!r}") from None
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"{what}[{c}] must satisfy low < high (finite), got ({lo}, {hi})")
        out.append((lo, hi))
    return out
