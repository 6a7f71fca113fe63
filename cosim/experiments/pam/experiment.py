"""The PRBS experiment of seed 001 on the simulated PAM arm: run, save, load and plot it, and the inverse model's data.

Seed 001 (Anh & Nam) excites a 2-axis PAM arm with PRBS voltages on both valves and records the
joint angles y1, y2 and the end-effector force yF. Here the lab rig is replaced by the simulated
plant :class:`symbolic.pam2.PAMArm` (:func:`run_experiment`), optionally with sensor noise
(:class:`SensorNoise`). Files (:func:`save_experiment`): ``pam_experiment.csv`` / ``.npz``
(columns :data:`DATA_COLUMNS`), ``experiment.json`` (seed, noise, sampling, parameter set) and
``pam_experiment.png``.

Sampling period: h = 0.1 s (10 Hz)
----------------------------------
The paper does not state its sampling rate. 0.1 s is 25 samples per shortest PRBS pulse
(2.5 s) and 50x the top of the excitation band (0.2 Hz), and it leaves 400 training samples
(40-80 s) for the 57 weights of the inverse model. The bound from below is identifiability of
an *inverse* NARX11 model: the voltage u(k) acts through the pressure lag of the valves and the
arm's inertia, so one sample after a PRBS step the joint must have moved well beyond the encoder
noise. ``python examples/pam_sampling_study.py`` measures the one-sample response and the
validation error of the inverse model at h = 0.02, 0.05 and 0.1 s (figures in the README).

Time alignment
--------------
At the sample instant t_k the DAQ reads the sensors and then writes u(k), held until t_{k+1};
so the measurement taken at t_k cannot contain u(k). An inverse model can only recover u(k) from
the first measurement that u(k) affects, the one at t_{k+1}. The identification data therefore
pair the paper's "y(k)" with the sensor sample at t_{k+1} (:func:`inverse_data`); with the
sample at t_k the network could do no better than repeat u(k-1).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.identification.prbs import PAPER_BAND, PAPER_DURATION, PAPER_LEVELS, prbs
from cosim.io import atomic_output_dir, atomic_write_bytes, new_figure, read_table, relocate, save_figure, write_csv, \
    write_npz
from symbolic.pam2 import INPUT_NAMES, INPUT_UNITS, OUTPUT_NAMES, OUTPUT_UNITS, PAMArm

__all__ = ["SAMPLING_PERIOD", "DATA_COLUMNS", "SensorNoise", "PAMExperiment", "run_experiment", "save_experiment",
           "load_experiment", "inverse_data", "plot_experiment"]

_log = logging.getLogger(__name__)

#: Sampling period of the experiment [s] (see the module docstring).
SAMPLING_PERIOD = 0.1
#: Columns of ``pam_experiment.csv`` / ``.npz``: time, voltages, sensor readings (with noise
#: when enabled) and the noise-free plant outputs ``*_true``.
DATA_COLUMNS = ("t", *INPUT_NAMES, *OUTPUT_NAMES, *(f"{n}_true" for n in OUTPUT_NAMES))
_UNITS = {"t": "s", **dict(zip(INPUT_NAMES, INPUT_UNITS)), **dict(zip(OUTPUT_NAMES, OUTPUT_UNITS)),
          **{f"{n}_true": u for n, u in zip(OUTPUT_NAMES, OUTPUT_UNITS)}}
_CSV_FILE = "pam_experiment.csv"
_DATA_FILE = "pam_experiment.npz"
_META_FILE = "experiment.json"
_PLOT_FILE = "pam_experiment.png"


@dataclass(frozen=True)
class SensorNoise:
    """Zero-mean Gaussian sensor noise, independent per sample and channel.

    Attributes
    ----------
    angle : float
        Standard deviation on y1, y2 [rad]. Default 5e-4 rad, about one count of the
        METRONIX 3600-line encoder read in quadrature (2 pi / 14400 = 4.4e-4 rad) [assumption].
    force : float
        Standard deviation on yF [N]. Default 0.05 N, 0.05 % of the ~98 N range of a
        10 kgf CBFS-10 load cell [assumption].
    pressure : float
        Standard deviation on the four pressures [Pa] (the paper records none; default 0).
    seed : int
        Seed of the noise generator.
    """

    angle: float = 5e-4
    force: float = 0.05
    pressure: float = 0.0
    seed: int = 1

    def __post_init__(self):
        for name in ("angle", "force", "pressure"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"SensorNoise.{name} must be a finite standard deviation >= 0, got {value!r}")

    def sample(self, shape: tuple[int, int]) -> np.ndarray:
        """Noise for ``shape = (N, 7)`` outputs in the order of :data:`symbolic.pam2.OUTPUT_NAMES`."""
        std = np.array([self.angle, self.angle, self.force, *(self.pressure,) * 4])
        return np.random.default_rng(self.seed).normal(size=shape) * std


@dataclass(frozen=True)
class PAMExperiment:
    """One recorded PRBS experiment. ``y`` are the sensor readings (noisy if noise was on),
    ``y_true`` the noise-free plant outputs; ``t[k] = k h``; ``u[k]`` is applied after ``y[k]``
    is read and held until ``t[k+1]``."""

    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    y_true: np.ndarray
    meta: dict = field(default_factory=dict)

    def columns(self) -> dict[str, np.ndarray]:
        """The named columns of :data:`DATA_COLUMNS`."""
        cols = {"t": self.t, **{n: self.u[:, j] for j, n in enumerate(INPUT_NAMES)}}
        cols.update({n: self.y[:, i] for i, n in enumerate(OUTPUT_NAMES)})
        cols.update({f"{n}_true": self.y_true[:, i] for i, n in enumerate(OUTPUT_NAMES)})
        return cols

    def save(self, out_dir) -> list[Path]:
        """Write the experiment's files into ``out_dir`` (:func:`save_experiment` without the figure)."""
        return save_experiment(self, out_dir, plot=False)


def run_experiment(arm: PAMArm | None = None, *, duration: float = PAPER_DURATION, dt: float = SAMPLING_PERIOD,
                   seed: int = 0, noise: SensorNoise | None = SensorNoise(), levels=PAPER_LEVELS,
                   band=PAPER_BAND, amplitude: str = "binary", substeps: int = 20) -> PAMExperiment:
    """Simulate the PRBS experiment of seed 001 on the arm.

    Parameters
    ----------
    arm : PAMArm, optional
        The plant (default :meth:`PAMArm.default`, parameter set PAM2-A).
    duration, dt : float
        Record length and sampling period [s] (80 s and :data:`SAMPLING_PERIOD`).
    seed : int
        PRBS seed (:func:`cosim.identification.prbs.prbs`).
    noise : SensorNoise or None
        Sensor noise; None records the noise-free outputs.
    levels, band
        PRBS levels per joint [V] and band [Hz] (the paper's by default).
    amplitude : {"binary", "uniform"}
        The paper's two-level PRBS, or the APRBS with a random level per pulse
        (:func:`cosim.identification.prbs.prbs`), on which scenario d trains its inverse model.
    substeps : int
        RK4 sub-steps per sample (20 at h = 0.1 s: 5 ms steps).
    """
    arm = PAMArm.default() if arm is None else arm
    if noise is not None and not isinstance(noise, SensorNoise):
        raise ValueError(f"noise must be a SensorNoise or None, got {noise!r}")
    signal = prbs(duration, dt, levels=levels, band=band, seed=seed, amplitude=amplitude)
    _log.info(f"PAM experiment: simulating {duration:g} s of the arm {arm.params.name!r} at {dt:g} s "
              f"({substeps} sub-steps per sample)")
    sim = arm.simulate(signal.u, dt, substeps=substeps)
    y = sim.y + (noise.sample(sim.y.shape) if noise is not None else 0.0)
    meta = {
        "format": "pgk-cosim-pam-experiment", "version": 1,
        "parameter_set": arm.params.name, "duration_s": float(duration), "dt_s": float(dt),
        "prbs": {"seed": seed, "amplitude": amplitude, "levels_V": [list(lv) for lv in signal.levels],
                 "band_Hz": list(signal.band), "clock_period_s": signal.clock_period, "order": signal.order},
        "noise": None if noise is None else {"angle_rad": noise.angle, "force_N": noise.force,
                                              "pressure_Pa": noise.pressure, "seed": noise.seed},
        "substeps": substeps,
    }
    return PAMExperiment(t=sim.t, u=sim.u, y=y, y_true=sim.y, meta=meta)


def load_experiment(directory) -> PAMExperiment:
    """Read the experiment written by :func:`save_experiment` (the NPZ file, else the CSV).

    Raises
    ------
    FileNotFoundError
        Neither ``pam_experiment.npz`` nor ``pam_experiment.csv`` is in ``directory``.
    ValueError
        A column is missing, the time axis is not uniform, or data are not finite.
    """
    d = Path(directory)
    path = d / _DATA_FILE if (d / _DATA_FILE).is_file() else d / _CSV_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no PAM experiment in {d}: expected {_DATA_FILE} or {_CSV_FILE} "
                                f"(run 'cosim pam experiment --out {d}' first)")
    cols, _ = read_table(path)
    missing = [c for c in ("t", *INPUT_NAMES, *OUTPUT_NAMES) if c not in cols]
    if missing:
        raise ValueError(f"{path}: missing column(s) {missing}; expected {list(DATA_COLUMNS)}")
    t = np.asarray(cols["t"], float)
    u = np.column_stack([cols[n] for n in INPUT_NAMES])
    y = np.column_stack([cols[n] for n in OUTPUT_NAMES])
    y_true = (np.column_stack([cols[f"{n}_true"] for n in OUTPUT_NAMES])
              if all(f"{n}_true" in cols for n in OUTPUT_NAMES) else y.copy())
    for name, a in (("t", t), ("u", u), ("y", y)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{path}: column group {name} has non-finite values")
    if len(t) < 4 or not np.allclose(np.diff(t), t[1] - t[0], rtol=1e-9, atol=1e-12) or t[1] <= t[0]:
        raise ValueError(f"{path}: the time column must be uniformly increasing with >= 4 samples")
    meta = {}
    if (d / _META_FILE).is_file():
        meta = json.loads((d / _META_FILE).read_text())
    return PAMExperiment(t=t, u=u, y=y, y_true=y_true, meta=meta)


def inverse_data(experiment: PAMExperiment, measured: str = "y") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Channel series of the inverse model: ``(t, Z, U)`` with ``Z[k] = [y1, y2, yF]`` sampled at
    ``t[k+1]`` (the first reading that ``u(k)`` affects) and ``U[k] = u(k)``, for k = 0 .. N-2.

    ``measured="y_true"`` uses the noise-free outputs.
    """
    if measured not in ("y", "y_true"):
        raise ValueError(f"measured must be 'y' or 'y_true', got {measured!r}")
    y = getattr(experiment, measured)
    return experiment.t[:-1], y[1:, :3], experiment.u[:-1]


def save_experiment(experiment: PAMExperiment, out_dir, *, plot: bool = True) -> list[Path]:
    """Write ``pam_experiment.csv``, ``pam_experiment.npz``, ``experiment.json`` and, with ``plot``,
    ``pam_experiment.png`` into ``out_dir``, all or nothing; other files there stay
    (:func:`cosim.io.atomic_output_dir` with ``merge=True``). Returns the paths written."""
    cols = experiment.columns()
    with atomic_output_dir(out_dir, merge=True) as tmp:
        paths = [write_csv(tmp / _CSV_FILE, cols, _UNITS), write_npz(tmp / _DATA_FILE, cols, _UNITS),
                 atomic_write_bytes(tmp / _META_FILE, json.dumps(experiment.meta, indent=1).encode())]
        if plot:
            paths.append(plot_experiment(experiment, tmp / _PLOT_FILE))
    return relocate(paths, tmp, out_dir)


def plot_experiment(experiment: PAMExperiment, path) -> Path:
    """The voltages and sensor readings over time, like Fig. 6 of seed 001, as a PNG."""
    fig, axes = new_figure(5, 1, figsize=(9, 9), sharex=True)
    names = (*INPUT_NAMES, *OUTPUT_NAMES[:3])
    units = (*INPUT_UNITS, *OUTPUT_UNITS[:3])
    series = (*experiment.u.T, *experiment.y[:, :3].T)
    for ax, data, name, unit in zip(axes, series, names, units):
        ax.plot(experiment.t, data, lw=1)
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].set_title("PRBS experiment on the simulated 2-axis PAM arm (seed 001, Fig. 6)")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    return save_figure(fig, path, dpi=100)
