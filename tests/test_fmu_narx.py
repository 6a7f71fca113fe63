"""NARX_<name>: a NARX network as a discrete-time FMU whose delay line is FMU state."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from _fmu_helpers import description, get_real, init, instance, set_real, vrs
from fmus.models.narx import build_narx_fmus, narx_model


def _weights(seed=3):
    from symbolic.narx.network import narx_dimensions

    rng = np.random.default_rng(seed)
    model = {"activation": "tanh", "input_lags": [2, 1], "input_delay": [0, 1], "output_lags": [2],
             "input_names": ["X", "Z"], "output_names": ["Qm_1"], "input_units": ["m", "m"], "output_units": ["N"],
             "input_offset": np.array([0.01, 0.55]), "input_scale": np.array([0.05, 0.02]),
             "output_offset": np.array([24.0]), "output_scale": np.array([3.0])}
    n_x = 3 + 2   # u: X(k), X(k-1), Z(k-1); y: Qm_1(k-1), Qm_1(k-2)
    model.update(W1=rng.normal(size=(5, n_x)) * 0.5, b1=rng.normal(size=5) * 0.1,
                 W2=rng.normal(size=(1, 5)) * 0.5, b2=np.array([0.05]))
    assert narx_dimensions(model)["n_x"] == n_x
    return model


@functools.lru_cache(maxsize=None)
def _fmus():
    return build_narx_fmus(_weights(), "test", sample_period=0.01)


@pytest.mark.parametrize("version", [2, 3])
def test_narx_fmu_validates_and_is_cosimulation_only(version):
    path = _fmus()[f"NARX_test_fmi{version}"]
    assert validate_fmu(str(path)) == []
    md = description(path)
    assert md.modelExchange is None
    names = [v.name for v in md.modelVariables]
    assert {"X", "Z", "Qm_1_prev", "Qm_1_hat", "X_lag1", "Z_lag1", "Qm_1_lag2"} <= set(names)
    deps = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    assert {"X", "Qm_1_prev"} <= deps["Qm_1_hat"]      # direct feedthrough of the newest samples


@pytest.mark.parametrize("version", [2, 3])
def test_narx_fmu_free_run_equals_the_casadi_network(version):
    from symbolic.narx.network import narx_step_function

    step = narx_step_function(_weights())
    path = _fmus()[f"NARX_test_fmi{version}"]
    rng = np.random.default_rng(0)
    u_seq = np.column_stack([0.01 + 0.05 * np.sin(0.2 * np.arange(60)), 0.55 + 0.02 * rng.uniform(-1, 1, 60)])
    state = np.zeros(int(step.numel_in(2)))
    y_prev = np.zeros(1)
    expected = []
    for u in u_seq:
        y, state = (np.asarray(v, float).ravel() for v in step(u, y_prev, state))
        expected.append(y[0])
        y_prev = y
    with instance(path) as (fmu, md, _):
        init(fmu, md)
        in_vr, out_vr = vrs(md, ["X", "Z", "Qm_1_prev"]), vrs(md, ["Qm_1_hat"])
        got, y_prev = [], 0.0
        for k, u in enumerate(u_seq):
            set_real(fmu, md, in_vr, [u[0], u[1], y_prev])
            y_prev = float(get_real(fmu, md, out_vr)[0])
            got.append(y_prev)
            fmu.doStep(currentCommunicationPoint=0.01 * k, communicationStepSize=0.01)  # shift the delay line
    np.testing.assert_allclose(got, expected, rtol=1e-13, atol=1e-12)
    assert np.std(got) > 1e-3


def test_narx_model_rejects_bad_names():
    with pytest.raises(ValueError, match="name must be a C identifier"):
        narx_model(_weights(), "bad name", 0.01)
    with pytest.raises(ValueError, match="sample_period must be a finite number > 0"):
        narx_model(_weights(), "ok", -1.0)
