"""Property-based tests (hypothesis) of every parser of user files: robot TOML, CSV and NPZ tables, the NARX model
dict/JSON and the metadata of a NARX ONNX file.

The property: whatever the input, the parser returns a valid result or raises its documented error type with a
message that names the file (or the field); never another exception. In the suite each test runs 100 derandomized
examples (a repeatable run). A long search: ``PGK_COSIM_PROPERTY_SECONDS=75 pytest -s tests/test_properties.py``
repeats rounds of fresh random examples for that many seconds per test (8 tests: 10 minutes) and prints how many
examples each test ran; ``PGK_COSIM_PROPERTY_EXAMPLES`` sets the examples per round.
"""

from __future__ import annotations

import copy
import io
import json
import os
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cosim.io import read_table, write_csv, write_npz
from symbolic.narx.schema import ModelSchemaError, validate
from symbolic.pgk6.parameters import (ParameterError, RobotParameters, default_parameters_path, load_parameters,
                                      parameters_from_dict)

_EXAMPLES = int(os.environ.get("PGK_COSIM_PROPERTY_EXAMPLES", "100"))
_SECONDS = float(os.environ.get("PGK_COSIM_PROPERTY_SECONDS", "0"))
_SETTINGS = settings(max_examples=_EXAMPLES, deadline=None, derandomize=_SECONDS == 0, database=None,
                     suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                            HealthCheck.filter_too_much])


def _search(prop, name: str) -> None:
    """Run the property once (the suite) or, with ``PGK_COSIM_PROPERTY_SECONDS``, in rounds of fresh examples
    until that time has passed; a long search prints its count."""
    stop, rounds, start = time.monotonic() + _SECONDS, 0, time.monotonic()
    while True:
        prop()
        rounds += 1
        if time.monotonic() >= stop:
            break
    if _SECONDS:
        print(f"\n{name}: {rounds * _EXAMPLES} examples in {time.monotonic() - start:.0f} s, no failure")


def _scratch(name: str) -> Path:
    """A fresh file path per example (hypothesis runs the body many times inside one test)."""
    return Path(tempfile.mkdtemp(prefix="pgk-prop-")) / name


# ------------------------------------------------------------------------------------------ robot TOML
_TOML_SCALARS = st.one_of(
    st.booleans(), st.integers(min_value=-(10 ** 30), max_value=10 ** 30), st.floats(allow_nan=True),
    st.text(max_size=8), st.datetimes(), st.dates(),
)
_TOML_VALUES = st.recursive(_TOML_SCALARS, lambda inner: st.one_of(
    st.lists(inner, max_size=7), st.dictionaries(st.text(max_size=6), inner, max_size=4)), max_leaves=40)
_SHIPPED = tomllib.loads(default_parameters_path().read_text())
_KEYS = sorted({(sec, key) for sec, table in _SHIPPED.items() if isinstance(table, dict) for key in table}
               | {("geometry", k) for k in ("base_points", "rail_directions", "platform_points", "rod_lengths",
                                            "base_azimuths_deg", "platform_azimuths_deg")})
_NUMBERISH = st.one_of(st.floats(min_value=-2.0, max_value=2.0), st.integers(min_value=-3, max_value=3))


def _near_valid(value):
    """Values close to what the key holds, so that the search reaches the checks behind the type checks."""
    return st.one_of(_TOML_VALUES, _NUMBERISH, st.lists(_NUMBERISH, min_size=0, max_size=8),
                     st.lists(st.lists(_NUMBERISH, min_size=2, max_size=4), min_size=5, max_size=7))


_EDITS = st.lists(st.tuples(st.sampled_from(["set", "delete", "add", "section"]), st.sampled_from(_KEYS),
                            _near_valid(None), st.text(min_size=1, max_size=6)), min_size=1, max_size=4)


def _check_robot(result_or_error, where: str):
    if isinstance(result_or_error, RobotParameters):
        p = result_or_error
        assert p.base_points.shape == (6, 3) and np.all(np.isfinite(p.rail_directions))
        np.testing.assert_allclose(np.linalg.norm(p.rail_directions, axis=1), 1.0, atol=1e-9)
        assert p.platform_mass > 0 and p.stroke[0] < p.stroke[1] and isinstance(p.name, str)
    else:
        assert isinstance(result_or_error, ParameterError), repr(result_or_error)
        assert str(result_or_error).startswith(where), str(result_or_error)


def test_robot_dicts_give_parameters_or_a_parameter_error():
    @_SETTINGS
    @given(edits=_EDITS)
    def prop(edits):
        data = copy.deepcopy(_SHIPPED)
        for op, (section, key), value, name in edits:
            table = data.get(section)
            if op == "section":
                data[section] = value
            elif not isinstance(table, dict):
                continue
            elif op == "set":
                table[key] = value
            elif op == "delete":
                table.pop(key, None)
            else:
                table[name] = value
        try:
            result = parameters_from_dict(data, source="edited.toml")
        except ParameterError as exc:
            result = exc
        _check_robot(result, "edited.toml: ")

    _search(prop, "test_robot_dicts_give_parameters_or_a_parameter_error")


_TOML_LINES = st.lists(st.one_of(
    st.builds(lambda k, v: f"{k[1]} = {v}", st.sampled_from(_KEYS),
              st.sampled_from(["5", "true", "-0.0", "1e999", "nan", "'x'", "[1, 2]", "[[0.1, 0, 0]]", "[]", "{a = 1}",
                               "1979-05-27", "0.45", "[0.45, 0.45, 0.45, 0.45, 0.45, 0.45]", '"""', "0x10"])),
    st.sampled_from(["[geometry]", "[inertia]", "[limits]", "[friction]", "[[geometry]]", "name = 'r'", "geometry = 5"]),
    st.text(max_size=20)), max_size=12)


def test_robot_files_give_parameters_or_a_parameter_error():
    @_SETTINGS
    @given(lines=_TOML_LINES, prefix=st.sampled_from(["", "shipped"]), raw=st.binary(max_size=64))
    def prop(lines, prefix, raw):
        path = _scratch("robot.toml")
        text = (default_parameters_path().read_text() if prefix else "") + "\n" + "\n".join(lines)
        for content in (text.encode("utf-8", "surrogatepass"), raw):
            path.write_bytes(content)
            try:
                result = load_parameters(path)
            except ParameterError as exc:
                result = exc
            _check_robot(result, f"{path}: ")

    _search(prop, "test_robot_files_give_parameters_or_a_parameter_error")


# ------------------------------------------------------------------------------------------ CSV and NPZ
_CSV_FIELD = st.one_of(st.sampled_from(["1", "-2.5e3", "nan", "inf", " 4 ", "", "x", "1,2", "0x1", "1_0", "1e999",
                                        '"3"', "#", "\x00", "٣"]),
                       st.floats(allow_nan=True).map(repr), st.text(max_size=5))
_CSV_HEADER = st.one_of(st.sampled_from(["t [s]", "u [-]", "y", "ref.pose[0] [m]", "a [m", "[m]", "", "t [s]",
                                         "x [[m]]", "a[b] [m]"]), st.text(max_size=8))


def test_csv_files_give_a_table_or_a_value_error():
    @_SETTINGS
    @given(header=st.lists(_CSV_HEADER, min_size=1, max_size=4),
           rows=st.lists(st.lists(_CSV_FIELD, min_size=0, max_size=5), max_size=6),
           tail=st.sampled_from(["", "\n", "\r\n", "\n\n", "\ufeff"]), raw=st.binary(max_size=80))
    def prop(header, rows, tail, raw):
        path = _scratch("data.csv")
        text = ",".join(header) + "\n" + "\n".join(",".join(r) for r in rows) + tail
        for content in (text.encode("utf-8", "surrogatepass"), raw):
            path.write_bytes(content)
            try:
                columns, units = read_table(path)
            except ValueError as exc:
                assert str(path) in str(exc), str(exc)
                continue
            lengths = {len(c) for c in columns.values()}
            assert len(lengths) == 1 and lengths.pop() >= 1 and set(columns) == set(units)
            assert all(c.dtype == float and c.ndim == 1 for c in columns.values())

    _search(prop, "test_csv_files_give_a_table_or_a_value_error")


_DTYPES = st.sampled_from(["f8", "f4", "i8", "u1", "?", "c16", "U3", "S2", "O", "M8[s]"])


@st.composite
def _arrays(draw):
    dtype = draw(_DTYPES)
    shape = tuple(draw(st.lists(st.integers(min_value=0, max_value=3), max_size=3)))
    n = int(np.prod(shape)) if shape else 1
    if dtype == "O":
        return np.array([None, {"a": 1}][: max(1, min(n, 2))], dtype=object)
    base = np.arange(n, dtype="f8").reshape(shape) if shape else np.float64(draw(st.floats(allow_nan=True)))
    return np.asarray(base).astype("U3" if dtype == "U3" else "S2" if dtype == "S2" else dtype)


def test_npz_files_give_a_table_or_a_value_error():
    @_SETTINGS
    @given(arrays=st.dictionaries(st.sampled_from(["t", "u", "y", "__units__", "__meta__", "x y", "k"]), _arrays(),
                                  max_size=4),
           units=st.one_of(st.none(), st.lists(st.text(max_size=6), max_size=4), st.just([1, 2])),
           cut=st.one_of(st.none(), st.integers(min_value=0, max_value=400)), flip=st.integers(min_value=0, max_value=2000))
    def prop(arrays, units, cut, flip):
        path = _scratch("data.npz")
        buf = io.BytesIO()
        extra = {} if units is None else {"__units__": np.array(units)}
        np.savez(buf, **{**arrays, **extra})
        content = bytearray(buf.getvalue())
        if cut is not None:
            content = content[:cut]
        elif flip < len(content):
            content[flip] ^= 0xFF
        path.write_bytes(bytes(content))
        try:
            columns, got_units = read_table(path)
        except ValueError as exc:
            assert str(path) in str(exc), str(exc)
            return
        assert all(c.dtype.kind in "biuf" for c in columns.values())
        assert all(isinstance(k, str) and isinstance(v, str) for k, v in got_units.items())

    _search(prop, "test_npz_files_give_a_table_or_a_value_error")


def test_written_tables_read_back(tmp_path):
    """The writers' output is always readable: the round trip the property tests' errors are measured against."""
    cols = {"t": np.arange(4) * 0.5, "ref.pose[0]": np.ones(4)}
    for path in (write_csv(tmp_path / "a.csv", cols, {"t": "s", "ref.pose[0]": "m"}),
                 write_npz(tmp_path / "a.npz", cols, {"t": "s"}, meta={"robot": "x=y"})):
        got, units = read_table(path)
        assert units["t"] == "s" and np.array_equal(got["ref.pose[0]"], cols["ref.pose[0]"])


# ------------------------------------------------------------------------------------------ NARX model dict / JSON
def _valid_model() -> dict:
    return {"format": "pgk-cosim-narx", "version": 1, "activation": "tanh", "input_lags": [1, 2],
            "input_delay": [1, 0], "output_lags": [1], "input_names": ["a", "b"], "output_names": ["y"],
            "input_offset": [0.0, 0.0], "input_scale": [1.0, 2.0], "output_offset": [0.0], "output_scale": [1.0],
            "W1": [[0.1, -0.2, 0.3, 0.0], [0.5, 0.1, -0.1, 0.2]], "b1": [0.0, 0.1], "W2": [[1.0, -1.0]],
            "b2": [0.0], "training": {"diverged": False, "snr_db": [10.0], "snr_med_db": 10.0, "loss_curve": []}}


_JSON = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(min_value=-10 ** 4, max_value=10 ** 4),
                               st.floats(allow_nan=True), st.text(max_size=6)),
                     lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=5), inner,
                                                                                           max_size=3)),
                     max_leaves=25)
_MODEL_KEYS = sorted(_valid_model()) + ["training.diverged", "training.snr_med_db", "training.snr_db", "hyperparameters"]


def test_model_dicts_validate_or_raise_a_schema_error():
    @_SETTINGS
    @given(edits=st.lists(st.tuples(st.sampled_from(_MODEL_KEYS), st.one_of(_JSON, st.lists(_NUMBERISH, max_size=5))),
                          min_size=1, max_size=3),
           drop=st.lists(st.sampled_from(_MODEL_KEYS), max_size=2))
    def prop(edits, drop):
        model = _valid_model()
        for key, value in edits:
            if key.startswith("training."):
                if isinstance(model.get("training"), dict):
                    model["training"][key.split(".", 1)[1]] = value
            else:
                model[key] = value
        for key in drop:
            model.pop(key, None)
        try:
            checked = validate(model, source="m.json")
        except ModelSchemaError as exc:
            assert "m.json" in str(exc), str(exc)
            return
        assert checked.n_hidden >= 1 and all(np.isfinite(a).all() for a in checked.arrays.values())

    _search(prop, "test_model_dicts_validate_or_raise_a_schema_error")


def test_model_json_files_load_or_raise_a_value_error():
    @_SETTINGS
    @given(text=st.one_of(_JSON.map(json.dumps), st.text(max_size=40),
                          st.builds(lambda k, v: json.dumps({**_valid_model(), k: v}), st.sampled_from(_MODEL_KEYS), _JSON)))
    def prop(text):
        from cosim.identification.narx import NARX

        path = _scratch("model.json")
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            NARX.load(path)
        except ValueError as exc:
            assert "model.json" in str(exc), str(exc)

    _search(prop, "test_model_json_files_load_or_raise_a_value_error")


# ------------------------------------------------------------------------------------------ ONNX metadata
@pytest.fixture(scope="module")
def onnx_bytes():
    from cosim.identification.narx import NARX
    from cosim.identification.onnx import export_onnx

    model = NARX.from_dict(_valid_model())
    path = Path(tempfile.mkdtemp(prefix="pgk-prop-")) / "model.onnx"
    export_onnx(model, path)
    return path.read_bytes()


def test_onnx_metadata_loads_or_raises_a_value_error(onnx_bytes):
    @_SETTINGS
    @given(edits=st.lists(st.tuples(st.sampled_from(["format", "input_lags", "output_lags", "input_delay",
                                                     "regressor_columns", "input_names", "output_scale", "extra"]),
                                    st.one_of(_JSON.map(json.dumps), st.text(max_size=12), st.none())),
                          min_size=1, max_size=3))
    def prop(edits):
        import onnx

        from cosim.identification.onnx import load_onnx

        m = onnx.load_from_string(onnx_bytes)
        props = {p.key: p.value for p in m.metadata_props}
        for key, value in edits:
            if value is None:
                props.pop(key, None)
            else:
                props[key] = value
        del m.metadata_props[:]
        for key, value in props.items():
            m.metadata_props.add(key=key, value=value)
        path = _scratch("model.onnx")
        path.write_bytes(m.SerializeToString())
        try:
            load_onnx(path)
        except ValueError as exc:
            assert str(path) in str(exc), str(exc)

    _search(prop, "test_onnx_metadata_loads_or_raises_a_value_error")
