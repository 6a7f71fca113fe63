"""Robot TOML: the default set "PGK-A", the geometry form against the explicit vectors, and the errors for every kind
of bad entry."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from symbolic.pgk6.parameters import ParameterError, default_parameters_path, load_parameters, parameters_from_dict


def _data():
    return tomllib.loads(default_parameters_path().read_text())


def _explicit():
    """PGK-A with the four leg vectors written out, as a user's file of the explicit form holds them."""
    data, p = _data(), load_parameters()
    data["geometry"] = {k: getattr(p, k).tolist() for k in ("base_points", "rail_directions", "platform_points",
                                                             "rod_lengths")}
    return data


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
    data = _explicit()
    data[section][key] = value
    with pytest.raises(ParameterError, match=match):
        parameters_from_dict(data)


def test_missing_and_unknown_keys():
    data = _explicit()
    del data["geometry"]["rod_lengths"]
    with pytest.raises(ParameterError, match=r"missing key geometry.rod_lengths \(or the geometry form: rod_length\)"):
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


def test_geometry_form_equals_the_explicit_vectors():
    """The shipped geometry form and its vectors written out are one robot: same fingerprint, same origin of vectors."""
    form, explicit = load_parameters(), parameters_from_dict(_explicit())
    assert form.fingerprint() == explicit.fingerprint()
    assert form.origin["base_points"] == "derived" and form.origin["rail_tilt_deg"] == "given"
    assert explicit.origin["base_points"] == "given" and "rail_tilt_deg" not in explicit.origin
    np.testing.assert_allclose(np.degrees(explicit.rail_headings), 0.0, atol=1e-9)    # toward the axis
    np.testing.assert_allclose(explicit.platform_radii, 0.15, atol=1e-12)


@pytest.mark.parametrize("tilt", [0.0, 12.5, 25.0, -20.0])
def test_tilt_is_the_angle_to_the_vertical_in_the_radial_plane(tilt):
    data = _data()
    data["geometry"]["rail_tilt_deg"] = tilt
    p = parameters_from_dict(data)
    np.testing.assert_allclose(np.degrees(p.rail_angles), abs(tilt), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(p.rail_directions, axis=1), 1.0, atol=1e-15)
    # the rail, the base point and the vertical axis lie in one plane: u x B has no vertical part
    np.testing.assert_allclose(np.cross(p.rail_directions, p.base_points)[:, 2], 0.0, atol=1e-15)
    if tilt:
        np.testing.assert_allclose(np.abs(np.degrees(p.rail_headings)), 0.0 if tilt > 0 else 180.0, atol=1e-9)


def test_six_azimuths_instead_of_pairs():
    data = _data()
    del data["geometry"]["base_pair_angle_deg"]
    data["geometry"]["base_azimuths_deg"] = [-10.0, 10.0, 110.0, 130.0, 230.0, 250.0]
    assert parameters_from_dict(data).fingerprint() == load_parameters().fingerprint()


@pytest.mark.parametrize("change,match", [
    ({"base_points": [[0.4, 0, 0]] * 6}, r"geometry.base_points is given, and so is geometry.base_radius"),
    ({"base_azimuths_deg": [0.0] * 6}, r"exactly one of geometry.base_pair_angle_deg, geometry.base_azimuths_deg"),
    ({"rail_tilt_deg": 90.0}, r"geometry.rail_tilt_deg must be in \(-90, 90\) deg .*got 90.0"),
    ({"base_pair_angle_deg": 60.0}, r"geometry.base_pair_angle_deg must be in \(0, 60\) deg"),
    ({"rod_length": 0.0}, r"geometry.rod_length must be positive, got 0.0"),
    ({"platform_radius": -0.1}, r"geometry.platform_radius must be positive"),
    ({"rod_length": [0.45] * 6}, r"geometry.rod_length must have shape \(\), got shape \(6,\)"),
])
def test_geometry_form_errors_name_the_key(change, match):
    data = _data()
    data["geometry"].update(change)
    with pytest.raises(ParameterError, match=match):
        parameters_from_dict(data)
    data = _data()
    del data["geometry"]["platform_radius"]
    with pytest.raises(ParameterError, match=r"geometry.platform_pair_angle_deg derives geometry.platform_points but "
                                             r"needs geometry.platform_radius"):
        parameters_from_dict(data)


@pytest.mark.parametrize("old,new,match", [
    (None, "geometry = 5", r"geometry must be a table \(\[geometry\] section\), got the integer 5"),
    ('name = "PGK-A"', "name = 3", r"name must be a string, got the integer 3"),
    ("rod_length = 0.45", "rod_length = 1e999", r"geometry.rod_length = inf contains NaN or inf"),
    (None, "limits = [1, 2]", r"missing section \[geometry\]"),
])
def test_strict_types_in_files(tmp_path, old, new, match):
    path = tmp_path / "r.toml"
    text = default_parameters_path().read_text()
    assert old is None or old in text
    path.write_text(new if old is None else text.replace(old, new))
    with pytest.raises(ParameterError, match=match):
        load_parameters(path)


@pytest.mark.parametrize("section,key,value", [
    ("inertia", "platform_mass", True), ("inertia", "payload_mass", "2"), ("limits", "stroke", [0.0, False]),
    ("geometry", "rod_length", [0.45]), ("inertia", "slider_masses", [1.5, [1.5], 1.5, 1.5, 1.5, 1.5]),
    ("friction", "viscous", {"a": 1}), ("inertia", "gravity", 10 ** 400),
])
def test_booleans_strings_and_ragged_values_are_refused(section, key, value):
    data = _data()
    data.setdefault(section, {})[key] = value
    with pytest.raises(ParameterError, match=f"{section}.{key}"):
        parameters_from_dict(data)


def test_load_errors_name_the_file(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(default_parameters_path().read_text().replace("platform_mass = 4.0", "platform_mass = true"))
    with pytest.raises(ParameterError, match=r"mine.toml: inertia.platform_mass = True is not numeric.*boolean"):
        load_parameters(path)
    path.write_bytes(b"\xff\xfe[geometry]")
    with pytest.raises(ParameterError, match=r"mine.toml: not a text file"):
        load_parameters(path)


def test_with_changes_refuses_booleans_and_counts_the_change_as_given():
    p = load_parameters()
    with pytest.raises(ParameterError, match="platform_mass must be numeric, got the boolean True"):
        p.with_changes(platform_mass=True)
    q = p.with_changes(rod_lengths=np.full(6, 0.5))
    assert q.origin["rod_lengths"] == "given" and q.digest() != p.digest() and len(q.digest()) == 10
    assert p.label == f"'PGK-A' (parameter fingerprint {p.digest()})"
