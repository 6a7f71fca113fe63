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


def test_build_from_a_user_robot_toml(tmp_path, capsys):
    text = default_parameters_path().read_text()
    text, n = re.subn(r"(?m)^(payload_mass\s*=\s*)[0-9.eE+-]+", r"\g<1>3.5", text)
    assert n == 1
    toml = tmp_path / "my.toml"
    toml.write_text(text)
    out = tmp_path / "dist"
    assert _run(["fmu", "build", "--robot", str(toml), "--fmi", "2", "--out", str(out)]) == 0
    assert "valid" in capsys.readouterr().out
    names = sorted(p.name for p in out.iterdir())
    assert names == ["PGK6_InverseDynamics_fmi2.fmu", "PGK6_InverseDynamics_fmi2_ref.csv",
                     "PGK6_Plant_fmi2.fmu", "PGK6_Plant_fmi2_ref.csv"]
    md = read_model_description(str(out / "PGK6_Plant_fmi2.fmu"))
    start = {v.name: v.start for v in md.modelVariables}
    assert float(start["payload_mass"]) == 3.5                      # the TOML reached the FMU
    with open(out / "PGK6_InverseDynamics_fmi2_ref.csv") as fh:
        rows = list(csv.reader(fh))
    from symbolic.pgk6 import Robot

    robot = Robot.from_toml(toml)
    hold = robot.inverse_dynamics(robot.params.home_pose, np.zeros(6), np.zeros(6))
    got = np.array(rows[1], dtype=float)[1:7]
    np.testing.assert_allclose(got, hold, rtol=1e-9)                # the golden run is this robot's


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
