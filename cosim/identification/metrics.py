"""Quality measures of an identified model: SNR (eq. (6) of the 6-PGK paper), SNR_med, MSE, MAE, NRMSE, fit %,
and the MSSE criterion (eq. (6) of the PAM paper, seed 001).

All functions take the measured signals ``y`` and the model's ``y_hat`` as arrays of shape
``(N, n_channels)`` (or ``(N,)`` for one channel) in the signal's SI unit, and return one
value per channel unless said otherwise. A prediction containing NaN or inf (a diverged
network) gives NaN, which every threshold test treats as a failure.

Examples
--------
>>> y, y_hat = np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 2.9])
>>> snr(y, y_hat).round(2)                    # 10 log10(14 / 0.01)
array([31.46])
>>> s = score(y, y_hat, channels=["Qm_1"])
>>> s.channels, round(s.msse, 6), s.fit_percent.round(2)
(('Qm_1',), 0.001667, array([92.93]))
>>> bool(np.isnan(snr(y, [1.0, np.nan, 3.0])[0]))  # a diverged estimate fails every threshold
True
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["snr", "snr_med", "mse", "mae", "nrmse", "fit_percent", "msse", "Scores", "score", "side_by_side"]


def _quiet(func):
    """Evaluate without overflow warnings: an exploding prediction is a result (inf/NaN), not a warning."""
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return func(*args, **kwargs)

    return wrapper


def _pair(y, y_hat) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y, dtype=float)
    y_hat = np.asarray(y_hat, dtype=float)
    if y.shape != y_hat.shape:
        raise ValueError(f"y and y_hat must have the same shape, got {y.shape} and {y_hat.shape}")
    if y.ndim == 1:
        y, y_hat = y[:, None], y_hat[:, None]
    if y.ndim != 2 or y.shape[0] == 0:
        raise ValueError(f"y must have shape (N,) or (N, n_channels) with N >= 1, got {y.shape}")
    if not np.isfinite(y).all():
        raise ValueError("the measured signal y contains NaN or inf")
    return y, y_hat


def _bad(y_hat: np.ndarray) -> np.ndarray:
    return ~np.isfinite(y_hat).all(axis=0)


@_quiet
def snr(y, y_hat) -> np.ndarray:
    """Signal-to-noise ratio per channel, eq. (6) of the 6-PGK paper, in dB.

    ``SNR_i = 10 log10( sum_j Q_i(j)^2 / sum_j (Q_i(j) - Q_i,FANN(j))^2 )``.
    A perfect estimate gives ``inf``; a non-finite estimate gives NaN.
    """
    y, y_hat = _pair(y, y_hat)
    num = np.sum(y * y, axis=0)
    den = np.sum((y - y_hat) ** 2, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = 10.0 * np.log10(num / den)
    out[_bad(y_hat)] = np.nan
    return out


def snr_med(y, y_hat) -> float:
    """``SNR_med``: the mean over the channels of :func:`snr` (Step 3' of the Evaluation Algorithm), in dB."""
    return float(np.mean(snr(y, y_hat)))


@_quiet
def mse(y, y_hat) -> np.ndarray:
    """Mean squared error per channel (unit^2)."""
    y, y_hat = _pair(y, y_hat)
    return np.mean((y - y_hat) ** 2, axis=0)


@_quiet
def mae(y, y_hat) -> np.ndarray:
    """Mean absolute error per channel (unit)."""
    y, y_hat = _pair(y, y_hat)
    return np.mean(np.abs(y - y_hat), axis=0)


@_quiet
def nrmse(y, y_hat) -> np.ndarray:
    """Normalised RMS error per channel, ``||y - y_hat|| / ||y - mean(y)||`` (dimensionless).

    A channel that is constant in ``y`` gives ``inf`` unless it is matched exactly (then 0).
    """
    y, y_hat = _pair(y, y_hat)
    num = np.linalg.norm(y - y_hat, axis=0)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(num == 0, 0.0, num / den)
    out[_bad(y_hat)] = np.nan
    return out


def fit_percent(y, y_hat) -> np.ndarray:
    """Fit per channel in percent, ``100 (1 - NRMSE)`` (100 is perfect, can be negative)."""
    return 100.0 * (1.0 - nrmse(y, y_hat))


@_quiet
def msse(y, y_hat) -> float:
    """Mean sum of squared errors, eq. (6) of the PAM paper: ``1/(2N) sum_t e(t)^T e(t)`` (a scalar)."""
    y, y_hat = _pair(y, y_hat)
    e = y - y_hat
    return float(np.sum(e * e) / (2.0 * y.shape[0]))


@dataclass(frozen=True)
class Scores:
    """All per-channel measures of one prediction (arrays of shape (n_channels,))."""

    snr_db: np.ndarray
    mse: np.ndarray
    mae: np.ndarray
    nrmse: np.ndarray
    fit_percent: np.ndarray
    msse: float
    channels: tuple[str, ...] = field(default=())

    @property
    def snr_med_db(self) -> float:
        """Mean SNR over the channels (dB)."""
        return float(np.mean(self.snr_db))

    def to_dict(self) -> dict:
        """Plain-Python representation (lists), for JSON."""
        return {
            "channels": list(self.channels),
            "snr_db": [float(v) for v in self.snr_db],
            "snr_med_db": self.snr_med_db,
            "mse": [float(v) for v in self.mse],
            "mae": [float(v) for v in self.mae],
            "nrmse": [float(v) for v in self.nrmse],
            "fit_percent": [float(v) for v in self.fit_percent],
            "msse": self.msse,
        }


def score(y, y_hat, channels=()) -> Scores:
    """Every measure of this module for one prediction."""
    y, y_hat = _pair(y, y_hat)
    channels = tuple(channels) or tuple(f"y{i + 1}" for i in range(y.shape[1]))
    if len(channels) != y.shape[1]:
        raise ValueError(f"channels must name the {y.shape[1]} columns, got {len(channels)}: {channels}")
    return Scores(snr(y, y_hat), mse(y, y_hat), mae(y, y_hat), nrmse(y, y_hat), fit_percent(y, y_hat),
                  msse(y, y_hat), channels)


def side_by_side(one_step: Scores, free_run: Scores, units=()) -> str:
    """A Markdown table with the one-step-ahead and free-run measures of each channel next to each other.

    With lagged measured outputs among the regressors the one-step SNR flatters, so the two
    are always reported together.
    """
    units = tuple(units) or ("",) * len(one_step.channels)
    lines = [
        "| channel | SNR one-step [dB] | SNR free-run [dB] | NRMSE one-step | NRMSE free-run "
        "| fit one-step [%] | fit free-run [%] | MAE one-step | MAE free-run |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for i, name in enumerate(one_step.channels):
        u = f" {units[i]}" if units[i] else ""
        lines.append(
            f"| {name} | {one_step.snr_db[i]:.2f} | {free_run.snr_db[i]:.2f} | {one_step.nrmse[i]:.4g} | "
            f"{free_run.nrmse[i]:.4g} | {one_step.fit_percent[i]:.2f} | {free_run.fit_percent[i]:.2f} | "
            f"{one_step.mae[i]:.4g}{u} | {free_run.mae[i]:.4g}{u} |"
        )
    lines.append(
        f"| **mean** | **{one_step.snr_med_db:.2f}** | **{free_run.snr_med_db:.2f}** | "
        f"{np.mean(one_step.nrmse):.4g} | {np.mean(free_run.nrmse):.4g} | {np.mean(one_step.fit_percent):.2f} | "
        f"{np.mean(free_run.fit_percent):.2f} | | |"
    )
    return "\n".join(lines)
