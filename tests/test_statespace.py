"""The neural state-space model (residual RNN): the ARX realisation and its state map against the ARX recursion,
the loss gradient against finite differences, training against the ARX start, and every file (JSON/NPZ, ONNX run from
its metadata alone, FMU) against the numpy model."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cosim.identification.arx import ARX
from cosim.identification.statespace import NeuralStateSpace, export_onnx_ss, onnx_free_run_ss
from symbolic.narx.regressors import RegressorSpec
from symbolic.narx.schema import ModelSchemaError
from symbolic.narx.statespace import (arx_state_space, initial_state_map, ss_loss_function, ss_n_parameters,
                                      ss_step_function)


def _system(N, seed, noise=0.0):
    """Two inputs, one output, a cubic term: y(k) = 1.3 y(k-1) - 0.6 y(k-2) + 0.5 u1(k) + 0.3 tanh(u2(k-1)) - 0.2 y^3."""
    rng = np.random.default_rng(seed)
    U = rng.uniform(-1, 1, (N, 2))
    y = np.zeros((N, 1))
    for k in range(2, N):
        y[k] = 1.3 * y[k - 1] - 0.6 * y[k - 2] + 0.5 * U[k, 0] + 0.3 * np.tanh(U[k - 1, 1]) - 0.2 * y[k - 1] ** 3
    return U, y + noise * rng.standard_normal((N, 1))


@pytest.mark.parametrize("delay", [0, 1])
def test_balanced_arx_realisation_and_state_map_reproduce_the_arx_recursion(delay):
    spec = RegressorSpec.from_lags([3, 2], [2], [delay, 1])
    rng = np.random.default_rng(1)
    coef = 0.3 * rng.standard_normal((1, spec.n_features))
    coef[0, -2:] = [0.9, -0.3]  # a stable autoregressive part
    A, B, C, D, M = arx_state_space(spec, coef)
    assert np.max(np.abs(np.linalg.eigvals(A))) < 1
    N, k0 = 200, spec.max_lag
    U = rng.standard_normal((N, 2))
    Y = rng.standard_normal((N, 1))  # measured history: only the first k0 samples are used
    Xu = spec.build_input_part(U)
    n_xu = Xu.shape[1]
    for k in range(k0, N):  # the ARX recursion, fed back from k0 on
        x = np.concatenate([Xu[k - k0], [Y[k - lag, c] for c, lag in spec.output_columns]])
        Y[k] = coef @ x
    Mk = initial_state_map(M, 2, 1, k0)
    x = Mk @ np.hstack([U[:k0], Y[:k0]])[::-1].ravel()
    out = []
    for k in range(k0, N):
        out.append(C @ x + D @ U[k])
        x = A @ x + B @ U[k]
    np.testing.assert_allclose(np.array(out), Y[k0:], rtol=1e-9, atol=1e-9)
    assert n_xu == len(spec.input_columns)


def test_loss_gradient_matches_central_differences():
    nx, n_u, n_y, n_h, n = 3, 2, 1, 2, 40
    f = ss_loss_function(nx, n_u, n_y, n_h, n)
    rng = np.random.default_rng(2)
    theta = 0.3 * rng.standard_normal(ss_n_parameters(nx, n_u, n_y, n_h) + nx)
    data = np.vstack([rng.uniform(-1, 1, (n_u, n)), rng.uniform(-1, 1, (n_y, n)), np.ones((1, n))])

    def sse(t):
        return float(f(t, data)[0])

    grad = np.asarray(f(theta, data)[1]).ravel()
    eps = 1e-6
    fd = np.array([(sse(theta + eps * e) - sse(theta - eps * e)) / (2 * eps) for e in np.eye(theta.size)])
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-8)


@pytest.fixture(scope="module")
def fitted():
    U, y = _system(1500, 0, noise=0.01)
    model = NeuralStateSpace([1, 2], [2], input_delay=[0, 1], hidden=4, max_iter=150, random_state=0)
    model.fit(U, y, input_names=["u1", "u2"], output_names=["y"], input_units=["V", "V"], output_units=["m"])
    return model


def test_training_improves_the_free_run_of_the_arx_start(fitted):
    U, y = _system(1000, 1)
    arx = ARX([1, 2], [2], input_delay=[0, 1]).fit(*_system(1500, 0, noise=0.01))
    k0 = fitted.max_lag_

    def rmse(pred):
        return float(np.sqrt(np.mean((pred - y[k0:]) ** 2)))

    assert fitted.nx_ == 2 and not fitted.diverged_
    assert rmse(fitted.predict(U, y)) < 0.5 * rmse(arx.predict(U, y, "free-run"))
    s = fitted.score(U, y)
    assert s["one_step"] is s["free_run"]


def test_files_round_trip_exactly(fitted, tmp_path):
    U, y = _system(300, 2)
    for suffix in (".json", ".npz"):
        back = NeuralStateSpace.load(fitted.save(tmp_path / f"m{suffix}"))
        np.testing.assert_array_equal(back.predict(U, y), fitted.predict(U, y))
        assert back.output_units_ == ("m",) and back.n_weights_ == fitted.n_weights_
    d = json.loads((tmp_path / "m.json").read_text())
    with pytest.raises(ModelSchemaError, match="field 'A' must be an array of shape \\(2, 2\\)"):
        NeuralStateSpace.from_dict(dict(d, A=[[1.0]]))
    with pytest.raises(ModelSchemaError, match="is not a pgk-cosim-ss model"):
        NeuralStateSpace.from_dict(dict(d, format="pgk-cosim-narx"))


def test_casadi_step_is_the_numpy_model(fitted):
    U, y = _system(200, 3)
    step = ss_step_function(fitted.to_dict())
    k0 = fitted.max_lag_
    Us, Ys = fitted._scaled(U[:k0], y[:k0])
    x = fitted._x0(Us, Ys)
    out = []
    for k in range(k0, len(U)):
        yk, x = (np.asarray(v).ravel() for v in step(U[k], x))
        out.append(yk)
    np.testing.assert_allclose(np.array(out), fitted.predict(U, y), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("dtype, rtol", [("float64", 1e-10), ("float32", 1e-3)])
def test_onnx_free_run_from_metadata_alone(fitted, tmp_path, dtype, rtol):
    U, y = _system(300, 4)
    path = export_onnx_ss(fitted, tmp_path / "m.onnx", dtype=dtype)
    ref = fitted.predict(U, y)
    np.testing.assert_allclose(onnx_free_run_ss(path, U, y), ref, rtol=rtol, atol=rtol * np.abs(ref).max())


def test_fmu_free_run_is_the_model(fitted, tmp_path):
    from fmpy.validation import validate_fmu

    from _fmu_helpers import get_real, init, instance, set_real, vrs
    from cosim.identification.statespace import ss_fmu_model
    from fmus.build import build_fmus

    path = build_fmus(ss_fmu_model(fitted.to_dict(), "test", 0.01), (2,), tmp_path)["NSS_test_fmi2"]
    assert validate_fmu(str(path)) == []
    U, _ = _system(60, 5)
    ref = fitted.simulate(U, np.zeros(fitted.nx_))[:, 0]  # the FMU's state starts at zero
    got = []
    with instance(path) as (fmu, md, _):
        init(fmu, md)
        in_vr, out_vr = vrs(md, ["u1", "u2"]), vrs(md, ["y_hat"])
        for k, u in enumerate(U):
            set_real(fmu, md, in_vr, u)
            # doStep computes y(k) from x(k) and u(k), holds it, and advances to x(k+1) (the discrete-time
            # semantics of the toolkit's FMUs: no direct feedthrough, y(k) read after the step)
            fmu.doStep(currentCommunicationPoint=0.01 * k, communicationStepSize=0.01)
            got.append(float(get_real(fmu, md, out_vr)[0]))
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    assert np.std(got) > 1e-2


def _numpy_free_run_sse(model_params, x0, Us, Ys):
    """The squared free-run error of the residual RNN in numpy, from ``x0`` (scaled units)."""
    p, x, sse = model_params, np.asarray(x0, float).copy(), 0.0
    for u, y in zip(Us, Ys):
        out = p["C"] @ x + p["D"] @ u + p["G"] @ np.tanh(p["Vx"] @ x + p["Vu"] @ u + p["bv"]) + p["c"]
        sse += float(np.sum((out - y) ** 2))
        x = p["A"] @ x + p["B"] @ u + p["F"] @ np.tanh(p["Wx"] @ x + p["Wu"] @ u + p["bw"])
    return sse


@pytest.mark.parametrize("segments, n", [(2, 301), (3, 301), (4, 300)])
def test_a_segmented_free_run_is_the_sum_of_independent_free_runs_with_an_exact_gradient(fitted, segments, n,
                                                                                         monkeypatch):
    """Each segment starts from its own state; the padding of the last one adds nothing; on threads or not,
    the same bits; the gradient against central differences."""
    import cosim.identification.statespace as ss

    U, y = _system(n, 7)
    Us, Ys = fitted._scaled(U, y)
    k0, nx = fitted.max_lag_, fitted.nx_
    rng = np.random.default_rng(3)
    x0s = [0.1 * rng.standard_normal(nx) for _ in range(segments)]
    theta = np.concatenate([fitted._theta(), *x0s])
    problem = ss._FreeRun(nx, 2, 1, 4, Us, Ys, k0, 0.0, segments)
    try:
        value, grad = problem.loss_grad(theta)
        starts = problem.starts + [len(Us)]
        ref = sum(_numpy_free_run_sse(fitted.params_, x0s[s], Us[a:b], Ys[a:b])
                  for s, (a, b) in enumerate(zip(starts[:-1], starts[1:])))
        assert value == pytest.approx(ref / (2 * (n - k0)), rel=1e-12)
        eps = 1e-6
        picks = list(rng.choice(theta.size - segments * nx, 6, replace=False)) + \
            list(range(theta.size - segments * nx, theta.size))
        for i in picks:
            e = np.zeros_like(theta)
            e[i] = eps
            fd = (problem.loss_grad(theta + e)[0] - problem.loss_grad(theta - e)[0]) / (2 * eps)
            assert grad[i] == pytest.approx(fd, rel=1e-5, abs=1e-9)
    finally:
        problem.close()
    monkeypatch.setattr(ss.os, "cpu_count", lambda: 1)          # no thread pool: the same bits
    serial = ss._FreeRun(nx, 2, 1, 4, Us, Ys, k0, 0.0, segments)
    assert serial._pool is None
    v1, g1 = serial.loss_grad(theta)
    assert v1 == value and np.array_equal(g1, grad)


def test_training_on_two_segments_fits_as_well_and_segments_auto_follows_the_record_length():
    from cosim.identification.statespace import auto_segments

    assert (auto_segments(3999), auto_segments(4000)) == (1, 2)
    U, y = _system(1500, 0, noise=0.01)
    Ut, yt = _system(1000, 1)
    kw = dict(input_delay=[0, 1], hidden=4, max_iter=150, random_state=0)
    one = NeuralStateSpace([1, 2], [2], **kw).fit(U, y)
    two = NeuralStateSpace([1, 2], [2], segments=2, **kw).fit(U, y)
    assert (one.segments_, two.segments_) == (1, 2)
    k0 = one.max_lag_
    rmse = [float(np.sqrt(np.mean((m.predict(Ut, yt) - yt[k0:]) ** 2))) for m in (one, two)]
    assert rmse[1] < 1.5 * rmse[0] and not two.diverged_


def test_the_time_budget_stops_the_training_with_a_warning_and_keeps_the_last_iterate(caplog):
    import logging

    U, y = _system(600, 0, noise=0.01)
    with caplog.at_level(logging.WARNING, logger="cosim.identification"):
        m = NeuralStateSpace([1, 2], [2], input_delay=[0, 1], hidden=3, max_iter=500, max_time=1e-6,
                             random_state=0).fit(U, y)
    assert m.training_message_ == "stopped at the time budget of 1e-06 s after 1 of 500 iterations"
    assert len(m.loss_curve_) == 2 and m.loss_curve_[1] < m.loss_curve_[0] and not m.diverged_
    assert "stopped at the time budget" in caplog.text
    full = NeuralStateSpace([1, 2], [2], input_delay=[0, 1], hidden=3, max_iter=5, max_time=None,
                            random_state=0).fit(U, y)
    assert not full.training_message_.startswith("stopped") and len(full.loss_curve_) == 6


@pytest.mark.parametrize("kwargs, match", [
    (dict(max_time=0), "max_time must be None or a number of seconds > 0, got 0"),
    (dict(max_time=float("nan")), "max_time must be None or a number of seconds > 0, got nan"),
    (dict(method="lm"), "method must be 'lbfgs' or 'adam' for the state-space model, got 'lm'"),
    (dict(training="series-parallel"), "trains on the free run only"),
    (dict(hidden=0), "hidden must be an int >= 1, got 0"),
    (dict(segments=0), "segments must be 'auto' or an int in \\[1, 64\\], got 0"),
    (dict(segments="two"), "segments must be 'auto' or an int in \\[1, 64\\], got 'two'"),
])
def test_bad_settings_are_errors(kwargs, match):
    U, y = _system(50, 6)
    with pytest.raises(ValueError, match=match):
        NeuralStateSpace(1, 1, **kwargs).fit(U, y)

