"""``cosim model``: info and trajectories, on the default robot and on a user's TOML."""

from __future__ import annotations

import json

import numpy as np

from cosim.cli import main
from cosim.io.trajectories import load_trajectory
from symbolic.pgk6.parameters import default_parameters_path


def test_model_info_json(capsys):
    assert main(["model", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["name"] == "PGK-A"
    np.testing.assert_allclose(info["q_home_m"], 0.1802, atol=5e-5)
    assert info["workspace_violations_home"] == []


def test_user_robot_trajectories(tmp_path, capsys):
    """A new user's robot: heavier payload in their own TOML, data and plots from one command."""
    text = default_parameters_path().read_text().replace("payload_mass = 2.0", "payload_mass = 3.0")
    text = text.replace('name = "PGK-A"', 'name = "my-robot"')
    toml = tmp_path / "my.toml"
    toml.write_text(text)
    out = tmp_path / "out"
    assert main(["model", "trajectories", "--robot", str(toml), "--out", str(out)]) == 0
    assert "robot 'my-robot'" in capsys.readouterr().out
    for name in ["trajectory_1.csv", "trajectory_6.csv", "trajectories.npz", "fig2_pose.png",
                 "fig3_motor_forces.png", "fig2_path3d.png"]:
        assert (out / name).stat().st_size > 0
    tr = load_trajectory(out / "trajectory_1.csv")
    static = tr.Qm[0].sum()
    # one more kg of payload at rest: the six forces grow (the sum by about g / (w . u_z)-weighted terms)
    assert main(["model", "trajectories", "--out", str(tmp_path / "ref"), "--no-plots"]) == 0
    assert static > load_trajectory(tmp_path / "ref" / "trajectory_1.csv").Qm[0].sum() + 5.0


def test_bad_robot_file_is_a_clear_error(tmp_path, capsys):
    toml = tmp_path / "bad.toml"
    toml.write_text(default_parameters_path().read_text().replace("platform_mass = 4.0", "platform_mass = -4.0"))
    assert main(["model", "info", "--robot", str(toml)]) == 2
    assert "inertia.platform_mass must be positive, got -4.0" in capsys.readouterr().err
    assert main(["model", "info", "--robot", str(tmp_path / "missing.toml")]) == 2
    assert "not found" in capsys.readouterr().err


def test_excitation_command_writes_trajectories_that_identify_reads(tmp_path, capsys):
    """A small design through the CLI: both trajectories in the paper's format, the design and the report; the
    optimised one conditions the regression better than the multisine, and ``cosim identify`` trains on it."""
    out = tmp_path / "exc"
    assert main(["model", "excitation", "--out", str(out), "--segments", "2", "--period", "5", "--harmonics", "4",
                 "--max-iter", "4", "--rounds", "1", "--no-cache"]) == 0
    text = capsys.readouterr().out
    assert "optimised: condition number" in text and "multisine: condition number" in text
    for name in ("excitation.csv", "multisine.csv", "trajectories.npz", "design.json", "report.md",
                 "excitation_pose.png", "excitation_coverage.png"):
        assert (out / name).stat().st_size > 0, name
    design = json.loads((out / "design.json").read_text())
    assert design["designs"]["optimised"]["condition"] < design["designs"]["multisine"]["condition"]
    tr = load_trajectory(out / "excitation.csv")
    assert tr.t[-1] > 10.0 and np.all(tr.q >= 0.0) and np.all(tr.q <= 0.4)
    assert "Lowest condition number: excitation (optimised)" in (out / "report.md").read_text()
    poses = "X,Y,Z,psi,phi,theta"
    assert main(["identify", str(out / "excitation.csv"), "--inputs", poses, "--outputs",
                 ",".join(f"Qm_{i}" for i in range(1, 7)), "--input-lags", "4", "--output-lags", "0",
                 "--input-delay", "0", "--hidden", "4", "--max-iter", "5", "--out", str(tmp_path / "id")]) == 0
    assert (tmp_path / "id" / "model.onnx").is_file()


def test_excitation_command_rejects_bad_settings(capsys):
    assert main(["model", "excitation", "--segments", "0", "--no-cache"]) == 2
    assert "segments must be an int >= 1, got 0" in capsys.readouterr().err
