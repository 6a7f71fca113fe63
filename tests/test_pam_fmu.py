"""The PAM2_Plant FMU (fmus/models/pam2.py): validation, CS/ME against the Python model, state events, input range.

The exported FMU switches exactly (state events: contact and force sensor, pull-only muscles, the Dahl
|q_dot|); its reference is :func:`fmus.reference.simulate` (solve_ivp with event location). The smooth form
(``events=False``) is the one :class:`symbolic.pam2.PAMArm` simulates, checked against it bit for bit.
"""

from __future__ import annotations

import shutil

import fmpy
import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

import dataclasses

from _fmu_helpers import get_real, init, instance, set_int, set_real, vrs
from cosim.identification.prbs import prbs
from fmus.models.pam2 import MODEL_NAME, build_pam2_fmus, pam2_model
from fmus.reference import simulate
from symbolic.pam2 import PAMArm
from symbolic.pam2.model import INDICATOR_NAMES

STEP = (6.0, 4.5)  # valve 1 above, valve 2 below neutral: the tip reaches the pad at about 0.25 s


@pytest.fixture(scope="module")
def arm():
    return PAMArm.default()


@pytest.fixture(scope="module")
def fmus(arm):
    paths = build_pam2_fmus(arm)
    return {2: paths[f"{MODEL_NAME}_fmi2"], 3: paths[f"{MODEL_NAME}_fmi3"]}


@pytest.fixture(scope="module")
def smooth_fmus(arm):
    paths = build_pam2_fmus(arm, events=False)
    return {2: paths[f"{MODEL_NAME}_fmi2"], 3: paths[f"{MODEL_NAME}_fmi3"]}


def _held(model, u):
    """``model`` with its inputs starting at ``u`` (the reference holds them)."""
    return dataclasses.replace(model, inputs=tuple(dataclasses.replace(s, start=v) for s, v in zip(model.inputs, u)))


@pytest.fixture(scope="module")
def step_reference(arm):
    """The event-located reference of the valve step on the 0.05 s grid up to 1 s, and its state events."""
    events = []
    t, x, y = simulate(_held(pam2_model(arm), STEP), 0.05 * np.arange(21), events=events)
    return t, x, y, events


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
    md = read_model_description(str(fmus[version]))
    assert md.numberOfEventIndicators == len(INDICATOR_NAMES) == 8
    names = {v.name for v in md.modelVariables}
    assert set(INDICATOR_NAMES) <= names


def test_variable_table_declares_the_valve_range(arm):
    table = pam2_model(arm).variable_table()
    for name in ("u_1", "u_2"):
        v = table[name]
        assert (v.causality, v.min, v.max, v.start) == ("input", 0.0, 10.0, 5.0)
    assert table["y_F"].unit == "N" and table["y_1"].unit == "rad"
    assert table["p_1a"].causality == "output"  # pressures are visible sensors


def _prbs_input(duration, dt, seed=3):
    sig = prbs(duration=duration, dt=dt, seed=seed)
    inp = np.zeros(len(sig.t), dtype=[("time", float), ("u_1", float), ("u_2", float)])
    inp["time"], inp["u_1"], inp["u_2"] = sig.t, sig.u[:, 0], sig.u[:, 1]
    return sig, inp


@pytest.mark.parametrize("version", [2, 3])
def test_smooth_export_equals_the_python_model(smooth_fmus, arm, version):
    """events=False: the generated C of the smooth form equals PAMArm.simulate (RK4, 10 sub-steps)."""
    dt = 0.05
    sig, inp = _prbs_input(20.0, dt)
    sim = arm.simulate(sig.u, dt, substeps=10)  # the FMU's default: RK4, 10 sub-steps
    res = fmpy.simulate_fmu(str(smooth_fmus[version]), fmi_type="CoSimulation", start_time=0.0, stop_time=20.0 - dt,
                            step_size=dt, output_interval=dt, input=inp, output=["y_1", "y_2", "y_F", "p_1a"])
    n = len(res)
    assert n == len(sig.t)
    assert np.ptp(sim.y[:, 0]) > 0.1
    assert read_model_description(str(smooth_fmus[version])).numberOfEventIndicators == 0
    for j, name in enumerate(("y_1", "y_2", "y_F", "p_1a")):
        np.testing.assert_allclose(res[name], sim.y[:n, j], rtol=1e-9, atol=1e-9 * np.abs(sim.y[:, j]).max())


@pytest.fixture(scope="module")
def pulses_reference(arm):
    """Valve pulses held over 0.1 s steps that press the tip into the pad and release it twice, and the
    event-located reference of their response."""
    t = 0.1 * np.arange(21)
    u = np.column_stack([np.where((t // 0.5) % 2 == 0, 6.5, 4.0), 5.0 + 0.5 * np.sin(3.0 * t)])
    events = []
    _, _, y = simulate(pam2_model(arm), t, u, events=events)
    return t, u, y, events


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("start, rtol", [({"n_substeps": 100}, 1e-7),                     # RK4 sub-steps of 1 ms
                                         ({"solver": 2, "rel_tol": 1e-10, "abs_tol": 1e-10}, 1e-9)])
def test_cosimulation_with_events_matches_the_event_located_reference(fmus, pulses_reference, version, start, rtol):
    """Contact, muscle and Dahl switches located inside doStep, with inputs that change between steps; the
    error is the integrator's (RK4 converges at 4th order through the events: 20 -> 100 sub-steps, 700x)."""
    t, u, y, events = pulses_reference
    assert {"contact_depth", "rate_1", "rate_2"} <= {name for _, name, _ in events}
    assert sum(name == "contact_depth" and on for _, name, on in events) == 2
    assert y[:, 2].max() > 1.0                                    # the tip presses the pad
    inp = np.zeros(len(t), dtype=[("time", float), ("u_1", float), ("u_2", float)])
    inp["time"], inp["u_1"], inp["u_2"] = t, u[:, 0], u[:, 1]
    res = fmpy.simulate_fmu(str(fmus[version]), fmi_type="CoSimulation", start_time=0.0, stop_time=t[-1],
                            step_size=0.1, output_interval=0.1, input=inp, start_values=start,
                            output=["y_1", "y_2", "y_F"])
    for j, name in enumerate(("y_1", "y_2", "y_F")):
        np.testing.assert_allclose(res[name], y[:, j], rtol=0, atol=rtol * max(1.0, np.abs(y[:, j]).max()),
                                   err_msg=name)


@pytest.mark.parametrize("version", [2, 3])
def test_model_exchange_with_events_matches_the_event_located_reference(fmus, step_reference, version):
    """fmpy's CVode locates the crossings on GetEventIndicators; the event iteration switches the modes."""
    t, _, y, events = step_reference
    inp = np.array([(0.0, *STEP), (t[-1], *STEP)], dtype=[("time", float), ("u_1", float), ("u_2", float)])
    res = fmpy.simulate_fmu(str(fmus[version]), fmi_type="ModelExchange", start_time=0.0, stop_time=t[-1],
                            output_interval=0.05, input=inp, output=["y_1", "y_2", "y_F"], solver="CVode",
                            relative_tolerance=1e-10)
    tt = res["time"]
    event_times = tt[1:][np.diff(tt) == 0]
    for t_event, name, _ in events:                               # every reference event, at its time
        assert np.min(np.abs(event_times - t_event)) < 1e-7, (name, t_event)
    regular = np.r_[True, np.diff(tt) != 0] & np.r_[np.diff(tt) != 0, True]
    assert np.allclose(tt[regular], t)
    for j, name in enumerate(("y_1", "y_2", "y_F")):
        np.testing.assert_allclose(res[name][regular], y[:, j], rtol=0, atol=1e-7 * max(1.0, np.abs(y[:, j]).max()),
                                   err_msg=name)


def _contact_onset(path, H, solver, n_substeps):
    """The contact onset as the FMU locates it inside one doStep: the first grid step after which the force
    sensor reads > 0, then a bisection on the length of a single doStep from the state saved before it."""
    with instance(path) as (fmu, md, _):
        init(fmu, md, setup=lambda f: set_real(f, md, vrs(md, ["u_1", "u_2"]), list(STEP)))
        set_int(fmu, md, vrs(md, ["solver", "n_substeps"]), [solver, n_substeps])
        set_real(fmu, md, vrs(md, ["rel_tol", "abs_tol"]), [1e-11, 1e-11])
        y_f = vrs(md, ["y_F"])
        k, state = 0, None
        while True:
            state = fmu.getFMUstate()
            fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=H)
            if get_real(fmu, md, y_f)[0] > 0.0:
                break
            fmu.freeFMUstate(state)
            k += 1
        lo, hi = 0.0, H
        while hi - lo > 1e-12:
            mid = 0.5 * (lo + hi)
            fmu.setFMUstate(state)
            fmu.doStep(currentCommunicationPoint=k * H, communicationStepSize=mid)
            lo, hi = (lo, mid) if get_real(fmu, md, y_f)[0] > 0.0 else (mid, hi)
        fmu.freeFMUstate(state)
        return k * H + hi


@pytest.mark.parametrize("solver, n_substeps, tol", [(1, 10, 1e-7), (2, 1, 1e-11)])
def test_contact_onset_time_is_independent_of_the_step_size(fmus, step_reference, solver, n_substeps, tol):
    """The onset is located, not sampled: for communication steps of 50, 20 and 10 ms (RK4 sub-steps of 5, 2
    and 1 ms) it is the reference onset to the integrator's accuracy, far below the step size."""
    events = step_reference[3]
    t_on = next(t for t, name, on in events if name == "contact_depth" and on)
    assert 0.2 < t_on < 0.3
    onsets = [_contact_onset(fmus[2], H, solver, n_substeps) for H in (0.05, 0.02, 0.01)]
    np.testing.assert_allclose(onsets, t_on, rtol=0, atol=tol)


def test_the_smooth_model_tends_to_the_event_model_as_its_widths_shrink(arm, step_reference):
    """How the two forms relate (symbolic.pam2.model): the smooth terms are within w ln 2, f_eps / 2 and v_eps
    of the exact ones, so the trajectories differ in proportion to the smoothing widths."""
    t, x_event, y_event, _ = step_reference
    widths = ("muscle_force_smoothing", "joints_velocity_smoothing", "contact_smoothing")
    gaps = []
    for scale in (1.0, 0.01):
        smooth = _held(pam2_model(arm, events=False), STEP)
        params = tuple(dataclasses.replace(s, start=s.start * scale) if s.name in widths else s
                       for s in smooth.parameters)
        _, x, y = simulate(dataclasses.replace(smooth, parameters=params), t)
        gaps.append((np.abs(x[:, :2] - x_event[:, :2]).max(), np.abs(y[:, 2] - y_event[:, 2]).max()))
    (q_1, f_1), (q_2, f_2) = gaps
    assert q_1 < 1e-3 and f_1 < 1e-2                              # small already at the shipped widths
    assert 50 < q_1 / q_2 < 200 and 50 < f_1 / f_2 < 2000          # and linear in them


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
