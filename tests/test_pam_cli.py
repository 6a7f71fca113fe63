"""``cosim pam experiment | identify | report | fmu`` (cosim/cli/pam.py), run as a new user would."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from cosim.cli import pam as pam_commands


def _run(*argv) -> int:
    parser = argparse.ArgumentParser(prog="cosim")
    sub = parser.add_subparsers(dest="command", required=True)
    pam_commands.add_parser(sub)
    args = parser.parse_args(list(argv))
    return args.func(args)


def test_experiment_identify_report_end_to_end(tmp_path, capsys):
    out = tmp_path / "pam"
    assert _run("pam", "experiment", "--out", str(out), "--seed", "1") == 0
    for name in ("pam_experiment.csv", "pam_experiment.npz", "experiment.json", "pam_experiment.png"):
        assert (out / name).is_file()
    meta = json.loads((out / "experiment.json").read_text())
    assert meta["prbs"]["seed"] == 1 and meta["dt_s"] == 0.1 and meta["noise"]["angle_rad"] == 5e-4

    assert _run("pam", "identify", "--out", str(out), "--restarts", "2", "--no-compare") == 0
    printed = capsys.readouterr().out
    assert "training MSSE (scaled)" in printed and "paper 0.002659" in printed
    for name in ("model.json", "model.onnx", "report.md", "report.json", "pam_identification.png"):
        assert (out / name).is_file()
    first = json.loads((out / "report.json").read_text())
    assert first["restarts"] == 2 and first["n_weights"] == 57

    (out / "report.md").unlink()
    assert _run("pam", "report", "--out", str(out)) == 0
    printed = capsys.readouterr().out
    assert "Inverse MIMO NARX11" in printed and (out / "report.md").is_file()
    again = json.loads((out / "report.json").read_text())
    assert again["restarts"] == 2  # kept from the identification
    assert again["validation_one_step"]["msse"] == pytest.approx(first["validation_one_step"]["msse"], rel=1e-12)


def test_experiment_options(tmp_path, capsys):
    out = tmp_path / "aprbs"
    assert _run("pam", "experiment", "--out", str(out), "--signal", "aprbs", "--no-noise", "--duration", "20",
                "--no-plots") == 0
    from cosim.experiments.pam import load_experiment

    exp = load_experiment(out)
    assert len(exp.t) == 200 and len(np.unique(exp.u[:, 0])) > 2
    np.testing.assert_array_equal(exp.y, exp.y_true)
    assert not (out / "pam_experiment.png").exists()


def test_identify_without_data_names_the_missing_files(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"run 'cosim pam experiment --out"):
        _run("pam", "identify", "--out", str(tmp_path))
    with pytest.raises(FileNotFoundError, match=r"run 'cosim pam identify --out"):
        _run("pam", "report", "--out", str(tmp_path))
    with pytest.raises(ValueError, match="--iterations and --restarts must be >= 1"):
        _run("pam", "identify", "--out", str(tmp_path), "--iterations", "0")


def test_unknown_options_are_errors():
    with pytest.raises(SystemExit):
        _run("pam", "experiment", "--sigal", "prbs")
    with pytest.raises(SystemExit):
        _run("pam", "identify", "--method", "adam")


def test_fmu_command_writes_both_versions(tmp_path, capsys):
    assert _run("pam", "fmu", "--out", str(tmp_path)) == 0
    assert (tmp_path / "PAM2_Plant_fmi2.fmu").is_file() and (tmp_path / "PAM2_Plant_fmi3.fmu").is_file()
    assert "PAM2_Plant_fmi3.fmu" in capsys.readouterr().out
