"""Quality measures: SNR eq. (6), SNR_med, MSE, MAE, NRMSE, fit %, MSSE (seed 001 eq. 6), checked by their laws."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.identification import metrics


@pytest.fixture()
def signals():
    rng = np.random.default_rng(0)
    y = 20.0 + rng.standard_normal((500, 3))
    return y, y + 0.01 * rng.standard_normal((500, 3))


def test_snr_is_eq6():
    y = np.array([[1.0, 2.0], [3.0, -4.0]])
    e = np.array([[0.1, 0.0], [0.0, 0.5]])
    expect = 10 * np.log10(np.array([(1 + 9) / 0.01, (4 + 16) / 0.25]))
    np.testing.assert_allclose(metrics.snr(y, y - e), expect, rtol=1e-14)
    assert metrics.snr_med(y, y - e) == pytest.approx(expect.mean(), rel=1e-14)


def test_snr_laws(signals):
    y, yh = signals
    # an error of exactly 10 % of the signal is 20 dB; the SNR is invariant to a common scale
    np.testing.assert_allclose(metrics.snr(y, 0.9 * y), 20.0, rtol=1e-12)
    np.testing.assert_allclose(metrics.snr(3.7 * y, 3.7 * yh), metrics.snr(y, yh), rtol=1e-12)
    assert np.isinf(metrics.snr(y, y)).all()
    bad = yh.copy()
    bad[3, 1] = np.nan
    s = metrics.snr(y, bad)
    assert np.isnan(s[1]) and np.isfinite(s[[0, 2]]).all()
    assert not metrics.snr_med(y, bad) > 44.5  # a diverged estimate never passes a threshold


def test_error_measures(signals):
    y, yh = signals
    e = y - yh
    np.testing.assert_allclose(metrics.mse(y, yh), (e**2).mean(axis=0))
    np.testing.assert_allclose(metrics.mae(y, yh), np.abs(e).mean(axis=0))
    assert metrics.msse(y, yh) == pytest.approx(np.sum(e * e) / (2 * len(y)))
    # the mean predictor has NRMSE 1 and fit 0 %; the perfect one 0 and 100 %
    mean = np.broadcast_to(y.mean(axis=0), y.shape)
    np.testing.assert_allclose(metrics.nrmse(y, mean), 1.0, rtol=1e-12)
    np.testing.assert_allclose(metrics.fit_percent(y, mean), 0.0, atol=1e-10)
    np.testing.assert_allclose(metrics.fit_percent(y, y), 100.0)
    assert metrics.nrmse(y[:, 0], yh[:, 0]).shape == (1,)


def test_score_and_side_by_side(signals):
    y, yh = signals
    one = metrics.score(y, yh, ["a", "b", "c"])
    free = metrics.score(y, y + 0.5, ["a", "b", "c"])
    table = metrics.side_by_side(one, free, ["N", "N", "N"])
    assert "SNR one-step" in table and "SNR free-run" in table
    assert f"{one.snr_db[0]:.2f}" in table and f"{free.snr_db[2]:.2f}" in table
    assert one.to_dict()["snr_med_db"] == pytest.approx(one.snr_db.mean())


def test_bad_inputs(signals):
    y, yh = signals
    with pytest.raises(ValueError, match="same shape"):
        metrics.snr(y, yh[:-1])
    with pytest.raises(ValueError, match="measured signal"):
        metrics.snr(np.full_like(y, np.nan), yh)
    with pytest.raises(ValueError, match="channels must name"):
        metrics.score(y, yh, ["a"])
