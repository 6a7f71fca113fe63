"""The PAM2_Plant FMU (fmus/models/pam2.py): validation, CS/ME against the Python model, input range check."""

from __future__ import annotations

import shutil

import fmpy
import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu
from scipy.integrate import solve_ivp

from cosim.identification.prbs import prbs
from fmus.models.pam2 import MODEL_NAME, build_pam2_fmus, pam2_model
from symbolic.pam2 import PAMArm


@pytest.fixture(scope="module")
def arm():
    return PAMArm.default()


@pytest.fixture(scope="module")
def fmus(arm):
    paths = build_pam2_fmus(arm)
    return {2: paths[f"{MODEL_NAME}_fmi2"], 3: paths[f"{MODEL_NAME}_fmi3"]}


class _Instance:
    """A co-simulation instance that is always terminated and freed."""

    def __init__(self, path, version):
        self.md = read_model_description(path)
        self.dir = extract(path)
        cls = FMU2Slave if version == 2 else FMU3Slave
        self.fmu = cls(guid=self.md.guid, unzipDirectory=self.dir,
                       modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="pam")
        self.version = version
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}

    def __enter__(self):
        if self.version == 2:
            self.fmu.instantiate(loggingOn=True)
            self.fmu.setupExperiment(startTime=0.0)
        else:
            self.fmu.instantiate(loggingOn=True)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        return self

    def set(self, name, value):
        if self.version == 2:
            self.fmu.setReal([self.vr[name]], [value])
        else:
            self.fmu.setFloat64([self.vr[name]], [value])

    def get(self, name):
        return (self.fmu.getReal if self.version == 2 else self.fmu.getFloat64)([self.vr[name]])[0]

    def __exit__(self, *exc):
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()
            shutil.rmtree(self.dir, ignore_errors=True)
        return False


@pytest.mark.parametrize("version", [2, 3])
def test_fmu_validates(fmus, version):
    assert validate_fmu(str(fmus[version])) == []


def test_variable_table_declares_the_valve_range(arm):
    table = pam2_model(arm).variable_table()
    for name in ("u_1", "u_2"):
        v = table[name]
        assert (v.causality, v.min, v.max, v.start) == ("input", 0.0, 10.0, 5.0)
    assert table["y_F"].unit == "N" and table["y_1"].unit == "rad"
    assert table["p_1a"].causality == "output"  # pressures are visible sensors


@pytest.mark.parametrize("version", [2, 3])
def test_cosimulation_equals_the_python_model(fmus, arm, version):
    dt = 0.05
    sig = prbs(duration=20.0, dt=dt, seed=3)
    sim = arm.simulate(sig.u, dt, substeps=10)  # the FMU's default: RK4, 10 sub-steps
    inp = np.zeros(len(sig.t), dtype=[("time", float), ("u_1", float), ("u_2", float)])
    inp["time"], inp["u_1"], inp["u_2"] = sig.t, sig.u[:, 0], sig.u[:, 1]
    res = fmpy.simulate_fmu(str(fmus[version]), fmi_type="CoSimulation", start_time=0.0, stop_time=20.0 - dt,
                            step_size=dt, output_interval=dt, input=inp, output=["y_1", "y_2", "y_F", "p_1a"])
    n = len(res)
    assert n == len(sig.t)
    assert np.ptp(sim.y[:, 0]) > 0.1
    for j, name in enumerate(("y_1", "y_2", "y_F", "p_1a")):
        np.testing.assert_allclose(res[name], sim.y[:n, j], rtol=1e-9, atol=1e-9 * np.abs(sim.y[:, j]).max())


@pytest.mark.parametrize("version", [2, 3])
def test_model_exchange_matches_a_tight_reference(fmus, arm, version):
    u = np.array([5.6, 4.5])
    inp = np.array([(0.0, *u), (3.0, *u)], dtype=[("time", float), ("u_1", float), ("u_2", float)])
    res = fmpy.simulate_fmu(str(fmus[version]), fmi_type="ModelExchange", start_time=0.0, stop_time=3.0,
                            output_interval=0.05, input=inp, output=["y_1", "y_2", "y_F"], solver="CVode",
                            relative_tolerance=1e-10)
    ode, p = arm.functions["ode"], arm.parameter_vector
    sol = solve_ivp(lambda _t, s: np.asarray(ode(s, u, p)).ravel(), (0.0, 3.0), arm.rest_state(), method="DOP853",
                    rtol=1e-12, atol=1e-12, t_eval=res["time"])
    assert np.ptp(sol.y[0]) > 0.03
    np.testing.assert_allclose(res["y_1"], sol.y[0], atol=1e-6)
    np.testing.assert_allclose(res["y_2"], sol.y[1], atol=1e-6)


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("bad", [12.0, -0.5, float("nan")])
def test_out_of_range_voltage_is_an_fmi_error_that_names_it(fmus, version, bad, capfd):
    from fmpy.fmi1 import FMICallException

    with _Instance(fmus[version], version) as inst:
        with pytest.raises(FMICallException, match="status 3"):
            inst.set("u_1", bad)
    log = capfd.readouterr().out
    assert "u_1" in log and ("outside its range [0, 10]" in log or "nan" in log.lower())
    # a fresh instance works normally: the error did not break the library
    with _Instance(fmus[version], version) as inst:
        inst.set("u_1", 5.6)
        inst.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.1)
        assert inst.get("p_1a") > PAMArm.default().params.valve["neutral_pressure"]
