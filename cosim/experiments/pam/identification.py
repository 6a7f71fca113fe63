"""The inverse MIMO NARX11 model of seed 001: identification on a PRBS experiment and its scores, one-step and free-run.

Structure (seed 001, Fig. 8 and Table 2)
----------------------------------------
Table 2 lists 57 weights = 5 (8 + 1) + 2 (5 + 1): 8 network inputs, 5 hidden tanh units, 2
linear outputs. Fig. 8 labels the inputs ``u11/u21, u12/u22, u13/u23`` and the recurrent
``y1(t-1), y2(t-1)`` and identifies them with the measured y1(k), y2(k), yF(k) and the
delayed voltages u1(k-1), u2(k-1). Eight inputs come out when each measured channel enters at
lags 0 and 1 (n_A = n_B = 1): the three pairs ``u1c/u2c`` are channel c at k and k-1. In the
regressor order of :mod:`symbolic.narx.regressors` (lag-major) Table 2's input index j is::

    j = 1 y1(k)   2 y2(k)   3 yF(k)   4 y1(k-1)   5 y2(k-1)   6 yF(k-1)   7 u1(k-1)   8 u2(k-1)

This is ``NARX(input_lags=2, input_delay=0, output_lags=1, hidden=5, activation="tanh")``
with exogenous channels (y1, y2, yF) and outputs (u1, u2), trained on the data of
:func:`cosim.experiments.pam.experiment.inverse_data` (the sensor sample at t_{k+1} beside u(k)).

Training
--------
Batch back-propagation (:func:`identify`, ``method="bp"``) for 100 iterations on 40-80 s,
validated on 0-40 s, is the paper's protocol and the default. Levenberg-Marquardt
(``method="lm"``) is the second-order alternative; ``compare=True`` trains it on the same data
for the report. The spread of both over PRBS seeds is in the README.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from cosim.experiments.pam.experiment import PAMExperiment, inverse_data
from cosim.identification import metrics
from cosim.identification.narx import NARX
from symbolic.pam2 import INPUT_NAMES, INPUT_UNITS, OUTPUT_NAMES, OUTPUT_UNITS

__all__ = ["TRAIN_WINDOW", "VALIDATION_WINDOW", "HYPERPARAMETERS", "PAMIdentification", "identify", "evaluate"]

_log = logging.getLogger(__name__)

#: Training and validation windows of seed 001 [s], on the time of the voltage sample.
TRAIN_WINDOW = (40.0, 80.0)
VALIDATION_WINDOW = (0.0, 40.0)
#: The training settings of each method. bp: MATLAB's traingdx rule (adaptive rate from 0.02, momentum 0.9) from Nguyen-Widrow weights, the angles
#: entering in degrees and the force in newtons, unscaled (benchmarks/bench_pam_bp.py measures the choices)
HYPERPARAMETERS = {"bp": {"learning_rate": 0.02, "momentum": 0.9, "adaptive": True, "init": "nguyen-widrow",
                          "input_range": [(-np.pi / 180, np.pi / 180)] * 2 + [(-1.0, 1.0)]},
                   "lm": {"learning_rate": 0.5, "momentum": 0.0}}
#: The inverse model's exogenous inputs: the sensors y1, y2, yF.
_MEASURED, _MEASURED_UNITS = OUTPUT_NAMES[:3], OUTPUT_UNITS[:3]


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
    windows: dict = field(default_factory=lambda: {"train": TRAIN_WINDOW, "validation": VALIDATION_WINDOW})

    def summary(self) -> dict:
        """The figures of the run as JSON-ready types (``report.json``)."""
        out = {"method": self.method, "restarts": self.restarts, "chosen_seed": self.chosen_seed,
               "n_weights": int(self.model.n_weights_), "loss_curve": [float(v) for v in self.model.loss_curve_],
               "windows_s": {k: list(v) for k, v in self.windows.items()}}
        for split in self.scores:
            for mode in self.scores[split]:
                s = self.scores[split][mode]
                out[f"{split}_{mode}"] = {**s.to_dict(), "max_error_V": self.max_error[split][mode].tolist(),
                                          "msse_scaled": self.msse_scaled[split][mode]}
        out["comparison"] = self.comparison
        return out


def _fit(method: str, seed: int, Z, U, max_iter: int, hidden: int) -> NARX:
    model = NARX(input_lags=2, output_lags=1, input_delay=0, hidden=hidden, activation="tanh", method=method,
                 max_iter=max_iter, scaling="minmax", random_state=seed, **HYPERPARAMETERS[method])
    return model.fit(Z, U, input_names=_MEASURED, output_names=INPUT_NAMES, input_units=_MEASURED_UNITS,
                     output_units=INPUT_UNITS)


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
    if method not in HYPERPARAMETERS:
        raise ValueError(f"method must be one of {sorted(HYPERPARAMETERS)}, got {method!r}")
    if isinstance(restarts, bool) or not isinstance(restarts, (int, np.integer)) or restarts < 1:
        raise ValueError(f"restarts must be an int >= 1, got {restarts!r}")
    t, Z, U = inverse_data(experiment)
    train = _window(t, train_window, "training")
    _window(t, validation_window, "validation")  # fail early, before training, if it is empty
    best, best_loss, best_seed = None, np.inf, seed
    for k, s in enumerate(range(seed, seed + int(restarts))):
        _log.info(f"PAM identification ({method}): training weight set {k + 1}/{restarts} (seed {s}, "
                  f"{max_iter} iterations, {int(np.sum(train))} samples)")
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
            scores[split][key] = metrics.score(target, pred, INPUT_NAMES)
            max_error[split][key] = np.max(np.abs(pred - target), axis=0)
            msse_scaled[split][key] = metrics.msse(target / scale, pred / scale)
    return PAMIdentification(model=model, method=str(model.method), restarts=1,
                             chosen_seed=model.random_state, scores=scores, max_error=max_error,
                             msse_scaled=msse_scaled, predictions=predictions, t=times, targets=targets,
                             windows={"train": tuple(train_window), "validation": tuple(validation_window)})
