"""The generic FMU pipeline on small non-robot models: validation, structure, CS/ME results, discrete time."""

from __future__ import annotations

import math
import zipfile

import casadi as ca
import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from _fmu_helpers import built, description, discrete_model, get_real, init, instance, pendulum_model, \
    reference_beside, set_int, set_real, vrs
from fmus import Signal, build_fmu
from fmus.package import platform_folder
from fmus.model import FmuModel, SolverDefaults


@pytest.mark.parametrize("name", ["Pendulum", "Filter2"])
@pytest.mark.parametrize("version", [2, 3])
def test_validates_clean_and_has_the_standard_layout(name, version):
    path = built(name, version)
    assert validate_fmu(str(path)) == []
    with zipfile.ZipFile(path) as zf:
        files = set(zf.namelist())
    assert f"binaries/{platform_folder(version)}/{name}.so" in files
    assert {"modelDescription.xml", "sources/fmu_core.c", f"sources/fmi{version}_glue.c",
            "documentation/index.html", "documentation/reference.csv"} <= files
    # the FMI headers are never shipped or copied: they come from fmpy at build time
    assert not any(f.endswith("fmi2Functions.h") or f.endswith("fmi3Functions.h") for f in files)


@pytest.mark.parametrize("version", [2, 3])
def test_model_structure_declares_direct_feedthrough_truthfully(version):
    md = description(built("Pendulum", version))
    deps = {u.variable.name: sorted(d.name for d in (u.dependencies or [])) for u in md.outputs}
    assert deps["power"] == ["omega", "torque"]          # u * omega: direct feedthrough of torque
    assert deps["energy"] == ["omega", "phi"]            # no input in it
    assert deps["phi"] == ["phi"] and deps["omega"] == ["omega"]
    der = {u.variable.name: sorted(d.name for d in (u.dependencies or [])) for u in md.derivatives}
    assert der == {"der(phi)": ["omega"], "der(omega)": ["omega", "phi", "torque"]}
    init_deps = {u.variable.name: sorted(d.name for d in (u.dependencies or [])) for u in md.initialUnknowns}
    assert init_deps["der(omega)"] == ["damping", "g_over_l", "omega", "phi", "torque"]
    units = {v.name: v.unit for v in md.modelVariables}
    assert units["phi"] == "rad" and units["der(omega)"] == "rad/s2"
    assert ("time" in units) == (version == 3)          # the independent variable: required in FMI 3 only
    kinds = {v.name: (v.causality, v.variability) for v in md.modelVariables}
    assert kinds["g_over_l"] == ("parameter", "fixed") and kinds["damping"] == ("parameter", "tunable")


def _pendulum_reference(t, x0=(0.5, 0.0), u=0.0, g_over_l=9.81, damping=0.1):
    sol = solve_ivp(lambda _t, x: [x[1], -g_over_l * math.sin(x[0]) - damping * x[1] + u], (t[0], t[-1]), x0,
                    method="DOP853", t_eval=t, rtol=1e-12, atol=1e-13)
    return sol.y.T


@pytest.mark.parametrize("version", [2, 3])
def test_golden_csv_is_an_independent_solution_of_the_pendulum(version):
    cols, rows = reference_beside(built("Pendulum", version))
    assert cols == ["time", "phi", "omega", "energy", "power"]
    ref = _pendulum_reference(rows[:, 0])
    np.testing.assert_allclose(rows[:, 1:3], ref, rtol=0, atol=1e-8)
    energy = 9.81 * (1 - np.cos(ref[:, 0])) + 0.5 * ref[:, 1] ** 2
    np.testing.assert_allclose(rows[:, 3], energy, rtol=1e-8)
    assert np.all(np.diff(rows[:, 3]) <= 1e-12)        # damping only removes energy


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("solver", ["rk4", "dopri5"])
def test_co_simulation_matches_the_golden_run(version, solver):
    path = built("Pendulum", version)
    cols, rows = reference_beside(path)
    start = {"solver": 1, "n_substeps": 4} if solver == "rk4" else {"solver": 2, "rel_tol": 1e-11, "abs_tol": 1e-12}
    res = simulate_fmu(str(path), fmi_type="CoSimulation", stop_time=1.0, output_interval=1e-2,
                       start_values=start, output=cols[1:])
    assert res["time"][-1] == pytest.approx(1.0)
    for k, name in enumerate(cols[1:], start=1):
        np.testing.assert_allclose(res[name], rows[:, k], rtol=0, atol=1e-8 if solver == "rk4" else 1e-9,
                                   err_msg=name)


@pytest.mark.parametrize("version", [2, 3])
def test_model_exchange_matches_the_golden_run(version):
    path = built("Pendulum", version)
    cols, rows = reference_beside(path)
    res = simulate_fmu(str(path), fmi_type="ModelExchange", stop_time=1.0, output_interval=1e-2,
                       solver="CVode", relative_tolerance=1e-10, output=cols[1:])
    for k, name in enumerate(cols[1:], start=1):
        np.testing.assert_allclose(np.interp(rows[:, 0], res["time"], res[name]), rows[:, k], atol=1e-6,
                                   err_msg=name)


@pytest.mark.parametrize("version", [2, 3])
def test_discrete_time_model_steps_at_its_sample_instants(version):
    """y(k) = c x(k) + d u(k) is computed inside doStep from the input at the step's start and held: read after
    doStep(t_k, Ts) it is y(k); before the first step it is the output's start value."""
    path = built("Filter2", version)
    md = description(path)
    assert md.modelExchange is None and md.coSimulation is not None
    A = np.array([[0.9, 0.1], [-0.2, 0.8]])
    x = np.array([1.0, 0.0])
    with instance(path) as (fmu, md, _):
        init(fmu, md)
        w_vr, y_vr, x_vr = vrs(md, ["w"]), vrs(md, ["y"]), vrs(md, ["z_1", "z_2"])
        y_held = 0.0
        for k in range(20):
            w = math.sin(0.3 * k)
            set_real(fmu, md, w_vr, [w])
            assert get_real(fmu, md, y_vr)[0] == y_held                  # no direct feedthrough of w
            fmu.doStep(currentCommunicationPoint=0.01 * k, communicationStepSize=0.01)
            np.testing.assert_allclose(get_real(fmu, md, y_vr), [x[0] + 0.5 * w], rtol=1e-15, atol=1e-15)
            y_held = get_real(fmu, md, y_vr)[0]
            x = A @ x + np.array([0.0, 2.0 * w])
            np.testing.assert_allclose(get_real(fmu, md, x_vr), x, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("version", [2, 3])
def test_discrete_time_steps_of_other_lengths_process_the_instants_they_span(version):
    """Half steps process the instant at their start only; a step of 3 Ts processes three instants with the
    input held; the sample grid is t_k = t0 + k Ts whatever the importer's steps."""
    path = built("Filter2", version)
    A, B = np.array([[0.9, 0.1], [-0.2, 0.8]]), np.array([0.0, 2.0])
    with instance(path) as (fmu, md, _):
        init(fmu, md)
        w_vr, x_vr = vrs(md, ["w"]), vrs(md, ["z_1", "z_2"])
        set_real(fmu, md, w_vr, [1.0])
        x = np.array([1.0, 0.0])
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.005)     # instant 0
        x = A @ x + B
        np.testing.assert_allclose(get_real(fmu, md, x_vr), x, rtol=1e-15)
        fmu.doStep(currentCommunicationPoint=0.005, communicationStepSize=0.005)   # no instant in [0.005, 0.01)
        np.testing.assert_allclose(get_real(fmu, md, x_vr), x, rtol=1e-15)
        fmu.doStep(currentCommunicationPoint=0.01, communicationStepSize=0.03)     # instants 1, 2, 3
        for _ in range(3):
            x = A @ x + B
        np.testing.assert_allclose(get_real(fmu, md, x_vr), x, rtol=1e-14)


@pytest.mark.parametrize("version", [2, 3])
def test_several_instances_in_one_process_are_independent(version):
    path = built("Pendulum", version)
    with instance(path, name="a") as (a, md, _), instance(path, name="b") as (b, _, _):
        init(a, md)
        init(b, md, setup=lambda f: set_real(f, md, vrs(md, ["phi"]), [-1.0]))
        x_vr = vrs(md, ["phi", "omega"])
        for k in range(50):
            a.doStep(currentCommunicationPoint=0.01 * k, communicationStepSize=0.01)
            b.doStep(currentCommunicationPoint=0.01 * k, communicationStepSize=0.01)
        t = 0.01 * np.arange(51)
        np.testing.assert_allclose(get_real(a, md, x_vr), _pendulum_reference(t)[-1], atol=1e-7)
        np.testing.assert_allclose(get_real(b, md, x_vr), _pendulum_reference(t, x0=(-1.0, 0.0))[-1], atol=1e-7)


@pytest.mark.parametrize("version", [2, 3])
def test_tunable_parameter_and_substeps_change_between_steps(version):
    path = built("Pendulum", version)
    with instance(path) as (fmu, md, _):
        init(fmu, md)
        set_int(fmu, md, vrs(md, ["n_substeps"]), [8])
        set_real(fmu, md, vrs(md, ["damping"]), [2.0])
        for k in range(100):
            fmu.doStep(currentCommunicationPoint=0.01 * k, communicationStepSize=0.01)
        ref = _pendulum_reference(0.01 * np.arange(101), damping=2.0)[-1]
        np.testing.assert_allclose(get_real(fmu, md, vrs(md, ["phi", "omega"])), ref, atol=1e-9)


def test_build_is_cached_by_content_and_copies_to_out_dir(tmp_path):
    first = build_fmu(pendulum_model(), 2)
    assert build_fmu(pendulum_model(), 2) == first            # same content: same cached file
    copy = build_fmu(pendulum_model(), 2, out_dir=tmp_path)
    assert copy == tmp_path / "Pendulum_fmi2.fmu" and copy.read_bytes() == first.read_bytes()
    assert (tmp_path / "Pendulum_fmi2_ref.csv").is_file()
    changed = build_fmu(pendulum_model(solver=SolverDefaults(n_substeps=3)), 2)
    assert changed != first                                      # a different start value is a different FMU


def _fn(n_in=(2, 1, 2), n_out=1):
    x, u, p = (ca.SX.sym(s, n) for s, n in zip("xup", n_in))
    return ca.Function("h", [x, u, p], [ca.SX.zeros(n_out) + ca.sum1(x) if n_in[0] else ca.SX.zeros(n_out)])


@pytest.mark.parametrize("change, message", [
    (dict(name="bad name"), "model name must be an ASCII C identifier"),
    (dict(f=None), "f is required"),
    (dict(g=_fn(n_out=3)), "g output must have 2 elements"),
    (dict(f=_fn(n_in=(3, 1, 2), n_out=2)), "f input 0 (x) must have 2 elements"),
    (dict(state_outputs=("theta",)), "state_outputs entry 'theta' is not a state"),
    (dict(fixed_parameters=("mass",)), "fixed_parameters entry 'mass' is not a parameter"),
    (dict(valid_labels=()), "valid_labels needs 1 labels"),
    (dict(sample_period=0.0), "sample_period must be a finite number > 0"),
    (dict(states=(Signal("phi", "rad", start=5.0, max=3.0), Signal("omega", "rad/s"))),
     "start of phi = 5.0 is outside"),
    (dict(outputs=(Signal("energy", "J"), Signal("phi"))), "offending: ['phi']"),
    (dict(outputs=(Signal("time"), Signal("power"))), "offending: ['time']"),
    (dict(outputs=()), "at least one output"),
    (dict(default_experiment=(0.0, -1.0, 0.1)), "default_experiment"),
])
def test_bad_model_descriptions_are_rejected_by_name(change, message):
    with pytest.raises(ValueError) as err:
        pendulum_model(**change)
    assert message in str(err.value)


@pytest.mark.parametrize("kwargs, message", [
    (dict(name="a b"), "signal name must match"),
    (dict(name="x", unit="m//s"), "signal x: unit 'm//s' is malformed"),
    (dict(name="x", unit=3.0), "signal x: unit must be a string or None, got 3.0"),
    (dict(name="x", min=1.0, max=0.0), "min = 1.0 must be <= max = 0.0"),
    (dict(name="x", start=math.nan), "start must be a number"),
])
def test_bad_signals_are_rejected_by_name(kwargs, message):
    with pytest.raises(ValueError) as err:
        Signal(**kwargs)
    assert message in str(err.value)


@pytest.mark.parametrize("kwargs, message", [
    (dict(method="euler"), "solver method must be one of"),
    (dict(n_substeps=0), "n_substeps must be an int in [1, 100000]"),
    (dict(rel_tol=2.0), "rel_tol must be in (0, 1)"),
])
def test_bad_solver_defaults_are_rejected_by_name(kwargs, message):
    with pytest.raises(ValueError) as err:
        SolverDefaults(**kwargs)
    assert message in str(err.value)


def test_build_rejects_unknown_fmi_version_and_non_models():
    with pytest.raises(ValueError, match="fmi_version must be 2 or 3, got 4"):
        build_fmu(pendulum_model(), 4)
    with pytest.raises(ValueError, match="model must be an FmuModel, got dict"):
        build_fmu({}, 2)


def test_variable_table_is_the_single_source_of_names_and_references():
    model = pendulum_model()
    table = model.variable_table()
    for version in (2, 3):
        md = description(built("Pendulum", version))
        declared = list(table.python_names().items())[(1 if version == 2 else 0):]   # FMI 2: no "time"
        assert [(v.name, v.valueReference) for v in md.modelVariables] == declared
    assert table.vr("time") == 0 and table["der(phi)"].derivative_of == table.vr("phi")
    with pytest.raises(KeyError, match="no variable named 'nope'"):
        table["nope"]
    # the discrete model has no derivatives and no solver parameters
    names = discrete_model().variable_table().names
    assert "der(z_1)" not in names and "n_substeps" not in names


def test_build_without_golden_run_then_with_it(tmp_path, monkeypatch):
    monkeypatch.setenv("PGK_COSIM_CACHE", str(tmp_path / "cache"))
    model = pendulum_model(name="PendulumNoGolden")
    quick = build_fmu(model, 2, golden=False)
    with zipfile.ZipFile(quick) as zf:
        assert "documentation/reference.csv" not in zf.namelist()
    assert validate_fmu(str(quick)) == []
    full = build_fmu(model, 2)                                  # same folder, now with its reference run
    with zipfile.ZipFile(full) as zf:
        assert "documentation/reference.csv" in zf.namelist()
    assert full == quick and (full.parent / "PendulumNoGolden_fmi2_ref.csv").is_file()


def _stiff_model():
    """x' = -k x with k = 5000 1/s: RK4 is unstable for k h > 2.79, so a 2 ms step diverges."""
    x, u, p = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("p", 1)
    return FmuModel(name="Stiff", f=ca.Function("f", [x, u, p], [-p[0] * x + u[0]]),
                    g=ca.Function("g", [x, u, p], [x]), states=(Signal("x", "m", start=1.0),),
                    inputs=(Signal("u", "m/s", min=-10.0, max=10.0),), outputs=(Signal("y", "m"),),
                    parameters=(Signal("k", "1/s", start=5000.0, min=0.0, max=1e6),))


@pytest.mark.parametrize("version", [2, 3])
def test_a_diverging_rk4_step_suggests_substeps_or_the_adaptive_solver(version):
    """The issue's stiff user model at a 2 ms step: the error names both causes and what to try; solver = 2 then
    integrates it (the exact solution decays to 0)."""
    from fmpy.fmi1 import FMICallException

    path = build_fmu(_stiff_model(), version)
    with instance(path, logging_on=True) as (fmu, md, log):
        init(fmu, md)
        with pytest.raises(FMICallException):
            for k in range(1000):
                fmu.doStep(currentCommunicationPoint=0.002 * k, communicationStepSize=0.002)
        text = log.text()
        assert "became non-finite" in text and "raise n_substeps (now 1)" in text
        assert "set solver = 2 (Dormand-Prince with error control)" in text
    with instance(path) as (fmu, md, _):
        init(fmu, md, setup=lambda f: set_int(f, md, vrs(md, ["solver"]), [2]))
        for k in range(100):
            fmu.doStep(currentCommunicationPoint=0.002 * k, communicationStepSize=0.002)
        assert abs(get_real(fmu, md, vrs(md, ["y"]))[0]) < 1e-6


def _input_margin_model():
    """The pendulum whose second validity margin depends on the input: torque <= 5 (its range allows 10)."""
    x, u, p = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("p", 2)
    return pendulum_model(name="PendulumInputMargin",
                          valid=ca.Function("v", [x, u, p], [ca.vertcat(3.0 - ca.fabs(x[0]), 5.0 - u[0])]),
                          valid_labels=("3 - |phi|", "5 - torque"))


def test_the_margins_are_checked_again_only_after_a_variable_they_depend_on_is_set():
    plain, with_input = pendulum_model(), _input_margin_model()
    table = plain.variable_table()
    assert plain.valid_inputs() == [table.vr("phi")]            # not the torque, not the parameters
    assert with_input.valid_inputs() == sorted([table.vr("phi"), table.vr("torque")])


@pytest.mark.parametrize("version", [2, 3])
def test_setting_an_input_that_a_margin_depends_on_is_checked_at_the_next_step(version):
    """SetReal keeps the margins checked only when none of their variables changed: an input-dependent margin
    still stops the step that follows a bad input (and the error names it)."""
    from fmpy.fmi1 import FMICallException

    path = build_fmu(_input_margin_model(), version)
    with instance(path, logging_on=True) as (fmu, md, log):
        init(fmu, md)
        torque = vrs(md, ["torque"])
        set_real(fmu, md, torque, [4.0])
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
        set_real(fmu, md, torque, [6.0])                         # in its range [-10, 10], outside the margin
        with pytest.raises(FMICallException):
            fmu.doStep(currentCommunicationPoint=0.01, communicationStepSize=0.01)
        assert "5 - torque = -1 < 0 (outside the valid domain)" in log.text()


@pytest.mark.parametrize("version", [2, 3])
def test_a_set_call_that_fails_changes_no_variable(version):
    """SetReal / SetInteger check every value before setting any: an Error leaves the instance as it was."""
    from fmpy.fmi1 import FMICallException

    path = built("Pendulum", version)
    with instance(path) as (fmu, md, _):
        init(fmu, md)
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.01)
        names = ["torque", "damping", "energy"]
        before = get_real(fmu, md, vrs(md, names))
        with pytest.raises(FMICallException):
            set_real(fmu, md, vrs(md, ["torque", "damping"]), [1.0, 50.0])   # damping's range is [0, 10]
        assert np.array_equal(get_real(fmu, md, vrs(md, names)), before)     # torque and the outputs unchanged
    with instance(path) as (fmu, md, _):
        init(fmu, md)
        sub = vrs(md, ["n_substeps", "solver"])
        (n0, s0) = (fmu.getInt32 if version == 3 else fmu.getInteger)(sub)
        with pytest.raises(FMICallException):
            set_int(fmu, md, sub, [n0 + 1, 99])
        assert list((fmu.getInt32 if version == 3 else fmu.getInteger)(sub)) == [n0, s0]
