"""State events in the toolkit's own FMUs: a bouncing ball built by fmus, against its analytic bounce times.

Model Exchange offers the indicators to the importer (fmpy's CVode locates the crossings); Co-Simulation
locates them inside doStep. Both are compared with the closed-form trajectory of the ball.
"""

from __future__ import annotations

import dataclasses
from ctypes import c_double

import casadi as ca
import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from _fmu_helpers import BALL, ball_analytic, ball_model, built, description, get_real, init, instance, set_int, vrs
from fmus import FmuModel, Signal, build_fmu
from fmus.model import MAX_EVENTS_PER_STEP
from fmus.reference import event_iteration, simulate

VERSIONS = [2, 3]


def _impacts(t_end):
    return [t for t in ball_analytic([0.0])[2] if t < t_end]


@pytest.mark.parametrize("version", VERSIONS)
def test_ball_declares_its_event_indicator_and_validates(version):
    path = built("BouncingBall", version)
    assert validate_fmu(str(path)) == []
    md = description(path)
    assert md.numberOfEventIndicators == 1
    if version == 3:
        assert [u.variable.name for u in md.eventIndicators] == ["floor_gap"]
        assert [d.name for d in md.eventIndicators[0].dependencies] == ["h"]


def test_reference_run_is_the_analytic_ball():
    """The golden run (solve_ivp with its event search) bounces at the analytic times."""
    t, x, _ = simulate(ball_model())
    h, v, _ = ball_analytic(t)
    np.testing.assert_allclose(x[:, 0], h, rtol=0, atol=1e-9)
    np.testing.assert_allclose(x[:, 1], v, rtol=0, atol=1e-8)
    assert len(_impacts(t[-1])) == 4


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("solver", [1, 2])
@pytest.mark.parametrize("h", [0.01, 0.05, 0.25])
def test_co_simulation_locates_the_bounces_inside_do_step(version, solver, h):
    """Any communication step: the state after each step is the analytic one, so every bounce inside a step
    happened at its analytic time (a bounce late by dt leaves an error of about 2 v dt in h)."""
    path = built("BouncingBall", version)
    n = int(round(2.0 / h))
    with instance(path) as (fmu, md, log):
        init(fmu, md)
        set_int(fmu, md, vrs(md, ["solver"]), [solver])
        x_vr = vrs(md, ["h", "v"])
        got = []
        for k in range(n):
            fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
            got.append(get_real(fmu, md, x_vr))
        assert not log, log.text()
    t = h * np.arange(1, n + 1)
    hh, vv, _ = ball_analytic(t)
    got = np.array(got)
    np.testing.assert_allclose(got[:, 0], hh, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got[:, 1], vv, rtol=0, atol=1e-8)


@pytest.mark.parametrize("version", VERSIONS)
def test_fmpy_co_simulation_matches_the_analytic_ball(version):
    res = fmpy.simulate_fmu(str(built("BouncingBall", version)), fmi_type="CoSimulation", output_interval=0.01,
                            output=["height", "velocity"])
    h, v, _ = ball_analytic(res["time"])
    np.testing.assert_allclose(res["height"], h, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res["velocity"], v, rtol=0, atol=1e-8)


@pytest.mark.parametrize("version", VERSIONS)
def test_fmpy_model_exchange_finds_the_analytic_bounce_times(version):
    """CVode's root finding on GetEventIndicators, the bounce in NewDiscreteStates/UpdateDiscreteStates."""
    res = fmpy.simulate_fmu(str(built("BouncingBall", version)), fmi_type="ModelExchange", output_interval=0.01,
                            output=["height", "velocity"], relative_tolerance=1e-10)
    t = res["time"]
    events = t[1:][np.diff(t) == 0]          # fmpy records the state before and after each event
    impacts = _impacts(2.0)
    assert len(events) == 2 * len(impacts)   # the bounce below the floor, then the ball leaving it upwards
    np.testing.assert_allclose(events[::2], impacts, rtol=0, atol=1e-8)
    np.testing.assert_allclose(events[1::2], impacts, rtol=0, atol=1e-8)
    regular = np.r_[True, np.diff(t) != 0] & np.r_[np.diff(t) != 0, True]
    h, v, _ = ball_analytic(t[regular])
    np.testing.assert_allclose(res["height"][regular], h, rtol=0, atol=1e-6)
    np.testing.assert_allclose(res["velocity"][regular], v, rtol=0, atol=1e-6)


@pytest.mark.parametrize("version", VERSIONS)
def test_model_exchange_event_calls_follow_the_spec(version):
    """GetEventIndicators gives z; a state below the floor makes CompletedIntegratorStep ask for event mode; the
    event iteration reverses v and says so (valuesOfContinuousStatesChanged), a second one changes nothing."""
    with instance(built("BouncingBall", version), kind="me") as (fmu, md, log):
        init(fmu, md)
        update = fmu.newDiscreteStates if version == 2 else fmu.updateDiscreteStates
        info = update()
        assert not info[0] and not info[3]            # settled at the start, nothing changed
        fmu.enterContinuousTimeMode()
        z = (c_double * 1)()
        fmu.getEventIndicators(z, 1)
        assert z[0] == BALL["h0"]
        assert fmu.completedIntegratorStep()[0] is False
        fmu.setContinuousStates((c_double * 2)(-1e-6, -4.0), 2)
        fmu.getEventIndicators(z, 1)
        assert z[0] == -1e-6
        assert fmu.completedIntegratorStep()[0] is True   # sign of z disagrees with its mode
        fmu.enterEventMode()
        need, terminate, _, x_changed, time_defined, _ = update()
        assert (need, terminate, x_changed, time_defined) == (False, False, True, False)
        x = (c_double * 2)()
        fmu.getContinuousStates(x, 2)
        assert list(x) == [-1e-6, pytest.approx(4.0 * BALL["restitution"], rel=1e-15)]
        assert update()[3] is False                       # the fixed point: the reset applies once
        fmu.enterContinuousTimeMode()
        assert fmu.completedIntegratorStep()[0] is False  # below the floor, in the mode of below the floor
        with pytest.raises(FMICallException):
            fmu.getEventIndicators(z, 2)
        assert "GetEventIndicators: nz = 2, expected 1" in log.text()


@pytest.mark.parametrize("version", VERSIONS)
def test_the_modes_are_part_of_the_fmu_state(version):
    """A state saved between two bounces restores the mode too: the rerun from it is identical."""
    path = built("BouncingBall", version)
    with instance(path) as (fmu, md, _):
        init(fmu, md)
        get, set_ = (fmu.getFMUstate, fmu.setFMUstate) if version == 2 else (fmu.getFMUState, fmu.setFMUState)
        ser, deser = ((fmu.serializeFMUstate, fmu.deSerializeFMUstate) if version == 2 else
                      (fmu.serializeFMUState, fmu.deserializeFMUState))
        for k in range(60):                               # past the first bounce (0.45 s)
            fmu.doStep(currentCommunicationPoint=0.01 * k, communicationStepSize=0.01)
        blob = ser(get())
        for k in range(60, 150):
            fmu.doStep(currentCommunicationPoint=0.01 * k, communicationStepSize=0.01)
        first = get_real(fmu, md, vrs(md, ["h", "v"]))
        set_(deser(blob))
        for k in range(60, 150):
            fmu.doStep(currentCommunicationPoint=0.01 * k, communicationStepSize=0.01)
        assert np.array_equal(get_real(fmu, md, vrs(md, ["h", "v"])), first)


def _relay():
    """x' = -1 while x > 0 held at the last event, +1 otherwise: a sliding mode at x = 0 (chattering)."""
    x, u, p, m = ca.SX.sym("x"), ca.SX.sym("u", 0), ca.SX.sym("p", 0), ca.SX.sym("m")
    return FmuModel(name="Relay", f=ca.Function("f", [x, u, p, m], [1 - 2 * m]), g=ca.Function("g", [x, u, p, m], [x]),
                    indicator=ca.Function("z", [x, u, p], [x]), states=(Signal("x", start=0.1),),
                    outputs=(Signal("y"),), event_indicators=(Signal("z_x"),), default_experiment=(0.0, 0.09, 0.01))


@pytest.mark.parametrize("version", VERSIONS)
def test_chattering_is_a_discard_at_the_last_event_not_a_hang(version):
    path = build_fmu(_relay(), version)
    with instance(path) as (fmu, md, log):
        init(fmu, md)
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.05)
        np.testing.assert_allclose(get_real(fmu, md, vrs(md, ["x"])), [0.05], rtol=1e-14)
        with pytest.raises(FMICallException) as err:
            fmu.doStep(currentCommunicationPoint=0.05, communicationStepSize=0.1)
        assert err.value.status == 2                                   # Discard, with the reason
        assert f"more than {MAX_EVENTS_PER_STEP} state events" in log.text()
        if version == 2:
            assert 0.1 <= fmu.getRealStatus(2) < 0.1 + 1e-6             # lastSuccessfulTime: the sliding onset
        assert abs(get_real(fmu, md, vrs(md, ["x"]))[0]) < 1e-9


def test_event_iteration_without_a_fixed_point_is_an_error():
    x, u, p, m = ca.SX.sym("x"), ca.SX.sym("u", 0), ca.SX.sym("p", 0), ca.SX.sym("m")
    flip = dataclasses.replace(_relay(), name="Flip", reset=ca.Function("r", [x, u, p, m], [-x]))  # never settles
    with pytest.raises(RuntimeError, match="did not settle in 100 rounds"):
        event_iteration(flip, [0.3], [], [], [1.0])
    with instance(build_fmu(flip, 2, golden=False)) as (fmu, md, log):
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        with pytest.raises(FMICallException):
            fmu.exitInitializationMode()
        assert "did not settle in 100 rounds" in log.text()


def _three_input_g():
    x = ca.SX.sym("x", 2)
    return ca.Function("g3", [x, ca.SX.sym("u", 0), ca.SX.sym("p", 2)], [x[0]])


@pytest.mark.parametrize("kwargs, message", [
    (dict(event_indicators=(Signal("a"), Signal("b"))), "event_indicators needs 1 Signals"),
    (dict(indicator=None), "event_indicators and reset need an indicator Function"),
    (dict(sample_period=0.1), "state events (indicator) are for continuous-time models"),
    (dict(g=_three_input_g()), "g must map (x, u, p, m) -> (one output)"),
])
def test_bad_event_declarations_are_refused_by_name(kwargs, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        ball_model(**kwargs)


def test_semantics_page_describes_the_events():
    text = " ".join(ball_model().semantics())
    assert "1 event indicators (floor_gap)" in text and "Illinois" in text and str(MAX_EVENTS_PER_STEP) in text
