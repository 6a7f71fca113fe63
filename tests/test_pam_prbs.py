"""PRBS voltages of seed 001 (cosim/identification/prbs.py): shift register, levels, band, seeds, APRBS and errors."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.identification.prbs import PAPER_BAND, PAPER_LEVELS, PRIMITIVE_TAPS, mls, prbs


def _runs(x: np.ndarray) -> list[int]:
    """Lengths of the runs of equal consecutive samples."""
    edges = np.flatnonzero(np.diff(x) != 0) + 1
    bounds = np.concatenate([[0], edges, [len(x)]])
    return np.diff(bounds).tolist()


@pytest.mark.parametrize("order", sorted(PRIMITIVE_TAPS))
def test_every_tap_set_gives_a_maximum_length_sequence(order):
    n = 2 ** order - 1
    bits = mls(order, 1, 2 * n)
    np.testing.assert_array_equal(bits[:n], bits[n:])  # period divides 2^n - 1 ...
    assert int(bits[:n].sum()) == 2 ** (order - 1)  # ... and the balance of an m-sequence
    if order <= 12:  # the period is exactly 2^n - 1 (no shorter one)
        s = 2 * bits[:n].astype(float) - 1
        auto = np.array([np.dot(s, np.roll(s, k)) for k in range(1, n)])
        np.testing.assert_array_equal(auto, -1.0)  # two-valued autocorrelation
    runs = _runs(bits)[1:-1]  # runs of two periods, without the two cut by the window
    assert max(runs) == order  # the longest run of an m-sequence is its order


def test_levels_are_exactly_the_papers():
    sig = prbs(seed=0)
    assert sig.u.shape == (1600, 2)
    for j, (lo, hi) in enumerate(PAPER_LEVELS):
        assert set(np.unique(sig.u[:, j]).tolist()) == {lo, hi}
    # both levels are used a fair share of the time
    assert np.all(np.abs(np.mean(sig.u, axis=0) - np.mean(PAPER_LEVELS, axis=1)) < 0.4)


def test_time_axis_is_computed():
    sig = prbs(duration=10.0, dt=0.05, t0=3.0)
    np.testing.assert_array_equal(sig.t, 3.0 + 0.05 * np.arange(200))


def test_pulse_lengths_lie_in_the_band():
    f_lo, f_hi = PAPER_BAND
    dt = 0.05
    sig = prbs(duration=2000.0, dt=dt, seed=5)
    assert sig.clock_period == pytest.approx(1 / (2 * f_hi))
    assert sig.order == 8
    for j in range(2):
        runs = np.array(_runs(sig.u[:, j])[1:-1]) * dt  # the first and last pulses are cut by the record
        clocks = runs / sig.clock_period
        np.testing.assert_allclose(clocks, np.round(clocks), atol=1e-9)
        assert runs.min() == pytest.approx(1 / (2 * f_hi))
        assert runs.max() <= 1 / (2 * f_lo) + 1e-9
        # the pulse (half-period) frequencies span the band
        freqs = 1 / (2 * runs)
        assert freqs.min() == pytest.approx(f_lo) and freqs.max() == pytest.approx(f_hi)


def test_spectrum_follows_the_clock_period():
    dt = 0.5
    sig = prbs(duration=20000.0, dt=dt, seed=3)
    for j in range(2):
        x = sig.u[:, j] - sig.u[:, j].mean()
        power = np.abs(np.fft.rfft(x)) ** 2
        f = np.fft.rfftfreq(len(x), dt)
        below = power[f <= 0.2].sum() / power.sum()
        inside = power[(f >= 0.025) & (f <= 0.2)].sum() / power.sum()
        assert below == pytest.approx(0.774, abs=0.03)  # theory: int_0^0.5 sinc^2 / int_0^inf sinc^2
        assert 0.6 < inside < 0.72


def test_seeds_reproduce_and_decorrelate():
    a, b, c = prbs(seed=7), prbs(seed=7), prbs(seed=8)
    np.testing.assert_array_equal(a.u, b.u)
    assert not np.array_equal(a.u, c.u)
    long = prbs(duration=600.0, seed=7)
    s = (long.bits - 0.5) * 2
    corr = np.dot(s[:, 0], s[:, 1]) / len(s)
    assert abs(corr) < 0.3  # the two joints see different stretches of the sequence


def test_aprbs_keeps_the_switching_instants_and_spreads_the_levels():
    binary = prbs(seed=2)
    aprbs = prbs(seed=2, amplitude="uniform")
    for j, (lo, hi) in enumerate(PAPER_LEVELS):
        assert aprbs.u[:, j].min() >= lo and aprbs.u[:, j].max() <= hi
        assert len(np.unique(aprbs.u[:, j])) > 5
        switch_b = set(np.flatnonzero(np.diff(binary.u[:, j]) != 0).tolist())
        switch_a = set(np.flatnonzero(np.diff(aprbs.u[:, j]) != 0).tolist())
        assert switch_a == switch_b


@pytest.mark.parametrize("kwargs, match", [
    ({"band": (0.1, 0.15)}, r"2 f_lo <= f_hi"),
    ({"band": (0.0, 0.2)}, r"0 < f_lo"),
    ({"band": (0.001, 0.2)}, r"order 200 > 16"),
    ({"dt": 0.3}, r"clock period 1/\(2 f_hi\) = 2.5 s must be a whole number of samples of dt = 0.3 s"),
    ({"dt": 0.0}, r"dt must be in \(0, duration"),
    ({"duration": -1.0}, r"duration must be > 0 s"),
    ({"levels": ((5.6, 4.4),)}, r"levels\[0\] must be \(low, high\) with low < high"),
    ({"levels": "abc"}, r"levels must be a sequence of \(low, high\) pairs"),
    ({"levels": ()}, r"at least one channel"),
    ({"amplitude": "ternary"}, r"amplitude must be 'binary' or 'uniform'"),
])
def test_bad_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        prbs(**kwargs)


def test_bad_register_arguments():
    with pytest.raises(ValueError, match="order must be one of"):
        mls(17, 1, 10)
    with pytest.raises(ValueError, match=r"state must be in \[1, 15\]"):
        mls(4, 0, 10)
