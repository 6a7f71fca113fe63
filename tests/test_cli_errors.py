"""The command line as a new user meets it: every bad input is one line on stderr with exit status 2 (a traceback only
with --debug), "did you mean" for a mistyped name, help text without phantom defaults, -q, and a robot written by
`cosim model new` that the rest of the toolkit takes."""

from __future__ import annotations

import argparse
import json
import socket
import tomllib

import numpy as np
import pytest

from cosim.cli import build_parser, main
from cosim.io import write_csv
from symbolic.pgk6.parameters import default_parameters_path


def _error(capsys, argv) -> str:
    """Run ``argv``; it must fail with status 2 and exactly one line on stderr, which is returned."""
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


@pytest.mark.parametrize("argv,expected", [
    (["stdy"], "invalid choice: 'stdy'.* \\(did you mean 'study'\\?\\)"),
    (["model", "inf"], "invalid choice: 'inf'.*did you mean 'info'"),
    (["run", "model-based-contrl"], "did you mean 'model-based-control'"),
    (["pam", "fmu", "--fmi", "4"], "invalid choice: 4"),
    (["study", "--scheduler", "locl"], "--scheduler must be 'local', 'sync' or a Dask scheduler address "
                                       "tcp://HOST:PORT, got 'locl' \\(did you mean 'local'\\?\\)"),
    (["study", "--scheduler", "tcp://localhost"], "--scheduler must be .* got 'tcp://localhost'"),
    (["study", "--activations", "tanh,rfb"], "--activations must list tanh and/or rbf.*did you mean 'rbf'"),
    (["run", "model-based-control", "--variants", "nominal,noisy"], "unknown variant 'noisy'.*did you mean 'noise'"),
    (["run", "inverse-dynamics-data", "--t-end", "-1"], "--t-end must be a positive number of seconds, got -1.0"),
])
def test_mistakes_are_one_line_with_a_suggestion(capsys, argv, expected):
    import re

    line = _error(capsys, argv)
    assert re.search(expected, line), line


def test_unreachable_scheduler_is_one_line(capsys):
    with socket.socket() as s:  # a port that nothing listens on once closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    line = _error(capsys, ["study", "--scheduler", f"tcp://127.0.0.1:{port}", "--quick"])
    assert f"--scheduler 'tcp://127.0.0.1:{port}': no Dask scheduler answers there" in line


def _csv(path, n=600, h=0.1):
    t = np.arange(n) * h
    u = np.sin(0.7 * t)
    y = np.concatenate([[0.0], 0.5 * u[:-1]])
    write_csv(path, {"t": t, "u": u, "y": y}, {"t": "s"})
    return path


def test_data_files_that_used_to_give_tracebacks(tmp_path, capsys):
    empty = tmp_path / "empty.csv"
    empty.write_text("t [s],u [-],y [-]\n")
    assert "empty.csv: no data rows under the header" in _error(
        capsys, ["identify", str(empty), "--inputs", "u", "--outputs", "y", "--out", str(tmp_path / "o")])
    units = tmp_path / "units.npz"
    np.savez(units, u=np.arange(5.0), y=np.arange(5.0), __units__=np.arange(3))
    assert "units.npz: __units__ must be a 1-D array of 'name=unit' strings" in _error(
        capsys, ["identify", str(units), "--inputs", "u", "--outputs", "y", "--out", str(tmp_path / "o")])
    noise = tmp_path / "noise.npz"
    noise.write_bytes(np.random.default_rng(0).bytes(4096))
    line = _error(capsys, ["identify", str(noise), "--inputs", "u", "--outputs", "y", "--out", str(tmp_path / "o")])
    assert "noise.npz: not a valid NPZ file" in line and "pickle" not in line
    assert not (tmp_path / "o").exists()


def test_out_naming_a_file_is_refused_before_any_work(tmp_path, capsys):
    """A training that would run for minutes, a build, a PAM build: all refused at once, the file untouched."""
    data = _csv(tmp_path / "d.csv")
    taken = tmp_path / "taken"
    taken.write_text("mine")
    for argv in (["identify", str(data), "--inputs", "u", "--outputs", "y", "--method", "lm", "--hidden", "200",
                  "--max-iter", "100000", "--out", str(taken)],
                 ["fmu", "build", "--out", str(taken)],
                 ["pam", "fmu", "--out", str(taken)],
                 ["run", "inverse-dynamics-data", "--out", str(taken)],
                 ["model", "trajectories", "--out", str(taken / "sub")]):
        line = _error(capsys, argv)
        assert "--out" in line and "must be a folder" in line and "is a file" in line, line
    assert taken.read_text() == "mine"


def test_clipped_range_is_warned_and_q_keeps_the_warning(tmp_path, capsys):
    data = _csv(tmp_path / "d.csv")  # 60 s of data
    argv = ["identify", str(data), "--inputs", "u", "--outputs", "y", "--method", "lm", "--max-iter", "3",
            "--train-range", "0s:90s", "--out", str(tmp_path / "o")]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "train_range '0s:90s' reaches beyond the data (0 .. 59.9 s): clipped to samples 0:600" in err
    assert main(["-q", *argv[:-1], str(tmp_path / "o2")]) == 0
    assert "warning: train_range '0s:90s'" in capsys.readouterr().err
    assert main([*argv[:-3], "0s:30s", "--out", str(tmp_path / "o3")]) == 0
    assert "reaches beyond" not in capsys.readouterr().err


def test_robot_files_that_used_to_give_tracebacks(tmp_path, capsys):
    bad = tmp_path / "g.toml"
    bad.write_text("geometry = 5\n")
    assert _error(capsys, ["model", "info", "--robot", str(bad)]).endswith(
        "g.toml: geometry must be a table ([geometry] section), got the integer 5")
    bad.write_text(default_parameters_path().read_text().replace("platform_mass = 4.0", "platform_mass = true"))
    assert "inertia.platform_mass = True is not numeric: expected a number, got the boolean True" in _error(
        capsys, ["model", "info", "--robot", str(bad)])
    fake = tmp_path / "fake.fmu"
    fake.write_text("not a zip")
    assert "not an FMU (an FMU is a zip archive)" in _error(capsys, ["fmu", "validate", str(fake)])


def test_debug_shows_the_traceback(tmp_path, capsys):
    bad = tmp_path / "g.toml"
    bad.write_text("geometry = 5\n")
    assert main(["model", "info", "--robot", str(bad), "--debug"]) == 2
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "ParameterError" in err


def _all_parsers(parser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _all_parsers(sub)


def test_help_prints_each_default_once_and_none_for_required_options():
    for parser in _all_parsers(build_parser()):
        text = parser.format_help()
        assert "(default: None)" not in text and "default: False" not in text, parser.prog
        for action in parser._actions:
            if action.help and action.help != argparse.SUPPRESS:
                rendered = parser._get_formatter()._get_help_string(action)
                assert rendered.count("(default:") <= 1, (parser.prog, rendered)
    identify_help = next(p for p in _all_parsers(build_parser()) if p.prog == "cosim identify").format_help()
    assert "-q, --quiet" in identify_help and "--debug" in identify_help


def test_new_robot_to_info_to_robot(tmp_path, capsys):
    """A tilted-rail robot without computing a vector: model new > my.toml, model info, and a working Robot."""
    assert main(["model", "new", "--name", "tilted", "--tilt", "25", "--rod", "0.5"]) == 0
    text = capsys.readouterr().out
    toml = tmp_path / "my.toml"
    toml.write_text(text)
    assert "rail_tilt_deg = 25.0" in text and "rod_length = 0.5" in text
    assert "base_points" not in tomllib.loads(text)["geometry"]
    assert main(["model", "info", "--robot", str(toml), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    rows = {r["key"]: r for r in info["parameters"]}
    assert rows["geometry.rail_tilt_deg"]["origin"] == "given"
    np.testing.assert_allclose(rows["geometry.rail_tilt_deg"]["value"], 25.0, rtol=0, atol=1e-9)
    assert rows["geometry.rail_directions"]["origin"] == "derived"
    assert rows["geometry.rod_lengths"]["origin"] == "derived" and rows["inertia.total_mass"]["value"] == 6.0
    assert rows["friction.viscous"]["origin"] == "default" and info["workspace_violations_home"] == []
    assert info["name"] == "tilted" and len(info["fingerprint"]) == 10
    assert main(["model", "info", "--robot", str(toml)]) == 0
    lines = capsys.readouterr().out
    assert "rail_tilt_deg" in lines and "derived" in lines and "description" not in lines

    from symbolic.evaluation import interpreted
    from symbolic.pgk6 import Robot

    robot = Robot.from_toml(toml, evaluator=interpreted)
    home = robot.params.home_pose
    np.testing.assert_allclose(robot.ik(home), 0.2, rtol=0, atol=1e-6)       # mid-stroke of [0, 0.4] m
    pose = home + np.array([0.01, -0.01, 0.02, 0.03, -0.02, 0.01])
    np.testing.assert_allclose(robot.fk(robot.ik(pose)), pose, rtol=0, atol=1e-10)
    Q = robot.inverse_dynamics(home, np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(robot.forward_dynamics(home, np.zeros(6), Q), 0.0, rtol=0, atol=1e-9)
    # virtual work of a lift dZ at rest: Q . dq = g (M + sum m_i u_z,i dq_i) dZ with dq = J_inv e_Z
    p = robot.params
    dq = robot.jacobian_inverse(home)[:, 2]
    np.testing.assert_allclose(Q @ dq, p.gravity * (p.total_mass + np.sum(p.slider_masses * p.rail_directions[:, 2]
                                                                          * dq)), rtol=1e-9)


def test_new_robot_refuses_an_unreachable_home(capsys):
    line = _error(capsys, ["model", "new", "--rod", "0.05"])
    assert "rod length 0.05 m cannot bridge" in line
    line = _error(capsys, ["model", "new", "--home-z", "2.0"])
    assert "home pose Z = 2 m" in line and "outside the workspace" in line


def test_new_robot_out_never_overwrites(tmp_path, capsys):
    out = tmp_path / "r.toml"
    assert main(["model", "new", "--out", str(out)]) == 0
    capsys.readouterr()
    assert "exists" in _error(capsys, ["model", "new", "--out", str(out)])
