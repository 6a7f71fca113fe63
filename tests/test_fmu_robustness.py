"""Robustness of the FMI glue against corrupt states, odd call orders and NULL arguments (review of issue 3)."""

from __future__ import annotations

import ctypes
import math
import struct
import subprocess
import zipfile
import zlib
from ctypes import byref, c_double, c_int, c_void_p

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from _fmu_helpers import built, get_real, init, instance, set_int, set_real, vrs

VERSIONS = [2, 3]
HEADER = 88  # magic[8] + version (uint32) + checksum (uint32, CRC-32 of the snapshot) + token[64] + size (uint64)


def _api(fmu, version):
    """(get, set, free, serialize, deserialize) FMU-state methods of an fmpy instance."""
    if version == 3:
        return fmu.getFMUState, fmu.setFMUState, fmu.freeFMUState, fmu.serializeFMUState, fmu.deserializeFMUState
    return fmu.getFMUstate, fmu.setFMUstate, fmu.freeFMUstate, fmu.serializeFMUstate, fmu.deSerializeFMUstate


def _layout(md):
    """Byte offsets of the fields of a serialized state (the ``Snapshot`` struct of fmu_core.h after the header):
    the doubles ``r``, ``m``, the four scalars, then the ints."""
    reals = [v.valueReference for v in md.modelVariables if v.type in ("Real", "Float64")]
    ints = [v for v in md.modelVariables if v.type in ("Integer", "Int32")]
    n_real = max(reals) + 1
    m = HEADER + 8 * n_real
    start = m + 8 * max(md.numberOfEventIndicators, 1)
    i0 = start + 32
    mode = i0 + 4 * max(len(ints), 1)
    end = mode + 20
    return dict(
        r=HEADER, m=m, i=i0, ints={v.name: i0 + 4 * (v.valueReference - n_real) for v in ints},
        start_time=start, last_successful_time=start + 8, h_next=start + 16, sample_index=start + 24,
        mode=mode, outputs_valid=mode + 4, derivatives_valid=mode + 8, validity_checked=mode + 12,
        indicators_valid=mode + 16, size=(end + 7) // 8 * 8)


def _with_checksum(blob: bytes) -> bytes:
    """The serialized state with its CRC-32 recomputed, as a writer that knows the format would."""
    b = bytearray(blob)
    struct.pack_into("I", b, 12, zlib.crc32(bytes(b[HEADER:])))
    return bytes(b)


def _steps(fmu, t0, h, n):
    for k in range(n):
        fmu.doStep(currentCommunicationPoint=t0 + k * h, communicationStepSize=h)


PENDULUM_OUT = ["phi", "omega", "energy", "power"]


# -- 1. corrupt serialized states are refused -------------------------------------------------------

def _corrupt(md, blob, field, value):
    lay = _layout(md)
    assert lay["size"] == len(blob)             # the layout assumption itself is checked
    b = bytearray(blob)
    table = {v.name: v.valueReference for v in md.modelVariables}
    if field in lay["ints"]:
        struct.pack_into("i", b, lay["ints"][field], value)
    elif field in table:                          # a Float64 variable
        struct.pack_into("d", b, HEADER + 8 * table[field], value)
    elif field in ("start_time", "last_successful_time", "h_next"):
        struct.pack_into("d", b, lay[field], value)
    elif field == "sample_index":
        struct.pack_into("q", b, lay[field], value)
    else:
        struct.pack_into("i", b, lay[field], value)
    return _with_checksum(bytes(b))


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("field, value, message", [
    ("mode", 1000, "mode = 1000"),
    ("mode", -1, "mode = -1"),
    ("mode", 40, "mode = 40"),
    ("mode", 3, "mode = 3 (Event Mode) is not a Co-Simulation mode"),
    ("mode", 6, "mode = 6 (Error)"),
    ("outputs_valid", 2, "outputs_valid = 2"),
    ("validity_checked", -5, "validity_checked = -5"),
    ("n_substeps", 0, "n_substeps = 0 is outside its range"),
    ("solver", 9, "solver = 9 is outside its range"),
    ("phi", math.nan, "phi = nan is not finite"),
    ("torque", math.inf, "torque = inf is not finite"),
    ("h_next", -1.0, "h_next = -1"),
    ("h_next", math.inf, "h_next = inf"),
    ("last_successful_time", math.nan, "last_successful_time = nan"),
    ("sample_index", -3, "sample_index = -3"),
    ("rel_tol", -1.58, "variable rel_tol = -1.58"),                       # parameters and states: in range
    ("damping", -0.5, "variable damping = -0.5 is outside its range [0, 10]"),
    ("g_over_l", 1e9, "variable g_over_l = 1000000000 is outside its range [0, 100]"),
    ("phi", 5.0, "variable phi = 5 is outside its range [-3, 3]"),
    ("torque", -11.0, "variable torque = -11 is outside its range [-10, 10]"),
])
def test_corrupt_serialized_state_is_refused_with_the_field_named(version, field, value, message):
    with instance(built("Pendulum", version)) as (fmu, md, log):
        init(fmu, md)
        get, set_, free, ser, deser = _api(fmu, version)
        state = get()
        blob = ser(state)
        free(state)
        with pytest.raises(FMICallException) as err:
            deser(_corrupt(md, blob, field, value))
        assert err.value.status == 3
        assert message in log.text(), log.text()
    with instance(built("Pendulum", version)) as (fmu, md, log):   # the uncorrupted bytes still restore
        init(fmu, md)
        get, set_, free, ser, deser = _api(fmu, version)
        before = get_real(fmu, md, vrs(md, PENDULUM_OUT))
        state = get()
        blob = ser(state)
        _steps(fmu, 0.0, 0.01, 5)
        restored = deser(blob)
        set_(restored)
        assert np.array_equal(get_real(fmu, md, vrs(md, PENDULUM_OUT)), before)
        free(state)
        free(restored)


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("change, message", [
    (lambda b: struct.pack_into("d", b, HEADER + 8, 0.75), "checksum mismatch"),          # phi, checksum kept
    (lambda b: struct.pack_into("I", b, 8, 1), "state format version 1, this FMU reads version 2"),
    (lambda b: b.__setitem__(slice(0, 8), b"FMUSTAX\0"), "not a serialized FMU state"),
])
def test_serialized_state_carries_a_version_and_a_checksum(version, change, message):
    with instance(built("Pendulum", version)) as (fmu, md, log):
        init(fmu, md)
        get, _, free, ser, deser = _api(fmu, version)
        state = get()
        blob = bytearray(ser(state))
        free(state)
        assert struct.unpack_from("I", blob, 8)[0] == 2                          # the format version
        assert struct.unpack_from("I", blob, 12)[0] == zlib.crc32(bytes(blob[HEADER:]))
        change(blob)
        with pytest.raises(FMICallException):
            deser(bytes(blob))
        assert message in log.text(), log.text()


@pytest.mark.parametrize("version", VERSIONS)
def test_a_model_exchange_state_is_refused_by_a_co_simulation_instance(version):
    path = built("Pendulum", version)
    with instance(path, kind="me", name="me") as (me, md, _), instance(path, name="cs") as (cs, _, log):
        init(me, md)
        me.enterContinuousTimeMode()
        get, _, free, ser, _ = _api(me, version)
        state = get()
        blob = ser(state)
        free(state)
        init(cs, md)
        with pytest.raises(FMICallException):
            _api(cs, version)[4](blob)
        assert "Continuous-Time Mode) is not a Co-Simulation mode" in log.text()


# -- 2. SetFMUstate after an Error restores a consistent instance -----------------------------------

@pytest.mark.parametrize("version", VERSIONS)
def test_set_state_after_an_error_restores_a_usable_instance(version):
    path = built("Pendulum", version)
    with instance(path, name="ref") as (ref, md, _):
        init(ref, md)
        _steps(ref, 0.0, 0.01, 10)
        expected = get_real(ref, md, vrs(md, PENDULUM_OUT))
    with instance(path) as (fmu, md, log):
        init(fmu, md)
        get, set_, free, _, _ = _api(fmu, version)
        state = get()
        # a partially applied SetReal: torque is written, then damping is refused
        with pytest.raises(FMICallException):
            set_real(fmu, md, vrs(md, ["torque", "damping"]), [0.7, -1.0])
        set_(state)                                      # allowed after Error (FMI 2.0 and 3.0)
        assert get_real(fmu, md, vrs(md, ["torque"]))[0] == 0.0
        _steps(fmu, 0.0, 0.01, 10)
        assert np.array_equal(get_real(fmu, md, vrs(md, PENDULUM_OUT)), expected)
        # GetFMUstate stays refused in Error
        with pytest.raises(FMICallException):
            set_real(fmu, md, vrs(md, ["torque"]), [math.nan])
        with pytest.raises(FMICallException):
            get()
        assert "GetFMUState must not be called in Error" in log.text()
        free(state)


@pytest.mark.parametrize("version", VERSIONS)
def test_set_state_after_a_failed_rk4_step_is_identical_to_a_fresh_run(version):
    path = built("Pendulum", version)
    with instance(path, name="ref") as (ref, md, _):
        init(ref, md, setup=lambda f: set_real(f, md, vrs(md, ["phi", "omega"]), [2.9, 8.0]))
        _steps(ref, 0.0, 0.001, 3)
        expected = get_real(ref, md, vrs(md, PENDULUM_OUT))
    with instance(path) as (fmu, md, log):
        init(fmu, md, setup=lambda f: set_real(f, md, vrs(md, ["phi", "omega"]), [2.9, 8.0]))
        get, set_, free, _, _ = _api(fmu, version)
        state = get()
        with pytest.raises(FMICallException):
            fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.5)   # leaves the stops
        assert "pendulum beyond its stops" in log.text()
        set_(state)
        _steps(fmu, 0.0, 0.001, 3)
        assert np.array_equal(get_real(fmu, md, vrs(md, PENDULUM_OUT)), expected)
        free(state)


# -- 3. outputs after Terminate ----------------------------------------------------------------------

@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("kind", ["cs", "me"])
def test_outputs_read_after_terminate_belong_to_the_final_state(version, kind):
    with instance(built("Pendulum", version), kind=kind) as (fmu, md, _):
        init(fmu, md)
        set_real(fmu, md, vrs(md, ["torque"]), [0.4])
        if kind == "cs":
            _steps(fmu, 0.0, 0.01, 50)
        else:
            fmu.enterContinuousTimeMode()
            fmu.setContinuousStates((c_double * 2)(1.2, -0.8), 2)
        fmu.terminate()
        phi, omega, energy, power, d_omega = get_real(fmu, md, vrs(md, [*PENDULUM_OUT, "der(omega)"]))
        assert energy == pytest.approx(9.81 * (1 - math.cos(phi)) + 0.5 * omega ** 2, rel=1e-14)
        assert power == pytest.approx(0.4 * omega, rel=1e-14)
        assert d_omega == pytest.approx(-9.81 * math.sin(phi) - 0.1 * omega + 0.4, rel=1e-13)


@pytest.mark.parametrize("version", VERSIONS)
def test_terminate_at_an_out_of_domain_model_exchange_state_warns_and_terminates(version):
    with instance(built("Pendulum", version), kind="me") as (fmu, md, log):
        init(fmu, md)
        fmu.enterContinuousTimeMode()
        fmu.setContinuousStates((c_double * 2)(3.5, 0.0), 2)
        status = fmu.dll[f"fmi{version}Terminate"](c_void_p(fmu.component))
        assert status == 1                                        # Warning: terminated, outputs not refreshed
        assert "cannot be evaluated at the final state" in log.text()
        with pytest.raises(FMICallException):
            set_real(fmu, md, vrs(md, ["torque"]), [0.1])
        assert "SetReal must not be called in Terminated" in log.text()
    with instance(built("Pendulum", version), kind="me") as (fmu, md, log):
        init(fmu, md)
        fmu.enterContinuousTimeMode()
        fmu.setContinuousStates((c_double * 2)(3.5, 0.0), 2)
        assert fmu.dll[f"fmi{version}Terminate"](c_void_p(fmu.component)) == 1
        with pytest.raises(FMICallException):                     # a stale output is never returned as OK
            get_real(fmu, md, vrs(md, ["energy"]))
        assert "energy (output) is not available" in log.text()


# -- 4. FMI 3 solver failure: Discard, no early return ------------------------------------------------

def test_fmi3_solver_failure_is_a_discard_without_early_return():
    path = built("Pendulum", 3)
    with zipfile.ZipFile(path) as z:
        xml = z.read("modelDescription.xml").decode()
    assert 'mightReturnEarlyFromDoStep="false"' in xml
    with instance(path, earlyReturnAllowed=True) as (fmu, md, log):
        def setup(f):
            set_int(f, md, vrs(md, ["solver", "max_steps"]), [2, 20])
            set_real(f, md, vrs(md, ["rel_tol", "abs_tol"]), [1e-14, 1e-300])
        init(fmu, md, setup=setup)
        ev, term, early, t_ok = ctypes.c_bool(), ctypes.c_bool(True), ctypes.c_bool(True), c_double()
        status = fmu.dll.fmi3DoStep(c_void_p(fmu.component), c_double(0.0), c_double(0.5), ctypes.c_bool(True),
                                    byref(ev), byref(term), byref(early), byref(t_ok))
        assert status == 2                                    # fmi3Discard
        assert early.value is False and term.value is False
        assert 0.0 < t_ok.value < 0.5 and get_real(fmu, md, [0])[0] == t_ok.value
        assert "DOPRI5 cannot meet" in log.text()


# -- 5. FMI 2 status queries of unsupported kinds -----------------------------------------------------

def test_fmi2_unsupported_status_kinds_are_discards_that_keep_the_mode():
    with instance(built("Pendulum", 2)) as (fmu, md, log):
        init(fmu, md)
        comp = c_void_p(fmu.component)
        i, r, b, s, st = c_int(), c_double(), c_int(), ctypes.c_char_p(), c_int()
        assert fmu.dll.fmi2GetIntegerStatus(comp, 0, byref(i)) == 2
        assert fmu.dll.fmi2GetStringStatus(comp, 3, byref(s)) == 2
        assert fmu.dll.fmi2GetRealStatus(comp, 0, byref(r)) == 2
        assert fmu.dll.fmi2GetBooleanStatus(comp, 0, byref(b)) == 2
        assert fmu.dll.fmi2GetStatus(comp, 2, byref(st)) == 2
        assert "fmi2GetIntegerStatus: status kind 0 is not available" in log.text()
        assert all(cat == "logStatusDiscard" for _, cat, _ in log)
        _steps(fmu, 0.0, 0.01, 2)                               # mode unchanged: still stepping
        assert fmu.dll.fmi2GetRealStatus(comp, 2, byref(r)) == 0 and r.value == pytest.approx(0.02)
        assert fmu.dll.fmi2GetStatus(comp, 0, byref(st)) == 0 and st.value == 0
        assert fmu.dll.fmi2GetRealStatus(comp, 2, None) == 3      # NULL pointer stays an Error
        assert "NULL" in log.text()


# -- 6. DOPRI5 final clipped step ----------------------------------------------------------------------

@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("t0, H", [(0.0, 1e-15), (1000.0, 1e-12), (0.0, 1e-300)])
def test_dopri5_tiny_communication_steps_succeed(version, t0, H):
    with instance(built("Pendulum", version)) as (fmu, md, log):
        init(fmu, md, start_time=t0, setup=lambda f: set_int(f, md, vrs(md, ["solver"]), [2]))
        x0 = get_real(fmu, md, vrs(md, ["phi", "omega"]))
        fmu.doStep(currentCommunicationPoint=t0, communicationStepSize=H)
        assert get_real(fmu, md, [0])[0] == t0 + H
        np.testing.assert_allclose(get_real(fmu, md, vrs(md, ["phi", "omega"])), x0, atol=1e-9)
        assert "DOPRI5" not in log.text()


# -- 7. Model Exchange: an out-of-domain trial state is a Discard --------------------------------------

@pytest.mark.parametrize("version", VERSIONS)
def test_model_exchange_out_of_domain_state_is_a_discard_and_recoverable(version):
    with instance(built("Pendulum", version), kind="me") as (fmu, md, log):
        init(fmu, md)
        fmu.enterContinuousTimeMode()
        buf = (c_double * 2)()
        get_der = fmu.getDerivatives if version == 2 else fmu.getContinuousStateDerivatives
        fmu.setContinuousStates((c_double * 2)(3.5, 0.0), 2)
        with pytest.raises(FMICallException) as err:
            get_der(buf, 2)
        assert err.value.status == 2
        assert "pendulum beyond its stops: 3 - |phi| = -0.5" in log.text()
        assert log[-1][1] == "logStatusDiscard"
        with pytest.raises(FMICallException) as err:
            fmu.completedIntegratorStep()
        assert err.value.status == 2
        # the integrator retries with a smaller step: the instance is not in Error
        fmu.setContinuousStates((c_double * 2)(1.0, 2.0), 2)
        get_der(buf, 2)
        np.testing.assert_allclose(buf[:], [2.0, -9.81 * math.sin(1.0) - 0.2], rtol=1e-15)
        fmu.completedIntegratorStep()


# -- 8. FMU states are owned by their instance ---------------------------------------------------------

@pytest.mark.parametrize("version", VERSIONS)
def test_a_state_of_another_instance_is_refused(version):
    path = built("Pendulum", version)
    with instance(path, name="a") as (a, md, _), instance(path, name="b") as (b, _, log_b):
        init(a, md)
        init(b, md)
        state = _api(a, version)[0]()
        with pytest.raises(FMICallException):
            _api(b, version)[1](state)
        assert "not allocated by this instance" in log_b.text()
        _api(a, version)[2](state)
    with instance(path, name="c") as (c, md, log_c):
        init(c, md)
        get, set_, free, _, _ = _api(c, version)
        state = get()
        stale = type(state)(state.value)                # the importer kept a copy of the pointer
        free(state)
        with pytest.raises(FMICallException):          # a freed state is no longer this instance's
            set_(stale)
        assert "not allocated by this instance" in log_c.text()


# -- 9. NULL arrays with n > 0 -------------------------------------------------------------------------

@pytest.mark.parametrize("version", VERSIONS)
def test_null_arrays_with_nonzero_length_are_errors(version):
    p = "fmi2" if version == 2 else "fmi3"
    calls = [
        ("GetDirectionalDerivative", lambda d, c: getattr(d, f"{p}GetDirectionalDerivative")(
            c, None, 2, None, 1, None, *([None] if version == 2 else [1, None, 2]))),
        ("SetContinuousStates", lambda d, c: getattr(d, f"{p}SetContinuousStates")(c, None, 2)),
        ("GetContinuousStates", lambda d, c: getattr(d, f"{p}GetContinuousStates")(c, None, 2)),
        ("GetDerivatives", lambda d, c: getattr(
            d, f"{p}GetDerivatives" if version == 2 else f"{p}GetContinuousStateDerivatives")(c, None, 2)),
        ("GetNominalsOfContinuousStates", lambda d, c: getattr(d, f"{p}GetNominalsOfContinuousStates")(c, None, 2)),
        ("SetDebugLogging", lambda d, c: getattr(d, f"{p}SetDebugLogging")(c, 1, 3, None)),
    ]
    for name, call in calls:
        with instance(built("Pendulum", version), kind="me") as (fmu, md, log):
            init(fmu, md)
            fmu.enterContinuousTimeMode()
            assert call(fmu.dll, c_void_p(fmu.component)) == 3, name
            assert "NULL" in log.text() and name in log.text(), (name, log.text())


@pytest.mark.parametrize("version", VERSIONS)
def test_directional_derivative_at_an_invalid_state_is_not_ok(version):
    with instance(built("Pendulum", version), kind="me") as (fmu, md, log):
        init(fmu, md)
        fmu.enterContinuousTimeMode()
        fmu.setContinuousStates((c_double * 2)(3.5, 0.0), 2)
        with pytest.raises(FMICallException):
            fmu.getDirectionalDerivative(vrs(md, ["der(omega)"]), vrs(md, ["phi"]), [1.0])
        assert "pendulum beyond its stops" in log.text()


# -- 10. generated tables do not clash with <limits.h> ---------------------------------------------------

def test_generated_c_tables_compile_together_with_limits_h(tmp_path):
    from _fmu_helpers import pendulum_model
    from fmus.codegen import c_compiler

    src = tmp_path / "tables.c"
    src.write_text("#include <limits.h>\n#include <math.h>\n" + pendulum_model().variable_table().c_tables()
                   + "int probe(void) { return INT_MAX > 0; }\n")
    proc = subprocess.run([c_compiler(), "-fsyntax-only", "-Wall", str(src)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


# -- non-finite results (issue 14) --------------------------------------------------------------------

@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("H", [1.8e308, 1.7976931348623157e308])     # inf itself, and a finite step that overflows
def test_inverse_dynamics_never_reaches_an_infinite_time(version, H):
    with instance(built("PGK6_InverseDynamics", version)) as (fmu, md, log):
        init(fmu, md)
        fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e300)
        with pytest.raises(FMICallException) as err:
            fmu.doStep(currentCommunicationPoint=1e300, communicationStepSize=H)
        assert err.value.status == 3
        assert "communicationStepSize = inf must be finite" in log.text() or "is not a finite time" in log.text()
        if version == 2:
            assert math.isfinite(fmu.getRealStatus(2))                    # lastSuccessfulTime


@pytest.mark.parametrize("version", VERSIONS)
def test_model_exchange_terminated_on_an_overflowing_state_does_not_report_an_infinite_energy(version):
    with instance(built("PGK6_Plant", version), kind="me") as (fmu, md, log):
        init(fmu, md)
        fmu.enterContinuousTimeMode()
        x = get_real(fmu, md, [v.valueReference for v in md.modelVariables if v.name.startswith(("pose_", "vel_"))
                               and v.causality == "output"])
        x[6:] = 1e200                                                     # finite, but T = m v^2 / 2 overflows
        fmu.setContinuousStates((c_double * 12)(*x), 12)
        assert fmu.dll[f"fmi{version}Terminate"](c_void_p(fmu.component)) == 1   # Warning, with the reason
        with pytest.raises(FMICallException) as err:
            get_real(fmu, md, vrs(md, ["energy"]))
        assert err.value.status == 3
        assert "energy (output) is not available" in log.text()
