"""The ONNX interface read back from the file (cosim/identification/onnx_interface.py, ``cosim onnx info``): the
tensors, the column order and units, the timing and the start, for the NARX and state-space exports and a foreign
model; bad files get an error that names them."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from cosim.cli import main
from cosim.identification.narx import NARX
from cosim.identification.onnx import export_onnx
from cosim.identification.onnx_interface import describe_onnx, onnx_interface
from cosim.identification.statespace import NeuralStateSpace, export_onnx_ss


@pytest.fixture(scope="module")
def narx_file(tmp_path_factory):
    rng = np.random.default_rng(0)
    U = rng.uniform(-1.0, 1.0, (200, 2))
    Y = np.column_stack([np.tanh(U[:, 0]), U[:, 1] ** 2])
    net = NARX([2, 1], [1, 2], input_delay=[1, 0], hidden=3, method="lm", max_iter=5, random_state=0)
    net.fit(U, Y, input_names=["force", "volt"], output_names=["pos", "angle"], input_units=["N", "V"],
            output_units=["m", "rad"])
    return net, export_onnx(net, tmp_path_factory.mktemp("narx") / "m.onnx", dtype="float32")


def test_narx_interface_names_tensors_columns_units_and_start(narx_file):
    net, path = narx_file
    info = onnx_interface(path)
    n_x = net.spec_.n_features
    assert info["inputs"] == [{"name": "regressor", "type": "float", "shape": ["batch", n_x]}]
    assert info["outputs"] == [{"name": "y_hat", "type": "float", "shape": ["batch", 2]}]
    assert info["format"].startswith("pgk-cosim-narx-onnx/")
    cols = net.spec_.feature_names(["force", "volt"], ["pos", "angle"])
    assert info["metadata"]["regressor_columns"] == cols
    text = describe_onnx(path)
    assert f"| `regressor` | input | float | batch x {n_x} |" in text
    assert "| `y_hat` | output | float | batch x 2 |" in text
    assert ", ".join(f"`{c}`" for c in cols) in text
    assert "`force` [N], `volt` [V]" in text and "`pos` [m], `angle` [rad]" in text
    assert f"reaches {net.spec_.max_lag} samples into the past" in text
    assert "Raw SI values in, raw SI values out" in text and "pass u(k) and y(k-1)" in text
    # the graph itself carries the interface for a viewer
    assert "regressor_columns" in onnx.load(str(path)).graph.doc_string or \
        "regressor_columns" in onnx.load(str(path)).doc_string


def test_state_space_interface_names_the_state_and_its_start(tmp_path):
    rng = np.random.default_rng(1)
    U = rng.uniform(-1.0, 1.0, (300, 1))
    y = np.zeros((300, 1))
    for k in range(1, 300):
        y[k] = 0.8 * y[k - 1] + 0.3 * np.tanh(U[k - 1])
    model = NeuralStateSpace([2], [2], hidden=2, max_iter=5, random_state=0)
    model.fit(U, y, input_names=["u"], output_names=["y"], input_units=["V"], output_units=["m"])
    path = export_onnx_ss(model, tmp_path / "ss.onnx", dtype="float64")
    info = onnx_interface(path)
    assert [t["name"] for t in info["inputs"]] == ["u", "state"]
    assert [t["name"] for t in info["outputs"]] == ["y_hat", "state_next"]
    assert info["inputs"][1] == {"name": "state", "type": "double", "shape": [1, model.nx_]}
    text = describe_onnx(path)
    assert f"the state has {model.nx_} entries" in text and "initial_state_map @ s + initial_state_offset" in text
    assert "feed `state_next` back as `state`" in text and "`u` [V]" in text


def test_a_foreign_model_gets_its_tensors_only(tmp_path):
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "g",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [3])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [3])])
    path = tmp_path / "foreign.onnx"
    onnx.save(helper.make_model(graph), str(path))
    text = describe_onnx(path)
    assert "| `x` | input | float | 3 |" in text and "Not an export of this toolkit" in text
    assert onnx_interface(path)["format"] is None


def test_bad_files_are_named(tmp_path):
    with pytest.raises(ValueError, match="ONNX file '.*missing.onnx' does not exist"):
        onnx_interface(tmp_path / "missing.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x00\x01not a protobuf at all" * 10)
    with pytest.raises(ValueError, match="junk.onnx is not an ONNX model"):
        onnx_interface(junk)


def test_cosim_onnx_info_prints_the_interface(narx_file, capsys, tmp_path):
    _, path = narx_file
    assert main(["onnx", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("# m.onnx: interface") and "| `regressor` | input | float |" in out
    assert main(["onnx", "info", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["outputs"][0]["name"] == "y_hat"
    assert main(["onnx", "info", str(tmp_path / "nope.onnx")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_string_metadata_is_plain_and_json_strings_of_earlier_exports_still_load(narx_file, tmp_path):
    from cosim.identification.onnx import ONNX_FORMAT, load_onnx

    net, path = narx_file
    m = onnx.load(str(path))
    props = {p.key: p.value for p in m.metadata_props}
    assert props["format"] == ONNX_FORMAT and props["activation"] == net.activation and props["dtype"] == "float32"
    assert json.loads(props["regressor_columns"]) == net.spec_.feature_names(["force", "volt"], ["pos", "angle"])
    # an earlier export stored every value as JSON, the strings with their quotes
    del m.metadata_props[:]
    for k, v in props.items():
        if k == "format":
            v = v.replace("/2", "/1")
        m.metadata_props.add(key=k, value=json.dumps(v) if k in ("format", "activation", "dtype") else v)
    old = tmp_path / "old.onnx"
    old.write_bytes(m.SerializeToString())
    assert load_onnx(old, expect=net).meta["activation"] == net.activation
    del m.metadata_props[:]
    for k, v in props.items():
        m.metadata_props.add(key=k, value="[1, 2" if k == "input_lags" else v)
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(m.SerializeToString())
    with pytest.raises(ValueError, match="broken NARX metadata: metadata 'input_lags' is not JSON"):
        load_onnx(broken)
