"""``cosim identify`` and ``cosim study`` (cosim/cli/identify.py over cosim/identification/workflow.py): files written,
ranges in samples and seconds, validated ONNX, and clear errors that leave no partial files."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from cosim.cli import identify
from cosim.io import write_csv, write_npz
from cosim.identification.narx import NARX
from cosim.identification.onnx import load_onnx
from cosim.identification.workflow import identify as identify_library
from cosim.identification.workflow import parse_range

from _narx_data import teacher_data


def run(argv):
    parser = argparse.ArgumentParser(prog="cosim")
    identify.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args([str(a) for a in argv])
    return args.func(args)


@pytest.fixture()
def csv_file(tmp_path):
    U, Y = teacher_data(500)
    t = 0.01 * np.arange(500)
    cols = {"t": t, "u1": U[:, 0], "u2": U[:, 1], "y1": Y[:, 0], "y2": Y[:, 1]}
    units = {"t": "s", "u1": "V", "u2": "V", "y1": "N", "y2": "N"}
    return write_csv(tmp_path / "data.csv", cols, units), cols, units


def test_identify_writes_validated_model(csv_file, tmp_path):
    path, cols, _ = csv_file
    out = tmp_path / "out"
    rc = run(["identify", path, "--inputs", "u1,u2", "--outputs", "y1,y2", "--input-lags", "1", "--output-lags", "1",
              "--hidden", "4", "--activation", "tanh", "--method", "lm", "--max-iter", "30",
              "--train-range", "0s:3s", "--validate-range", "3s:", "--out", out])
    assert rc == 0
    assert sorted(p.name for p in out.iterdir() if p.name != ".cosim-output") == ["model.json", "model.npz", "model.onnx", "model_float64.onnx",
                                                     "report.md"]
    model = NARX.load(out / "model.json")
    np.testing.assert_array_equal(NARX.load(out / "model.npz").weights_["W1"], model.weights_["W1"])
    assert model.output_units_ == ("N", "N") and model.input_names_ == ("u1", "u2")
    U = np.column_stack([cols["u1"], cols["u2"]])
    Y = np.column_stack([cols["y1"], cols["y2"]])
    X, _ = model.spec_.build(U[300:], Y[300:])
    onnx_model = load_onnx(out / "model_float64.onnx", expect=model)
    np.testing.assert_allclose(onnx_model.predict(X), model.predict(U[300:], Y[300:]), rtol=1e-12)
    report = (out / "report.md").read_text()
    assert "Training range" in report and "Validation range" in report
    assert "SNR one-step" in report and "SNR free-run" in report
    assert "Training samples 0:300, validation samples 300:500" in report
    assert "## ONNX interface" in report and "| `regressor` | input | float | batch x " in report
    # the validation one-step SNR of the report is the model's
    s = model.score(U[300:], Y[300:])
    assert f"{s['one_step'].snr_med_db:.2f}" in report and f"{s['free_run'].snr_med_db:.2f}" in report


def test_identify_reads_npz_with_sample_ranges(tmp_path):
    U, Y = teacher_data(200)
    path = write_npz(tmp_path / "d.npz", {"a": U[:, 0], "b": U[:, 1], "c": Y[:, 0]})
    out = tmp_path / "o"
    assert run(["identify", path, "--inputs", "a,b", "--outputs", "c", "--input-lags", "2,1", "--output-lags", "1",
                "--method", "online", "--max-iter", "3", "--learning-rate", "0.1", "--train-range", ":150",
                "--out", out]) == 0
    model = NARX.load(out / "model.json")
    assert model.spec_.input_lags == (2, 1)
    assert "no validation range given" in (out / "report.md").read_text()


@pytest.mark.parametrize("change, match", [
    (dict(inputs="u1,nope"), r"column\(s\) \['nope'\] not in the data"),
    (dict(nan=True), "'u2' has 1 NaN"),
    (dict(train="0:3", lags="5"), "lags need at least 6"),
    (dict(ragged=True), "header columns|ragged"),
    (dict(lags="1,2,3"), "one entry per channel"),
    (dict(train="10:5"), "0 <= a < b"),
    (dict(train="1s:20"), "mixes samples and seconds"),
    (dict(outputs="y1,u1"), "both inputs and outputs"),
])
def test_identify_errors_leave_no_files(csv_file, tmp_path, change, match):
    path, cols, units = csv_file
    if change.get("nan"):
        cols = dict(cols, u2=cols["u2"].copy())
        cols["u2"][17] = np.nan
        path = write_csv(tmp_path / "nan.csv", cols, units)
    if change.get("ragged"):
        lines = path.read_text().splitlines()
        lines[5] = ",".join(lines[5].split(",")[:-1])
        path = tmp_path / "ragged.csv"
        path.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    before = set(tmp_path.iterdir())
    with pytest.raises(ValueError, match=match):
        run(["identify", path, "--inputs", change.get("inputs", "u1,u2"), "--outputs", change.get("outputs", "y1,y2"),
             "--input-lags", change.get("lags", "1"), "--train-range", change.get("train", "0:400"),
             "--method", "lm", "--max-iter", "2", "--out", out])
    assert not out.exists()
    assert set(tmp_path.iterdir()) == before  # no temporary folders left behind


def test_max_time_is_refused_for_the_narx_by_name(csv_file, tmp_path):
    path, _, _ = csv_file
    with pytest.raises(ValueError, match="--max-time is an option of the state-space model"):
        run(["identify", path, "--inputs", "u1,u2", "--outputs", "y1,y2", "--method", "lm", "--max-iter", "2",
             "--max-time", "60", "--out", tmp_path / "o"])
    assert not (tmp_path / "o").exists()


def test_parse_range_units():
    t = 0.5 * np.arange(10)
    assert parse_range("1s:3s", 10, t, "r") == slice(2, 6)
    assert parse_range(":4", 10, None, "r") == slice(0, 4)
    assert parse_range(None, 10, None, "r") == slice(0, 10)
    assert parse_range(slice(3, None), 10, None, "r") == slice(3, 10)
    with pytest.raises(ValueError, match="no time column"):
        parse_range("1s:2s", 10, None, "r")
    with pytest.raises(ValueError, match="selects no samples"):
        parse_range("100s:200s", 10, t, "r")
    with pytest.raises(ValueError, match=r"r slice\(5, 2, None\) must be a slice a:b with 0 <= a < b <= 10"):
        parse_range(slice(5, 2), 10, None, "r")


def test_library_function_is_the_command_and_replaces_the_folder_all_or_nothing(csv_file, tmp_path, monkeypatch):
    path, _, _ = csv_file
    out = tmp_path / "lib"
    kw = dict(input_lags=2, hidden=3, method="lm", max_iter=5, random_state=1)
    res = identify_library(path, ["u1", "u2"], ["y1", "y2"], out, estimator=NARX(**kw), train_range="0:300",
                           validate_range=slice(300, 500))
    assert res.last_range == "validation" and res.ranges["training"] == slice(0, 300)
    assert sorted(p.name for p in res.files) == sorted(p.name for p in out.iterdir() if p.name != ".cosim-output")
    assert res.parity["model_float64.onnx"] <= 1e-12 and res.parity["model.onnx"] <= 1e-5
    assert run(["identify", path, "--inputs", "u1,u2", "--outputs", "y1,y2", "--input-lags", "2", "--hidden", "3",
                "--max-iter", "5", "--seed", "1", "--train-range", ":300", "--validate-range", "300:",
                "--out", tmp_path / "cli"]) == 0
    assert (tmp_path / "cli" / "model.json").read_text() == (out / "model.json").read_text()
    # a failing run leaves the previous folder as it was, a successful one replaces it whole
    (out / "notes.txt").write_text("old")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(ValueError, match="train_range"):
        identify_library(path, ["u1", "u2"], ["y1", "y2"], out, estimator=NARX(**kw), train_range="9:3")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    import cosim.identification.workflow as workflow

    real = workflow.export_onnx

    def fails_second_time(model, target, **kwargs):  # after model.json, model.npz and model.onnx were written
        if target.name == "model_float64.onnx":
            raise OSError("disk full")
        return real(model, target, **kwargs)

    monkeypatch.setattr(workflow, "export_onnx", fails_second_time)
    with pytest.raises(OSError, match="disk full"):
        identify_library(path, ["u1", "u2"], ["y1", "y2"], out, estimator=NARX(**kw), train_range=":300")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    monkeypatch.undo()
    identify_library(path, ["u1", "u2"], ["y1", "y2"], out, estimator=NARX(**kw), train_range=":300")
    assert not (out / "notes.txt").exists() and "no validation range given" in (out / "report.md").read_text()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    # a folder holding the data would be replaced with it: refused
    with pytest.raises(ValueError, match="holds the data file"):
        identify_library(path, ["u1", "u2"], ["y1", "y2"], path.parent, estimator=NARX(**kw))


def test_study_command_quick(paper_trajs, tmp_path, capsys):
    data = tmp_path / "trajectories.npz"
    np.savez(data, pose=np.stack([t.pose[:250] for t in paper_trajs]), Qm=np.stack([t.Qm[:250] for t in paper_trajs]))
    out = tmp_path / "study"
    assert run(["study", "--quick", "--data", data, "--scheduler", "sync", "--no-progress", "--weight-sets", "2",
                "--out", out]) == 0
    text = capsys.readouterr().out
    assert "tanh: gamma =" in text and "rbf: gamma =" in text
    assert (out / "report.md").is_file() and (out / "success_gamma_tanh.png").is_file()
    assert any((out / "tasks").glob("*.npz"))
    with pytest.raises(FileNotFoundError):
        run(["study", "--quick", "--data", tmp_path / "missing.npz", "--scheduler", "sync", "--out", out])


def test_identify_fmu_export_predicts_like_the_model(csv_file, tmp_path):
    """--fmu: NARX_<stem> FMUs that validate and, fed one step at a time, give the model's one-step predictions."""
    from fmpy.validation import validate_fmu

    from _fmu_helpers import narx_one_step

    path, cols, _ = csv_file
    out = tmp_path / "out"
    assert run(["identify", path, "--inputs", "u1,u2", "--outputs", "y1,y2", "--hidden", "3", "--method", "lm",
                "--max-iter", "10", "--train-range", ":300", "--fmu", "--out", out]) == 0
    model = NARX.load(out / "model.json")
    U = np.column_stack([cols["u1"], cols["u2"]])[:60]
    Y = np.column_stack([cols["y1"], cols["y2"]])[:60]
    expected = model.predict(U, Y)
    for version in (2, 3):
        fmu = out / f"NARX_data_fmi{version}.fmu"
        assert validate_fmu(str(fmu)) == []
        got = narx_one_step(fmu, U, Y, ["u1", "u2"], ["y1", "y2"], 0.01)
        np.testing.assert_allclose(got[model.spec_.max_lag:], expected, rtol=1e-12, atol=1e-12)


def test_identify_fmu_needs_a_sample_period(tmp_path):
    U, Y = teacher_data(200)
    data = write_csv(tmp_path / "nots.csv", {"u1": U[:, 0], "u2": U[:, 1], "y1": Y[:, 0], "y2": Y[:, 1]})
    with pytest.raises(ValueError, match="the FMU needs a sample_period, or a time column 't' in the data"):
        run(["identify", data, "--inputs", "u1,u2", "--outputs", "y1,y2", "--hidden", "3", "--max-iter", "3",
             "--fmu", "--out", tmp_path / "o"])
    assert not (tmp_path / "o").exists()


def test_parallel_training_defaults_and_flags(csv_file, tmp_path):
    path, _, _ = csv_file
    common = ["identify", path, "--inputs", "u1,u2", "--outputs", "y1,y2", "--hidden", "3", "--max-iter", "20",
              "--train-range", ":300", "--validate-range", "300:"]
    from cosim.identification.statespace import NeuralStateSpace

    # the default of --training parallel: the neural state-space model (benchmarks/bench_simerr.py)
    assert identify.PARALLEL_DEFAULTS == {"model": "ss", "method": "lbfgs", "horizon": "auto"}
    assert run(common + ["--training", "parallel", "--out", tmp_path / "s"]) == 0
    ss = NeuralStateSpace.load(tmp_path / "s" / "model.json")
    assert ss.get_params()["method"] == "lbfgs" and ss.nx_ == 2
    assert (ss.get_params()["max_time"], ss.get_params()["segments"]) == (480.0, "auto")
    assert run(common + ["--training", "parallel", "--max-time", "0", "--out", tmp_path / "s0"]) == 0
    assert NeuralStateSpace.load(tmp_path / "s0" / "model.json").get_params()["max_time"] is None
    report = (tmp_path / "s" / "report.md").read_text()
    assert "Neural state-space identification" in report and "| `state` | input | float | 1 x 2 |" in report
    assert run(common + ["--training", "parallel", "--model", "narx", "--out", tmp_path / "a"]) == 0
    model = NARX.load(tmp_path / "a" / "model.json")
    hp = model.get_params()
    assert (hp["method"], hp["horizon"], hp["linear"]) == ("lbfgs", "auto", True) and "L" in model.weights_
    report = (tmp_path / "a" / "report.md").read_text()
    assert "linear ARX bypass" in report and "Simulation-error stages" in report
    with pytest.raises(ValueError, match="--model ss trains on the free run: use --training parallel"):
        run(common + ["--model", "ss", "--out", tmp_path / "c"])
    with pytest.raises(ValueError, match="--linear and --horizon are NARX options"):
        run(common + ["--training", "parallel", "--horizon", "10", "--out", tmp_path / "c"])
    assert run(common + ["--training", "parallel", "--model", "narx", "--horizon", "full", "--no-linear",
                         "--input-range=-3:3",
                         "--output-range=-2:2,-1:1", "--out", tmp_path / "b"]) == 0
    model = NARX.load(tmp_path / "b" / "model.json")
    assert model.get_params()["horizon"] is None and "L" not in model.weights_
    np.testing.assert_array_equal(model.input_scale_, [3.0, 3.0])
    np.testing.assert_array_equal(model.output_offset_, [0.0, 0.0])
    np.testing.assert_array_equal(model.output_scale_, [2.0, 1.0])
    assert "declared ranges for the inputs and outputs" in (tmp_path / "b" / "report.md").read_text()
    with pytest.raises(ValueError, match="--input-range must look like lo:hi or lo:hi,lo:hi,.., got '1'"):
        run(common + ["--input-range", "1", "--out", tmp_path / "c"])
    with pytest.raises(ValueError, match="--horizon must be an int, 'auto' or 'full', got 'long'"):
        run(common + ["--training", "parallel", "--model", "narx", "--horizon", "long", "--out", tmp_path / "c"])
    assert not (tmp_path / "c").exists()
