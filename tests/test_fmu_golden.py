"""Committed golden runs: the reference run packed in each shipped FMU equals ``tests/golden/<Model>_ref.csv``.

``PAM2_Plant_step_ref.csv`` adds a valve step of the PAM arm, and ``PGK6_Plant_step_ref.csv`` the 6-PGK
platform under motor forces 2 % above those that hold it: the standard runs of both plants stay at rest.

A physics change (masses, geometry, friction, the muscle law, the integration of the golden run)
fails here and, once the files are regenerated, shows up as a git diff of ``tests/golden/``. The
files hold the short standard golden run of each model (its ``default_experiment``, inputs and
parameters at their start values, see :mod:`fmus.package`), values with 9 significant digits and magnitudes
below 1e-12 written as 0, so that a reformulation that keeps the physics (e.g. Newton-Euler instead
of Lagrange, equal to ~1e-10) leaves them (almost) unchanged.

Compared with ``rtol = 1e-8`` and, per column, ``atol = 1e-8 * max|column| + 1e-12`` (columns
that are zero up to round-off).

To regenerate them after an intended physics change::

    PGK_COSIM_REGENERATE_GOLDEN=1 .venv/bin/python -m pytest tests/test_fmu_golden.py

then review ``git diff tests/golden/`` and commit it with the change.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np
import pytest

from _fmu_helpers import parse_reference

GOLDEN = Path(__file__).parent / "golden"
RTOL = 1e-8
ATOL_REL, ATOL_FLOOR = 1e-8, 1e-12
MODELS = ("PGK6_Plant", "PGK6_InverseDynamics", "PAM2_Plant")
_REGENERATE = os.environ.get("PGK_COSIM_REGENERATE_GOLDEN") == "1"


def _build(name: str, version: int) -> Path:
    if name == "PAM2_Plant":
        from fmus.models.pam2 import build_pam2_fmus

        return build_pam2_fmus(fmi_versions=(version,))[f"{name}_fmi{version}"]
    from fmus.models.pgk6 import build_pgk6_fmus

    return build_pgk6_fmus(fmi_versions=(version,))[f"{name}_fmi{version}"]


def _value(x: float) -> str:
    # below the absolute floor a value is round-off (or physically nil): written as 0, so that it does not
    # churn the diff when the arithmetic changes
    return "0" if abs(x) < ATOL_FLOOR else format(x, ".9g")


def _golden_text(cols: list[str], data: np.ndarray) -> str:
    # time exactly (it is computed, t0 + k h), the values to 9 significant digits
    lines = [",".join(cols)] + [",".join([repr(float(row[0]))] + [_value(float(x)) for x in row[1:]])
                                for row in data]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("name", MODELS)
@pytest.mark.parametrize("version", [2, 3])
def test_packed_golden_run_equals_the_committed_file(name, version):
    with zipfile.ZipFile(_build(name, version)) as zf:
        cols, data = parse_reference(zf.read("documentation/reference.csv").decode())
    path = GOLDEN / f"{name}_ref.csv"
    if _REGENERATE:
        path.write_text(_golden_text(cols, data))
    want_cols, want = parse_reference(path.read_text())
    assert cols == want_cols
    assert data.shape == want.shape
    np.testing.assert_array_equal(data[:, 0], want[:, 0])          # the time grid is computed, t0 + k h
    for k, col in enumerate(cols[1:], start=1):
        atol = ATOL_REL * np.abs(want[:, k]).max() + ATOL_FLOOR
        np.testing.assert_allclose(data[:, k], want[:, k], rtol=RTOL, atol=atol, err_msg=f"{name}: {col}")


def _pam2_step_model():
    """PAM2_Plant with valve 1 at 6 V and valve 2 at 4.5 V from the rest state: its standard golden run stays at
    rest (neutral voltages are an equilibrium), which no change of the muscle or arm physics would move."""
    import dataclasses

    from fmus.models.pam2 import pam2_model

    model = pam2_model()
    inputs = tuple(dataclasses.replace(s, start=v) for s, v in zip(model.inputs, (6.0, 4.5)))
    return dataclasses.replace(model, inputs=inputs)


def test_pam2_step_response_equals_the_committed_file():
    from fmus.package import golden_run

    cols, data = golden_run(_pam2_step_model())
    path = GOLDEN / "PAM2_Plant_step_ref.csv"
    if _REGENERATE:
        path.write_text(_golden_text(cols, data))
    want_cols, want = parse_reference(path.read_text())
    assert cols == want_cols and data.shape == want.shape
    assert np.ptp(want[:, cols.index("q_1")]) > 0.05                 # the arm really moves (rad)
    for k, col in enumerate(cols[1:], start=1):
        atol = ATOL_REL * np.abs(want[:, k]).max() + ATOL_FLOOR
        np.testing.assert_allclose(data[:, k], want[:, k], rtol=RTOL, atol=atol, err_msg=f"PAM2 step: {col}")


def test_pgk6_plant_under_raised_forces_equals_the_committed_file():
    """PGK6_Plant with every motor force 2 % above the static forces: the platform rises (its standard golden
    run holds it at rest, which tests no dynamics)."""
    import dataclasses

    from fmus.models.pgk6 import plant_model
    from fmus.package import golden_run

    model = plant_model()
    inputs = tuple(dataclasses.replace(s, start=1.02 * s.start) for s in model.inputs)
    cols, data = golden_run(dataclasses.replace(model, inputs=inputs))
    path = GOLDEN / "PGK6_Plant_step_ref.csv"
    if _REGENERATE:
        path.write_text(_golden_text(cols, data))
    want_cols, want = parse_reference(path.read_text())
    assert cols == want_cols and data.shape == want.shape
    assert np.ptp(want[:, cols.index("pose_Z")]) > 1e-3                # the platform really moves (m)
    for k, col in enumerate(cols[1:], start=1):
        atol = ATOL_REL * np.abs(want[:, k]).max() + ATOL_FLOOR
        np.testing.assert_allclose(data[:, k], want[:, k], rtol=RTOL, atol=atol, err_msg=f"PGK6 step: {col}")


def test_golden_files_are_the_short_standard_runs():
    """Small files: the default experiment of each model, every output column, nothing else in the folder."""
    from fmus.models.pam2 import pam2_model
    from fmus.models.pgk6 import inverse_dynamics_model, plant_model

    steps = ["PAM2_Plant_step_ref.csv", "PGK6_Plant_step_ref.csv"]
    assert sorted(p.name for p in GOLDEN.glob("*.csv")) == sorted([f"{m}_ref.csv" for m in MODELS] + steps)
    for role, model in zip(MODELS, (plant_model(), inverse_dynamics_model(), pam2_model())):
        cols, data = parse_reference((GOLDEN / f"{role}_ref.csv").read_text())   # named by role, not robot
        t0, t1, h = model.default_experiment
        assert data.shape[0] == round((t1 - t0) / h) + 1 and data[-1, 0] == pytest.approx(t1, rel=1e-12)
        assert cols == ["time"] + [v.name for v in model.variable_table() if v.causality == "output"]
        assert (GOLDEN / f"{role}_ref.csv").stat().st_size < 100_000
