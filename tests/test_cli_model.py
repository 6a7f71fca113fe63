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
