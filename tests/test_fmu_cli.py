"""``cosim fmu build``: one command builds the FMUs of any robot TOML, each with its golden CSV."""

from __future__ import annotations

import argparse
import csv
import re

import numpy as np
import pytest
from fmpy import read_model_description

from cosim.cli import fmu as fmu_command
from symbolic.pgk6.parameters import default_parameters_path


def _run(argv) -> int:
    parser = argparse.ArgumentParser(prog="cosim")
    fmu_command.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def _user_robot(tmp_path, name="My Robot (v2)", payload=3.5):
    text = default_parameters_path().read_text()
    text, n = re.subn(r"(?m)^(payload_mass\s*=\s*)[0-9.eE+-]+", rf"\g<1>{payload}", text)
    text, m = re.subn(r'(?m)^name\s*=\s*".*"', f'name = "{name}"', text)
    assert n == 1 and m == 1
    toml = tmp_path / "my.toml"
    toml.write_text(text)
    return toml


def test_build_from_a_user_robot_toml(tmp_path, capsys, monkeypatch):
    import os

    shared_cache = os.environ.get("PGK_COSIM_CACHE")
    monkeypatch.setenv("PGK_COSIM_CACHE", str(tmp_path / "cache"))     # a cold cache: every stage runs
    toml = _user_robot(tmp_path)
    out = tmp_path / "dist"
    from cosim.cli import main

    assert main(["fmu", "build", "--robot", str(toml), "--fmi", "2", "--out", str(out), "--win64", "no"]) == 0
    captured = capsys.readouterr()
    assert "valid" in captured.out
    # one progress line per long stage, on stderr through logging (the fmus.* loggers, configured by the CLI)
    for stage in ("PGK6_Plant_My_Robot_v2: compiling", "PGK6_Plant_My_Robot_v2: golden run",
                  "PGK6_Plant_My_Robot_v2_fmi2.fmu: validating"):
        assert stage in captured.err, stage
    names = sorted(p.name for p in out.iterdir())
    assert names == ["PGK6_InverseDynamics_My_Robot_v2_fmi2.fmu", "PGK6_InverseDynamics_My_Robot_v2_fmi2_ref.csv",
                     "PGK6_Plant_My_Robot_v2_fmi2.fmu", "PGK6_Plant_My_Robot_v2_fmi2_ref.csv"]
    md = read_model_description(str(out / "PGK6_Plant_My_Robot_v2_fmi2.fmu"))
    assert md.modelName == md.coSimulation.modelIdentifier == "PGK6_Plant_My_Robot_v2"
    assert "'My Robot (v2)'" in md.description and "parameter fingerprint" in md.description
    start = {v.name: v.start for v in md.modelVariables}
    assert float(start["payload_mass"]) == 3.5                      # the TOML reached the FMU
    with open(out / "PGK6_InverseDynamics_My_Robot_v2_fmi2_ref.csv") as fh:
        rows = list(csv.reader(fh))
    from symbolic.pgk6 import Robot

    robot = Robot.from_toml(toml)
    hold = robot.inverse_dynamics(robot.params.home_pose, np.zeros(6), np.zeros(6))
    got = np.array(rows[1], dtype=float)[1:7]
    np.testing.assert_allclose(got, hold, rtol=1e-9)                # the golden run is this robot's
    np.testing.assert_allclose([float(start[f"Qm_{i}"]) for i in range(1, 7)], hold, rtol=1e-12)   # at rest

    # the same build again with -q: cached, and not a line on stderr
    capsys.readouterr()
    code, _, err = _main(["fmu", "build", "--robot", str(toml), "--fmi", "2", "--out", str(out), "--win64", "no", "-q"],
                         capsys)
    assert code == 0 and err == ""
    # the shipped robot into the same folder: two robots side by side, nothing overwritten
    if shared_cache:
        monkeypatch.setenv("PGK_COSIM_CACHE", shared_cache)          # its FMUs are built by other tests too
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert _main(["fmu", "build", "--fmi", "2", "--out", str(out), "--win64", "no", "-q", "--no-validate"],
                 capsys)[0] == 0
    after = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {k: after[k] for k in before} == before
    assert sorted(set(after) - set(before)) == ["PGK6_InverseDynamics_PGK_A_fmi2.fmu",
                                                "PGK6_InverseDynamics_PGK_A_fmi2_ref.csv",
                                                "PGK6_Plant_PGK_A_fmi2.fmu", "PGK6_Plant_PGK_A_fmi2_ref.csv"]


def test_validate_command_and_bad_arguments(tmp_path, capsys):
    from _fmu_helpers import built

    assert _run(["fmu", "validate", str(built("Pendulum", 3))]) == 0
    assert "valid" in capsys.readouterr().out
    with pytest.raises(FileNotFoundError, match="no such FMU file"):
        _run(["fmu", "validate", str(tmp_path / "none.fmu")])
    with pytest.raises(FileNotFoundError, match="--robot: no such file"):
        _run(["fmu", "build", "--robot", str(tmp_path / "none.toml"), "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        _run(["fmu", "build", "--fmi", "4"])


def _main(argv, capsys) -> tuple[int, str, str]:
    from cosim.cli import main

    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize("content", [b"hello, not a zip\n", b"", b"PK\x03\x04" + bytes(100)])
def test_validate_of_a_file_that_is_no_fmu_is_a_one_line_error(tmp_path, capsys, content):
    fake = tmp_path / "fake.fmu"
    fake.write_bytes(content)
    code, out, err = _main(["fmu", "validate", str(fake)], capsys)
    assert code == 2 and out == ""
    assert err.strip().splitlines() == [f"cosim fmu validate: error: not an FMU (an FMU is a zip archive): {fake}"]


def test_out_naming_an_existing_file_fails_before_any_work(tmp_path, capsys):
    taken = tmp_path / "dist"
    taken.write_text("a file, not a folder")
    code, out, err = _main(["fmu", "build", "--out", str(taken)], capsys)
    assert code == 2 and out == ""
    # the one line, and no progress line: nothing was generated, compiled or run before the check
    [line] = err.strip().splitlines()
    assert line.startswith("cosim fmu build: error: --out") and "must be a folder" in line and "is a file" in line
    assert taken.read_text() == "a file, not a folder"
    code, _, err = _main(["fmu", "build", "--out", str(taken / "sub")], capsys)
    assert code == 2 and "cosim fmu build: error: --out" in err and len(err.strip().splitlines()) == 1


def test_help_states_each_default_once(capsys):
    from cosim.cli import main

    assert main(["fmu", "build", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "(default: the shipped PGK-A)" in text and "(default: None)" not in text
    assert "-q, --quiet" in text and "--win64 {auto,yes,no}" in text
