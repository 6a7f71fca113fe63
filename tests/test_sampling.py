"""Sample periods read from a time column (cosim.io.sample_period): rounded to the data's resolution, and an
inconsistent column refused with the sample named."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.io import read_table, sample_period, write_csv


@pytest.mark.parametrize("h", [0.01, 0.001, 0.002, 0.0125, 0.1, 2.5e-4, 7.0])
def test_a_float_time_column_gives_the_decimal_period(tmp_path, h):
    t = 3.0 + np.arange(6001) * h                      # as t = t0 + k h, written and read back in full precision
    write_csv(tmp_path / "d.csv", {"t": t}, {"t": "s"})
    back = read_table(tmp_path / "d.csv")[0]["t"]
    assert sample_period(back) == h
    assert np.diff(back).min() != h or np.diff(back).max() != h or h == 7.0   # the raw steps are not clean


def test_a_period_without_a_short_decimal_keeps_full_precision():
    t = np.arange(301) / 3.0
    np.testing.assert_allclose(sample_period(t), 1.0 / 3.0, rtol=1e-15)


def test_a_column_written_with_few_digits():
    t = np.round(np.arange(1000) * 0.004, 3)         # "%.3f" time stamps
    assert sample_period(t) == 0.004


@pytest.mark.parametrize("t,match", [
    ([0.0, 0.01, 0.02, 0.04, 0.05], r"not uniformly sampled: the step from sample 2 \(t = 0.02 s\) to sample 3 "
                                    r"\(t = 0.04 s\) is 0.02 s, the column's sample period is 0.01 s"),
    ([0.0, 0.01, 0.01, 0.02], r"not strictly increasing: sample 1 \(t = 0.01 s\) to sample 2"),
    ([0.0, 0.01, np.nan], r"NaN/inf at sample 2"),
    ([0.5], r"needs at least two samples"),
    ([0.0, 0.0100001, 0.02], r"not uniformly sampled"),
])
def test_an_inconsistent_time_column_is_an_error_naming_the_sample(t, match):
    with pytest.raises(ValueError, match=match):
        sample_period(np.array(t), name="t")


def test_the_identify_fmu_gets_the_clean_period(tmp_path):
    """The call site of the identify workflow: its FMU sample period is the rounded one."""
    from cosim.identification.workflow import _sample_period

    t = np.arange(2000) * 0.01
    assert float(np.median(np.diff(t))) != 0.01
    assert _sample_period(None, t, "t") == 0.01
    with pytest.raises(ValueError, match="not uniformly sampled.*; give a sample_period"):
        _sample_period(None, np.r_[t, t[-1] + 0.5], "t")
