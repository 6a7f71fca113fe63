"""The compiled per-sample on-line update against the numpy engine, and the streaming learner against partial_fit."""

import numpy as np
import pytest

from cosim.identification import fann
from cosim.runtime.blocks import TableSource
from cosim.identification.blocks import IdentifierBlock
from cosim.runtime.system import System
from cosim.identification.narx import NARX
from cosim.identification.online import OnlineLearner, compile_online_stream, compile_online_update
from symbolic.narx.regressors import RegressorSpec
from symbolic.narx.network import narx_online_stream_function, narx_online_update_function

from _narx_data import stream_run


def teacher(n, seed=0, n_u=2):
    """A smooth nonlinear MIMO system: y depends on u(k), u(k-1) and y(k-1)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=float)
    U = np.column_stack([np.sin(0.05 * t + i) for i in range(n_u)]) + 0.02 * rng.standard_normal((n, n_u))
    Y = np.zeros((n, 2))
    for k in range(1, n):
        Y[k, 0] = 0.6 * Y[k - 1, 0] + 0.5 * np.tanh(U[k, 0] + 0.3 * U[k - 1, 1])
        Y[k, 1] = 0.3 * Y[k - 1, 1] + 0.4 * U[k, 1] * U[k - 1, 0]
    return U, Y


def _stream(f, theta, X, T, gamma):
    est = []
    for x, t in zip(X, T):
        yh, theta = f(theta, x, t, gamma)
        est.append(np.asarray(yh, dtype=float).ravel())
        theta = np.asarray(theta, dtype=float).ravel()
    return np.array(est), theta


@pytest.mark.parametrize("activation", ["tanh", "rbf"])
def test_update_function_and_its_c_equal_online_run(activation):
    n_x, n_h, n_y = 5, 4, 2
    rng = np.random.default_rng(1)
    N = 300
    X = np.column_stack([np.sin(0.03 * np.arange(N) + i) for i in range(n_x)]) + 0.05 * rng.standard_normal((N, n_x))
    T = np.column_stack([np.tanh(X[:, 0] - X[:, 1]), X[:, 2] * X[:, 3]])
    w = fann.init_weights(n_x, n_h, n_y, 4)
    ref = fann.online_run({k: v[None] for k, v in w.items()}, X, T, 0.1, activation, store=True)
    ref_theta = fann.flatten({k: v[0] for k, v in ref.weights.items()})
    f = narx_online_update_function(n_x, n_h, n_y, activation)
    assert f.name() == "narx_online_update"
    assert [f.name_in(i) for i in range(4)] == ["weights", "x", "target", "gamma"]
    assert [f.name_out(i) for i in range(2)] == ["y_hat", "weights_next"]
    est, theta = _stream(f, fann.flatten(w), X, T, 0.1)
    np.testing.assert_allclose(est, ref.estimates[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(theta, ref_theta, rtol=1e-12, atol=1e-12)
    c = compile_online_update(n_x, n_h, n_y, activation)
    est_c, theta_c = _stream(c.call1, fann.flatten(w), X, T, 0.1)
    np.testing.assert_allclose(est_c, ref.estimates[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(theta_c, ref_theta, rtol=1e-12, atol=1e-12)


def test_update_with_zero_rate_is_the_forward_pass():
    w = fann.init_weights(3, 2, 2, 0)
    x, t = np.array([0.3, -0.2, 0.9]), np.array([1.0, -1.0])
    yh, w_next = narx_online_update_function(3, 2, 2)(fann.flatten(w), x, t, 0.0)
    np.testing.assert_array_equal(np.asarray(w_next).ravel(), fann.flatten(w))
    np.testing.assert_allclose(np.asarray(yh).ravel(), fann.forward(w, x[None], "tanh")[0], rtol=1e-15)


@pytest.mark.parametrize("args, match", [
    ((0, 3, 2), "n_x must be an int >= 1, got 0"),
    ((3, True, 2), "n_h must be an int >= 1, got True"),
    ((3, 3, 2.0), "n_y must be an int >= 1, got 2.0"),
    ((3, 3, 2, "relu"), "activation must be 'tanh' or 'rbf', got 'relu'"),
])
def test_update_function_bad_arguments(args, match):
    with pytest.raises(ValueError, match=match):
        narx_online_update_function(*args)


def test_stream_function_is_the_update_on_the_regressor_of_cosim_regressors():
    spec = RegressorSpec.create(3, 2, [2, 0, 1], [1, 3], [0, 1, 2])
    k0, n_s = spec.max_lag, 5
    assert k0 == 3
    rng = np.random.default_rng(8)
    U, Y = rng.standard_normal((k0 + 1, 3)), rng.standard_normal((k0 + 1, 2))
    off, sc = rng.standard_normal(n_s), rng.uniform(0.5, 2.0, n_s)
    S = (np.hstack([U, Y]) - off) / sc
    X, T = spec.build(S[:, :3], S[:, 3:])
    w = fann.flatten(fann.init_weights(spec.n_features, 4, 2, 9))
    line = S[:k0][::-1].ravel()  # [scaled(k-1), .., scaled(k-k0)]
    f = narx_online_stream_function(spec.input_lags, spec.input_delay, spec.output_lags, 4, "rbf")
    c = compile_online_stream(spec, 4, "rbf")
    sample = np.concatenate([U[k0], Y[k0]])
    for out in (f(w, line, sample, off, sc, 0.3, 1e6), c.call1(w, line, sample, off, sc, 0.3, 1e6)):
        y_hat, y_out, w_next, line_next, scaled, n_ok = (np.asarray(v, dtype=float).ravel() for v in out)
        y_ref, w_ref = narx_online_update_function(spec.n_features, 4, 2, "rbf")(w, X[0], T[0], 0.3)
        np.testing.assert_allclose(y_hat, np.asarray(y_ref).ravel(), rtol=1e-13, atol=1e-14)
        np.testing.assert_allclose(w_next, np.asarray(w_ref).ravel(), rtol=1e-13, atol=1e-14)
        # rtol 1e-13, not 1e-14: the compiled update may contract a*b + c into one FMA (fmus.codegen's native target)
        np.testing.assert_allclose(y_out, off[3:] + sc[3:] * y_hat, rtol=1e-13)
        np.testing.assert_allclose(line_next, S[1:][::-1].ravel(), rtol=1e-14)
        np.testing.assert_allclose(scaled, S[k0], rtol=1e-14)
        assert n_ok[0] == w.size


@pytest.mark.parametrize("bad, expected_failures", [(2.0, 1), (-2.0, 1), (np.inf, None), (np.nan, None)])
def test_stream_function_counts_weights_within_the_limit(bad, expected_failures):
    f = narx_online_stream_function([1], [1], [1], 2)
    w = np.full(f.nnz_in(0), 0.5)
    w[3] = bad
    n_ok = float(f(w, np.zeros(2), np.zeros(2), np.zeros(2), np.ones(2), 0.0, 1.5)[5])
    if expected_failures is None:
        assert n_ok < w.size  # NaN fails the comparison (inf and NaN spread through the gradient)
    else:
        assert n_ok == w.size - expected_failures


@pytest.mark.parametrize("args, match", [
    (([1, 2], [0], [1], 3), "input_delay has 1 entries but input_lags has 2"),
    (([1], [0], [], 3), "need >= 1 output channel"),
    (([0], [0], [0], 3), "the regressor is empty"),
    (([1], [0], [1], 0), "n_h must be an int >= 1, got 0"),
])
def test_stream_function_bad_arguments(args, match):
    with pytest.raises(ValueError, match=match):
        narx_online_stream_function(*args)


KW = dict(input_lags=[2, 1], output_lags=[1, 2], input_delay=[0, 1], hidden=3, learning_rate=0.2,
          method="online", random_state=5)


@pytest.mark.parametrize("activation", ["tanh", "rbf"])
def test_learner_per_sample_equals_partial_fit_per_sample(activation):
    U, Y = teacher(150, seed=3)
    ref = NARX(**KW, activation=activation, scaling="none")
    learner = OnlineLearner(NARX(**KW, activation=activation, scaling="none"), 2, 2, capacity=2)
    k0 = learner.k0
    assert k0 == 2
    ref.partial_fit(U[: k0 + 1], Y[: k0 + 1])  # the first call needs a whole regressor
    expected = [ref.online_estimates_[0]]
    for k in range(k0 + 1, len(U)):
        ref.partial_fit(U[k : k + 1], Y[k : k + 1])
        expected.append(ref.online_estimates_[0])
    got = []
    for k in range(len(U)):
        g = learner.learn(np.concatenate([U[k], Y[k]]))  # a buffer the next call overwrites
        got.append(None if g is None else g.copy())
    assert all(g is None for g in got[:k0])
    got = np.array(got[k0:])
    np.testing.assert_allclose(got, np.array(expected), rtol=1e-10, atol=1e-12)
    est, tgt = learner.commit()
    np.testing.assert_allclose(est, got, rtol=0, atol=0)
    np.testing.assert_array_equal(tgt, Y[k0:])
    for key in ("W1", "b1", "W2", "b2"):
        np.testing.assert_allclose(learner.estimator.weights_[key], ref.weights_[key], rtol=1e-10, atol=1e-12)


def test_commit_leaves_the_estimator_as_partial_fit_over_the_segment():
    # a fitted estimator with min-max scaling continues on-line; the learner works in its raw units
    U, Y = teacher(260, seed=4)
    first = dict(U=U[:120], Y=Y[:120])
    ref = NARX(**KW, scaling="minmax").fit(first["U"], first["Y"])
    model = NARX(**KW, scaling="minmax").fit(first["U"], first["Y"])
    ref.partial_fit(U[120:], Y[120:])
    learner = OnlineLearner(model, 2, 2)
    for k in range(120, len(U)):
        assert learner.learn(np.concatenate([U[k], Y[k]])) is not None  # the fit's last samples are the history
    learner.commit()
    for key in ("W1", "b1", "W2", "b2"):
        np.testing.assert_allclose(model.weights_[key], ref.weights_[key], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(model.online_estimates_, ref.online_estimates_, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(model.training_snr_, ref.training_snr_, rtol=1e-9)
    np.testing.assert_allclose(model.loss_curve_, ref.loss_curve_, rtol=1e-9)
    # both continue alike from their histories
    ref.partial_fit(U[:40], Y[:40])
    model.partial_fit(U[:40], Y[:40])
    np.testing.assert_allclose(model.online_estimates_, ref.online_estimates_, rtol=1e-10, atol=1e-10)


def _blocks_run(engine, chunk, U, Y, passes=2, **kw):
    lo_u, hi_u = U.min(0) - 0.1, U.max(0) + 0.1
    lo_y, hi_y = Y.min(0) - 0.1, Y.max(0) + 0.1
    blk = IdentifierBlock("ident", NARX(**{**KW, **kw}, scaling="none"), input_range=(lo_u, hi_u),
                          output_range=(lo_y, hi_y), chunk=chunk, engine=engine)
    t = np.arange(len(U), dtype=float)
    src = TableSource("src", t, {"u": U, "y": Y})
    runs = [System([src, blk], [("src.u", "ident.u"), ("src.y", "ident.y")]).run(t_end=t[-1], h=1.0)
            for _ in range(passes)]
    return blk, runs


def test_compiled_block_equals_partial_fit_block_per_sample():
    U, Y = teacher(180, seed=5)
    fast, runs_fast = _blocks_run("compiled", 3, U, Y)  # capacity 3: the segment buffer grows
    ref, _ = _blocks_run("partial_fit", 1, U, Y)  # one sample per partial_fit call
    np.testing.assert_allclose(fast.estimates_, ref.estimates_, rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(fast.targets_, ref.targets_)
    assert len(fast.targets_) == 2 * (len(U) - 1) - fast._learner.k0  # the history carries over the passes
    for key in ("W1", "b1", "W2", "b2"):
        np.testing.assert_allclose(fast.estimator.weights_[key], ref.estimator.weights_[key], rtol=1e-10,
                                   atol=1e-12)
    # the compiled engine refreshes y_hat at every sample: the recorded output is the previous estimate
    y_rec = runs_fast[-1]["ident.y_hat"]
    np.testing.assert_allclose(y_rec[1:], fast.estimates_[-(len(U) - 1):], rtol=1e-13)   # the compiled update may use FMA
    fitted_fast, fitted_ref = fast.fitted_model(), ref.fitted_model()
    np.testing.assert_allclose(fitted_fast.predict(U, Y), fitted_ref.predict(U, Y), rtol=1e-9, atol=1e-10)
    assert len(fast.estimator.loss_curve_) == 2  # one hand-over per run


def test_partial_fit_block_waits_for_a_whole_regressor():
    # chunk 1 with k0 = 2: the first partial_fit call gets k0 + 1 samples instead of failing
    U, Y = teacher(30, seed=6)
    blk, _ = _blocks_run("partial_fit", 1, U, Y, passes=1)
    assert len(blk.estimates_) == len(U) - 1 - 2


def test_divergence_stops_learning_and_never_raises():
    U, Y = teacher(200, seed=7)
    blk, runs = _blocks_run("compiled", 10, 30 * U, 30 * Y, learning_rate=500.0, divergence_limit=50.0)
    assert blk.diverged_ and blk.estimator.diverged_
    est = blk.estimates_
    first_nan = int(np.argmax(np.isnan(est).any(axis=1)))
    assert 0 < first_nan < len(est) and np.isnan(est[first_nan:]).all()
    assert np.isnan(runs[-1]["ident.y_hat"][-1]).all()
    for v in blk.estimator.weights_.values():  # the estimator keeps finite weights within the limit
        assert np.all(np.isfinite(v)) and np.abs(v).max() <= 50.0
    assert np.isnan(blk.estimator.training_snr_).all()
    assert np.isnan(blk.fitted_model().predict(U, Y)).all()


def test_non_finite_sample_is_an_error():
    learner = OnlineLearner(NARX(**KW, scaling="none"), 2, 2)
    U, Y = teacher(5)
    for k in range(3):
        learner.learn(np.concatenate([U[k], Y[k]]))
    with pytest.raises(ValueError, match="non-finite sample"):
        learner.learn(np.array([np.nan, 0.0, 0.0, 0.0]))
    assert not learner.diverged


@pytest.mark.parametrize("make, match", [
    (lambda: OnlineLearner(NARX(**KW, scaling="none"), 2, 2, offset=np.zeros(4)), "given together"),
    (lambda: OnlineLearner(NARX(**KW, scaling="none"), 2, 2, offset=np.zeros(3), scale=np.ones(3)),
     r"n_inputs \+ n_outputs = 4 values, got \(3,\)"),
    (lambda: OnlineLearner(NARX(**KW, scaling="none"), 2, 2, offset=np.zeros(4), scale=[1, 1, 0, 1]),
     "scale finite and > 0"),
    (lambda: OnlineLearner(NARX(**KW, scaling="none"), 2, 2, capacity=0), "capacity must be an int >= 1, got 0"),
    (lambda: OnlineLearner(NARX(**KW, scaling="minmax"), 2, 2), "needs scaling='none', got 'minmax'"),
    (lambda: OnlineLearner(NARX(**{**KW, "method": "bp"}, scaling="none"), 2, 2), "needs method='online'"),
    (lambda: OnlineLearner(NARX(**KW, scaling="none").fit(*teacher(40)), 3, 2),
     "the estimator has 2 inputs and 2 outputs, the stream 3 and 2"),
    (lambda: OnlineLearner(NARX(**KW, scaling="minmax").fit(*teacher(40)), 2, 2, offset=np.zeros(4),
                           scale=np.ones(4)), "scaling is the identity"),
])
def test_learner_bad_arguments(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_block_bad_engine():
    with pytest.raises(ValueError, match=r"engine must be one of \('compiled', 'partial_fit'\), got 'fast'"):
        IdentifierBlock("ident", NARX(method="online", scaling="none"), input_range=([0.0], [1.0]),
                        output_range=([0.0], [1.0]), engine="fast")


@pytest.fixture(scope="module")
def onnx_zero_delay(tmp_path_factory):
    from cosim.identification.onnx import export_onnx

    U, Y = teacher(120, seed=9)
    model = NARX(input_lags=[2, 1], output_lags=[1, 2], input_delay=[0, 1], hidden=4, random_state=3).fit(U, Y)
    return export_onnx(model, tmp_path_factory.mktemp("onnx0") / "m.onnx")


@pytest.mark.parametrize("feedback", ["measured", "free-run"])
def test_onnx_block_with_direct_feedthrough_matches_streaming_wrapper(onnx_zero_delay, feedback):
    from cosim.identification.blocks import NarxOnnxBlock
    from cosim.identification.onnx import NarxStream

    U, Y = teacher(60, seed=10)
    t = np.arange(len(U), dtype=float)
    u0, y0 = np.array([0.1, -0.2]), np.array([0.3, 0.05])
    blk = NarxOnnxBlock(onnx_zero_delay, "narx", feedback=feedback, u0=u0, y0=y0)
    assert blk.has_feedthrough  # input delay 0 on the first channel: y_hat(k) uses u(k)
    conns = [("src.u", "narx.u")] + ([("src.y", "narx.y_meas")] if feedback == "measured" else [])
    res = System([TableSource("src", t, {"u": U, "y": Y}), blk], conns).run(t_end=t[-1], h=1.0)
    # the reference: the wrapper with the same history before the start
    stream = NarxStream(onnx_zero_delay)
    for _ in range(4):
        stream.step(u0, y0)
    expected = stream_run(stream, U, Y, feedback, y0)
    np.testing.assert_allclose(res["narx.y_hat"], expected, rtol=1e-5, atol=1e-5)
