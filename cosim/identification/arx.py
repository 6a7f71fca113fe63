"""The linear ARX baseline: least squares on the same regressors (eqs. (7)-(8)) as the neural NARX model.

``y(k) = A x(k) + c`` with ``x(k)`` the regressor of :mod:`symbolic.narx.regressors`; fitted by
ordinary least squares (optionally ridge-regularised), predicted one-step-ahead or free-run.
"""

from __future__ import annotations

import numpy as np

from cosim.identification.metrics import score as _score
from symbolic.narx.regressors import RegressorSpec

__all__ = ["ARX"]


class ARX:
    """Linear ARX model with the regressor layout of :class:`cosim.identification.narx.NARX`.

    Parameters
    ----------
    input_lags, output_lags, input_delay
        As for :class:`cosim.identification.narx.NARX`.
    ridge : float
        Tikhonov regularisation ``>= 0`` added to the normal equations (0: plain least squares).

    Attributes
    ----------
    spec_ : RegressorSpec
    coef_ : ndarray, shape (n_outputs, n_features)
    intercept_ : ndarray, shape (n_outputs,)

    Examples
    --------
    Least squares recovers a linear system ``y(k) = 0.5 u(k-1) + 0.3 y(k-1)`` exactly:

    >>> rng = np.random.default_rng(0)
    >>> u = rng.standard_normal((100, 1))
    >>> y = np.zeros((100, 1))
    >>> for k in range(1, 100):
    ...     y[k] = 0.5 * u[k - 1] + 0.3 * y[k - 1]
    >>> ARX(input_lags=1, output_lags=1).fit(u, y).coef_.round(9)
    array([[0.5, 0.3]])
    """

    def __init__(self, input_lags=1, output_lags=1, *, input_delay=1, ridge: float = 0.0):
        self.input_lags = input_lags
        self.output_lags = output_lags
        self.input_delay = input_delay
        self.ridge = ridge

    def fit(self, U, Y) -> "ARX":
        """Least-squares fit on channel series ``U`` (N, n_inputs) and ``Y`` (N, n_outputs); returns ``self``."""
        if not self.ridge >= 0:
            raise ValueError(f"ridge must be >= 0, got {self.ridge!r}")
        spec, U, Y = RegressorSpec.for_data(U, Y, self.input_lags, self.output_lags, self.input_delay)
        X, T = spec.build(U, Y)
        # centre and scale the columns so the least-squares problem is well conditioned
        mu, sd = X.mean(axis=0), X.std(axis=0)
        sd = np.where(sd > 0, sd, 1.0)
        Xs = np.hstack([(X - mu) / sd, np.ones((len(X), 1))])
        if self.ridge > 0:
            reg = np.sqrt(self.ridge) * np.eye(Xs.shape[1])
            reg[-1, -1] = 0.0
            Xs = np.vstack([Xs, reg])
            T = np.vstack([T, np.zeros((Xs.shape[1], T.shape[1]))])
        theta, *_ = np.linalg.lstsq(Xs, T, rcond=None)
        self.coef_ = (theta[:-1] / sd[:, None]).T
        self.intercept_ = theta[-1] - self.coef_ @ mu
        self.spec_ = spec
        return self

    def predict(self, U, Y, mode: str = "one-step") -> np.ndarray:
        """One-step or free-run prediction of ``Y[k0:]`` (see :meth:`cosim.identification.narx.NARX.predict`)."""
        if not hasattr(self, "coef_"):
            raise ValueError("this ARX is not fitted yet: call fit first")
        if mode not in ("one-step", "free-run"):
            raise ValueError(f"mode must be 'one-step' or 'free-run', got {mode!r}")
        spec = self.spec_
        k0 = spec.max_lag
        if mode == "one-step":
            U, Y = spec.check_data(U, Y)
            X, _ = spec.build(U, Y)
            return X @ self.coef_.T + self.intercept_
        U, Y = spec.check_data(U, Y, min_rows=k0 + 1)
        Xu = spec.build_input_part(U)
        n_xu = Xu.shape[1]
        Au, Ay = self.coef_[:, :n_xu], self.coef_[:, n_xu:]
        cols = spec.output_columns
        ch = np.array([c for c, _ in cols], dtype=int)
        lag = np.array([lg for _, lg in cols], dtype=int)
        buf = np.empty((len(U), spec.n_outputs))
        buf[:k0] = Y[:k0]
        base = Xu @ Au.T + self.intercept_
        with np.errstate(over="ignore", invalid="ignore"):
            for i in range(len(Xu)):
                k = k0 + i
                buf[k] = base[i] + (Ay @ buf[k - lag, ch] if len(ch) else 0.0)
        return buf[k0:]

    def score(self, U, Y) -> dict:
        """One-step and free-run :class:`cosim.identification.metrics.Scores` on ``Y[k0:]``."""
        U, Y = self.spec_.check_data(U, Y)
        k0 = self.spec_.max_lag
        return {m.replace("-", "_"): _score(Y[k0:], self.predict(U, Y, m)) for m in ("one-step", "free-run")}
