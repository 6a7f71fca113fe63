"""``cosim ssp export`` / ``cosim ssp run``: a scenario and user systems round-tripped through our master, Ecos
and libcosim, the three engines' results compared, and the one-step feedthrough delay of the independent
engines pinned down by exact discrete solutions."""

from __future__ import annotations

import textwrap
import zipfile

import numpy as np
import pytest

from _ssp_helpers import cli_run
from cosim.cli import main
from cosim.runtime.results import Results
from fmus.build import build_fmu
from test_master_fmu import first_order, static_gain

H = 0.01
N = 50
A, B, K = -1.0, 2.0, -0.5  # x' = A x + B u, and the gain block's y = K u (c = 0)


def _cosim_run(ssp, tmp_path, *args) -> Results:
    return cli_run(ssp, "cosim", tmp_path, *args)


@pytest.fixture(scope="module")
def scenario_ssp(tmp_path_factory):
    """Scenario c's wiring exported by the CLI: its FMU-only part (plant and inverse-dynamics FMUs)."""
    path = tmp_path_factory.mktemp("scenario") / "c.ssp"
    assert main(["ssp", "export", "--scenario", "model-based-control", "--out", str(path)]) == 0
    return path


def test_scenario_export_keeps_the_fmus_and_names_what_it_leaves_out(scenario_ssp, tmp_path, capsys):
    from fmpy.ssp.ssd import read_ssd

    read_ssd(str(scenario_ssp), validate=True)  # the SSP 1.0 schema
    with zipfile.ZipFile(scenario_ssp) as zf:
        assert sorted(zf.namelist()) == ["SystemStructure.ssd", "resources/PGK6_InverseDynamics_PGK_A_fmi2.fmu",
                                         "resources/PGK6_Plant_PGK_A_fmi2.fmu"]
    assert main(["ssp", "export", "--scenario", "model-based-control", "--out", str(tmp_path / "again.ssp")]) == 0
    out = capsys.readouterr().out
    assert "2 FMU component(s) (plant, invdyn), 0 connection(s)" in out
    assert "left out, no SSP form: ref (TableSource), ctrl (PDBlock)" in out
    assert "ctrl.Qm -> plant.Qm" in out and "ref.acc -> invdyn.acc" in out


def test_a_scenario_round_trips_through_the_three_engines(scenario_ssp, tmp_path):
    """The plant's motor forces left at their start values Qm0 (the PD block that drove them is left out)
    move it: the three engines agree to rounding, and the power balance holds, integrated: with
    constant forces and no friction, E(t) - E(0) = sum_i Qm0_i (q_i(t) - q_i(0))."""
    from fmpy import read_model_description

    t_end = "0.3"
    ours = _cosim_run(scenario_ssp, tmp_path, "--t-end", t_end)
    assert ours.time.size == 301
    assert np.abs(ours["plant.pose_Z"] - ours["plant.pose_Z"][0]).max() > 1e-3  # it moves: no constants compared
    with zipfile.ZipFile(scenario_ssp) as zf:
        zf.extract("resources/PGK6_Plant_PGK_A_fmi2.fmu", tmp_path)
    start = {v.name: v.start for v in read_model_description(str(tmp_path / "resources/PGK6_Plant_PGK_A_fmi2.fmu"))
             .modelVariables}
    qm0 = np.array([float(start[f"Qm_{i}"]) for i in range(1, 7)])
    q = np.column_stack([ours[f"plant.q_{i}"] for i in range(1, 7)])
    work = (q - q[0]) @ qm0
    energy = ours["plant.energy"] - ours["plant.energy"][0]
    assert np.abs(work).max() > 1e-2  # J: the forces do work
    np.testing.assert_allclose(energy, work, rtol=0, atol=1e-9 * np.abs(work).max())
    for engine in ("ecos", "libcosim"):
        got = cli_run(scenario_ssp, engine, tmp_path, "--t-end", t_end)
        assert got.column_names == ours.column_names
        np.testing.assert_allclose(got.time, ours.time, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.data, ours.data, rtol=1e-12, atol=1e-12, err_msg=engine)


def _system_file(tmp_path, body: str, name: str = "system.py"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return path


@pytest.fixture(scope="module")
def feedthrough_ssp(tmp_path_factory):
    """A first-order FMU fed back through a static gain with direct feedthrough, from a system file."""
    tmp = tmp_path_factory.mktemp("feedthrough")
    first, gain = build_fmu(first_order(), 2, golden=False), build_fmu(static_gain(), 2, golden=False)
    src = _system_file(tmp, f"""
        from cosim.runtime.blocks import FMUBlock
        from cosim.runtime.system import System

        STOP_TIME, STEP_SIZE = {N * H!r}, {H!r}


        def system():
            tight = {{"solver": 2, "rel_tol": 1e-12, "abs_tol": 1e-14}}
            return System([FMUBlock({str(first)!r}, "A", parameters={{"a": {A}, "b": {B}, **tight}}),
                           FMUBlock({str(gain)!r}, "G", parameters={{"k": {K}, "c": 0.0}})],
                          [("A.y", "G.u"), ("G.y", "A.u")])
        """)
    path = tmp / "feedthrough.ssp"
    assert main(["ssp", "export", str(src), "--out", str(path)]) == 0
    return path


def _exact(delayed: bool) -> np.ndarray:
    """The state of A at t_k = k H, exactly, with u held over each step: u_k = K x_k, or K x_{k-1} when
    the gain's output reaches A one macro step late."""
    phi, gam = np.exp(A * H), (np.exp(A * H) - 1.0) / A * B
    x = np.empty(N + 1)
    x[0] = 1.0
    for k in range(N):
        x[k + 1] = phi * x[k] + gam * K * x[max(k - 1, 0) if delayed else k]
    return x


def test_engines_pass_a_direct_feedthrough_one_macro_step_later_than_our_master(feedthrough_ssp, tmp_path):
    """Why the independent engines differ from ours on feedthrough: ours resolves the gain's output at each
    communication point (u_k = K x_k, Jacobi or Gauss-Seidel alike); Ecos and libcosim read every
    output once after all components stepped, so A's input is the gain of the previous state
    (u_k = K x_{k-1}). Each engine matches its exact discrete solution to rounding; they also record
    the gain's output differently (Ecos after the inputs are passed on, libcosim before)."""
    undelayed, delayed = _exact(False), _exact(True)
    for method in ("jacobi", "gauss-seidel"):
        ours = _cosim_run(feedthrough_ssp, tmp_path, "--method", method)
        np.testing.assert_allclose(ours["A.y"], undelayed, rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(ours["G.y"], K * undelayed, rtol=1e-12, atol=1e-13)
    ecos, libcosim = (cli_run(feedthrough_ssp, e, tmp_path) for e in ("ecos", "libcosim"))
    for got in (ecos, libcosim):
        np.testing.assert_allclose(got["A.y"], delayed, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(ecos["G.y"], K * delayed, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(libcosim["G.y"][1:], K * delayed[:-1], rtol=1e-12, atol=1e-13)
    # the size of the difference: first order in h, here
    gap = np.abs(ours["A.y"] - ecos["A.y"]).max()
    assert 0.1 * H < gap / np.abs(undelayed).max() < H


def test_system_file_conventions_and_their_errors(tmp_path, capsys):
    first = build_fmu(first_order(), 2, golden=False)
    head = textwrap.dedent(f"""
        from cosim.runtime.blocks import FMUBlock, PythonBlock
        from cosim.runtime.system import System
        fmu = FMUBlock({str(first)!r}, "A")
        py = PythonBlock("gain", outfcn=lambda t, x, u, p: 2 * u, inputs=["u"], outputs=["y"])
        """)
    const = _system_file(tmp_path, head + "SYSTEM = System([fmu])\n", "const.py")
    assert main(["ssp", "export", str(const), "--out", str(tmp_path / "c.ssp"), "--stop-time", "1",
                 "--step", "0.1"]) == 0
    got = _cosim_run(tmp_path / "c.ssp", tmp_path)
    assert got.time.size == 11 and "A.y" in got.column_names
    mixed = _system_file(tmp_path, head + "def system():\n    return System([fmu, py], [('A.y', 'gain.u')])\n",
                         "mixed.py")
    capsys.readouterr()
    assert main(["ssp", "export", str(mixed), "--out", str(tmp_path / "m.ssp")]) == 2
    assert "no SSP form: ['gain (PythonBlock)']" in capsys.readouterr().err
    assert not (tmp_path / "m.ssp").exists()
    assert main(["ssp", "export", str(mixed), "--fmu-only", "--out", str(tmp_path / "m.ssp")]) == 0
    assert "left out, no SSP form: gain (PythonBlock)" in capsys.readouterr().out
    for body, message in (("x = 1\n", "defines neither a function system() nor a module-level SYSTEM"),
                          ("SYSTEM = 42\n", "must be a cosim.runtime.system.System, got int")):
        assert main(["ssp", "export", str(_system_file(tmp_path, body, "bad.py")), "--out",
                     str(tmp_path / "b.ssp")]) == 2
        assert message in capsys.readouterr().err
    assert main(["ssp", "export", str(tmp_path / "missing.py"), "--out", str(tmp_path / "b.ssp")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_run_errors_are_one_line(tmp_path, capsys, feedthrough_ssp):
    no_exp = _system_file(tmp_path, f"""
        from cosim.runtime.blocks import FMUBlock
        from cosim.runtime.system import System
        SYSTEM = System([FMUBlock({str(build_fmu(first_order(), 3, golden=False))!r}, "A")])
        """)
    assert main(["ssp", "export", str(no_exp), "--out", str(tmp_path / "n.ssp")]) == 0
    n = str(tmp_path / "n.ssp")
    cases = [([n], "gives no stop time; pass t_end"),
             ([n, "--t-end", "1"], "gives no step size; pass h"),
             ([n, "--t-end", "1", "--step", "0.3"], "must be a whole number of steps"),
             ([n, "--t-end", "1", "--step", "0.5", "--engine", "libcosim"],
              "FMI 1.0 and 2.0 FMUs only; these components are FMI 3.0: ['A']"),
             ([str(feedthrough_ssp), "--engine", "ecos", "--method", "jacobi"], "--method applies to --engine cosim"),
             ([str(tmp_path / "missing.ssp")], "does not exist")]
    for args, message in cases:
        assert main(["ssp", "run", *args, "--out", str(tmp_path / "o")]) == 2, args
        assert message in capsys.readouterr().err, args
    assert not (tmp_path / "o").exists()


def test_a_value_the_fmu_refuses_is_an_error_in_every_engine(tmp_path, capsys):
    """The FMU refuses a = -200 (its range is [-100, 100]): our master stops at setup; Ecos, which ignores the
    status of the values it sets, is caught by reading them back; libcosim, whose C++ exception aborts its
    process, runs in a child, and the error names the engine and the reason."""
    src = _system_file(tmp_path, f"""
        from cosim.runtime.blocks import FMUBlock
        from cosim.runtime.system import System
        STOP_TIME, STEP_SIZE = 0.5, 0.1
        SYSTEM = System([FMUBlock({str(build_fmu(first_order(), 2, golden=False))!r}, "A",
                                  parameters={{"a": -200.0}})])
        """)
    assert main(["ssp", "export", str(src), "--out", str(tmp_path / "bad.ssp")]) == 0
    expected = {"cosim": "variable a = -200 is outside its range [-100, 100]",
                "ecos": "Ecos did not apply A.a = -200.0",
                "libcosim": "libcosim crashed (SIGABRT)"}
    for engine, message in expected.items():
        capsys.readouterr()
        assert main(["ssp", "run", str(tmp_path / "bad.ssp"), "--engine", engine, "--out", str(tmp_path / "o")]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


def test_import_ecospy_needs_no_library_path():
    """In a fresh interpreter with no LD_LIBRARY_PATH, import_ecospy loads oneTBB (from PyPI's tbb package
    where the system has none) and returns a working ecospy."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}
    code = ("from cosim.runtime._engine_worker import import_ecospy; e = import_ecospy(); "
            "print(e.EcosSimulationStructure.__name__)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0 and proc.stdout.strip() == "EcosSimulationStructure", proc.stderr[-2000:]
