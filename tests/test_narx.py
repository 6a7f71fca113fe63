"""The NARX estimator: regressors (eqs. 7-8), gradients vs finite differences, on-line/batch training laws,
divergence handling, persistence, bad inputs, and the casadi network (symbolic/narx/network.py) vs numpy and its C."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from cosim.identification import fann
from cosim.identification.narx import NARX, NotFittedError
from symbolic.narx.regressors import RegressorSpec

from _narx_data import teacher_data


# ------------------------------------------------------------------------------ regressors
def test_regressor_is_eq7_for_equal_lags():
    spec = RegressorSpec.create(6, 6, input_lags=2, output_lags=3, input_delay=1)
    rng = np.random.default_rng(1)
    U, Y = rng.standard_normal((20, 6)), rng.standard_normal((20, 6))
    X, T = spec.build(U, Y)
    assert spec.n_features == 6 * (2 + 3) and spec.max_lag == 3
    k = 7
    row = X[k - 3]
    expect = np.concatenate([U[k - 1], U[k - 2], Y[k - 1], Y[k - 2], Y[k - 3]])
    np.testing.assert_array_equal(row, expect)
    np.testing.assert_array_equal(T[k - 3], Y[k])


def test_pam_narx11_layout_has_57_weights():
    # 3 measured channels at y(k), y(k-1) and 2 voltages u(k-1): 8 inputs, 5 tanh, 2 linear = 57 weights
    spec = RegressorSpec.create(3, 2, input_lags=2, output_lags=1, input_delay=0)
    assert spec.n_features == 8
    assert fann.n_weights(8, 5, 2) == 57
    assert spec.feature_names(["th1", "th2", "F"], ["u1", "u2"])[:3] == ["th1(k)", "th2(k)", "F(k)"]
    assert spec.max_lag == 1


def test_per_channel_lags_and_delays():
    spec = RegressorSpec.create(2, 1, input_lags=[1, 3], output_lags=[2], input_delay=[0, 2])
    assert spec.input_columns == [(0, 0), (1, 2), (1, 3), (1, 4)]
    assert spec.output_columns == [(0, 1), (0, 2)]
    assert spec.max_lag == 4


def test_stacked_sample_columns_gather_the_built_regressor():
    # x_i(k) = s(k - lag_i)[j_i] with s = [u, y]: the streaming view gives the rows of build()
    spec = RegressorSpec.from_lags([1, 3, 0], [2, 1], [0, 2, 1])
    rng = np.random.default_rng(4)
    U, Y = rng.standard_normal((12, 3)), rng.standard_normal((12, 2))
    S = np.hstack([U, Y])
    X, _ = spec.build(U, Y)
    for k in range(spec.max_lag, len(U)):
        np.testing.assert_array_equal([S[k - lag, j] for lag, j in spec.sample_columns], X[k - spec.max_lag])
    # the predictor's delay line: inputs at lags 1 .. 4, outputs at lag 2 (u(k), y(k-1) arrive at each call)
    assert spec.state_columns == [(lag, j) for lag in (1, 2, 3, 4) for j in (0, 1, 2)] + [(2, 3), (2, 4)]
    assert {c for c in spec.sample_columns if c[0] >= 1 and c[1] < 3 or c[0] >= 2} <= set(spec.state_columns)
    with pytest.raises(ValueError, match="input_delay has 2 entries but input_lags has 3"):
        RegressorSpec.from_lags([1, 3, 0], [2, 1], [0, 2])


@pytest.mark.parametrize("kwargs, match", [
    (dict(input_lags=[1, 2, 3]), "one entry per channel"),
    (dict(input_lags=-1), ">= 0"),
    (dict(input_lags=1.5), "int"),
    (dict(input_lags=0, output_lags=0), "empty"),
])
def test_bad_lags_are_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RegressorSpec.create(2, 1, **{"input_lags": 1, "output_lags": 1, **kwargs})


# ------------------------------------------------------------------------------ network laws
def test_initial_weights_uniform_and_reproducible():
    a = fann.flatten(fann.init_weights(12, 7, 6, 5))
    b = fann.flatten(fann.init_weights(12, 7, 6, 5))
    c = fann.flatten(fann.init_weights(12, 7, 6, 6))
    assert a.size == fann.n_weights(12, 7, 6) == 7 * 13 + 6 * 8
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.min() >= -0.5 and a.max() <= 0.5


@pytest.mark.parametrize("activation", ["tanh", "rbf"])
def test_jacobian_matches_finite_differences(activation):
    rng = np.random.default_rng(2)
    w = fann.init_weights(5, 4, 3, 0)
    X = rng.standard_normal((7, 5))
    theta = fann.flatten(w)
    _, J = fann.jacobian(w, X, activation)
    h = 1e-6
    for p in range(theta.size):
        tp, tm = theta.copy(), theta.copy()
        tp[p] += h
        tm[p] -= h
        fd = (fann.forward(fann.unflatten(tp, 5, 4, 3), X, activation)
              - fann.forward(fann.unflatten(tm, 5, 4, 3), X, activation)) / (2 * h)
        np.testing.assert_allclose(J[:, :, p], fd, rtol=1e-6, atol=1e-8)
    Jx = fann.input_jacobian(w, X, activation)
    for i in range(5):
        Xp, Xm = X.copy(), X.copy()
        Xp[:, i] += h
        Xm[:, i] -= h
        fd = (fann.forward(w, Xp, activation) - fann.forward(w, Xm, activation)) / (2 * h)
        np.testing.assert_allclose(Jx[:, :, i], fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("activation", ["tanh", "rbf"])
def test_online_update_is_one_gradient_step(activation):
    # one sample: w_new = w - gamma dE/dw with E = 1/2 ||t - y_hat||^2 (gradient by finite differences)
    rng = np.random.default_rng(3)
    w = fann.init_weights(4, 3, 2, 1)
    x, t = rng.standard_normal(4), rng.standard_normal(2)
    theta = fann.flatten(w)

    def E(th):
        e = t - fann.forward(fann.unflatten(th, 4, 3, 2), x[None], activation)[0]
        return 0.5 * e @ e

    grad = np.array([(E(theta + h) - E(theta - h)) / 2e-6 for h in np.eye(theta.size) * 1e-6])
    res = fann.online_run({k: v[None] for k, v in w.items()}, x[None], t[None], 0.3, activation, store=True)
    new = fann.flatten({k: v[0] for k, v in res.weights.items()})
    np.testing.assert_allclose(new, theta - 0.3 * grad, rtol=1e-7, atol=1e-9)
    # the stored estimate is the one made before the update
    np.testing.assert_allclose(res.estimates[0, 0], fann.forward(w, x[None], activation)[0], rtol=1e-14)


@pytest.mark.parametrize("activation", ["tanh", "rbf"])
def test_freerun_sensitivity_matches_finite_differences(activation):
    from cosim.identification.narx import _freerun_sensitivity

    spec = RegressorSpec.create(1, 2, input_lags=2, output_lags=[2, 1], input_delay=1)
    rng = np.random.default_rng(4)
    Us, Ys = rng.uniform(-1, 1, (30, 1)), rng.uniform(-1, 1, (30, 2))
    w = fann.init_weights(spec.n_features, 3, 2, 2)
    Xu = spec.build_input_part(Us)
    k0 = spec.max_lag
    Yh, J = _freerun_sensitivity(w, Xu, Ys[:k0], spec.output_columns, activation)
    ref = fann.freerun_batch({k: v[None] for k, v in w.items()}, Xu, Ys[:k0], spec.output_columns, activation)[0]
    np.testing.assert_allclose(Yh, ref, rtol=1e-13)
    theta = fann.flatten(w)
    shapes = (spec.n_features, 3, 2)

    def sim(th):
        return fann.freerun_batch({k: v[None] for k, v in fann.unflatten(th, *shapes).items()}, Xu,
                                  Ys[:k0], spec.output_columns, activation)[0]

    for p in range(0, theta.size, 3):
        tp, tm = theta.copy(), theta.copy()
        tp[p] += 1e-6
        tm[p] -= 1e-6
        np.testing.assert_allclose(J[:, :, p], (sim(tp) - sim(tm)) / 2e-6, rtol=1e-5, atol=1e-8)


def test_masked_padding_is_exact():
    # a network padded with unused hidden units and regressor columns evolves exactly like the small one
    rng = np.random.default_rng(5)
    X, T = rng.uniform(-1, 1, (200, 6)), rng.uniform(-1, 1, (200, 2))
    for act in ("tanh", "rbf"):
        w = fann.init_weights(4, 3, 2, 9)
        small = fann.online_run({k: v[None] for k, v in w.items()}, X[:, :4], T, 0.2, act)
        big = {"W1": np.zeros((1, 5, 6)), "b1": np.zeros((1, 5)), "W2": np.zeros((1, 2, 5)), "b2": w["b2"][None]}
        big["W1"][0, :3, :4], big["b1"][0, :3], big["W2"][0, :, :3] = w["W1"], w["b1"], w["W2"]
        padded = fann.online_run(big, X, T, 0.2, act, hidden_mask=np.array([[1, 1, 1, 0, 0]]),
                                 input_mask=np.array([[1, 1, 1, 1, 0, 0]]))
        np.testing.assert_allclose(padded.sq_error, small.sq_error, rtol=1e-12)
        np.testing.assert_allclose(padded.weights["W1"][0, :3, :4], small.weights["W1"][0], rtol=1e-12)
        assert not padded.weights["W1"][0, 3:].any() and not padded.weights["W1"][0, :, 4:].any()


# ------------------------------------------------------------------------------ training
def test_online_training_recovers_a_known_narx_system():
    U, Y = teacher_data(1500)
    model = NARX(1, 1, hidden=6, method="online", learning_rate=0.05, max_iter=40, random_state=0)
    model.fit(U[:1000], Y[:1000])
    assert not model.diverged_
    # the on-line estimates get better pass after pass, and the learnt network predicts unseen data
    assert model.loss_curve_[-1] < 0.2 * model.loss_curve_[0]
    s = model.score(U[1000:], Y[1000:])
    assert s["one_step"].snr_med_db > 30.0
    assert s["free_run"].snr_med_db > 25.0


def test_lm_recovers_the_known_system_closely():
    U, Y = teacher_data(800)
    model = NARX(1, 1, hidden=4, method="lm", max_iter=60, random_state=1).fit(U[:500], Y[:500])
    s = model.score(U[500:], Y[500:])
    assert s["one_step"].snr_med_db > 45.0
    assert s["free_run"].snr_med_db > 35.0
    assert all(np.diff(model.loss_curve_) <= 0)  # LM only accepts improving steps


def test_batch_bp_decreases_the_msse():
    U, Y = teacher_data(400)
    model = NARX(1, 1, hidden=4, method="bp", learning_rate=0.5, momentum=0.5, max_iter=100, random_state=0)
    model.fit(U, Y)
    assert len(model.loss_curve_) == 100
    assert model.loss_curve_[-1] < 0.5 * model.loss_curve_[0]


def test_parallel_training_improves_free_run():
    U, Y = teacher_data(500)
    sp = NARX(1, 1, hidden=4, method="lm", max_iter=3, random_state=3).fit(U, Y)
    par = NARX(1, 1, hidden=4, method="lm", training="parallel", max_iter=15, random_state=3).fit(U, Y)
    # the parallel criterion is the free-run error: its final loss equals the free-run MSSE it reports
    fr = par.predict(U, Y, "free-run")
    ys = par.output_scale_
    msse = np.sum(((fr - Y[1:]) / ys) ** 2) / (2 * len(fr))
    np.testing.assert_allclose(par.loss_curve_[-1], msse, rtol=1e-9)
    assert par.score(U, Y)["free_run"].snr_med_db > sp.score(U, Y)["free_run"].snr_med_db


def test_partial_fit_in_chunks_equals_one_pass():
    U, Y = teacher_data(300)
    # scaling "none": partial_fit fits its scaling on the first chunk, fit on the whole series
    whole = NARX(1, 1, hidden=3, learning_rate=0.1, scaling="none", random_state=2).fit(U, Y)
    parts = NARX(1, 1, hidden=3, learning_rate=0.1, scaling="none", random_state=2)
    for a, b in ((0, 120), (120, 121), (121, 300)):
        parts.partial_fit(U[a:b], Y[a:b])
    for k in whole.weights_:
        np.testing.assert_allclose(parts.weights_[k], whole.weights_[k], rtol=1e-12)


def test_partial_fit_history_survives_a_reused_buffer():
    # regression: the estimator kept views of the caller's arrays as the history of the next chunk
    U, Y = teacher_data(200)
    ref = NARX(2, 2, hidden=3, learning_rate=0.1, scaling="none", random_state=2)
    ref.partial_fit(U[:100], Y[:100]).partial_fit(U[100:], Y[100:])
    model = NARX(2, 2, hidden=3, learning_rate=0.1, scaling="none", random_state=2)
    bu, by = U[:100].copy(), Y[:100].copy()
    model.partial_fit(bu, by)
    bu[:], by[:] = 1e3, -1e3  # the caller reuses its buffers
    model.partial_fit(U[100:], Y[100:])
    np.testing.assert_array_equal(model.online_estimates_, ref.online_estimates_)
    # the same after fit, and for a loaded model fed chunks shorter than its lags
    model = NARX(2, 2, hidden=3, learning_rate=0.1, scaling="none", random_state=2)
    bu, by = U[:100].copy(), Y[:100].copy()
    model.fit(bu, by)
    bu[:], by[:] = 1e3, -1e3
    model.partial_fit(U[100:], Y[100:])
    np.testing.assert_array_equal(model.online_estimates_, ref.online_estimates_)
    lag3 = NARX(3, 3, hidden=3, learning_rate=0.1, scaling="none", random_state=2).fit(U, Y).to_dict()
    loaded, one = NARX.from_dict(lag3), NARX.from_dict(lag3)
    loaded.partial_fit(U[:2], Y[:2]).partial_fit(U[2:10], Y[2:10])
    one.partial_fit(U[:10], Y[:10])
    np.testing.assert_array_equal(loaded.online_estimates_, one.online_estimates_)


def test_divergence_is_a_result_not_an_exception():
    U, Y = teacher_data(300)
    model = NARX(1, 1, hidden=5, learning_rate=500.0, random_state=0, divergence_limit=1e3).fit(U, Y)
    assert model.diverged_
    assert np.isnan(model.predict(U, Y)).all()
    assert np.isnan(model.training_snr_).all()


def test_predict_shapes_and_modes():
    U, Y = teacher_data(100)
    model = NARX([1, 2], 2, hidden=3, random_state=0).fit(U, Y)
    assert model.max_lag_ == 2
    assert model.predict(U, Y).shape == (98, 2)
    # free run only needs the first k0 outputs
    np.testing.assert_array_equal(model.predict(U, Y[:2], "free-run"), model.predict(U, Y, "free-run"))
    with pytest.raises(ValueError, match="mode"):
        model.predict(U, Y, "two-step")


# ------------------------------------------------------------------------------ persistence
@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_save_load_round_trip_is_exact(tmp_path, suffix):
    U, Y = teacher_data(200)
    model = NARX([1, 2], 1, input_delay=[0, 1], hidden=3, activation="rbf", random_state=0).fit(
        U, Y, input_names=["a", "b"], output_names=["p", "q"], input_units=["m", "rad"], output_units=["N", "N"])
    back = NARX.load(model.save(tmp_path / f"m{suffix}"))
    np.testing.assert_array_equal(back.predict(U, Y), model.predict(U, Y))
    np.testing.assert_array_equal(back.predict(U, Y, "free-run"), model.predict(U, Y, "free-run"))
    assert back.output_names_ == ("p", "q") and back.input_units_ == ("m", "rad")
    assert back.spec_ == model.spec_


def test_load_errors(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        NARX.load(bad)
    other = tmp_path / "other.json"
    other.write_text('{"format": "something-else"}')
    with pytest.raises(ValueError, match="not a pgk-cosim-narx"):
        NARX.load(other)
    with pytest.raises(ValueError, match=".json or .npz"):
        NARX.load(tmp_path / "model.pkl")
    U, Y = teacher_data(50)
    d = NARX(1, 1, hidden=2, random_state=0).fit(U, Y).to_dict()
    d["W1"] = np.zeros((2, 7))
    with pytest.raises(ValueError, match=r"model dict: field 'W1' has shape \(2, 7\), expected \(n_h, 4\)"):
        NARX.from_dict(d)


@pytest.mark.parametrize("change, match", [
    (dict(version=3), r"unsupported model version 3 \(field 'version'\)"),
    (dict(activation="relu"), r"field 'activation' must be one of \('tanh', 'rbf'\), got 'relu'"),
    (dict(input_lags=[1, 1.5]), r"field 'input_lags'.*entries must be ints, got 1.5"),
    (dict(input_delay=[1]), "input_delay has 1 entries but input_lags has 2"),
    (dict(input_lags=[10 ** 9, 1]), r"field 'input_lags'.*entries must be <= 10000 samples \(MAX_LAG\), got 1000000000"),
    (dict(output_lags=[1, 20000]), r"field 'output_lags'.*entries must be <= 10000 samples \(MAX_LAG\), got 20000"),
    (dict(output_lags=[]), ">= 1 output channel"),
    (dict(input_scale=[1.0, 0.0]), r"field 'input_scale' must be > 0, got \[1.0, 0.0\]"),
    (dict(b2=[0.1, float("nan")]), "field 'b2' has non-finite entries"),
    (dict(b1=[0.0]), r"field 'b1' has shape \(1,\), expected \(2,\)"),
    (dict(output_names=["p"]), "field 'output_names' must be a list of 2 strings"),
    (dict(training=[1]), "field 'training' must be a dict"),
    (dict(training={"diverged": "no"}), "field 'training.diverged' must be true or false"),
])
def test_saved_model_schema_names_file_and_field(tmp_path, change, match):
    U, Y = teacher_data(50)
    path = NARX(1, 1, hidden=2, random_state=0).fit(U, Y).save(tmp_path / "m.json")
    d = json.loads(path.read_text())
    d.update(change)
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=f"model file {re.escape(str(path))}.*" + match):
        NARX.load(path)
    npz = NARX(1, 1, hidden=2, random_state=0).fit(U, Y).save(tmp_path / "m.npz")
    with np.load(npz) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["W2"] = arrays["W2"][:, :1]
    np.savez(npz, **arrays)
    with pytest.raises(ValueError, match=f"model file {re.escape(str(npz))}: field 'W2' has shape"):
        NARX.load(npz)


def test_network_functions_use_the_schema():
    from symbolic.narx.network import narx_dimensions, narx_step_function

    U, Y = teacher_data(50)
    d = NARX(1, 1, hidden=2, random_state=0).fit(U, Y).to_dict()
    assert narx_dimensions({k: v for k, v in d.items() if k not in ("format", "version")})["n_h"] == 2
    with pytest.raises(ValueError, match="model dict is not a pgk-cosim-narx model: field 'format' is 'x'"):
        narx_step_function(dict(d, format="x"))
    with pytest.raises(ValueError, match=r"model dict: field 'W2' has shape \(2, 3\), expected \(2, 2\)"):
        narx_step_function(dict(d, W2=np.zeros((2, 3))))


# ------------------------------------------------------------------------------ bad inputs
def test_bad_inputs_get_clear_errors():
    U, Y = teacher_data(50)
    with pytest.raises(ValueError, match=r"inputs must have shape \(N, 2\)"):
        NARX(1, 1).fit(U, Y).predict(U[:, :1], Y)
    with pytest.raises(ValueError, match="one entry per channel"):
        NARX([1, 1, 1], 1).fit(U, Y)  # lags for 3 channels, data has 2
    Un = U.copy()
    Un[7, 1] = np.nan
    with pytest.raises(ValueError, match="non-finite.*sample 7, column 1"):
        NARX(1, 1).fit(Un, Y)
    with pytest.raises(ValueError, match="lags need at least 6"):
        NARX(5, 1).fit(U[:5], Y[:5])
    with pytest.raises(ValueError, match="same number of samples"):
        NARX(1, 1).fit(U, Y[:-1])
    with pytest.raises(ValueError, match="activation"):
        NARX(activation="relu").fit(U, Y)
    with pytest.raises(ValueError, match="learning_rate"):
        NARX(learning_rate=0).fit(U, Y)
    with pytest.raises(ValueError, match="needs a batch method"):
        NARX(training="parallel").fit(U, Y)
    with pytest.raises(ValueError, match="partial_fit"):
        NARX(method="lm").partial_fit(U, Y)
    with pytest.raises(ValueError, match="unknown parameter"):
        NARX().set_params(gamma=0.1)
    with pytest.raises(TypeError):
        NARX(gamma=0.1)  # unknown keywords are errors
    with pytest.raises(NotFittedError):
        NARX().predict(U, Y)


# ------------------------------------------------------------------------------ casadi network
@pytest.fixture(scope="module")
def mimo_model():
    rng = np.random.default_rng(7)
    U = rng.standard_normal((120, 3))
    Y = np.cumsum(rng.standard_normal((120, 2)), axis=0) * 0.1
    model = NARX([2, 1, 3], [1, 2], input_delay=[0, 1, 1], hidden=4, activation="tanh", random_state=0,
                 max_iter=2, learning_rate=0.05).fit(U, Y)
    return model, U, Y


def _stream(f, U, Y, k0, free):
    s = np.zeros(f.size1_in(2))
    out, prev = [], None
    for k in range(len(U)):
        y_new = (Y[k - 1] if k <= k0 or not free else prev) if k >= 1 else np.zeros(Y.shape[1])
        yh, s = f(U[k], y_new, s)
        prev = np.array(yh).ravel()
        out.append(prev)
    return np.array(out)[k0:]


@pytest.mark.parametrize("activation", ["tanh", "rbf"])
def test_casadi_step_function_equals_numpy(mimo_model, activation):
    from symbolic.narx.network import narx_regressor_function, narx_step_function

    model, U, Y = mimo_model
    model = NARX.from_dict(dict(model.to_dict(), activation=activation))
    d = model.to_dict()
    f = narx_step_function(d)
    assert f.name() == "narx_step"
    assert [f.name_in(i) for i in range(3)] == ["u_new", "y_new", "state"]
    assert [f.name_out(i) for i in range(2)] == ["y_hat", "state_next"]
    k0 = model.max_lag_
    np.testing.assert_allclose(_stream(f, U, Y, k0, False), model.predict(U, Y), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(_stream(f, U, Y, k0, True), model.predict(U, Y, "free-run"), rtol=1e-12, atol=1e-12)
    g = narx_regressor_function(d)
    X, _ = model.spec_.build(U, Y)
    got = np.array(g.map(len(X))(X.T)).T
    np.testing.assert_allclose(got, model.predict(U, Y), rtol=1e-12, atol=1e-12)


def test_state_layout_names(mimo_model):
    from symbolic.narx.network import narx_dimensions, narx_state_names

    model, _, _ = mimo_model
    d = model.to_dict()
    dims = narx_dimensions(d)
    names = narx_state_names(d)
    assert dims["n_state"] == len(names) == 3 * 3 + 2 * 1
    assert names[:4] == ["u1(k-1)", "u2(k-1)", "u3(k-1)", "u1(k-2)"]
    assert names[-2:] == ["y1(k-2)", "y2(k-2)"]


def test_generated_c_equals_numpy(mimo_model):
    from fmus.codegen import compile_functions
    from symbolic.narx.network import narx_regressor_function, narx_step_function

    model, U, Y = mimo_model
    d = model.to_dict()
    lib = compile_functions({"narx_step": narx_step_function(d), "regressor": narx_regressor_function(d)},
                            "narx_test")
    X, _ = model.spec_.build(U, Y)
    (yc,) = lib["regressor"](X, n=len(X))
    np.testing.assert_allclose(yc, model.predict(U, Y), rtol=1e-12, atol=1e-12)
    step = lib["narx_step"]
    s = np.zeros(narx_step_function(d).size1_in(2))
    out = []
    for k in range(len(U)):
        yh, s = step.call1(U[k], Y[k - 1] if k >= 1 else np.zeros(2), s)
        out.append(yh)
    np.testing.assert_allclose(np.array(out)[model.max_lag_:], model.predict(U, Y), rtol=1e-12, atol=1e-12)


def test_symbolic_narx_bad_model():
    from symbolic.narx.network import narx_step_function

    with pytest.raises(ValueError, match="lacks the entries"):
        narx_step_function({"activation": "tanh"})


def test_nfir_model_free_run_equals_one_step():
    # without output lags the network runs on its own: free-run and one-step are the same prediction
    U, Y = teacher_data(200)
    model = NARX(3, 0, input_delay=0, hidden=3, method="lm", max_iter=5, random_state=0).fit(U, Y)
    assert model.max_lag_ == 2 and model.spec_.n_features == 6
    np.testing.assert_allclose(model.predict(U, Y), model.predict(U, Y[:2], "free-run"), rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("method", ["lm", "bp", "lbfgs"])
def test_long_training_reports_its_iterations_in_log_lines(method, caplog, monkeypatch):
    """A long fit writes throttled progress lines to the logger cosim.identification (the CLI shows them)."""
    import logging

    from cosim.identification import progress

    monkeypatch.setattr(progress.TrainingProgress, "default_interval", 0.0)  # a line per iteration
    U, Y = teacher_data(200)
    with caplog.at_level(logging.INFO, logger="cosim.identification"):
        NARX(1, 1, hidden=3, method=method, max_iter=5, random_state=0).fit(U, Y)
    lines = [r.getMessage() for r in caplog.records if r.name == "cosim.identification"]
    assert lines and all(line.startswith(f"NARX {method}") and "loss" in line for line in lines)
    assert re.search(r"iteration 1/5, loss [0-9.e+-]+, [0-9.]+ s", lines[0])
