"""Robot TOML: the default set "PGK-A" and the errors for every kind of bad entry."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from symbolic.pgk6.parameters import ParameterError, default_parameters_path, load_parameters, parameters_from_dict


def _data():
    return tomllib.loads(default_parameters_path().read_text())


def test_default_is_pgk_a_as_specified():
    p = load_parameters()
    assert p.name == "PGK-A"
    radius_b = np.linalg.norm(p.base_points[:, :2], axis=1)
    np.testing.assert_allclose(radius_b, 0.40, atol=1e-11)
    np.testing.assert_allclose(p.base_points[:, 2], 0.0)
    np.testing.assert_allclose(np.degrees(p.rail_angles), 30.0, atol=1e-9)
    # guides lean toward the vertical axis: horizontal part of u anti-parallel to B
    horizontal = np.einsum("ij,ij->i", p.rail_directions[:, :2], p.base_points[:, :2])
    assert np.all(horizontal < 0)
    np.testing.assert_allclose(np.linalg.norm(p.platform_points, axis=1), 0.15, atol=1e-11)
    az_b = np.degrees(np.arctan2(p.base_points[:, 1], p.base_points[:, 0])) % 360
    az_p = np.degrees(np.arctan2(p.platform_points[:, 1], p.platform_points[:, 0])) % 360
    np.testing.assert_allclose(az_b, [350, 10, 110, 130, 230, 250], atol=1e-8)
    np.testing.assert_allclose(az_p, [310, 50, 70, 170, 190, 290], atol=1e-8)
    np.testing.assert_allclose(p.rod_lengths, 0.45)
    assert (p.platform_mass, p.payload_mass) == (4.0, 2.0)
    m, r, h = 6.0, 0.20, 0.02  # the disc of the issue
    np.testing.assert_allclose(np.diag(p.platform_inertia), [m * (3 * r**2 + h**2) / 12] * 2 + [m * r**2 / 2],
                               rtol=1e-12)
    np.testing.assert_allclose(p.slider_masses, 1.5)
    np.testing.assert_allclose(p.rod_masses, 0.0)
    np.testing.assert_allclose(p.platform_com, 0.0)
    np.testing.assert_allclose(p.home_pose, [0, 0, 0.55, 0, 0, 0])


@pytest.mark.parametrize(
    "section,key,value,match",
    [
        ("geometry", "rail_directions", [[0, 0, 1.1]] + [[0, 0, 1]] * 5, r"rail_directions\[0\].*not a unit vector"),
        ("inertia", "platform_mass", -1.0, r"inertia.platform_mass must be positive, got -1.0"),
        ("inertia", "slider_masses", [1.5, 1.5, 0.0, 1.5, 1.5, 1.5], r"slider_masses\[2\] must be positive, got 0.0"),
        ("inertia", "rod_masses", [0, 0, 0, -0.1, 0, 0], r"rod_masses\[3\] must be non-negative"),
        ("inertia", "platform_inertia", [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]], r"platform_inertia.*not symmetric"),
        ("inertia", "platform_inertia", [[1, 0, 0], [0, -1, 0], [0, 0, 1]], r"not positive definite"),
        ("geometry", "rod_lengths", [0.45] * 5, r"geometry.rod_lengths must have shape \(6,\), got shape \(5,\)"),
        ("geometry", "base_points", [[0, 0]] * 6, r"base_points must have shape \(6, 3\), got shape \(6, 2\)"),
        ("limits", "stroke", [0.4, 0.0], r"limits.stroke.*q_min < q_max"),
        ("inertia", "gravity", float("nan"), r"inertia.gravity.*NaN or inf"),
        ("inertia", "payload_mass", "heavy", r"inertia.payload_mass = 'heavy' is not numeric"),
    ],
)
def test_bad_entries_name_key_and_value(section, key, value, match):
    data = _data()
    data[section][key] = value
    with pytest.raises(ParameterError, match=match):
        parameters_from_dict(data)


def test_missing_and_unknown_keys():
    data = _data()
    del data["geometry"]["rod_lengths"]
    with pytest.raises(ParameterError, match=r"missing key geometry.rod_lengths"):
        parameters_from_dict(data)
    data = _data()
    data["inertia"]["platform_mas"] = 4.0
    with pytest.raises(ParameterError, match=r"unknown key\(s\) in \[inertia\]: \['platform_mas'\]"):
        parameters_from_dict(data)


def test_file_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.toml"):
        load_parameters(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry\n")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_parameters(bad)


def test_with_changes_validates():
    p = load_parameters()
    assert p.with_changes(payload_mass=3.0).total_mass == 7.0
    with pytest.raises(ParameterError, match="payload_mass must be non-negative"):
        p.with_changes(payload_mass=-1.0)
    with pytest.raises(TypeError, match="unknown robot parameter"):
        p.with_changes(payload=1.0)
