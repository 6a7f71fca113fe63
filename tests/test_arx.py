"""The linear ARX baseline recovers a linear ARX system exactly, in one-step and free-run."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.identification.arx import ARX


def test_arx_recovers_linear_system():
    rng = np.random.default_rng(0)
    N = 400
    U = rng.standard_normal((N, 2))
    Y = np.zeros((N, 1))
    for k in range(2, N):
        Y[k] = 0.5 * Y[k - 1] - 0.2 * Y[k - 2] + 1.5 * U[k - 1, 0] - 0.7 * U[k - 1, 1] + 3.0
    arx = ARX(1, 2).fit(U, Y)
    np.testing.assert_allclose(arx.coef_, [[1.5, -0.7, 0.5, -0.2]], atol=1e-9)
    np.testing.assert_allclose(arx.intercept_, [3.0], atol=1e-8)
    np.testing.assert_allclose(arx.predict(U, Y, "free-run"), Y[2:], atol=1e-8)
    s = arx.score(U, Y)
    assert s["one_step"].snr_med_db > 150 and s["free_run"].snr_med_db > 150


def test_arx_errors():
    with pytest.raises(ValueError, match="not fitted"):
        ARX().predict(np.zeros((5, 1)), np.zeros((5, 1)))
    with pytest.raises(ValueError, match="ridge"):
        ARX(ridge=-1).fit(np.zeros((5, 1)), np.zeros((5, 1)))
    with pytest.raises(ValueError, match="lags need"):
        ARX(4, 4).fit(np.zeros((3, 1)), np.zeros((3, 1)))
