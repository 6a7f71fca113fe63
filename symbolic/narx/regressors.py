"""NARX regressor vectors: which lagged channel samples feed the network, eqs. (7)-(8) of the 6-PGK paper.

A NARX model predicts the output channels ``y(k)`` from lagged samples of the exogenous
(input) channels ``u`` and of the output channels themselves:

.. math::

    \\hat y(k) = f\\big(u_c(k - d_c), \\dots, u_c(k - d_c - n_{u,c} + 1),\\;
                      y_c(k - 1), \\dots, y_c(k - n_{y,c})\\big)

where, per channel ``c``, ``n_u`` is the number of input lags, ``d`` the input delay (the
first input lag: 1 for the 6-PGK regressor of eq. (7), 0 for the PAM NARX11 model of
seed 001, which uses ``y(k)`` and ``y(k-1)`` of its measured channels) and ``n_y`` the
number of output lags (always starting at lag 1).

Column layout (the same everywhere: numpy network, ARX, ONNX, casadi, FMU): first the
input part, lag-major (all input channels at the smallest lag, then the next lag ...),
then the output part, lag-major from lag 1. With ``d = 1`` and equal lags this is exactly
eq. (7): ``[X(k-1) .. theta(k-1), .., X(k-n_qp) .. theta(k-n_qp), Qm1(k-1) .. Qm6(k-1), ..,
Qm1(k-n_Q) .. Qm6(k-n_Q)]``; the target is eq. (8): ``[Qm1(k) .. Qm6(k)]``.

Rows start at sample ``k0 = max_lag``, the first sample whose whole history is in the data.

Streaming code sees the channels as one stacked sample ``s(m) = [u(m), y(m)]`` per instant and
gathers the regressor of sample ``k`` as ``x_i = s(k - lag_i)[j_i]`` with ``(lag_i, j_i)`` from
:attr:`RegressorSpec.sample_columns`; the delay line a streaming predictor carries between
calls is :attr:`RegressorSpec.state_columns`. Every regressor and delay line in the toolkit
(numpy, ONNX wrapper, casadi, FMU) is derived from these properties.

Examples
--------
>>> spec = RegressorSpec.from_lags(input_lags=[2, 1], output_lags=[1], input_delay=[0, 1])
>>> spec.feature_names(["X", "Z"], ["Qm"])
['X(k)', 'X(k-1)', 'Z(k-1)', 'Qm(k-1)']
>>> spec.sample_columns, spec.max_lag
([(0, 0), (1, 0), (1, 1), (1, 2)], 1)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

__all__ = ["RegressorSpec", "as_channel_ints", "MAX_LAG"]

#: The largest lag or delay of any channel, in samples (checked wherever lags are read: estimators, model files,
#: ONNX metadata, FMUs), so that a corrupt file cannot ask for a delay line of 10^9 samples.
MAX_LAG = 10_000


def as_channel_ints(value, n_channels: int, name: str, minimum: int = 0) -> tuple[int, ...]:
    """Expand an int or a per-channel sequence of ints into a tuple of ``n_channels`` ints.

    Raises
    ------
    ValueError
        If the sequence length is not ``n_channels`` or a value is not an integer in ``[minimum, MAX_LAG]``.
    """
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        values = (int(value),) * n_channels
    else:
        try:
            values = tuple(value)
        except TypeError:
            raise ValueError(f"{name} must be an int or a sequence of {n_channels} ints, got {value!r}") from None
        if len(values) != n_channels:
            raise ValueError(f"{name} must have one entry per channel ({n_channels}), got {len(values)}: {value!r}")
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"{name} entries must be ints, got {v!r} in {value!r}")
        values = tuple(int(v) for v in values)
    for v in values:
        if v < minimum:
            raise ValueError(f"{name} entries must be >= {minimum}, got {v} in {list(values)}")
        if v > MAX_LAG:
            raise ValueError(f"{name} entries must be <= {MAX_LAG} samples (MAX_LAG), got {v}")
    return values


@dataclass(frozen=True)
class RegressorSpec:
    """The lag structure of a NARX regressor (see the module docstring for the column layout).

    Parameters
    ----------
    input_lags : tuple of int
        Number of lags of each exogenous (input) channel, ``n_u,c >= 0``.
    input_delay : tuple of int
        First lag of each input channel, ``d_c >= 0`` (1 in eq. (7), 0 for the PAM NARX11 model).
    output_lags : tuple of int
        Number of lags of each output channel, ``n_y,c >= 0``, lags ``1 .. n_y,c``.
    """

    input_lags: tuple[int, ...]
    input_delay: tuple[int, ...]
    output_lags: tuple[int, ...]

    @classmethod
    def create(cls, n_inputs: int, n_outputs: int, input_lags=1, output_lags=1, input_delay=1) -> "RegressorSpec":
        """Build and validate a spec from ints or per-channel sequences."""
        if n_inputs < 0 or n_outputs < 1:
            raise ValueError(f"need >= 1 output channel and n_inputs >= 0, got {n_inputs} inputs and "
                             f"{n_outputs} outputs")
        spec = cls(
            as_channel_ints(input_lags, n_inputs, "input_lags"),
            as_channel_ints(input_delay, n_inputs, "input_delay"),
            as_channel_ints(output_lags, n_outputs, "output_lags"),
        )
        if spec.n_features == 0:
            raise ValueError(
                f"the regressor is empty: input_lags={list(spec.input_lags)}, output_lags={list(spec.output_lags)}"
            )
        return spec

    @classmethod
    def from_lags(cls, input_lags, output_lags, input_delay) -> "RegressorSpec":
        """The spec of per-channel sequences, the channel counts taken from their lengths (as a model dict stores them).

        Raises
        ------
        ValueError
            If ``input_delay`` and ``input_lags`` differ in length, or as :meth:`create`.
        """
        try:
            lags, ylags, delay = list(input_lags), list(output_lags), list(input_delay)
        except TypeError:
            raise ValueError(f"input_lags, output_lags and input_delay must be sequences of ints, got "
                             f"{input_lags!r}, {output_lags!r}, {input_delay!r}") from None
        if len(delay) != len(lags):
            raise ValueError(f"input_delay has {len(delay)} entries but input_lags has {len(lags)}")
        return cls.create(len(lags), len(ylags), lags, ylags, delay)

    @classmethod
    def for_data(cls, U, Y, input_lags=1, output_lags=1, input_delay=1):
        """The spec for channel series ``U`` (N, n_inputs) and ``Y`` (N, n_outputs), and the series checked by it.

        Returns ``(spec, U, Y)`` with ``U`` and ``Y`` as validated 2-D float arrays.
        """
        U = np.asarray(U, dtype=float)
        Y = np.asarray(Y, dtype=float)
        n_in = U.shape[1] if U.ndim == 2 else 1
        n_out = Y.shape[1] if Y.ndim == 2 else 1
        spec = cls.create(n_in, n_out, input_lags, output_lags, input_delay)
        U, Y = spec.check_data(U, Y)
        return spec, U, Y

    @property
    def n_inputs(self) -> int:
        return len(self.input_lags)

    @property
    def n_outputs(self) -> int:
        return len(self.output_lags)

    @property
    def input_columns(self) -> list[tuple[int, int]]:
        """``(channel, lag)`` of each input-part column, lag-major."""
        cols = []
        top = max((d + n for d, n in zip(self.input_delay, self.input_lags) if n > 0), default=0)
        for lag in range(top):
            for c, (d, n) in enumerate(zip(self.input_delay, self.input_lags)):
                if d <= lag < d + n:
                    cols.append((c, lag))
        return cols

    @property
    def output_columns(self) -> list[tuple[int, int]]:
        """``(channel, lag)`` of each output-part column, lag-major from lag 1."""
        cols = []
        for lag in range(1, max(self.output_lags, default=0) + 1):
            for c, n in enumerate(self.output_lags):
                if lag <= n:
                    cols.append((c, lag))
        return cols

    @property
    def sample_columns(self) -> list[tuple[int, int]]:
        """Each regressor column as ``(lag, j)``: entry ``j`` of the stacked sample ``s(k - lag) = [u, y](k - lag)``."""
        n_u = self.n_inputs
        return [(lag, c) for c, lag in self.input_columns] + [(lag, n_u + c) for c, lag in self.output_columns]

    @property
    def state_columns(self) -> list[tuple[int, int]]:
        """The delay line of a streaming predictor as ``(lag, j)`` of the stacked sample, in state order.

        At the call for sample ``k`` a predictor receives ``u(k)`` and ``y(k-1)``; it carries every
        input channel at lags ``1 .. input_history``, then every output channel at lags
        ``2 .. output_history`` (lag-major; channels with fewer lags keep unused slots).
        """
        n_u, n_y = self.n_inputs, self.n_outputs
        cols = [(lag, c) for lag in range(1, self.input_history + 1) for c in range(n_u)]
        return cols + [(lag, n_u + c) for lag in range(2, self.output_history + 1) for c in range(n_y)]

    @property
    def n_features(self) -> int:
        """Regressor length, ``6 (n_qp + n_Q)`` for eq. (7)."""
        return len(self.input_columns) + len(self.output_columns)

    @property
    def input_history(self) -> int:
        """Largest input lag used, ``max_c (d_c + n_u,c - 1)`` (0 if none)."""
        return max((lag for _, lag in self.input_columns), default=0)

    @property
    def output_history(self) -> int:
        """Largest output lag used (0 if none)."""
        return max(self.output_lags, default=0)

    @property
    def max_lag(self) -> int:
        """``k0``: the first sample index with a complete regressor."""
        return max(self.input_history, self.output_history)

    def feature_names(self, input_names: Sequence[str], output_names: Sequence[str]) -> list[str]:
        """Column names such as ``X(k-1)`` or ``Qm_1(k-2)``."""

        def lagged(name, lag):
            return f"{name}(k)" if lag == 0 else f"{name}(k-{lag})"

        return [lagged(input_names[c], lag) for c, lag in self.input_columns] + [
            lagged(output_names[c], lag) for c, lag in self.output_columns
        ]

    def feature_affine(self, input_offset, input_scale, output_offset, output_scale) -> tuple[np.ndarray, np.ndarray]:
        """Per-column offset and scale of the regressor from the per-channel ones."""
        ic, oc = self.input_columns, self.output_columns
        off = np.array([input_offset[c] for c, _ in ic] + [output_offset[c] for c, _ in oc], dtype=float)
        sc = np.array([input_scale[c] for c, _ in ic] + [output_scale[c] for c, _ in oc], dtype=float)
        return off, sc

    def check_data(self, U: np.ndarray, Y: np.ndarray, *, min_rows: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Validate a pair of channel time series and return them as float arrays.

        Raises
        ------
        ValueError
            On a wrong shape or column count, NaN/inf, different lengths or too few samples for the lags.
        """
        U = np.asarray(U, dtype=float)
        Y = np.asarray(Y, dtype=float)
        if U.ndim == 1 and self.n_inputs == 1:
            U = U[:, None]
        if Y.ndim == 1 and self.n_outputs == 1:
            Y = Y[:, None]
        if U.ndim != 2 or U.shape[1] != self.n_inputs:
            raise ValueError(f"inputs must have shape (N, {self.n_inputs}), got {U.shape}")
        if Y.ndim != 2 or Y.shape[1] != self.n_outputs:
            raise ValueError(f"outputs must have shape (N, {self.n_outputs}), got {Y.shape}")
        for arr, what in ((U, "inputs"), (Y, "outputs")):
            bad = ~np.isfinite(arr)
            if bad.any():
                r, c = np.argwhere(bad)[0]
                raise ValueError(f"{what} contain {bad.sum()} non-finite values "
                                 f"(first at sample {r}, column {c}: {arr[r, c]})")
        if min_rows is None and U.shape[0] != Y.shape[0]:
            raise ValueError(f"inputs and outputs must have the same number of samples, "
                             f"got {U.shape[0]} and {Y.shape[0]}")
        need = self.max_lag + 1 if min_rows is None else min_rows
        if U.shape[0] < need:
            raise ValueError(
                f"the data has {U.shape[0]} samples but the lags need at least {need} (max lag {self.max_lag})"
            )
        return U, Y

    def build(self, U: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Regressor matrix and targets, eqs. (7)-(8).

        Parameters
        ----------
        U : ndarray, shape (N, n_inputs)
            Exogenous channels.
        Y : ndarray, shape (N, n_outputs)
            Output channels.

        Returns
        -------
        X : ndarray, shape (N - k0, n_features)
            Row ``i`` is the regressor of sample ``k = k0 + i``.
        T : ndarray, shape (N - k0, n_outputs)
            ``Y[k0:]``.
        """
        N = U.shape[0]
        k0 = self.max_lag
        cols = [U[k0 - lag : N - lag, c] for c, lag in self.input_columns]
        cols += [Y[k0 - lag : N - lag, c] for c, lag in self.output_columns]
        X = np.stack(cols, axis=1) if cols else np.zeros((N - k0, 0))
        return X, Y[k0:]

    def build_input_part(self, U: np.ndarray) -> np.ndarray:
        """Only the input-part columns of :meth:`build` (rows ``k0 ..``), used by free-run simulation."""
        N = U.shape[0]
        k0 = self.max_lag
        cols = [U[k0 - lag : N - lag, c] for c, lag in self.input_columns]
        return np.stack(cols, axis=1) if cols else np.zeros((N - k0, 0))
