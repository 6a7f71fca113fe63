"""The NARX blocks: ONNX and generated-C feedforward against the reference streaming wrapper and the numpy network,
on-line identifier against partial_fit."""

import numpy as np
import pytest

from cosim.runtime.blocks import TableSource
from cosim.identification.blocks import IdentifierBlock, NarxCBlock, NarxOnnxBlock
from cosim.runtime.system import System
from cosim.identification.narx import NARX
from cosim.identification.onnx import NarxStream, export_onnx

from _narx_data import stream_run


def data(n=120, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=float)
    U = np.column_stack([np.sin(0.05 * t), np.cos(0.031 * t)]) + 0.01 * rng.standard_normal((n, 2))
    Y = np.column_stack([U[:, 0] + 0.3 * np.roll(U[:, 1], 1), 2.0 * U[:, 1] ** 2])
    return t, U, Y


@pytest.fixture(scope="module")
def onnx_file(tmp_path_factory):
    t, U, Y = data()
    model = NARX(input_lags=2, output_lags=2, input_delay=1, hidden=4, method="online", random_state=3).fit(U, Y)
    return export_onnx(model, tmp_path_factory.mktemp("onnx") / "m.onnx")


def test_onnx_block_with_measured_feedback_is_the_one_step_prediction(onnx_file):
    # an independent reference: the numpy network on the regressor matrix (float32 file: float32 tolerance)
    t, U, Y = data(60, seed=1)
    model = NARX(input_lags=2, output_lags=2, input_delay=1, hidden=4, method="online", random_state=3).fit(*data()[1:])
    blk = NarxOnnxBlock(onnx_file, "narx", feedback="measured")
    res = System([TableSource("src", t, {"u": U, "y": Y}), blk], [("src.u", "narx.u"), ("src.y", "narx.y_meas")]
                 ).run(t_end=t[-1], h=1.0)
    np.testing.assert_allclose(res["narx.y_hat"][model.max_lag_:], model.predict(U, Y), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("feedback", ["measured", "free-run"])
def test_onnx_block_matches_streaming_wrapper(onnx_file, feedback):
    t, U, Y = data(60, seed=1)
    src = TableSource("src", t, {"u": U, "y": Y})
    blk = NarxOnnxBlock(onnx_file, "narx", feedback=feedback)
    assert blk.feedthrough == {"y_hat": frozenset()}  # input delay 1: no direct feedthrough
    conns = [("src.u", "narx.u")] + ([("src.y", "narx.y_meas")] if feedback == "measured" else [])
    res = System([src, blk], conns).run(t_end=t[-1], h=1.0)
    expected = stream_run(NarxStream(onnx_file), U, Y, feedback, np.zeros(2))
    np.testing.assert_allclose(res["narx.y_hat"], expected, rtol=1e-6, atol=1e-6)


def test_identifier_block_equals_partial_fit_on_scaled_data():
    t, U, Y = data(200, seed=2)
    lo_u, hi_u = U.min(0) - 0.1, U.max(0) + 0.1
    lo_y, hi_y = Y.min(0) - 0.1, Y.max(0) + 0.1
    kw = dict(input_lags=2, output_lags=1, input_delay=0, hidden=3, learning_rate=0.2, method="online",
              scaling="none", random_state=5)
    blk = IdentifierBlock("ident", NARX(**kw), input_range=(lo_u, hi_u), output_range=(lo_y, hi_y), chunk=7)
    src = TableSource("src", t, {"u": U, "y": Y})
    System([src, blk], [("src.u", "ident.u"), ("src.y", "ident.y")]).run(t_end=t[-1], h=1.0)
    su, sy = (hi_u - lo_u) / 2, (hi_y - lo_y) / 2
    ou, oy = (hi_u + lo_u) / 2, (hi_y + lo_y) / 2
    n = len(t) - 1  # samples taken at the steps k = 0 .. n-1
    ref = NARX(**kw).partial_fit((U[:n] - ou) / su, (Y[:n] - oy) / sy)
    np.testing.assert_allclose(blk.estimates_, oy + sy * ref.online_estimates_, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(blk.targets_, Y[ref.max_lag_:n], rtol=1e-12, atol=1e-12)
    raw = blk.fitted_model()
    np.testing.assert_allclose(raw.predict(U, Y), oy + sy * ref.predict((U - ou) / su, (Y - oy) / sy),
                               rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("kw, match", [
    (dict(estimator=NARX(method="online")), "scaling='none'"),
    (dict(input_range=([0.0, 1.0], [0.0, 2.0])), "high > low"),
    (dict(chunk=0), "chunk must be an integer >= 1"),
])
def test_identifier_block_bad_arguments(kw, match):
    base = dict(estimator=NARX(method="online", scaling="none"), input_range=([0.0], [1.0]),
                output_range=([0.0], [1.0]))
    base.update(kw)
    with pytest.raises(ValueError, match=match):
        IdentifierBlock("ident", **base)


def test_onnx_block_bad_arguments(onnx_file, tmp_path):
    with pytest.raises(ValueError, match="feedback must be"):
        NarxOnnxBlock(onnx_file, "n", feedback="closed")
    with pytest.raises(ValueError, match="y0 must have 2 values"):
        NarxOnnxBlock(onnx_file, "n", y0=[1.0])
    with pytest.raises(FileNotFoundError):
        NarxOnnxBlock(tmp_path / "none.onnx", "n")


def test_generic_onnx_block_evaluates_its_graph_at_every_point(tmp_path):
    import onnx
    from onnx import TensorProto, helper

    from cosim.runtime.blocks import OnnxBlock

    x = helper.make_tensor_value_info("x", TensorProto.DOUBLE, [1, 3])
    y = helper.make_tensor_value_info("y", TensorProto.DOUBLE, [1, 3])
    graph = helper.make_graph([helper.make_node("Mul", ["x", "x"], ["y"])], "square", [x], [y])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, tmp_path / "square.onnx")
    blk = OnnxBlock(tmp_path / "square.onnx", "sq", units={"x": "m", "y": "m2"})
    assert [(p.name, p.size, p.unit) for p in blk.inputs] == [("x", 3, "m")] and blk.has_feedthrough
    t = np.linspace(0.0, 1.0, 11)
    v = np.column_stack([t, -2 * t, t ** 2])
    res = System([TableSource("src", t, {"v": v}, units={"v": "m"}), blk], [("src.v", "sq.x")]).run(t_end=1.0, h=0.1)
    np.testing.assert_allclose(res["sq.y"], v ** 2, rtol=1e-15, atol=1e-15)
    with pytest.raises(ValueError, match="units given for unknown ONNX inputs/outputs"):
        OnnxBlock(tmp_path / "square.onnx", "sq", units={"z": "m"})


@pytest.mark.parametrize("delay", [0, 1])
def test_c_block_with_measured_feedback_is_the_one_step_prediction(delay):
    # the independent reference: the numpy network on the regressor matrix, in float64 throughout
    t, U, Y = data(60, seed=1)
    model = NARX(input_lags=2, output_lags=2, input_delay=delay, hidden=4, method="online", random_state=3).fit(
        *data()[1:])
    blk = NarxCBlock(model, "narx", feedback="measured")
    assert blk.has_feedthrough == (delay == 0)
    res = System([TableSource("src", t, {"u": U, "y": Y}), blk], [("src.u", "narx.u"), ("src.y", "narx.y_meas")]
                 ).run(t_end=t[-1], h=1.0)
    assert res.info["engine"] == "compiled"
    np.testing.assert_allclose(res["narx.y_hat"][model.max_lag_:], model.predict(U, Y), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("feedback", ["measured", "free-run"])
@pytest.mark.parametrize("delays", [[0, 1], [1, 1]])
def test_c_block_predicts_what_the_float64_onnx_block_predicts(tmp_path, feedback, delays):
    t, U, Y = data(80, seed=4)
    model = NARX(input_lags=[2, 1], output_lags=[1, 2], input_delay=delays, hidden=4, method="online",
                 random_state=2).fit(*data()[1:])
    onnx64 = export_onnx(model, tmp_path / "m64.onnx", dtype="float64")
    u0, y0 = np.array([0.1, -0.2]), np.array([0.3, 0.05])
    conns = [("src.u", "narx.u")] + ([("src.y", "narx.y_meas")] if feedback == "measured" else [])
    out = {}
    for kind, make in (("onnx", lambda: NarxOnnxBlock(onnx64, "narx", feedback=feedback, u0=u0, y0=y0)),
                       ("c", lambda: NarxCBlock(model, "narx", feedback=feedback, u0=u0, y0=y0))):
        for engine in ("python", "compiled"):
            res = System([TableSource("src", t, {"u": U, "y": Y}), make()], conns).run(t_end=t[-1], h=1.0,
                                                                                       engine=engine)
            out[kind, engine] = res["narx.y_hat"]
    scale = np.max(np.abs(out["onnx", "python"]))
    for key, y in out.items():
        np.testing.assert_allclose(y, out["onnx", "python"], rtol=0, atol=1e-12 * scale, err_msg=str(key))
    np.testing.assert_array_equal(out["c", "python"], out["c", "compiled"])  # one kernel, two loops


def test_c_block_loads_a_model_file_or_dict(tmp_path):
    t, U, Y = data(40, seed=5)
    model = NARX(input_lags=2, output_lags=1, input_delay=1, hidden=3, method="online", random_state=1).fit(U, Y)
    runs = []
    for source in (model, model.to_dict(), model.save(tmp_path / "m.json"), model.save(tmp_path / "m.npz")):
        blk = NarxCBlock(source, "narx", feedback="free-run", y0=Y[0])
        runs.append(System([TableSource("src", t, {"u": U}), blk], [("src.u", "narx.u")]).run(t_end=t[-1], h=1.0))
    for r in runs[1:]:
        np.testing.assert_allclose(r["narx.y_hat"], runs[0]["narx.y_hat"], rtol=1e-15, atol=1e-15)


def test_c_block_bad_arguments(tmp_path):
    model = NARX(input_lags=1, output_lags=1, input_delay=1, hidden=2, method="online", random_state=0).fit(
        *data(30)[1:])
    with pytest.raises(ValueError, match="feedback must be"):
        NarxCBlock(model, "n", feedback="closed")
    with pytest.raises(ValueError, match="u0 must have 2 values"):
        NarxCBlock(model, "n", u0=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="model file must end in .json or .npz"):
        NarxCBlock(tmp_path / "model.onnx", "n")
