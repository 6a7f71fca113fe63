"""Simulation-error training: the generated-C free-run loss against the numpy free run, its gradient against finite
differences, the linear bypass through every export, declared ranges, and the ONNX free run from metadata alone."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cosim.identification import fann
from cosim.identification.narx import NARX
from cosim.identification.simerr import SimulationError, auto_horizons, minimise
from symbolic.narx.regressors import RegressorSpec
from symbolic.narx.simulation import n_parameters


def _mimo():
    """Two inputs, two outputs, unequal lags and delays: every index of the window layout is exercised."""
    spec = RegressorSpec.from_lags([2, 1], [2, 1], [0, 1])
    rng = np.random.default_rng(4)
    N = 120
    Us = rng.uniform(-1, 1, (N, 2))
    Ys = 0.5 * rng.uniform(-1, 1, (N, 2))
    return spec, Us, Ys


def _theta(spec, n_h, linear, seed=1):
    rng = np.random.default_rng(seed)
    theta = 0.4 * rng.standard_normal(n_parameters(spec, n_h, linear))
    if linear:  # a contracting bypass, so that the free run stays bounded
        theta[-spec.n_outputs * spec.n_features:] *= 0.3
    return theta


def _numpy_weights(theta, spec, n_h, linear):
    n_x, n_y = spec.n_features, spec.n_outputs
    n_w = fann.n_weights(n_x, n_h, n_y)
    w = fann.unflatten(theta[:n_w], n_x, n_h, n_y)
    if linear:
        w["L"] = theta[n_w:].reshape(n_y, n_x)
    return w


@pytest.mark.parametrize("activation", ["tanh", "rbf"])
@pytest.mark.parametrize("linear", [True, False])
def test_full_free_run_loss_is_the_numpy_free_run(activation, linear):
    spec, Us, Ys = _mimo()
    n_h = 3
    theta = _theta(spec, n_h, linear)
    problem = SimulationError(spec, n_h, activation, linear, horizon=None).setup(Us, Ys)
    w = _numpy_weights(theta, spec, n_h, linear)
    k0 = spec.max_lag
    Yh = fann.freerun_batch({k: v[None] for k, v in w.items()}, spec.build_input_part(Us), Ys[:k0],
                            spec.output_columns, activation)[0]
    expected = np.sum((Yh - Ys[k0:]) ** 2) / (2 * len(Yh))
    value, _ = problem.loss_grad(theta)
    assert value == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(problem.simulate(theta, Us, Ys), Yh, rtol=1e-12, atol=1e-14)


def test_truncated_loss_is_the_sum_of_segments_warmed_up_from_data():
    spec, Us, Ys = _mimo()
    n_h, m = 3, 25
    theta = _theta(spec, n_h, True)
    w = {k: v[None] for k, v in _numpy_weights(theta, spec, n_h, True).items()}
    k0 = spec.max_lag
    sse, n = 0.0, 0
    for start in range(k0, len(Us), m):  # each segment starts from the measured outputs before it
        stop = min(start + m, len(Us))
        Uw, Yw = Us[start - k0 : stop], Ys[start - k0 : stop]
        Yh = fann.freerun_batch(w, spec.build_input_part(Uw), Yw[:k0], spec.output_columns, "tanh")[0]
        sse += np.sum((Yh - Yw[k0:]) ** 2)
        n += len(Yh)
    problem = SimulationError(spec, n_h, "tanh", True, horizon=m).setup(Us, Ys)
    assert problem.n_samples == n and problem.horizon_ == m
    assert problem.loss_grad(theta)[0] == pytest.approx(sse / (2 * n), rel=1e-12)


@pytest.mark.parametrize("horizon", [None, 7])
def test_gradient_matches_central_differences(horizon):
    spec, Us, Ys = _mimo()
    n_h = 3
    theta = _theta(spec, n_h, True, seed=2)
    problem = SimulationError(spec, n_h, "tanh", True, horizon=horizon, alpha=1e-3).setup(Us, Ys)
    _, grad = problem.loss_grad(theta)
    eps = 1e-6
    fd = np.empty_like(theta)
    for i in range(theta.size):
        tp, tm = theta.copy(), theta.copy()
        tp[i] += eps
        tm[i] -= eps
        fd[i] = (problem.loss_grad(tp)[0] - problem.loss_grad(tm)[0]) / (2 * eps)
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-9)


def test_blown_up_free_run_is_a_large_finite_value():
    spec = RegressorSpec.from_lags([1], [1], [1])
    u = np.ones((300, 1))
    problem = SimulationError(spec, 2, "tanh", True).setup(u, np.zeros((300, 1)))
    theta = np.zeros(problem.n_parameters)
    theta[-1] = 10.0  # y(k) = 10 y(k-1) + ...: overflows over 300 samples
    theta[-2] = 1.0
    value, grad = problem.loss_grad(theta)
    assert np.isfinite(value) and value >= 1e29 and not grad.any()


def test_auto_horizons_grow_from_the_time_constant_to_the_record():
    spec = RegressorSpec.from_lags([1], [1], [1])
    L = np.array([[0.3, 0.95]])  # y(k) = 0.95 y(k-1) + ..: tau = 19.5 samples
    assert auto_horizons(spec, L, 100000) == [194, 1552, 12416, None]
    unstable = np.array([[0.3, 1.2]])
    assert auto_horizons(spec, unstable, 1000) == [16, 128, None]
    assert auto_horizons(spec, L, 100) == [None]


def _oe_system(N, seed, noise):
    """An output-error system: the noise is on the measurement only, so one-step fitting is biased."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, (N, 1))
    y = np.zeros((N, 1))
    for k in range(2, N):
        y[k] = 1.2 * y[k - 1] - 0.5 * y[k - 2] + 0.4 * np.tanh(2.0 * u[k - 1]) - 0.1 * y[k - 1] ** 3
    return u, y, y + noise * rng.standard_normal((N, 1))


def test_parallel_lbfgs_beats_series_parallel_on_output_error_data():
    u, y, y_meas = _oe_system(3000, 0, 0.1)
    u_test, y_test, _ = _oe_system(2000, 1, 0.0)
    kw = dict(input_lags=2, output_lags=2, hidden=4, random_state=0)
    sp = NARX(**kw, method="lm", max_iter=60).fit(u, y_meas)
    par = NARX(**kw, training="parallel", method="lbfgs", max_iter=300).fit(u, y_meas)
    assert par.linear_ and "L" in par.weights_ and par.horizons_[-1]["horizon"] == 3000 - 2

    def rmse(model):
        return float(np.sqrt(np.mean((model.predict(u_test, y_test, "free-run") - y_test[2:]) ** 2)))

    # noise std 0.1; the free run of the simulation-error model is far closer to the true system
    assert rmse(par) < 0.5 * rmse(sp)
    assert rmse(par) < 0.05


def test_adam_and_lbfgs_decrease_the_free_run_loss():
    u, _, y_meas = _oe_system(800, 2, 0.02)
    spec = RegressorSpec.from_lags([2], [2], [1])
    model = NARX(2, 2, hidden=3, training="parallel", method="lbfgs", max_iter=1, random_state=0).fit(u, y_meas)
    Us, Ys = model._scaled(u, y_meas)
    problem = SimulationError(spec, 3, "tanh", True).setup(Us, Ys)
    theta0 = model._pack(model.weights_)
    for optimiser, kw in (("lbfgs", {}), ("adam", {"learning_rate": 1e-3})):
        res = minimise(problem, theta0, optimiser=optimiser, max_iter=50, **kw)
        assert res.loss_curve[-1] < res.loss_curve[0]
        assert problem.loss_grad(res.theta)[0] <= min(res.loss_curve) * (1 + 1e-12)
    with pytest.raises(ValueError, match="optimiser must be one of"):
        minimise(problem, theta0, optimiser="newton")


@pytest.fixture(scope="module")
def residual_model():
    u, _, y_meas = _oe_system(600, 3, 0.02)
    model = NARX([3], [2], input_delay=0, hidden=3, training="parallel", method="lbfgs", max_iter=40,
                 random_state=1).fit(u, y_meas, input_names=["u"], output_names=["y"])
    u_test, y_test, _ = _oe_system(400, 4, 0.0)
    return model, u_test, y_test


def test_linear_bypass_starts_from_least_squares_arx():
    from cosim.identification.arx import ARX

    u, _, y_meas = _oe_system(600, 5, 0.02)
    model = NARX(2, 2, hidden=3, method="lm", linear=True, max_iter=1, random_state=0)
    model._setup(u, y_meas, None, None, None, None)
    Us, Ys = model._scaled(u, y_meas)
    model._init_linear(Us, Ys)
    arx = ARX(2, 2).fit(u, y_meas)
    # the bypass in raw units: y = off_y + sc_y (L (x - off_x) / sc_x + b2); with W2 = 0 it is the ARX model
    X, _ = model.spec_.build(u, y_meas)
    np.testing.assert_allclose(model.predict(u, y_meas), arx.predict(u, y_meas), rtol=1e-9, atol=1e-12)
    assert not model.weights_["W2"].any() and X.shape[1] == model.weights_["L"].shape[1]


def test_residual_model_round_trips_json_npz_and_casadi(residual_model, tmp_path):
    from symbolic.narx.network import narx_regressor_function

    model, u, y = residual_model
    for suffix in (".json", ".npz"):
        back = NARX.load(model.save(tmp_path / f"m{suffix}"))
        assert back.linear and "L" in back.weights_ and back.n_weights_ == model.n_weights_
        np.testing.assert_array_equal(back.predict(u, y, "free-run"), model.predict(u, y, "free-run"))
    d = model.to_dict()
    assert d["version"] == 2
    X, _ = model.spec_.build(u, y)
    f = narx_regressor_function(d)
    got = np.array([np.asarray(f(x)).ravel() for x in X])
    np.testing.assert_allclose(got, model.predict(u, y), rtol=1e-12, atol=1e-12)


def test_schema_refuses_a_bad_bypass(residual_model):
    from symbolic.narx.schema import ModelSchemaError, validate

    d = residual_model[0].to_dict()
    with pytest.raises(ModelSchemaError, match=r"field 'L' has shape \(1, 3\), expected \(1, 5\)"):
        validate(dict(d, L=np.zeros((1, 3))))
    with pytest.raises(ModelSchemaError, match="field 'L' .*needs version 2, the file says 1"):
        validate(dict(d, version=1))


def test_onnx_free_run_from_metadata_alone(residual_model, tmp_path):
    """The recipe of cosim.identification.onnx: onnxruntime, numpy and the file's metadata, nothing else."""
    import onnx
    import onnxruntime as ort

    from cosim.identification.onnx import export_onnx

    model, u, y = residual_model
    path = export_onnx(model, tmp_path / "m.onnx", dtype="float64")
    meta = {p.key: p.value if p.key in ("format", "activation", "dtype") else json.loads(p.value)
            for p in onnx.load(str(path)).metadata_props}  # the README's rule: those are plain strings
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    k0, columns = meta["max_lag"], meta["sample_columns"]
    n_u = len(meta["input_names"])
    assert meta["linear"] is True and k0 == 2
    s = np.zeros((len(u), n_u + len(meta["output_names"])))
    s[:, :n_u] = u
    s[:k0, n_u:] = y[:k0]  # measured initial conditions
    for k in range(k0, len(u)):
        x = np.array([[s[k - lag, j] for lag, j in columns]])
        s[k, n_u:] = session.run(["y_hat"], {"regressor": x})[0][0]
    np.testing.assert_allclose(s[k0:, n_u:], model.predict(u, y, "free-run"), rtol=1e-10, atol=1e-12)


def test_declared_ranges_set_the_scaling_not_the_data():
    u, _, y = _oe_system(300, 6, 0.0)
    kw = dict(input_lags=1, output_lags=1, hidden=2, method="lm", max_iter=2, random_state=0)
    a = NARX(**kw, input_range=(-2.0, 2.0), output_range=[(-1.0, 3.0)]).fit(u, y)
    b = NARX(**kw, input_range=(-2.0, 2.0), output_range=[(-1.0, 3.0)]).fit(0.5 * u, 0.5 * y)
    np.testing.assert_array_equal(a.input_offset_, [0.0])
    np.testing.assert_array_equal(a.input_scale_, [2.0])
    np.testing.assert_array_equal(a.output_offset_, [1.0])
    np.testing.assert_array_equal(a.output_scale_, [2.0])
    assert (b.input_scale_, b.output_offset_) == (a.input_scale_, a.output_offset_)
    mixed = NARX(**kw, input_range=[None]).fit(u, y)  # None: fitted on the training data
    assert mixed.input_scale_[0] == pytest.approx((u.max() - u.min()) / 2)


@pytest.mark.parametrize("kwargs, match", [
    (dict(input_range=(2.0, 1.0)), r"input_range\[0\] must satisfy low < high \(finite\), got \(2.0, 1.0\)"),
    (dict(output_range=[(0, 1), (0, 1)]), r"output_range must be one \(low, high\) pair or one per channel \(1\)"),
    (dict(input_range=["ab"]), r"input_range\[0\] must be a \(low, high\) pair of numbers, got 'ab'"),
    (dict(horizon=0, method="lbfgs"), "horizon must be an int >= 1, 'auto' or None, got 0"),
    (dict(horizon=10, method="lm"), "horizon needs method 'lbfgs' or 'adam', got method='lm'"),
    (dict(linear=True, method="online"), "the linear bypass .* needs a batch method"),
    (dict(alpha=-1.0, method="lbfgs"), "alpha must be >= 0, got -1.0"),
    (dict(linear="yes", method="lm"), "linear must be True, False or None, got 'yes'"),
])
def test_bad_simulation_error_settings_are_errors(kwargs, match):
    u, _, y = _oe_system(50, 7, 0.0)
    with pytest.raises(ValueError, match=match):
        NARX(1, 1, hidden=2, **kwargs).fit(u, y)


def test_adaptive_back_propagation_survives_a_rate_that_diverges_without_it():
    from _narx_data import teacher_data

    U, Y = teacher_data(300)
    kw = dict(input_lags=1, output_lags=1, hidden=4, method="bp", learning_rate=50.0, momentum=0.9, max_iter=100,
              random_state=0)
    assert NARX(**kw).fit(U, Y).diverged_
    model = NARX(**kw, adaptive=True).fit(U, Y)
    curve = np.asarray(model.loss_curve_)
    assert not model.diverged_ and len(curve) == 100
    assert np.all(curve[1:] <= 1.04 * curve[:-1])  # a step that raises the MSSE by more is undone
    assert curve[-1] < 0.5 * curve[0]


def test_nguyen_widrow_rows_have_the_documented_norm():
    from _narx_data import teacher_data

    U, Y = teacher_data(50)
    a = NARX(1, 1, hidden=6, method="bp", max_iter=1, init="nguyen-widrow", random_state=3)
    a._setup(U, Y, None, None, None, None)
    W1 = a.weights_["W1"]
    np.testing.assert_allclose(np.linalg.norm(W1, axis=1), 0.7 * 6 ** (1 / 4), rtol=1e-12)
    b = NARX(1, 1, hidden=6, method="bp", max_iter=1, init="nguyen-widrow", random_state=3)
    b._setup(U, Y, None, None, None, None)
    np.testing.assert_array_equal(W1, b.weights_["W1"])
    with pytest.raises(ValueError, match="init must be 'uniform' or 'nguyen-widrow', got 'zeros'"):
        NARX(1, 1, method="bp", init="zeros").fit(U, Y)
    with pytest.raises(ValueError, match="adaptive .* is for method='bp', got method='lm'"):
        NARX(1, 1, method="lm", adaptive=True).fit(U, Y)


def test_default_learning_rate_serves_the_streaming_learner():
    from cosim.identification.online import OnlineLearner

    est = NARX(1, 1, hidden=2, method="online", scaling="none", random_state=0)
    assert est.learning_rate is None and est.learning_rate_ == 0.25
    learner = OnlineLearner(est, 1, 1)
    assert learner.learning_rate == 0.25
    assert NARX(1, 1, method="adam").learning_rate_ == 1e-3
