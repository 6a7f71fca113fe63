"""FMI call orders the standard allows, rollback, serialization, directional derivatives and bad input."""

from __future__ import annotations

import math
from ctypes import c_double

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from _fmu_helpers import built, get_real, init, instance, set_int, set_real, vrs

VERSIONS = [2, 3]


def _step(fmu, t, h):
    fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)


def _run(fmu, md, n=20, h=0.01, t0=0.0):
    for k in range(n):
        _step(fmu, t0 + k * h, h)
    return get_real(fmu, md, vrs(md, ["phi", "omega", "energy", "power"]))


@pytest.mark.parametrize("version", VERSIONS)
def test_reset_then_initialize_again_reproduces_the_run(version):
    with instance(built("Pendulum", version)) as (fmu, md, _):
        init(fmu, md)
        set_real(fmu, md, vrs(md, ["torque"]), [0.3])
        first = _run(fmu, md)
        fmu.reset()
        init(fmu, md)
        set_real(fmu, md, vrs(md, ["torque"]), [0.3])
        assert np.array_equal(_run(fmu, md), first)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("solver", [1, 2])
def test_get_state_step_set_state_repeat_step_is_identical(version, solver):
    with instance(built("Pendulum", version)) as (fmu, md, _):
        init(fmu, md, setup=lambda f: set_int(f, md, vrs(md, ["solver"]), [solver]))
        _run(fmu, md, n=5)
        state = fmu.getFMUState() if version == 3 else fmu.getFMUstate()
        a = _run(fmu, md, n=7, t0=0.05)
        (fmu.setFMUState if version == 3 else fmu.setFMUstate)(state)
        b = _run(fmu, md, n=7, t0=0.05)
        assert np.array_equal(a, b)
        (fmu.freeFMUState if version == 3 else fmu.freeFMUstate)(state)


@pytest.mark.parametrize("version", VERSIONS)
def test_serialized_state_restores_in_a_second_instance(version):
    path = built("Pendulum", version)
    with instance(path, name="a") as (a, md, _), instance(path, name="b") as (b, _, log_b):
        init(a, md)
        init(b, md)
        set_real(a, md, vrs(md, ["torque"]), [-0.7])
        _run(a, md, n=9)
        get, ser, deser, free = ((a.getFMUState, a.serializeFMUState, b.deserializeFMUState, a.freeFMUState)
                                 if version == 3 else
                                 (a.getFMUstate, a.serializeFMUstate, b.deSerializeFMUstate, a.freeFMUstate))
        state = get()
        blob = ser(state)
        free(state)
        state_b = deser(blob)
        (b.setFMUState if version == 3 else b.setFMUstate)(state_b)
        assert np.array_equal(_run(a, md, n=4, t0=0.09), _run(b, md, n=4, t0=0.09))
        # bytes of another size are refused with a logged reason, not a crash
        with pytest.raises(FMICallException):
            deser(blob[:-3])
        assert "expected" in log_b.text()


@pytest.mark.parametrize("version", VERSIONS)
def test_terminate_and_free_after_an_error_then_reset_makes_it_usable(version):
    with instance(built("Pendulum", version)) as (fmu, md, log):
        init(fmu, md)
        with pytest.raises(FMICallException) as err:
            set_real(fmu, md, vrs(md, ["torque"]), [math.nan])
        assert err.value.status == 3
        assert "torque = nan is not finite" in log.text()
        with pytest.raises(FMICallException):        # Error state: stepping is refused
            _step(fmu, 0.0, 0.01)
        assert "must not be called in Error" in log.text()
        fmu.reset()
        init(fmu, md)
        set_real(fmu, md, vrs(md, ["torque"]), [0.3])
        assert np.all(np.isfinite(_run(fmu, md, n=3)))
        fmu.terminate()
    # a fresh instance can terminate straight after an error too (the context manager frees it)
    with instance(built("Pendulum", version)) as (fmu, md, log):
        init(fmu, md)
        with pytest.raises(FMICallException):
            set_real(fmu, md, vrs(md, ["damping"]), [math.inf])
        fmu.terminate()


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name, value, message", [
    ("damping", -1.0, "damping = -1 is outside its range [0, 10]"),
    ("torque", 11.0, "torque = 11 is outside its range [-10, 10]"),
    ("torque", -math.inf, "torque = -inf is not finite"),
])
def test_bad_values_are_errors_naming_the_variable(version, name, value, message):
    with instance(built("Pendulum", version)) as (fmu, md, log):
        init(fmu, md)
        with pytest.raises(FMICallException) as err:
            set_real(fmu, md, vrs(md, [name]), [value])
        assert err.value.status == 3
        assert message in log.text()
        assert all(cat == "logStatusError" for _, cat, _ in log)


@pytest.mark.parametrize("version", VERSIONS)
def test_calls_in_the_wrong_state_are_errors(version):
    path = built("Pendulum", version)
    with instance(path) as (fmu, md, log):
        with pytest.raises(FMICallException):
            _step(fmu, 0.0, 0.01)                       # before initialization
        assert "DoStep must not be called in Instantiated" in log.text()
    with instance(path) as (fmu, md, log):
        init(fmu, md)
        with pytest.raises(FMICallException):
            set_real(fmu, md, vrs(md, ["g_over_l"]), [1.0])   # fixed parameter after initialization
        assert "g_over_l (fixed parameter) cannot be set in Step Mode" in log.text()
    with instance(path) as (fmu, md, log):
        init(fmu, md)
        with pytest.raises(FMICallException):
            set_real(fmu, md, vrs(md, ["energy"]), [1.0])     # an output
        assert "energy (output) cannot be set" in log.text()
    with instance(path) as (fmu, md, log):
        init(fmu, md)
        with pytest.raises(FMICallException):
            _step(fmu, 0.5, 0.01)                             # not the FMU's time
        assert "differs from the FMU time" in log.text()
    with instance(path) as (fmu, md, log):
        init(fmu, md)
        with pytest.raises(FMICallException):
            fmu.enterInitializationMode() if version == 2 else fmu.enterInitializationMode(startTime=0.0)
        assert "EnterInitializationMode must not be called in Step Mode" in log.text()


@pytest.mark.parametrize("version", VERSIONS)
def test_invalid_state_is_an_error_naming_the_margin(version):
    with instance(built("Pendulum", version)) as (fmu, md, log):
        init(fmu, md, setup=lambda f: set_real(f, md, vrs(md, ["phi", "omega"]), [2.9, 8.0]))
        with pytest.raises(FMICallException):
            for k in range(100):
                _step(fmu, 0.01 * k, 0.01)
        text = log.text()
        assert "Pendulum: pendulum beyond its stops: 3 - |phi| = -" in text and "phi = " in text


@pytest.mark.parametrize("version", VERSIONS)
def test_dopri5_that_cannot_meet_its_tolerance_discards_with_a_reason(version):
    with instance(built("Pendulum", version)) as (fmu, md, log):
        def setup(f):
            set_int(f, md, vrs(md, ["solver", "max_steps"]), [2, 20])
            set_real(f, md, vrs(md, ["rel_tol", "abs_tol"]), [1e-14, 1e-300])
        init(fmu, md, setup=setup)
        x0 = get_real(fmu, md, vrs(md, ["phi", "omega"]))
        with pytest.raises(FMICallException) as err:
            _step(fmu, 0.0, 0.5)
        assert err.value.status == 2                         # Discard, not Error
        assert "DOPRI5 cannot meet rel_tol = 1e-14" in log.text() and "max_steps" in log.text()
        assert log[-1][1] == "logStatusDiscard"
        if version == 2:
            t_ok = fmu.getRealStatus(2)                       # fmi2LastSuccessfulTime
        else:
            t_ok = get_real(fmu, md, [0])[0]
        assert 0.0 < t_ok < 0.5
        # the state is the last accepted one: consistent with an exact solution up to t_ok
        from test_fmu_generic import _pendulum_reference
        ref = _pendulum_reference(np.array([0.0, t_ok]), x0=tuple(x0))[-1]
        np.testing.assert_allclose(get_real(fmu, md, vrs(md, ["phi", "omega"])), ref, atol=1e-9)


def test_fmi3_dopri5_discards_without_early_return_even_when_the_importer_allows_it():
    # mightReturnEarlyFromDoStep = false: early return is for events only; a solver failure is a Discard
    # at lastSuccessfulTime (a master retrying from an early-return time could loop forever)
    with instance(built("Pendulum", 3), earlyReturnAllowed=True) as (fmu, md, log):
        def setup(f):
            set_int(f, md, vrs(md, ["solver", "max_steps"]), [2, 20])
            set_real(f, md, vrs(md, ["rel_tol", "abs_tol"]), [1e-14, 1e-300])
        init(fmu, md, setup=setup)
        with pytest.raises(FMICallException) as err:
            fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.5)
        assert err.value.status == 2
        t_ok = get_real(fmu, md, [0])[0]
        assert 0.0 < t_ok < 0.5
        assert "DOPRI5 cannot meet" in log.text()
        # the master continues from lastSuccessfulTime with a larger step budget
        set_int(fmu, md, vrs(md, ["max_steps"]), [100000])
        event, terminate, early, t_end = fmu.doStep(currentCommunicationPoint=t_ok, communicationStepSize=0.5 - t_ok)
        assert not early and t_end == pytest.approx(0.5)


@pytest.mark.parametrize("version", VERSIONS)
def test_directional_derivatives_match_finite_differences(version):
    path = built("Pendulum", version)
    with instance(path, kind="me") as (fmu, md, _):
        init(fmu, md)
        fmu.enterContinuousTimeMode()
        x = np.array([0.4, -0.3])
        fmu.setContinuousStates((c_double * 2)(*x), 2)
        unknowns = vrs(md, ["der(phi)", "der(omega)", "energy", "power", "phi"])
        for known, seed in (("phi", 1.0), ("omega", 1.0), ("torque", 1.0)):
            kvr = vrs(md, [known])
            dd = np.array(fmu.getDirectionalDerivative(unknowns, kvr, [seed]))

            def outputs(delta):
                xs = x.copy()
                u = 0.0
                if known == "phi":
                    xs[0] += delta
                elif known == "omega":
                    xs[1] += delta
                else:
                    u = delta
                phi, om = xs
                return np.array([om, -9.81 * math.sin(phi) - 0.1 * om + u,
                                 9.81 * (1 - math.cos(phi)) + 0.5 * om ** 2, u * om, phi])

            fd = (outputs(1e-6) - outputs(-1e-6)) / 2e-6
            np.testing.assert_allclose(dd, fd, rtol=1e-7, atol=1e-8, err_msg=known)


@pytest.mark.parametrize("version", VERSIONS)
def test_model_exchange_derivatives_are_the_model_equations(version):
    with instance(built("Pendulum", version), kind="me") as (fmu, md, log):
        init(fmu, md)
        fmu.enterContinuousTimeMode()
        fmu.setTime(0.25)
        fmu.setContinuousStates((c_double * 2)(1.0, 2.0), 2)
        buf = (c_double * 2)()
        fmu.getDerivatives(buf, 2) if version == 2 else fmu.getContinuousStateDerivatives(buf, 2)
        dx = np.array(buf[:])
        np.testing.assert_allclose(dx, [2.0, -9.81 * math.sin(1.0) - 0.2], rtol=1e-15)
        with pytest.raises(FMICallException):
            fmu.setContinuousStates((c_double * 2)(math.nan, 0.0), 2)
        assert "state phi = nan is not finite" in log.text()


@pytest.mark.parametrize("version", VERSIONS)
def test_logging_is_filtered_by_category(version):
    path = built("Pendulum", version)
    with instance(path) as (fmu, md, log):
        init(fmu, md)
        _run(fmu, md, n=2)
        assert not any(cat == "logCalls" for _, cat, _ in log)            # call tracing is opt-in
        fmu.setDebugLogging(True, ["logCalls"])
        _run(fmu, md, n=2, t0=0.02)
        assert [m for _, cat, m in log if cat == "logCalls"].count("DoStep") == 2
        fmu.setDebugLogging(False, ["logStatusError"])                    # errors switched off
        with pytest.raises(FMICallException):
            set_real(fmu, md, vrs(md, ["torque"]), [math.nan])
        assert not any(cat == "logStatusError" for _, cat, _ in log)
    with instance(path) as (fmu, md, log):
        with pytest.raises(FMICallException):
            fmu.setDebugLogging(True, ["logEverything"])
        assert 'unknown log category "logEverything"' in log.text()
