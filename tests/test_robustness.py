"""The robustness sweep of scenario c: a grid of tasks in this process, stored as they finish, resumed after an
interruption, and its table and figure."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.experiments.pgk6 import ControlOptions, ExcitationOptions, ModelOptions
from cosim.experiments.pgk6 import robustness as rb

SMALL = rb.SweepOptions(
    payloads=(1.0, 4.0), levels=(0.0,), controllers=("pd", "pd+ct-nominal", "pd+hybrid"), t_end=1.0,
    control=ControlOptions(excitation=ExcitationOptions(segments=1, max_iter=2, rounds=1), excitation_method="optimised",
                           models=ModelOptions(hidden=5, hybrid_hidden=3, max_iter=8), evaluate_snr=False))


def test_sweep_runs_in_process_and_resumes_after_an_interruption(tmp_path, monkeypatch):
    out = tmp_path / "sweep"
    real = rb.sweep_task
    calls = []

    def interrupted(task, scaling=None):
        calls.append(task["payload"])
        if len(calls) == 2:
            raise KeyboardInterrupt  # killed in the middle of the grid
        return real(task, scaling)

    monkeypatch.setattr(rb, "sweep_task", interrupted)
    with pytest.raises(KeyboardInterrupt):
        rb.robustness_sweep(out, options=SMALL, scheduler="sync", progress=False)
    assert len(list((out / "tasks").glob("*.npz"))) == 1          # the finished task survived
    monkeypatch.setattr(rb, "sweep_task", real)
    s = rb.robustness_sweep(out, options=SMALL, scheduler="sync", progress=False)
    assert s["tasks"] == {"computed": 1, "reused": 1}
    again = rb.robustness_sweep(out, options=SMALL, scheduler="sync", progress=False)
    assert again["tasks"] == {"computed": 0, "reused": 2} and again["rms"] == s["rms"]
    for name in ("summary.json", "summary.md", "robustness.csv", "robustness.png"):
        assert (out / name).is_file(), name
    rms = s["rms"]["0"]
    # the heavier the actual payload, the worse the model with the nominal payload tracks; the hybrid model has
    # learnt each plant and tracks the heavy one better than the wrong model does
    assert rms["pd+ct-nominal"]["position_m"][1] > rms["pd+ct-nominal"]["position_m"][0]
    assert rms["pd+hybrid"]["position_m"][1] < rms["pd+ct-nominal"]["position_m"][1]
    assert all(np.isfinite(v) for c in rms.values() for k in c.values() for v in k)


def test_sweep_rejects_a_bad_grid(tmp_path):
    from dataclasses import replace

    with pytest.raises(ValueError, match="controllers must be a non-empty subset"):
        rb.robustness_sweep(tmp_path, options=replace(SMALL, controllers=("lqg",)), scheduler="sync")
    with pytest.raises(ValueError, match=r"payloads must be a non-empty list of finite values >= 0, got \[-1.0\]"):
        rb.robustness_sweep(tmp_path, options=replace(SMALL, payloads=(-1.0,)), scheduler="sync")
