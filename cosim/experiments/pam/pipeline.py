"""The PAM-arm pipeline of seed 001: PRBS experiment, inverse MIMO NARX11 identification, report, feedforward.

Seed 001 (Anh & Nam) identifies the inverse dynamics of a 2-axis PAM arm: from the measured
joint angles y1, y2 and end-effector force yF, a network with 5 tanh hidden units and linear
outputs estimates the two valve voltages u1, u2. Here the lab rig is replaced by the
simulated plant :class:`symbolic.pam2.PAMArm`, and every network is a :class:`cosim.identification.narx.NARX`.

1. **Experiment** (:func:`run_experiment`): PRBS voltages of :func:`cosim.identification.prbs.prbs` on both
   joints (4.4-5.6 V, 4.5-5.5 V, 0.025-0.2 Hz, 80 s), held over each sample; the plant is
   simulated and its sensors sampled, optionally with sensor noise (:class:`SensorNoise`).
   Files: ``pam_experiment.csv`` / ``.npz`` (columns :data:`DATA_COLUMNS`) and
   ``experiment.json`` (seed, noise, sampling, parameter set).
2. **Identification** (:func:`identify`): inverse NARX11 trained by batch back-propagation for
   100 iterations on 40-80 s and validated on 0-40 s, as in section 3 of seed 001.
3. **Report** (:func:`write_report`): MSSE and maximum error beside the paper's figures, SNR
   one-step and free-run, the weights laid out like Table 2, and the differences.
4. **Feedforward** (:func:`pam_reference`, :func:`feedforward`, :func:`scenario_d`,
   :func:`track`): the identified inverse model turned into voltages for a reference motion,
   alone, with a PID, against the PID alone (co-simulation scenario d). On PAM2-A (APRBS-trained
   model, 40 s reference) the RMS angle errors are: none 0.043/0.059 rad, feedforward alone
   0.013/0.016, PID alone 0.0066/0.0077, feedforward + PID 0.0030/0.0024 rad (joint 1/2).

Sampling period: h = 0.1 s (10 Hz)
----------------------------------
The paper does not state its sampling rate. 0.1 s is 25 samples per shortest PRBS pulse
(2.5 s) and 50x the top of the excitation band (0.2 Hz), and it leaves 400 training samples
(40-80 s) for the 57 weights. The bound from below is identifiability of an *inverse* NARX11
model: the voltage u(k) acts through the 80 ms pressure lag and the arm's inertia, so one
sample after a 1.2 V PRBS step joint 1 has moved by 0.45 mrad at h = 0.02 s, 4.2 mrad at
h = 0.05 s and 20 mrad at h = 0.1 s, against 0.5 mrad of encoder noise. Measured on PAM2-A
with the default noise, back-propagation, PRBS seeds 0-3 (rerun with
``python examples/pam_sampling_study.py``): the free-run validation MSSE of
the inverse model is 0.03-0.17 V^2 at h = 0.1 s against 0.21-0.76 V^2 at h = 0.05 s (the
one-step MSSE, 0.01-0.02 V^2 for both, hides the difference because u(k-1) is an input).

Inverse NARX11 structure (seed 001, Fig. 8 and Table 2)
-------------------------------------------------------
Table 2 lists 57 weights = 5 (8 + 1) + 2 (5 + 1): 8 network inputs, 5 hidden tanh units, 2
linear outputs. Fig. 8 labels the inputs ``u11/u21, u12/u22, u13/u23`` and the recurrent
``y1(t-1), y2(t-1)`` and identifies them with the measured y1(k), y2(k), yF(k) and the
delayed voltages u1(k-1), u2(k-1). Eight inputs come out when each measured channel enters at
lags 0 and 1 (n_A = n_B = 1): the three pairs ``u1c/u2c`` are channel c at k and k-1. In the
regressor order of :mod:`symbolic.narx.regressors` (lag-major) Table 2's input index j is::

    j = 1 y1(k)   2 y2(k)   3 yF(k)   4 y1(k-1)   5 y2(k-1)   6 yF(k-1)   7 u1(k-1)   8 u2(k-1)

This is ``NARX(input_lags=2, input_delay=0, output_lags=1, hidden=5, activation="tanh")``
with exogenous channels (y1, y2, yF) and outputs (u1, u2).

Training method and the documented validation bound
---------------------------------------------------
Batch back-propagation (:func:`identify`, ``method="bp"``) is the paper's method and the
default. Measured on PAM2-A with the default experiment (noise on) for PRBS seeds 0-4:
validation SNR one-step 30.0-31.2 dB (u1) and 31.5-37.8 dB (u2), free-run 25.5-28.0 dB and
28.9-36.4 dB, scaled validation MSSE one-step 0.032-0.066. The bound checked by
``tests/test_pam_identify.py`` is :data:`VALIDATION_BOUND`. Levenberg-Marquardt
(``method="lm"``) drives the training MSSE to ~1e-10 - the binary PRBS makes the inverse a
two-level classification that tanh units can saturate onto - and on some seeds reaches the
paper's error < 0.01 V on one channel, but it generalises erratically (validation one-step
SNR of u1 from 11 to 69 dB over the same seeds).

Time alignment. At the sample instant t_k the DAQ reads the sensors and then writes u(k),
held until t_{k+1}; so the measurement taken at t_k cannot contain u(k). An inverse model
can only recover u(k) from the first measurement that u(k) affects, the one at t_{k+1}.
The identification data therefore pair the paper's "y(k)" with the sensor sample at t_{k+1}
(:func:`inverse_data`); with the sample at t_k, the network can do no better than repeat
u(k-1), and it misses every PRBS switch by the full step (tried: max error 1.2 V).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.identification import metrics
from cosim.io import (
    atomic_write_bytes,
    read_table,
    save_figure,
    write_csv,
    write_npz,
)
from cosim.identification.narx import NARX
from cosim.identification.prbs import PAPER_BAND, PAPER_DURATION, PAPER_LEVELS, prbs
from symbolic.pam2 import OUTPUT_NAMES, OUTPUT_UNITS, PAMArm

__all__ = [
    "SAMPLING_PERIOD",
    "DATA_COLUMNS",
    "PAPER_MSSE",
    "PAPER_MAX_ERROR",
    "VALIDATION_BOUND",
    "SensorNoise",
    "PAMExperiment",
    "run_experiment",
    "load_experiment",
    "inverse_data",
    "PAMIdentification",
    "identify",
    "evaluate",
    "weights_table",
    "write_report",
    "pid_voltage",
    "PAMReference",
    "pam_reference",
    "feedforward",
    "PAMScenario",
    "scenario_d",
    "PIDGains",
    "TrackingResult",
    "track",
]

#: Sampling period of the experiment [s] (see the module docstring).
SAMPLING_PERIOD = 0.1
#: MSSE after 100 back-propagation iterations, seed 001 section 3 ("Mean Sum of Scaled Error").
PAPER_MSSE = 0.002659
#: Validation error bound of seed 001 section 3 ("error < 0.01 [V]" for Uh1/Uh2).
PAPER_MAX_ERROR = 0.01
#: Validation bound of the default pipeline (BP, seed 001 protocol; see the module docstring):
#: minimum SNR per voltage channel one-step and free-run [dB], maximum scaled one-step MSSE.
VALIDATION_BOUND = {"snr_one_step_db": 28.0, "snr_free_run_db": 22.0, "msse_scaled_one_step": 0.1}
#: Training and validation windows of seed 001 [s], on the time of the voltage sample.
TRAIN_WINDOW = (40.0, 80.0)
VALIDATION_WINDOW = (0.0, 40.0)

_MEASURED = ("y_1", "y_2", "y_F")
_PRESSURES = ("p_1a", "p_1b", "p_2a", "p_2b")
#: Columns of ``pam_experiment.csv`` / ``.npz``: time, voltages, sensor readings (with noise
#: when enabled) and the noise-free plant outputs ``*_true``.
DATA_COLUMNS = ("t", "u_1", "u_2", *OUTPUT_NAMES, *(f"{n}_true" for n in OUTPUT_NAMES))
_UNITS = {"t": "s", "u_1": "V", "u_2": "V", **dict(zip(OUTPUT_NAMES, OUTPUT_UNITS)),
          **{f"{n}_true": u for n, u in zip(OUTPUT_NAMES, OUTPUT_UNITS)}}
_DATA_FILE = "pam_experiment.npz"
_META_FILE = "experiment.json"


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
        cols = {"t": self.t, "u_1": self.u[:, 0], "u_2": self.u[:, 1]}
        cols.update({n: self.y[:, i] for i, n in enumerate(OUTPUT_NAMES)})
        cols.update({f"{n}_true": self.y_true[:, i] for i, n in enumerate(OUTPUT_NAMES)})
        return cols

    def save(self, out_dir) -> list[Path]:
        """Write ``pam_experiment.csv``, ``pam_experiment.npz`` and ``experiment.json`` into ``out_dir``."""
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        cols = self.columns()
        paths = [write_csv(out / "pam_experiment.csv", cols, _UNITS), write_npz(out / _DATA_FILE, cols, _UNITS)]
        paths.append(atomic_write_bytes(out / _META_FILE, json.dumps(self.meta, indent=1).encode()))
        return paths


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
        (:func:`cosim.identification.prbs.prbs`), which trains a better feedforward (see :func:`scenario_d`).
    substeps : int
        RK4 sub-steps per sample (20 at h = 0.1 s: 5 ms steps).
    """
    arm = PAMArm.default() if arm is None else arm
    if noise is not None and not isinstance(noise, SensorNoise):
        raise ValueError(f"noise must be a SensorNoise or None, got {noise!r}")
    signal = prbs(duration, dt, levels=levels, band=band, seed=seed, amplitude=amplitude)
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
    """Read the experiment written by :meth:`PAMExperiment.save` (the NPZ file, else the CSV).

    Raises
    ------
    FileNotFoundError
        Neither ``pam_experiment.npz`` nor ``pam_experiment.csv`` is in ``directory``.
    ValueError
        A column is missing, the time axis is not uniform, or data are not finite.
    """
    d = Path(directory)
    path = d / _DATA_FILE if (d / _DATA_FILE).is_file() else d / "pam_experiment.csv"
    if not path.is_file():
        raise FileNotFoundError(f"no PAM experiment in {d}: expected {_DATA_FILE} or pam_experiment.csv "
                                f"(run 'cosim pam experiment --out {d}' first)")
    cols, _ = read_table(path)
    missing = [c for c in ("t", "u_1", "u_2", *OUTPUT_NAMES) if c not in cols]
    if missing:
        raise ValueError(f"{path}: missing column(s) {missing}; expected {list(DATA_COLUMNS)}")
    t = np.asarray(cols["t"], float)
    u = np.column_stack([cols["u_1"], cols["u_2"]])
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


def _window(t: np.ndarray, window: tuple[float, float], name: str) -> np.ndarray:
    h = t[1] - t[0]
    mask = (t >= window[0] - 1e-9 * h) & (t < window[1] - 1e-9 * h)
    if mask.sum() < 8:
        raise ValueError(f"the {name} window {window} s holds only {int(mask.sum())} samples; the data cover "
                         f"[{t[0]:.6g}, {t[-1]:.6g}] s")
    return mask


@dataclass
class PAMIdentification:
    """Result of :func:`identify`. ``scores[split][mode]`` is a :class:`cosim.identification.metrics.Scores` for
    split ``"train"``/``"validation"`` and mode ``"one_step"``/``"free_run"``; ``max_error`` the
    matching maximum absolute voltage errors [V] per channel; ``msse_scaled`` the MSSE of
    eq. (6) on the [-1, 1]-scaled voltages (the paper's "mean sum of scaled error")."""

    model: NARX
    method: str
    restarts: int
    chosen_seed: int
    scores: dict
    max_error: dict
    msse_scaled: dict
    predictions: dict
    t: dict
    targets: dict
    comparison: dict = field(default_factory=dict)

    def summary(self) -> dict:
        out = {"method": self.method, "restarts": self.restarts, "chosen_seed": self.chosen_seed,
               "n_weights": int(self.model.n_weights_), "loss_curve": [float(v) for v in self.model.loss_curve_]}
        for split in self.scores:
            for mode in self.scores[split]:
                s = self.scores[split][mode]
                out[f"{split}_{mode}"] = {**s.to_dict(), "max_error_V": self.max_error[split][mode].tolist(),
                                          "msse_scaled": self.msse_scaled[split][mode]}
        out["comparison"] = self.comparison
        return out


#: bp: MATLAB's traingdx rule (adaptive rate from 0.02, momentum 0.9) from Nguyen-Widrow weights, the angles
#: entering in degrees and the force in newtons, unscaled (benchmarks/bench_pam_bp.py measures the choices)
_HYPER = {"bp": {"learning_rate": 0.02, "momentum": 0.9, "adaptive": True, "init": "nguyen-widrow",
                 "input_range": [(-np.pi / 180, np.pi / 180)] * 2 + [(-1.0, 1.0)]},
          "lm": {"learning_rate": 0.5, "momentum": 0.0}}


def _fit(method: str, seed: int, Z, U, max_iter: int, hidden: int) -> NARX:
    model = NARX(input_lags=2, output_lags=1, input_delay=0, hidden=hidden, activation="tanh", method=method,
                 max_iter=max_iter, scaling="minmax", random_state=seed, **_HYPER[method])
    return model.fit(Z, U, input_names=_MEASURED, output_names=("u_1", "u_2"),
                     input_units=("rad", "rad", "N"), output_units=("V", "V"))


def identify(experiment: PAMExperiment, *, method: str = "bp", restarts: int = 5, seed: int = 0,
             max_iter: int = 100, hidden: int = 5, train_window=TRAIN_WINDOW, validation_window=VALIDATION_WINDOW,
             compare: bool = True) -> PAMIdentification:
    """Identify the inverse MIMO NARX11 model of seed 001 (module docstring) on an experiment.

    Parameters
    ----------
    experiment : PAMExperiment
    method : {"bp", "lm"}
        ``"bp"``: batch back-propagation (gradient descent on the MSSE with MATLAB's adaptive
        rate and momentum 0.9, Nguyen-Widrow initial weights, inputs in deg and N), the paper's
        method; ``"lm"``: Levenberg-Marquardt.
    restarts : int
        Initial weight sets tried (seeds ``seed .. seed + restarts - 1``, uniform in
        [-0.5, 0.5]); the one with the lowest *training* MSSE is kept, never chosen on validation.
    max_iter : int
        Training iterations (100 in seed 001).
    hidden : int
        Hidden tanh units (5 in seed 001).
    train_window, validation_window : (start, stop) in s
        On the time of the voltage sample; 40-80 s and 0-40 s in seed 001.
    compare : bool
        Also train the other method with the same settings and store its validation figures
        in ``comparison`` (for the report).

    Raises
    ------
    ValueError
        An unknown method, restarts < 1, windows without data, or every restart diverged.
    """
    if method not in _HYPER:
        raise ValueError(f"method must be one of {sorted(_HYPER)}, got {method!r}")
    if isinstance(restarts, bool) or not isinstance(restarts, (int, np.integer)) or restarts < 1:
        raise ValueError(f"restarts must be an int >= 1, got {restarts!r}")
    t, Z, U = inverse_data(experiment)
    train = _window(t, train_window, "training")
    _window(t, validation_window, "validation")  # fail early, before training, if it is empty
    best, best_loss, best_seed = None, np.inf, seed
    for s in range(seed, seed + int(restarts)):
        model = _fit(method, s, Z[train], U[train], max_iter, hidden)
        if model.diverged_ or not model.loss_curve_:
            continue
        if model.loss_curve_[-1] < best_loss:
            best, best_loss, best_seed = model, model.loss_curve_[-1], s
    if best is None:
        raise ValueError(f"all {restarts} training runs of the inverse NARX11 model diverged (method={method!r})")
    result = evaluate(best, experiment, train_window=train_window, validation_window=validation_window)
    result.method, result.restarts, result.chosen_seed = method, int(restarts), best_seed
    if compare:
        other = "lm" if method == "bp" else "bp"
        alt = identify(experiment, method=other, restarts=restarts, seed=seed, max_iter=max_iter, hidden=hidden,
                       train_window=train_window, validation_window=validation_window, compare=False)
        result.comparison = {other: {
            "training_msse_scaled": float(alt.model.loss_curve_[-1]),
            "validation_msse_scaled_one_step": alt.msse_scaled["validation"]["one_step"],
            "validation_max_error_V_one_step": alt.max_error["validation"]["one_step"].tolist(),
            "validation_max_error_V_free_run": alt.max_error["validation"]["free_run"].tolist(),
            "validation_snr_db_one_step": alt.scores["validation"]["one_step"].snr_db.tolist(),
            "validation_snr_db_free_run": alt.scores["validation"]["free_run"].snr_db.tolist(),
        }}
    return result


def evaluate(model: NARX, experiment: PAMExperiment, *, train_window=TRAIN_WINDOW,
             validation_window=VALIDATION_WINDOW) -> PAMIdentification:
    """Score a fitted inverse model on an experiment's training and validation windows
    (one-step and free-run), without training. ``method`` is read from the model."""
    t, Z, U = inverse_data(experiment)
    train = _window(t, train_window, "training")
    valid = _window(t, validation_window, "validation")
    scores, max_error, msse_scaled, predictions, times, targets = {}, {}, {}, {}, {}, {}
    k0 = model.max_lag_
    scale = model.output_scale_
    for split, mask in (("train", train), ("validation", valid)):
        z, u = Z[mask], U[mask]
        target = u[k0:]
        times[split], targets[split] = t[mask][k0:], target
        scores[split], max_error[split], msse_scaled[split], predictions[split] = {}, {}, {}, {}
        for mode, key in (("one-step", "one_step"), ("free-run", "free_run")):
            pred = model.predict(z, u, mode)
            predictions[split][key] = pred
            scores[split][key] = metrics.score(target, pred, ("u_1", "u_2"))
            max_error[split][key] = np.max(np.abs(pred - target), axis=0)
            msse_scaled[split][key] = metrics.msse(target / scale, pred / scale)
    return PAMIdentification(model=model, method=str(model.method), restarts=1,
                             chosen_seed=model.random_state, scores=scores, max_error=max_error,
                             msse_scaled=msse_scaled, predictions=predictions, t=times, targets=targets)


_INPUT_LABELS = ("y1(k)", "y2(k)", "yF(k)", "y1(k-1)", "y2(k-1)", "yF(k-1)", "u1(k-1)", "u2(k-1)")


def weights_table(model: NARX) -> str:
    """The 57 weights as a Markdown table laid out like Table 2 of seed 001: one row per hidden
    unit (input weights j = 1..8, input bias, weights to outputs k = 1, 2), and a last row with
    the output biases. The weights act on the [-1, 1]-scaled channels (as in MATLAB's mapminmax)."""
    w = model.weights_
    W1, b1, W2, b2 = w["W1"], w["b1"], w["W2"], w["b2"]
    n_h, n_x = W1.shape
    labels = _INPUT_LABELS if n_x == len(_INPUT_LABELS) else tuple(str(j + 1) for j in range(n_x))
    head = ["i \\ j"] + [f"{j + 1}: {lab}" for j, lab in enumerate(labels)] + ["0 (bias)"]
    head += [f"W_kj, k={k + 1}" for k in range(W2.shape[0])]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i in range(n_h):
        cells = [str(i + 1)] + [f"{W1[i, j]:.5g}" for j in range(n_x)] + [f"{b1[i]:.5g}"]
        cells += [f"{W2[k, i]:.5g}" for k in range(W2.shape[0])]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("| 0 (bias) | " + " | ".join([""] * (n_x + 1)) + " | " +
                 " | ".join(f"{v:.5g}" for v in b2) + " |")
    total = W1.size + b1.size + W2.size + b2.size
    lines.append("")
    lines.append(f"Total number of weighting values = {total} (seed 001 Table 2: 57).")
    return "\n".join(lines)


def write_report(result: PAMIdentification, out_dir, experiment: PAMExperiment | None = None) -> list[Path]:
    """Write ``model.json``, ``model.onnx``, the FMUs ``NARX_pam2_fmi2.fmu`` / ``NARX_pam2_fmi3.fmu`` (the
    network as generated C, its delay line as FMU state), ``report.md``, ``report.json`` and
    ``pam_identification.png``.

    Returns the paths written.
    """
    from cosim.identification.onnx import export_onnx
    from fmus.models.narx import build_narx_fmus

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [result.model.save(out / "model.json"), export_onnx(result.model, out / "model.onnx")]
    period = float(experiment.t[1] - experiment.t[0]) if experiment is not None else SAMPLING_PERIOD
    paths += list(build_narx_fmus(result.model.to_dict(), "pam2", period, out_dir=out).values())
    summary = result.summary()
    if experiment is not None:
        summary["experiment"] = experiment.meta
    paths.append(atomic_write_bytes(out / "report.json", json.dumps(summary, indent=1).encode()))
    paths.append(_plot(result, out / "pam_identification.png"))
    paths.append(atomic_write_bytes(out / "report.md", _markdown(result, experiment).encode()))
    return paths


def _markdown(result: PAMIdentification, experiment: PAMExperiment | None) -> str:
    v1, vf = result.scores["validation"]["one_step"], result.scores["validation"]["free_run"]
    me = result.max_error
    ms = result.msse_scaled
    meta = experiment.meta if experiment is not None else {}
    noise = meta.get("noise")
    noise_txt = ("off" if noise is None else
                 f"angle {noise['angle_rad']:g} rad, force {noise['force_N']:g} N (std)") if meta else "unknown"
    train_loss = result.model.loss_curve_[-1]
    method_name = {"bp": "batch back-propagation (adaptive rate from 0.02, momentum 0.9, Nguyen-Widrow init)",
                   "lm": "Levenberg-Marquardt"}[result.method]
    lines = [
        "# Inverse MIMO NARX11 model of the 2-axis PAM arm (seed 001)",
        "",
        f"Plant: simulated arm `{meta.get('parameter_set', '?')}` (`symbolic/pam2/model.py`), PRBS seed "
        f"{meta.get('prbs', {}).get('seed', '?')}, sampling {meta.get('dt_s', '?')} s, sensor noise {noise_txt}.",
        f"Network: {result.model.n_weights_} weights, 8 inputs `{', '.join(_INPUT_LABELS)}`, 5 tanh hidden, "
        f"linear outputs u1, u2. Training: {method_name}, {len(result.model.loss_curve_)} iterations on 40-80 s, "
        f"best of {result.restarts} initial weight sets by training MSSE (seed {result.chosen_seed}); "
        "validation on 0-40 s.",
        "",
        "## Against the paper",
        "",
        "| quantity | seed 001 | this run |",
        "|---|---|---|",
        f"| training MSSE, eq. (6), scaled voltages, after the last iteration | {PAPER_MSSE} | {train_loss:.6g} |",
        f"| validation MSSE (scaled), one-step / free-run | - | {ms['validation']['one_step']:.4g} / "
        f"{ms['validation']['free_run']:.4g} |",
        f"| validation MSSE (V^2), one-step / free-run | - | {v1.msse:.4g} / {vf.msse:.4g} |",
        f"| validation max error u1, u2 (V), one-step | < {PAPER_MAX_ERROR} | "
        f"{me['validation']['one_step'][0]:.4g}, {me['validation']['one_step'][1]:.4g} |",
        f"| validation max error u1, u2 (V), free-run | - | "
        f"{me['validation']['free_run'][0]:.4g}, {me['validation']['free_run'][1]:.4g} |",
        f"| validation SNR u1, u2 (dB), one-step | - | {v1.snr_db[0]:.2f}, {v1.snr_db[1]:.2f} |",
        f"| validation SNR u1, u2 (dB), free-run | - | {vf.snr_db[0]:.2f}, {vf.snr_db[1]:.2f} |",
        "",
        "SNR is eq. (6) of the 6-PGK paper applied to the voltages. One-step feeds the measured "
        "u(k-1); free-run feeds back the model's own previous estimate (the way it runs as a feedforward).",
        "",
        "## All measures",
        "",
        "Training (40-80 s):",
        "",
        metrics.side_by_side(result.scores["train"]["one_step"], result.scores["train"]["free_run"], ("V", "V")),
        "",
        "Validation (0-40 s):",
        "",
        metrics.side_by_side(v1, vf, ("V", "V")),
        "",
    ]
    if result.comparison:
        (other, c), = result.comparison.items()
        name = {"bp": "back-propagation", "lm": "Levenberg-Marquardt"}[other]
        lines += [
            f"Same data, same settings, trained by {name} instead: training MSSE (scaled) "
            f"{c['training_msse_scaled']:.4g}, validation MSSE (scaled, one-step) "
            f"{c['validation_msse_scaled_one_step']:.4g}, max error one-step "
            f"{', '.join(f'{v:.3g}' for v in c['validation_max_error_V_one_step'])} V, free-run "
            f"{', '.join(f'{v:.3g}' for v in c['validation_max_error_V_free_run'])} V, SNR one-step "
            f"{', '.join(f'{v:.1f}' for v in c['validation_snr_db_one_step'])} dB, free-run "
            f"{', '.join(f'{v:.1f}' for v in c['validation_snr_db_free_run'])} dB.",
            "",
        ]
    lines += [
        "## Weights (layout of Table 2)",
        "",
        weights_table(result.model),
        "",
        "![estimation and validation](pam_identification.png)",
        "",
        "## Where and why the figures differ from the paper",
        "",
        "- **The plant is a simulation.** The paper's arm, its geometry, masses and valve "
        "characteristics are not published; `symbolic/pam2/model.py` is a documented stand-in built "
        "from the datasheets of the parts in Table 1 plus stated assumptions. The numbers above "
        "describe that model, not the lab rig.",
        "- **Time alignment.** The paper's input y(k) is taken as the sensor sample at t(k+1), the "
        "first one the voltage u(k) can affect (see `cosim/experiments/pam/pipeline.py`). With the reading at t(k), "
        "no inverse model can see a PRBS switch before it happens and the error at each switch "
        "is the full 1.2 V step.",
        "- **The paper's < 0.01 V error is not reproduced.** Each PRBS switch is a 1.0-1.2 V "
        "step; the inverse model must infer it from one sample of a lagged, noisy response, and "
        "the largest errors sit at those switches (see the figure). With 100 iterations of plain "
        "back-propagation the network is also not converged (compare the Levenberg-Marquardt "
        "row). The paper gives neither its scaling nor the error definition behind "
        "'MSSE 0.002659' and '< 0.01 V', nor its sampling rate, so only the structure and "
        "protocol are reproduced exactly: 8 inputs, 5 tanh, 2 linear outputs, 57 weights, "
        "100 iterations, training 40-80 s, validation 0-40 s.",
        "- **Levenberg-Marquardt** (the row above) interpolates the 400 training samples almost "
        "exactly: the binary PRBS makes the inverse a two-level decision that saturated tanh units "
        "reproduce. On some PRBS seeds it meets the paper's < 0.01 V on a channel, on others it "
        "generalises worse than back-propagation (see `cosim/experiments/pam/pipeline.py` for the measured spread). "
        "A two-level PRBS also leaves the voltages between the levels unseen; the APRBS option "
        "(`cosim pam experiment --signal aprbs`) trains a better feedforward.",
        "- **Weights.** Table 2's values belong to the paper's rig and scaling; ours act on "
        "[-1, 1]-scaled channels of the simulated arm, so only their layout is comparable.",
        "",
    ]
    return "\n".join(lines)


def _plot(result: PAMIdentification, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 6), sharex="col")
    for col, split in enumerate(("train", "validation")):
        t = result.t[split]
        for row in range(2):
            ax = axes[row, col]
            ax.plot(t, result.targets[split][:, row], "k-", lw=1.2, label="measured u")
            ax.plot(t, result.predictions[split]["one_step"][:, row], "C0--", lw=1, label="one-step")
            ax.plot(t, result.predictions[split]["free_run"][:, row], "C3:", lw=1, label="free-run")
            ax.set_ylabel(f"u{row + 1} [V]")
            ax.grid(alpha=0.3)
        axes[0, col].set_title({"train": "Estimation (40-80 s)", "validation": "Validation (0-40 s)"}[split])
        axes[1, col].set_xlabel("t [s]")
    axes[0, 0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)


# ---------------------------------------------------------------------------------------------- scenario d


@dataclass(frozen=True)
class PAMReference:
    """A reachable reference motion: ``y_ref[k] = [y1, y2, yF]`` at ``t[k] = k h`` and the
    voltages ``u_ideal`` that produce it on the nominal plant (the perfect feedforward)."""

    t: np.ndarray
    y_ref: np.ndarray
    u_ideal: np.ndarray
    dt: float


def pam_reference(arm: PAMArm | None = None, *, duration: float = 40.0, dt: float = SAMPLING_PERIOD,
                  periods=(16.0, 11.0), amplitudes=(0.5, 0.4), substeps: int = 20) -> PAMReference:
    """A smooth reference for tracking: the nominal plant's response to sinusoidal voltages
    ``u_j = 5 + a_j sin(2 pi t / T_j)`` (inside the PRBS ranges and band, where the inverse model
    was trained), so the reference is exactly reachable and ``u_ideal`` is known.

    Raises
    ------
    ValueError
        Amplitudes that leave the training ranges 4.4-5.6 V / 4.5-5.5 V, or non-positive periods.
    """
    arm = PAMArm.default() if arm is None else arm
    amplitudes = tuple(float(a) for a in amplitudes)
    periods = tuple(float(p) for p in periods)
    limits = (0.6, 0.5)
    for j in range(2):
        if not 0 <= amplitudes[j] <= limits[j]:
            raise ValueError(f"amplitudes[{j}] must be in [0, {limits[j]}] V (the PRBS range of joint {j + 1}), "
                             f"got {amplitudes[j]}")
        if not periods[j] > 0:
            raise ValueError(f"periods[{j}] must be > 0 s, got {periods[j]}")
    n = int(round(duration / dt))
    t = dt * np.arange(n)
    u = 5.0 + np.column_stack([amplitudes[j] * np.sin(2 * np.pi * t / periods[j]) for j in range(2)])
    sim = arm.simulate(u, dt, substeps=substeps)
    return PAMReference(t=t, y_ref=sim.y[:, :3], u_ideal=u, dt=float(dt))


def feedforward(model: NARX, reference: PAMReference, u0=(5.0, 5.0)) -> np.ndarray:
    """Feedforward voltages for a reference: the inverse model run free (its own previous
    voltage fed back), with ``Z[k] = y_ref[k+1]`` as in :func:`inverse_data`.

    Returns
    -------
    ndarray (N, 2)
        ``u_ff[k]`` to apply over ``[t_k, t_{k+1})``; the last sample repeats the one before,
        and the values are clipped to the valve range 0-10 V.
    """
    n = len(reference.t)
    Z = reference.y_ref[1:]
    U0 = np.tile(np.asarray(u0, dtype=float), (n - 1, 1))
    pred = model.predict(Z, U0, mode="free-run")
    k0 = model.max_lag_
    u = np.vstack([U0[:k0], pred])
    u = np.vstack([u, u[-1:]])
    return np.clip(u, 0.0, 10.0)


@dataclass(frozen=True)
class PAMScenario:
    """Everything co-simulation scenario d needs: the plant, a reference, the identified
    inverse model and its feedforward voltages for that reference."""

    arm: PAMArm
    reference: PAMReference
    model: NARX
    u_ff: np.ndarray


def scenario_d(model=None, arm: PAMArm | None = None, **reference_options) -> PAMScenario:
    """Build scenario d. ``model`` is a fitted :class:`NARX`, a path to ``model.json`` or a
    directory holding one (written by ``cosim pam identify``); None identifies one first (about
    a second) on an APRBS experiment (``amplitude="uniform"``): a model trained on the paper's
    two-level PRBS has only seen two voltages per joint and extrapolates poorly on a smooth
    reference (measured on PAM2-A: feedforward RMS error 0.47 V on joint 1 against 0.10 V).
    Remaining keywords go to :func:`pam_reference`."""
    arm = PAMArm.default() if arm is None else arm
    if model is None:
        model = identify(run_experiment(arm, amplitude="uniform"), compare=False).model
    elif not isinstance(model, NARX):
        path = Path(model)
        model = NARX.load(path / "model.json" if path.is_dir() else path)
    reference = pam_reference(arm, **reference_options)
    return PAMScenario(arm=arm, reference=reference, model=model, u_ff=feedforward(model, reference))


@dataclass(frozen=True)
class PIDGains:
    """Discrete PID on each joint, ``u = u_ff + Kp e + Ki sum(e) h + Kd (e(k) - e(k-1)) / h`` with
    ``e = y_ref - y`` [rad]. The defaults (Kp 5 V/rad, Ki 20 V/(rad s), Kd 0) were tuned on PAM2-A
    at h = 0.1 s over Kp in {2, 5, 10}, Ki in {0, 5, 20}, Kd in {0, 0.2}: the best PID alone."""

    kp: tuple[float, float] = (5.0, 5.0)
    ki: tuple[float, float] = (20.0, 20.0)
    kd: tuple[float, float] = (0.0, 0.0)


def pid_voltage(u_ff, e, e_prev, integral, gains: PIDGains | None, h: float, limits, first: bool = False):
    """One sample of the joint PID of :class:`PIDGains` on top of the feedforward ``u_ff`` [V].

    ``e = y_ref - y`` [rad] now, ``e_prev`` one sample earlier, ``integral`` the sum of past
    ``e h``. The voltage is clipped to ``limits`` and the integrator holds while a joint is
    saturated (anti-windup). Returns ``(u, integral_next)``; ``gains=None`` is no feedback.
    """
    if gains is None:
        return np.clip(u_ff, *limits), integral
    kp, ki, kd = (np.asarray(g, dtype=float) for g in (gains.kp, gains.ki, gains.kd))
    d = np.zeros_like(e) if first else (e - e_prev) / h
    raw = u_ff + kp * e + ki * (integral + e * h) + kd * d
    u = np.clip(raw, *limits)
    return u, np.where(raw == u, integral + e * h, integral)


@dataclass(frozen=True)
class TrackingResult:
    """A tracking run: ``y[k]`` [rad] measured at ``t[k]``, ``u[k]`` [V] applied after it, and the
    RMS angle error per joint [rad]."""

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    rms: np.ndarray


def track(arm: PAMArm, reference: PAMReference, *, u_ff=None, gains: PIDGains | None = PIDGains(),
          substeps: int = 20) -> TrackingResult:
    """Run the arm along ``reference`` with feedforward ``u_ff`` (N, 2) [V] (None: 5 V), PID
    feedback ``gains`` (None: open loop), or both - the comparison of scenario d. The voltage is
    clipped to the valve range; the integrator stops while a joint is saturated (anti-windup).
    """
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
        u, integral = pid_voltage(ff[k], e, e_prev, integral, gains, h, (lo, hi), first=(k == 0))
        e_prev = e
        ys[k], us[k] = y, u
        x = np.asarray(step(x, u, p, h)).ravel()
    rms = np.sqrt(np.mean((ys - reference.y_ref[:, :2]) ** 2, axis=0))
    return TrackingResult(t=reference.t.copy(), y=ys, u=us, rms=rms)
