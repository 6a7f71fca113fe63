"""The neural NARX estimator: a one-hidden-layer FANN (eq. (5)) on NARX regressors (eqs. (7)-(8)) of the 6-PGK
paper, trained on-line (per-sample back-propagation), by batch back-propagation (seed 001), by
Levenberg-Marquardt, or by L-BFGS / Adam on generated C (:mod:`cosim.identification.simerr`), in
series-parallel (one-step) or parallel (free-run, simulation-error) configuration, optionally with a
linear bypass (``y = W2 F(W1 x + b1) + b2 + L x``, initialised from least-squares ARX).

The same class serves the 6-PGK inverse dynamics (6 pose channels in, 6 motor forces out,
``input_delay=1``) and the PAM arm of seed 001 (NARX11: 3 measured channels at lags 0 and 1,
2 control voltages at lag 1, ``input_delay=0``, 5 tanh hidden units: 57 weights).

Saved models (``save``/``load``, ``to_dict``/``from_dict``) follow the schema of
:mod:`symbolic.narx.schema` (a ``.json`` file, or an ``.npz`` file of the array fields plus a
``meta`` JSON entry), which every reader validates.

The network acts on *scaled* regressors: ``y_s = W2 F(W1 x_s + b1) + b2`` with ``x_s`` built
from the scaled channels in the column order of :mod:`symbolic.narx.regressors`, and
``y = offset + scale * y_s``. Floats are written with ``repr`` precision, so a JSON round
trip is exact.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from cosim.identification import fann
from cosim.identification.channels import channel_names, setup_channels
from cosim.identification.metrics import score as _score
from cosim.identification.progress import TrainingProgress
from cosim.io import atomic_write_bytes
from symbolic.narx.regressors import RegressorSpec
from symbolic.narx.schema import ARRAY_FIELDS, MODEL_FORMAT, MODEL_VERSION, OPTIONAL_ARRAY_FIELDS, validate

__all__ = ["NARX", "NotFittedError", "MODEL_FORMAT"]

_METHODS = ("online", "bp", "lm", "lbfgs", "adam")
_TRAINING = ("series-parallel", "parallel")
_SCALINGS = ("minmax", "standard", "none")


class NotFittedError(ValueError, AttributeError):
    """The estimator is used before ``fit``/``partial_fit``/``load``."""


class NARX:
    """Neural NARX model with a scikit-learn style interface.

    Parameters
    ----------
    input_lags : int or sequence of int
        Lags of each exogenous channel (``n_qp`` in eq. (7)); 0 leaves a channel out.
    output_lags : int or sequence of int
        Lags of each output channel (``n_Q`` in eq. (7)), lags ``1 .. n``.
    input_delay : int or sequence of int
        First lag of each exogenous channel: 1 in eq. (7) (``X(k-1)`` is the newest pose
        used), 0 when the current sample enters (the PAM NARX11 model uses ``y(k)``).
    hidden : int
        Number of hidden neurons ``n_h``.
    activation : {"tanh", "rbf"}
        Hidden-layer function (HTF or RBF, see :mod:`cosim.identification.fann`); the output layer is linear.
    method : {"online", "bp", "lm", "lbfgs", "adam"}
        ``"online"``: the paper's estimation and identification algorithm (estimate, then one
        per-sample gradient step with ``learning_rate``), ``max_iter`` passes (default 1).
        ``"bp"``: batch gradient descent on the MSSE (eq. (6) of seed 001), ``max_iter``
        iterations (default 100), optional ``momentum``. ``"lm"``: Levenberg-Marquardt on the
        same criterion, ``max_iter`` iterations (default 100), damping starting at ``mu``.
        ``"lbfgs"`` (default 1000 iterations) and ``"adam"`` (default 2000 steps of
        ``learning_rate``): the same criterion and its exact gradient as generated C
        (:mod:`cosim.identification.simerr`), fast on long records.
    learning_rate : float, optional
        ``gamma`` of the paper (on-line), the step of batch back-propagation, or Adam's step, > 0;
        ``None``: 0.25, or 1e-3 for Adam.
    max_iter : int, optional
        Passes (on-line) or iterations (batch); see ``method``.
    training : {"series-parallel", "parallel"}
        Batch methods only: fit the one-step predictor, or the free-run simulation
        (simulation-error / parallel training: gradients through the recurrence, by forward
        sensitivities for ``"bp"``/``"lm"`` and by CasADi's reverse mode for ``"lbfgs"``/``"adam"``).
        The free run starts from the measured outputs before it (warm-up from data).
    linear : bool, optional
        A linear bypass ``L x`` beside the tanh units, initialised with ``b2`` from least-squares
        ARX on the scaled training regressors (and ``W2 = 0``, so training starts from the ARX
        model). ``None``: on for parallel training by L-BFGS or Adam, off otherwise.
    horizon : int, "auto" or None
        Parallel training by L-BFGS or Adam: the length of the simulated segments in samples, each
        warmed up from the measured outputs before it (truncated simulation error); ``None``: one
        free run over the whole record. ``"auto"``: a curriculum of growing horizons from a few
        time constants of the ARX initialisation to the whole record (:func:`cosim.identification.simerr.auto_horizons`).
    alpha : float
        L2 regularisation ``alpha / 2 ||theta||^2`` of L-BFGS / Adam training, >= 0.
    scaling : {"minmax", "standard", "none"}
        Per-channel scaling fitted on the training data: to [-1, 1], to zero mean and unit
        standard deviation, or none. A channel with a declared range is scaled from it instead.
    input_range, output_range : sequence of (low, high), optional
        Declared ranges of the input and output channels (the robot's workspace and stroke, an
        FMU's min/max, in raw units), mapped to [-1, 1]; one pair for all channels or one per
        channel, ``None`` for a channel fitted on the training data. The scaling then does not
        depend on the data, in particular not on data the model is tested on.
    momentum : float
        Momentum in [0, 1) of batch back-propagation.
    adaptive : bool
        Batch back-propagation with an adaptive learning rate (the rule of MATLAB's ``traingdx``):
        after a step that lowers the MSSE the rate grows by 5 %; a step that raises it by more than
        4 % is undone, the rate shrinks by 30 % and the momentum restarts.
    init : {"uniform", "nguyen-widrow"}
        Initial weights: uniform in [-0.5, 0.5] (the 6-PGK paper's Step 0), or Nguyen-Widrow hidden
        weights (MATLAB's ``initnw``, the default of the toolbox seed 001 used) with uniform output weights.
    mu : float
        Initial Levenberg-Marquardt damping, > 0.
    divergence_limit : float
        Weight magnitude beyond which training counts as diverged (``diverged_`` is set,
        nothing is raised, predictions are NaN).
    random_state : int, sequence of int or None
        Seed of the initial weights, uniform in [-0.5, 0.5] (passed to ``numpy.random.default_rng``).

    Attributes
    ----------
    spec_ : RegressorSpec
    weights_ : dict
        ``W1 (n_h, n_x)``, ``b1``, ``W2 (n_y, n_h)``, ``b2`` acting on scaled data.
    input_offset_, input_scale_, output_offset_, output_scale_ : ndarray
    diverged_ : bool
    loss_curve_ : list of float
        MSSE (scaled units) per iteration of the batch methods, or per pass on-line
        (of the estimates made before each update).
    online_estimates_ : ndarray or None
        On-line: the estimates made before each update during the last pass (raw units),
        aligned with ``Y[k0:]``.
    training_snr_ : ndarray
        SNR per output channel on the training data (dB): on-line, of the estimates made
        before each update; batch, of the one-step prediction after training.
    linear_, learning_rate_ : bool, float
        The bypass and the step in use (the arguments, or their defaults).
    horizons_ : list of dict
        L-BFGS / Adam: per stage, the ``horizon`` simulated (samples), ``iterations``,
        ``evaluations``, ``seconds`` and the final ``loss``.

    Examples
    --------
    A known system ``y(k) = 0.6 y(k-1) + tanh(u_1(k-1) - 0.5 u_2(k-1))``, identified by Levenberg-Marquardt
    and judged one-step-ahead and in free run:

    >>> t = np.arange(300)
    >>> U = np.column_stack([np.sin(0.05 * t), np.cos(0.03 * t)])
    >>> Y = np.zeros((300, 1))
    >>> for k in range(1, 300):
    ...     Y[k] = 0.6 * Y[k - 1] + np.tanh(U[k - 1, 0] - 0.5 * U[k - 1, 1])
    >>> net = NARX(input_lags=1, output_lags=1, hidden=3, method="lm", max_iter=50, random_state=0).fit(U, Y)
    >>> net.spec_.feature_names(["u1", "u2"], ["y"]), net.n_weights_
    (['u1(k-1)', 'u2(k-1)', 'y(k-1)'], 16)
    >>> s = net.score(U, Y)
    >>> bool(s["one_step"].snr_med_db > 40 and s["free_run"].snr_med_db > 35)
    True
    """

    def __init__(
        self,
        input_lags=1,
        output_lags=1,
        *,
        input_delay=1,
        hidden: int = 5,
        activation: str = "tanh",
        method: str = "online",
        learning_rate: float | None = None,
        max_iter: int | None = None,
        training: str = "series-parallel",
        linear: bool | None = None,
        horizon=None,
        alpha: float = 0.0,
        scaling: str = "minmax",
        input_range=None,
        output_range=None,
        momentum: float = 0.0,
        adaptive: bool = False,
        init: str = "uniform",
        mu: float = 1e-3,
        divergence_limit: float = 1e6,
        random_state=None,
    ):
        self.input_lags = input_lags
        self.output_lags = output_lags
        self.input_delay = input_delay
        self.hidden = hidden
        self.activation = activation
        self.method = method
        self.learning_rate = learning_rate
        self.max_iter = max_iter
        self.training = training
        self.linear = linear
        self.horizon = horizon
        self.alpha = alpha
        self.scaling = scaling
        self.input_range = input_range
        self.output_range = output_range
        self.momentum = momentum
        self.adaptive = adaptive
        self.init = init
        self.mu = mu
        self.divergence_limit = divergence_limit
        self.random_state = random_state

    # ------------------------------------------------------------------ parameters
    _PARAMS = ("input_lags", "output_lags", "input_delay", "hidden", "activation", "method", "learning_rate",
               "max_iter", "training", "linear", "horizon", "alpha", "scaling", "input_range", "output_range",
               "momentum", "adaptive", "init", "mu", "divergence_limit", "random_state")

    def get_params(self, deep: bool = True) -> dict:
        """The constructor arguments (scikit-learn contract)."""
        return {k: getattr(self, k) for k in self._PARAMS}

    def set_params(self, **params) -> "NARX":
        """Set constructor arguments; an unknown name is an error."""
        for k, v in params.items():
            if k not in self._PARAMS:
                raise ValueError(f"unknown parameter {k!r} for NARX; valid: {', '.join(self._PARAMS)}")
            setattr(self, k, v)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={getattr(self, k)!r}" for k in self._PARAMS)
        return f"NARX({args})"

    def _validate(self) -> None:
        if isinstance(self.hidden, bool) or not isinstance(self.hidden, (int, np.integer)) or self.hidden < 1:
            raise ValueError(f"hidden must be an int >= 1, got {self.hidden!r}")
        if self.activation not in fann.ACTIVATIONS:
            raise ValueError(f"activation must be one of {fann.ACTIVATIONS}, got {self.activation!r}")
        if self.method not in _METHODS:
            raise ValueError(f"method must be one of {_METHODS}, got {self.method!r}")
        if self.training not in _TRAINING:
            raise ValueError(f"training must be one of {_TRAINING}, got {self.training!r}")
        if self.training == "parallel" and self.method == "online":
            raise ValueError("training='parallel' (free-run) needs a batch method ('bp' or 'lm'), got method='online'")
        if self.scaling not in _SCALINGS:
            raise ValueError(f"scaling must be one of {_SCALINGS}, got {self.scaling!r}")
        if self.learning_rate is not None and not (np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ValueError(f"learning_rate must be > 0 or None, got {self.learning_rate!r}")
        if self.linear not in (None, True, False):
            raise ValueError(f"linear must be True, False or None, got {self.linear!r}")
        if self.linear_ and self.method == "online":
            raise ValueError("the linear bypass (linear=True) needs a batch method, got method='online'")
        h = self.horizon
        if not (h is None or h == "auto" or (isinstance(h, (int, np.integer)) and not isinstance(h, bool) and h >= 1)):
            raise ValueError(f"horizon must be an int >= 1, 'auto' or None, got {h!r}")
        if h is not None and self.method not in ("lbfgs", "adam"):
            raise ValueError(f"horizon needs method 'lbfgs' or 'adam', got method={self.method!r}")
        if not (np.isfinite(self.alpha) and self.alpha >= 0):
            raise ValueError(f"alpha must be >= 0, got {self.alpha!r}")
        if self.max_iter is not None and (not isinstance(self.max_iter, (int, np.integer)) or self.max_iter < 1):
            raise ValueError(f"max_iter must be an int >= 1 or None, got {self.max_iter!r}")
        if not 0.0 <= self.momentum < 1.0:
            raise ValueError(f"momentum must be in [0, 1), got {self.momentum!r}")
        if self.adaptive not in (True, False):
            raise ValueError(f"adaptive must be True or False, got {self.adaptive!r}")
        if self.adaptive and self.method != "bp":
            raise ValueError(f"adaptive (learning rate) is for method='bp', got method={self.method!r}")
        if self.init not in ("uniform", "nguyen-widrow"):
            raise ValueError(f"init must be 'uniform' or 'nguyen-widrow', got {self.init!r}")
        if not self.mu > 0:
            raise ValueError(f"mu must be > 0, got {self.mu!r}")
        if not self.divergence_limit > 0:
            raise ValueError(f"divergence_limit must be > 0, got {self.divergence_limit!r}")

    def _iterations(self) -> int:
        if self.max_iter is not None:
            return int(self.max_iter)
        return {"online": 1, "lbfgs": 1000, "adam": 2000}.get(self.method, 100)

    @property
    def learning_rate_(self) -> float:
        """The step in use: ``learning_rate``, or its default for the method (0.25; Adam 1e-3)."""
        if self.learning_rate is not None:
            return float(self.learning_rate)
        return 1e-3 if self.method == "adam" else 0.25

    @property
    def linear_(self) -> bool:
        """Whether the network has the linear bypass (``linear``, or its default for the method and training)."""
        if self.linear is not None:
            return bool(self.linear)
        return self.training == "parallel" and self.method in ("lbfgs", "adam")

    # ------------------------------------------------------------------ setup helpers
    def _setup(self, U, Y, input_names, output_names, input_units, output_units):
        self._validate()
        spec, U, Y = setup_channels(self, U, Y, input_names, output_names, input_units, output_units)
        n_out = spec.n_outputs
        if self.init == "nguyen-widrow":
            self.weights_ = _nguyen_widrow(spec.n_features, int(self.hidden), n_out, self.random_state)
        else:
            self.weights_ = fann.init_weights(spec.n_features, int(self.hidden), n_out, self.random_state)
        if self.linear_:
            self.weights_["L"] = np.zeros((n_out, spec.n_features))
        self.n_features_in_ = spec.n_inputs
        self.diverged_ = False
        self.loss_curve_ = []
        self.online_estimates_ = None
        self._history = None
        return U, Y

    def _check_fitted(self) -> None:
        if not hasattr(self, "weights_"):
            raise NotFittedError("this NARX is not fitted yet: call fit, partial_fit or NARX.load first")

    def _scaled(self, U, Y):
        return (U - self.input_offset_) / self.input_scale_, (Y - self.output_offset_) / self.output_scale_

    def _unscale(self, Ys):
        return self.output_offset_ + self.output_scale_ * Ys

    @property
    def max_lag_(self) -> int:
        """``k0``: predictions start at this sample index."""
        self._check_fitted()
        return self.spec_.max_lag

    @property
    def n_weights_(self) -> int:
        """Number of weights and biases."""
        self._check_fitted()
        n_x, n_y = self.spec_.n_features, self.spec_.n_outputs
        extra = n_x * n_y if "L" in self.weights_ else 0
        return fann.n_weights(n_x, int(self.weights_["W1"].shape[0]), n_y) + extra

    # ------------------------------------------------------------------ training
    def fit(self, U, Y, *, input_names=None, output_names=None, input_units=None, output_units=None) -> "NARX":
        """Fit on channel time series: ``U`` (N, n_inputs) exogenous channels, ``Y`` (N, n_outputs) outputs.

        Regressors are built internally (eqs. (7)-(8)); scaling is fitted on this data. Names
        and units label the channels in reports, ONNX metadata and saved models.
        Returns ``self``. A diverged training sets ``diverged_`` and does not raise.
        """
        U, Y = self._setup(U, Y, input_names, output_names, input_units, output_units)
        Us, Ys = self._scaled(U, Y)
        if self.method == "online":
            for _ in range(self._iterations()):
                self._online_pass(Us, Ys, Y)
                if self.diverged_:
                    break
        else:
            self._batch(Us, Ys)
            if not self.diverged_:
                X, _ = self.spec_.build(Us, Ys)
                est = self._unscale(fann.forward(self.weights_, X, self.activation))
                self.training_snr_ = _score(Y[self.spec_.max_lag :], est).snr_db
        self._history = (_tail(U, self.spec_.max_lag), _tail(Y, self.spec_.max_lag))
        return self

    def partial_fit(self, U, Y, *, input_names=None, output_names=None, input_units=None,
                    output_units=None) -> "NARX":
        """One on-line pass (estimate, then update, per sample) over a new chunk of data.

        The first call sets up the model (scaling from this chunk); later calls continue
        from the stored weights and from the last ``k0`` samples of the previous chunk, so
        feeding a series in chunks equals feeding it at once. Only ``method="online"``.
        """
        if not hasattr(self, "weights_"):
            if self.method != "online":
                raise ValueError(f"partial_fit is on-line learning and needs method='online', got {self.method!r}")
            U, Y = self._setup(U, Y, input_names, output_names, input_units, output_units)
            Uf, Yf = U, Y
        else:
            self._validate()
            U, Y = self.spec_.check_data(U, Y, min_rows=1)
            if len(U) != len(Y):
                raise ValueError(f"inputs and outputs must have the same number of samples, got {len(U)} and {len(Y)}")
            if self._history is None:  # a loaded model: no previous chunk to continue from
                Uf, Yf = U, Y
            else:
                hu, hy = self._history
                Uf, Yf = np.concatenate([hu, U]), np.concatenate([hy, Y])
        if not self.diverged_:
            Us, Ys = self._scaled(Uf, Yf)
            self._online_pass(Us, Ys, Yf)
        # copies: the caller may reuse (and overwrite) the arrays it passed in
        k0 = self.spec_.max_lag
        self._history = (_tail(Uf, k0), _tail(Yf, k0))
        return self

    def _online_pass(self, Us, Ys, Y) -> None:
        if len(Us) <= self.spec_.max_lag:  # not one whole regressor yet (a short first chunk of a loaded model)
            return
        X, T = self.spec_.build(Us, Ys)
        w = {k: v[None] for k, v in self.weights_.items()}
        res = fann.online_run(w, X, T, self.learning_rate_, self.activation, limit=self.divergence_limit, store=True)
        weights = None if res.diverged[0] else {k: v[0] for k, v in res.weights.items()}
        self._record_pass(weights, res.estimates[0], Y[self.spec_.max_lag :], float(res.sq_error[0].sum()))

    def _record_pass(self, weights, estimates, targets, sq_error) -> None:
        """Store the outcome of one on-line pass; ``weights=None`` marks it diverged."""
        if weights is None:
            self.diverged_ = True
            self.training_snr_ = np.full(self.spec_.n_outputs, np.nan)
            self.online_estimates_ = np.full(np.shape(estimates), np.nan)
            self.loss_curve_.append(float("nan"))
            return
        self.weights_ = weights
        est = self._unscale(estimates)
        self.online_estimates_ = est
        self.training_snr_ = _score(targets, est).snr_db
        self.loss_curve_.append(sq_error / (2 * len(estimates)))

    # ------------------------------------------------------------------ streaming hooks
    def start_online(self, n_inputs: int, n_outputs: int) -> dict:
        """Hook for a streaming learner (:class:`cosim.identification.online.OnlineLearner`): the on-line state.

        An unfitted estimator is set up as the first :meth:`partial_fit` call would, but
        without data, so it needs ``scaling="none"`` (a streaming learner scales the channels
        itself). A fitted one must have ``n_inputs`` inputs and ``n_outputs`` outputs.

        Returns
        -------
        dict
            ``weights`` (dict of copies of ``weights_``, scaled units), ``history`` (copies of
            the last ``k0`` input and output samples of the previous pass, or ``None``) and
            ``diverged`` (bool).
        """
        if self.method != "online":
            raise ValueError(f"on-line streaming needs method='online', got {self.method!r}")
        if not hasattr(self, "weights_"):
            if self.scaling != "none":
                raise ValueError(f"on-line streaming without data needs scaling='none', got {self.scaling!r}")
            self._validate()
            k0 = RegressorSpec.create(n_inputs, n_outputs, self.input_lags, self.output_lags,
                                      self.input_delay).max_lag
            self._setup(np.zeros((k0 + 1, n_inputs)), np.zeros((k0 + 1, n_outputs)), None, None, None, None)
        else:
            self._validate()
            if (self.spec_.n_inputs, self.spec_.n_outputs) != (n_inputs, n_outputs):
                raise ValueError(f"the estimator has {self.spec_.n_inputs} inputs and {self.spec_.n_outputs} outputs, "
                                 f"the stream {n_inputs} and {n_outputs}")
        history = getattr(self, "_history", None)
        return {"weights": {k: np.array(v, dtype=float) for k, v in self.weights_.items()},
                "history": None if history is None else (history[0].copy(), history[1].copy()),
                "diverged": bool(self.diverged_)}

    def record_online(self, weights, estimates, targets, history) -> "NARX":
        """Hook for a streaming learner: store a streamed segment as :meth:`partial_fit` over it would.

        Parameters
        ----------
        weights : dict or None
            The weights after the segment (scaled units); ``None`` if training diverged in it.
        estimates : ndarray, shape (n, n_outputs)
            The estimates made before each update, scaled units.
        targets : ndarray, shape (n, n_outputs)
            The measured outputs they estimate, raw units.
        history : (ndarray, ndarray)
            The last ``k0`` input and output samples (raw units), to continue from.
        """
        self._check_fitted()
        estimates = np.asarray(estimates, dtype=float)
        targets = np.asarray(targets, dtype=float)
        if estimates.shape != targets.shape or estimates.ndim != 2 or estimates.shape[1] != self.spec_.n_outputs:
            raise ValueError(f"estimates {estimates.shape} and targets {targets.shape} must both be "
                             f"(n, {self.spec_.n_outputs})")
        if not self.diverged_ and len(estimates):
            if weights is not None:
                weights = {k: np.array(weights[k], dtype=float) for k in ("W1", "b1", "W2", "b2")}
            ts = (targets - self.output_offset_) / self.output_scale_
            self._record_pass(weights, estimates, targets, float(np.sum((ts - estimates) ** 2)))
        self._history = (np.array(history[0], dtype=float), np.array(history[1], dtype=float))
        return self

    def _shapes(self):
        return self.spec_.n_features, int(self.weights_["W1"].shape[0]), self.spec_.n_outputs

    def _pack(self, w) -> np.ndarray:
        """Flat parameters: :func:`fann.flatten` then ``L.ravel()`` (the layout of :mod:`symbolic.narx.simulation`)."""
        theta = fann.flatten(w)
        return np.concatenate([theta, np.asarray(w["L"], dtype=float).ravel()]) if "L" in w else theta

    def _unpack(self, theta) -> dict:
        n_x, n_h, n_y = self._shapes()
        n_w = fann.n_weights(n_x, n_h, n_y)
        w = fann.unflatten(theta[:n_w], n_x, n_h, n_y)
        if "L" in self.weights_:
            w["L"] = np.asarray(theta[n_w:], dtype=float).reshape(n_y, n_x).copy()
        return w

    def _init_linear(self, Us, Ys) -> None:
        """The bypass ``L`` and ``b2`` from least squares on the scaled training regressors (ARX), ``W2 = 0``."""
        X, T = self.spec_.build(Us, Ys)
        A = np.hstack([X, np.ones((len(X), 1))])
        coef, *_ = np.linalg.lstsq(A, T, rcond=None)
        self.weights_["L"] = coef[:-1].T.copy()
        self.weights_["b2"] = coef[-1].copy()
        self.weights_["W2"] = np.zeros_like(self.weights_["W2"])

    def _residuals(self, theta, Us, Ys, with_jacobian: bool):
        """Predictions minus targets (scaled, flattened) and optionally their Jacobian, one-step or free-run."""
        w = self._unpack(theta)
        if self.training == "series-parallel":
            X, T = self.spec_.build(Us, Ys)
            if with_jacobian:
                Yh, J = fann.jacobian(w, X, self.activation)
                return (Yh - T).ravel(), J.reshape(-1, J.shape[-1])
            return (fann.forward(w, X, self.activation) - T).ravel(), None
        k0 = self.spec_.max_lag
        Xu = self.spec_.build_input_part(Us)
        T = Ys[k0:]
        if with_jacobian:
            Yh, J = _freerun_sensitivity(w, Xu, Ys[:k0], self.spec_.output_columns, self.activation)
            return (Yh - T).ravel(), J.reshape(-1, J.shape[-1])
        Yh = fann.freerun_batch({k: v[None] for k, v in w.items()}, Xu, Ys[:k0], self.spec_.output_columns,
                                self.activation)[0]
        return (Yh - T).ravel(), None

    def _batch(self, Us, Ys) -> None:
        if self.linear_:
            self._init_linear(Us, Ys)
        if self.method in ("lbfgs", "adam"):
            self._simulation_error(Us, Ys)
            return
        theta = self._pack(self.weights_)
        n_rows = len(Us) - self.spec_.max_lag

        def loss(r):
            return float(r @ r / (2 * n_rows))  # MSSE, eq. (6) of seed 001

        limit = self.divergence_limit
        progress = TrainingProgress(f"NARX {self.method}", self._iterations())
        with np.errstate(over="ignore", invalid="ignore"):
            r, J = self._residuals(theta, Us, Ys, True)
            current = loss(r)
            if self.method == "bp":
                velocity = np.zeros_like(theta)
                rate = self.learning_rate_
                for it in range(self._iterations()):
                    progress.update(it + 1, current)
                    if not np.isfinite(current) or np.abs(theta).max() > limit:
                        break
                    grad = J.T @ r / n_rows
                    step = self.momentum * velocity - rate * grad
                    r_new, J_new = self._residuals(theta + step, Us, Ys, True)
                    new = loss(r_new)
                    if self.adaptive and not new <= 1.04 * current:  # traingdx: undo, slow down, drop momentum
                        rate *= 0.7
                        velocity = np.zeros_like(theta)
                        self.loss_curve_.append(current)
                        continue
                    if self.adaptive and new < current:
                        rate *= 1.05
                    theta, velocity, r, J, current = theta + step, step, r_new, J_new, new
                    self.loss_curve_.append(current)
            else:
                mu = float(self.mu)
                eye = np.eye(theta.size)
                for it in range(self._iterations()):
                    progress.update(it + 1, current)
                    g = J.T @ r
                    H = J.T @ J
                    accepted = False
                    while mu < 1e12:
                        try:
                            step = np.linalg.solve(H + mu * eye, g)
                        except np.linalg.LinAlgError:
                            mu *= 10.0
                            continue
                        trial = theta - step
                        r_trial, _ = self._residuals(trial, Us, Ys, False)
                        new = loss(r_trial)
                        if np.isfinite(new) and new < current:
                            theta, accepted = trial, True
                            mu = max(mu / 10.0, 1e-15)
                            break
                        mu *= 10.0
                    if not accepted:
                        break
                    r, J = self._residuals(theta, Us, Ys, True)
                    current = loss(r)
                    self.loss_curve_.append(current)
        self._finish(theta, current)

    def _finish(self, theta, current) -> None:
        limit = self.divergence_limit
        if not np.isfinite(current) or not np.isfinite(theta).all() or np.abs(theta).max() > limit:
            self.diverged_ = True
            self.training_snr_ = np.full(self.spec_.n_outputs, np.nan)
            return
        self.weights_ = self._unpack(theta)

    def _simulation_error(self, Us, Ys) -> None:
        """L-BFGS or Adam on the (truncated) free-run MSSE through generated C, :mod:`cosim.identification.simerr`."""
        from cosim.identification.simerr import SimulationError, auto_horizons, minimise

        if self.training == "series-parallel":
            horizons = [1]  # one-step prediction: every segment is one sample warmed up from data
        elif self.horizon == "auto":
            horizons = auto_horizons(self.spec_, self.weights_.get("L"), len(Us))
        else:
            horizons = [self.horizon]
        theta = self._pack(self.weights_)
        budget = self._iterations()
        current = np.inf
        self.horizons_ = []
        for i, horizon in enumerate(horizons):
            problem = SimulationError(self.spec_, int(self.weights_["W1"].shape[0]), self.activation, self.linear_,
                                      horizon, float(self.alpha)).setup(Us, Ys)
            share = budget // len(horizons) + (1 if i < budget % len(horizons) else 0)
            res = minimise(problem, theta, optimiser=self.method, max_iter=max(share, 1),
                           learning_rate=self.learning_rate_,
                           progress=TrainingProgress(f"NARX {self.method}, horizon {problem.horizon_}", max(share, 1)))
            theta = res.theta
            current = res.loss_curve[-1] if res.loss_curve else np.inf
            self.loss_curve_.extend(float(v) for v in res.loss_curve)
            self.horizons_.append({"horizon": problem.horizon_, "iterations": len(res.loss_curve) - 1,
                                   "evaluations": res.n_evaluations, "seconds": res.seconds,
                                   "loss": float(problem.loss_grad(theta)[0])})
            current = self.horizons_[-1]["loss"]
        self._finish(theta, current if current < 1e29 else np.inf)

    # ------------------------------------------------------------------ prediction
    def predict(self, U, Y, mode: str = "one-step") -> np.ndarray:
        """Predict the output channels for samples ``k0 .. N-1`` (``k0 = max_lag_``).

        Parameters
        ----------
        U : ndarray, shape (N, n_inputs)
        Y : ndarray, shape (N, n_outputs) or (M >= k0, n_outputs)
            Measured outputs. ``"one-step"`` uses all of them (series-parallel); ``"free-run"``
            uses only the first ``k0`` samples as initial conditions and feeds back its own
            predictions (parallel).
        mode : {"one-step", "free-run"}

        Returns
        -------
        ndarray, shape (N - k0, n_outputs)
            Aligned with ``Y[k0:]``; NaN everywhere if training diverged.
        """
        self._check_fitted()
        if mode not in ("one-step", "free-run"):
            raise ValueError(f"mode must be 'one-step' or 'free-run', got {mode!r}")
        k0 = self.spec_.max_lag
        if mode == "one-step":
            U, Y = self.spec_.check_data(U, Y)
        else:
            U, Y = self.spec_.check_data(U, Y, min_rows=k0 + 1)
            if len(Y) < k0:
                raise ValueError(f"free-run needs the first {k0} output samples as initial conditions, got {len(Y)}")
        if self.diverged_:
            return np.full((len(U) - k0, self.spec_.n_outputs), np.nan)
        Us, Ys = self._scaled(U, Y)
        if mode == "one-step":
            X, _ = self.spec_.build(Us, Ys)
            Yh = fann.forward(self.weights_, X, self.activation)
        else:
            Xu = self.spec_.build_input_part(Us)
            w = {k: v[None] for k, v in self.weights_.items()}
            Yh = fann.freerun_batch(w, Xu, Ys[:k0], self.spec_.output_columns, self.activation)[0]
        return self._unscale(Yh)

    def score(self, U, Y) -> dict:
        """One-step and free-run :class:`cosim.identification.metrics.Scores` on ``Y[k0:]``, side by side."""
        self._check_fitted()
        k0 = self.spec_.max_lag
        U, Y = self.spec_.check_data(U, Y)
        return {
            mode.replace("-", "_"): _score(Y[k0:], self.predict(U, Y, mode), self.output_names_)
            for mode in ("one-step", "free-run")
        }

    # ------------------------------------------------------------------ persistence
    def to_dict(self) -> dict:
        """The documented model dict (numpy arrays for the weight and scaling entries)."""
        self._check_fitted()
        d = {
            "format": MODEL_FORMAT,
            "version": MODEL_VERSION,
            "activation": self.activation,
            "input_lags": list(self.spec_.input_lags),
            "input_delay": list(self.spec_.input_delay),
            "output_lags": list(self.spec_.output_lags),
            "input_names": list(self.input_names_),
            "output_names": list(self.output_names_),
            "input_units": list(self.input_units_),
            "output_units": list(self.output_units_),
            "input_offset": self.input_offset_,
            "input_scale": self.input_scale_,
            "output_offset": self.output_offset_,
            "output_scale": self.output_scale_,
            **{k: self.weights_[k] for k in ("W1", "b1", "W2", "b2", "L") if k in self.weights_},
            "hyperparameters": {k: v for k, v in self.get_params().items() if _jsonable(v)},
            "training": {
                "diverged": bool(self.diverged_),
                "snr_db": [float(v) for v in getattr(self, "training_snr_", [])],
                "snr_med_db": float(np.mean(self.training_snr_)) if hasattr(self, "training_snr_") else None,
                "loss_curve": [float(v) for v in self.loss_curve_],
            },
        }
        return d

    @classmethod
    def from_dict(cls, d: dict, *, source=None) -> "NARX":
        """Rebuild a fitted estimator from :meth:`to_dict` output (arrays or lists).

        Raises
        ------
        symbolic.narx.schema.ModelSchemaError
            (a ``ValueError``) if ``d`` does not follow the schema; the message names ``source``
            (the file, if any) and the field.
        """
        checked = validate(d, source=source)
        spec, arr = checked.spec, checked.arrays
        hp = dict(d.get("hyperparameters") or {})
        hp.update(input_lags=list(spec.input_lags), output_lags=list(spec.output_lags),
                  input_delay=list(spec.input_delay), activation=checked.activation)
        model = cls(**{k: v for k, v in hp.items() if k in cls._PARAMS})
        model.hidden = checked.n_hidden
        model.spec_ = spec
        model.weights_ = {k: arr[k] for k in ("W1", "b1", "W2", "b2", "L") if k in arr}
        model.linear = "L" in arr
        model.input_offset_, model.input_scale_ = arr["input_offset"], arr["input_scale"]
        model.output_offset_, model.output_scale_ = arr["output_offset"], arr["output_scale"]
        model.input_names_ = tuple(d.get("input_names") or channel_names(None, spec.n_inputs, "u", ""))
        model.output_names_ = tuple(d.get("output_names") or channel_names(None, spec.n_outputs, "y", ""))
        model.input_units_ = tuple(d.get("input_units") or ("",) * spec.n_inputs)
        model.output_units_ = tuple(d.get("output_units") or ("",) * spec.n_outputs)
        tr = d.get("training") or {}
        model.diverged_ = bool(tr.get("diverged", False))
        model.loss_curve_ = list(tr.get("loss_curve", []))
        if tr.get("snr_db"):
            model.training_snr_ = np.asarray(tr["snr_db"], dtype=float)
        model.n_features_in_ = spec.n_inputs
        model.online_estimates_ = None
        model._history = None
        return model

    def save(self, path) -> Path:
        """Write the model as ``.json`` or ``.npz`` (schema: :mod:`symbolic.narx.schema`), all or nothing.

        Returns the path.
        """
        path = Path(path)
        d = self.to_dict()
        if path.suffix == ".json":
            out = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}
            data = json.dumps(out, indent=1, allow_nan=True).encode("utf-8")
        elif path.suffix == ".npz":
            arrays = [k for k in ARRAY_FIELDS + OPTIONAL_ARRAY_FIELDS if k in d]
            meta = {k: v for k, v in d.items() if k not in arrays}
            buf = io.BytesIO()
            np.savez(buf, meta=np.array(json.dumps(meta)), **{k: np.asarray(d[k]) for k in arrays})
            data = buf.getvalue()
        else:
            raise ValueError(f"model file must end in .json or .npz, got {path.name!r}")
        return atomic_write_bytes(path, data)

    @classmethod
    def load(cls, path) -> "NARX":
        """Read a model written by :meth:`save`, validated against :mod:`symbolic.narx.schema`.

        Raises
        ------
        ValueError
            Not JSON or NPZ, unreadable, or not following the schema (the message names the file and the field).
        """
        path = Path(path)
        if path.suffix == ".json":
            with open(path, encoding="utf-8") as fh:
                try:
                    d = json.load(fh)
                except json.JSONDecodeError as exc:
                    raise ValueError(f"{path} is not valid JSON: {exc}") from None
        elif path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                if "meta" not in z:
                    raise ValueError(f"{path} has no 'meta' entry: not a {MODEL_FORMAT} file")
                d = json.loads(str(z["meta"]))
                d.update({k: z[k] for k in ARRAY_FIELDS + OPTIONAL_ARRAY_FIELDS if k in z})
        else:
            raise ValueError(f"model file must end in .json or .npz, got {path.name!r}")
        return cls.from_dict(d, source=path)


def _nguyen_widrow(n_x: int, n_h: int, n_y: int, seed) -> dict:
    """Nguyen-Widrow initial weights for inputs in [-1, 1]: hidden rows of norm ``0.7 n_h^(1/n_x)`` with spread
    biases, output weights uniform in [-0.5, 0.5]; reproducible from ``seed``."""
    w = fann.init_weights(n_x, n_h, n_y, seed)
    rng = np.random.default_rng(seed)
    beta = 0.7 * n_h ** (1.0 / n_x)
    W1 = rng.uniform(-1.0, 1.0, (n_h, n_x))
    w["W1"] = beta * W1 / np.linalg.norm(W1, axis=1, keepdims=True)
    w["b1"] = beta * np.linspace(-1.0, 1.0, n_h) * (np.sign(w["W1"][:, 0]) if n_h > 1 else 0.0)
    return w


def _jsonable(v) -> bool:
    try:
        json.dumps(v)
        return True
    except TypeError:
        return False


def _tail(A: np.ndarray, n: int) -> np.ndarray:
    """A copy of the last ``n`` rows of ``A`` (all of them if it has fewer)."""
    return A[max(len(A) - n, 0) :].copy()


def _freerun_sensitivity(w, Xu, Y0, output_columns, activation):
    """Free-run prediction and its Jacobian w.r.t. the flat weights by forward sensitivity propagation.

    ``dy(k)/dtheta = df/dtheta|_x(k) + sum_(c,l) df/dx_(c,l) dy_c(k-l)/dtheta``; the measured
    initial conditions have zero sensitivity. With a linear bypass ``L`` its block follows the
    network's, as in :meth:`NARX._pack`.
    """
    W1, b1, W2, b2 = w["W1"], w["b1"], w["W2"], w["b2"]
    L = w.get("L")
    n_h, n_x = W1.shape
    n_y = W2.shape[0]
    n_net = fann.n_weights(n_x, n_h, n_y)
    n_w = n_net + (n_y * n_x if L is not None else 0)
    k0 = Y0.shape[0]
    Np, n_xu = Xu.shape
    ch = np.array([c for c, _ in output_columns], dtype=int)
    lag = np.array([lg for _, lg in output_columns], dtype=int)
    ybuf = np.zeros((k0 + Np, n_y))
    ybuf[:k0] = Y0
    sbuf = np.zeros((k0 + Np, n_y, n_w))
    eye = np.eye(n_y)
    i1 = n_h * n_x
    for i in range(Np):
        k = k0 + i
        x = np.concatenate([Xu[i], ybuf[k - lag, ch]])
        a = W1 @ x + b1
        h, dh = fann._act(a, activation)
        ybuf[k] = W2 @ h + b2 + (L @ x if L is not None else 0.0)
        G = W2 * dh  # (n_y, n_h)
        Jd = np.empty((n_y, n_w))
        Jd[:, :i1] = (G[:, :, None] * x[None, None, :]).reshape(n_y, i1)
        Jd[:, i1 : i1 + n_h] = G
        Jd[:, i1 + n_h : i1 + n_h + n_y * n_h] = (eye[:, :, None] * h[None, None, :]).reshape(n_y, n_y * n_h)
        Jd[:, i1 + n_h + n_y * n_h : n_net] = eye
        if L is not None:
            Jd[:, n_net:] = (eye[:, :, None] * x[None, None, :]).reshape(n_y, n_y * n_x)
        if len(ch):
            Jx = G @ W1[:, n_xu:]  # (n_y, n_yc)
            if L is not None:
                Jx = Jx + L[:, n_xu:]
            Jd += Jx @ sbuf[k - lag, ch]
        sbuf[k] = Jd
    return ybuf[k0:], sbuf[k0:]
