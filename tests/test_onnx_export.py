"""ONNX export: checker, opset, metadata, parity with the numpy network (float32/float64), the delay line against
the regressor matrix and the casadi functions, the streaming wrapper against predict and the casadi step function,
and clear errors for corrupt or mismatched files."""

from __future__ import annotations

import numpy as np
import onnx
import pytest

from cosim.identification.narx import NARX
from cosim.identification.onnx import DelayLine, NarxStream, OPSET, export_onnx, load_onnx
from symbolic.narx.regressors import RegressorSpec


@pytest.fixture(scope="module", params=["tanh", "rbf"])
def fitted(request):
    # forces around a large mean and a platform height that moves little: the hard case for float32
    rng = np.random.default_rng(0)
    N = 400
    t = np.arange(N) * 0.01
    U = np.column_stack([0.05 * np.sin(t), 0.54 + 0.015 * np.cos(2 * t), 0.1 * np.sin(3 * t)])
    Y = np.column_stack([25 + 5 * np.sin(t + 0.3), 20 + 3 * np.cos(t)]) + 0.01 * rng.standard_normal((N, 2))
    model = NARX(2, [1, 2], hidden=6, activation=request.param, method="lm", max_iter=20, random_state=0)
    model.fit(U, Y, input_names=["X", "Z", "psi"], output_names=["Qm_1", "Qm_2"], input_units=["m", "m", "rad"],
              output_units=["N", "N"])
    return model, U, Y


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_parity_checker_and_metadata(fitted, tmp_path, dtype):
    model, U, Y = fitted
    path = export_onnx(model, tmp_path / "m.onnx", dtype=dtype)
    m = onnx.load(str(path))
    onnx.checker.check_model(m, full_check=True)
    assert m.opset_import[0].version == OPSET >= 17
    loaded = load_onnx(path, expect=model)
    meta = loaded.meta
    assert meta["input_lags"] == [2, 2, 2] and meta["output_lags"] == [1, 2] and meta["input_delay"] == [1, 1, 1]
    assert meta["output_names"] == ["Qm_1", "Qm_2"] and meta["input_units"] == ["m", "m", "rad"]
    assert meta["activation"] == model.activation and meta["hidden"] == 6
    assert meta["training_snr_db"] == pytest.approx(list(model.training_snr_))
    assert meta["regressor_columns"][0] == "X(k-1)"
    X, _ = model.spec_.build(U, Y)
    ref = model.predict(U, Y)
    if dtype == "float32":
        # compare with the numpy network at the float32-rounded regressor the file receives
        X = X.astype(np.float32).astype(float)
        Us, Ys = model._scaled(U, Y)
        from cosim.identification import fann

        off, sc = model.spec_.feature_affine(model.input_offset_, model.input_scale_, model.output_offset_,
                                             model.output_scale_)
        ref = model._unscale(fann.forward(model.weights_, (X - off) / sc, model.activation))
    got = loaded.predict(X)
    assert got.dtype == np.dtype(dtype)
    rel = np.max(np.abs(got - ref)) / np.max(np.abs(ref))
    assert rel <= (1e-6 if dtype == "float32" else 1e-12)


def test_stream_equals_predict_and_casadi(fitted, tmp_path):
    from symbolic.narx.network import narx_step_function

    model, U, Y = fitted
    stream = NarxStream(export_onnx(model, tmp_path / "m.onnx", dtype="float64"))
    f = narx_step_function(model.to_dict())
    assert stream.n_state == f.size1_in(2)
    k0 = model.max_lag_
    one, free, prev = [], [], None
    s = np.zeros(stream.n_state)
    for k in range(len(U)):
        y_new = Y[k - 1] if k >= 1 else np.zeros(2)
        one.append(stream.step(U[k], y_new))
        _, s = f(U[k], y_new, s)
        np.testing.assert_allclose(stream.state, np.array(s).ravel(), rtol=0, atol=0)
    np.testing.assert_allclose(np.array(one)[k0:], model.predict(U, Y), rtol=1e-12)
    stream.reset()
    for k in range(len(U)):
        y_new = (Y[k - 1] if k <= k0 else prev) if k >= 1 else np.zeros(2)
        prev = stream.step(U[k], y_new)
        free.append(prev)
    np.testing.assert_allclose(np.array(free)[k0:], model.predict(U, Y, "free-run"), rtol=1e-12)
    stream.reset(np.arange(stream.n_state, dtype=float))
    np.testing.assert_array_equal(stream.state, np.arange(stream.n_state))
    with pytest.raises(ValueError, match="state must have shape"):
        stream.reset(np.zeros(3))
    with pytest.raises(ValueError, match="u_new of shape"):
        stream.step(np.zeros(2), np.zeros(2))


def test_corrupt_and_mismatched_files(fitted, tmp_path):
    model, U, Y = fitted
    good = export_onnx(model, tmp_path / "m.onnx")
    with pytest.raises(FileNotFoundError):
        load_onnx(tmp_path / "missing.onnx")
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(b"\x08\x07garbage" + bytes(range(256)))
    with pytest.raises(ValueError, match="corrupt|onnx.checker"):
        load_onnx(corrupt)
    truncated = tmp_path / "truncated.onnx"
    truncated.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    with pytest.raises(ValueError):
        load_onnx(truncated)
    other = NARX(1, 1, hidden=3, random_state=0).fit(U, Y)
    with pytest.raises(ValueError, match="does not match the expected model: input_lags"):
        load_onnx(good, expect=other)
    # a valid ONNX model that is not a NARX export
    m = onnx.load(str(good))
    del m.metadata_props[:]
    plain = tmp_path / "plain.onnx"
    onnx.save(m, str(plain))
    with pytest.raises(ValueError, match="not a NARX export"):
        load_onnx(plain)
    with pytest.raises(ValueError, match="regressor must have shape"):
        load_onnx(good).predict(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="dtype"):
        export_onnx(model, tmp_path / "x.onnx", dtype="float16")


def test_delay_line_is_the_regressor_matrix_and_the_casadi_line():
    from symbolic.narx.network import narx_online_stream_function

    spec = RegressorSpec.from_lags([2, 0, 1], [1, 3], [0, 1, 2])
    k0, n_s = spec.max_lag, 5
    rng = np.random.default_rng(3)
    S = rng.standard_normal((12, n_s))
    X, _ = spec.build(S[:, :3], S[:, 3:])
    line = DelayLine(spec)
    f = narx_online_stream_function(spec.input_lags, spec.input_delay, spec.output_lags, 2)
    w = np.zeros(f.nnz_in(0))
    for k in range(len(S)):
        if k >= k0:
            np.testing.assert_array_equal(line.past(k0), S[k - k0:k])
            np.testing.assert_array_equal(line.line(), S[k - k0:k][::-1].ravel())
            line.set_input(S[k, :3])
            np.testing.assert_array_equal(line.regressor(), X[k - k0])
            # the generated learner shifts its line exactly as the delay line moves on
            line_next = np.asarray(f(w, line.line(), S[k], np.zeros(n_s), np.ones(n_s), 0.0, 1.0)[3]).ravel()
        line.push(S[k, :3], S[k, 3:])
        if k >= k0:
            np.testing.assert_array_equal(line_next, line.line())
    # a state vector holds the entries of state_columns; load_line / line and set_state / state round-trip
    other = DelayLine(spec)
    other.load_line(line.line())
    np.testing.assert_array_equal(other.past(k0), line.past(k0))
    np.testing.assert_array_equal(line.state, [S[len(S) - lag, j] for lag, j in spec.state_columns])
    other.set_state(line.state)
    np.testing.assert_array_equal(other.state, line.state)
    other.reset(u=[1.0, 2.0, 3.0], y=[4.0, 5.0])
    np.testing.assert_array_equal(other.past(k0), np.tile([1.0, 2.0, 3.0, 4.0, 5.0], (k0, 1)))
    with pytest.raises(ValueError, match=r"past samples must have shape \(n <= 3, 5\), got \(4, 5\)"):
        other.load_past(S[:4])
    with pytest.raises(ValueError, match="the line holds the last 3 samples, asked for 4"):
        other.past(4)
    with pytest.raises(ValueError, match=r"line must have shape \(15,\), got \(3,\)"):
        other.load_line(np.zeros(3))
    with pytest.raises(ValueError, match=r"state must have shape \(10,\), got \(2,\)"):
        other.set_state(np.zeros(2))
