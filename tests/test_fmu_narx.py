"""NARX_<name>: a NARX network as a discrete-time FMU whose delay line is FMU state, run by a plain importer.

The reference is the numpy network of :class:`cosim.identification.narx.NARX` (``predict``), not the
CasADi Function the FMU is generated from.
"""

from __future__ import annotations

import functools
import subprocess
import zipfile

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from _fmu_helpers import description, get_real, init, instance, set_int, set_real, vrs
from cosim.identification.narx import NARX
from fmus.models.narx import MAX_LAG, build_narx_fmus, narx_model

TS = 0.01
VERSIONS = [2, 3]


def _weights(seed=3):
    from symbolic.narx.network import narx_dimensions

    rng = np.random.default_rng(seed)
    model = {"activation": "tanh", "input_lags": [2, 1], "input_delay": [0, 1], "output_lags": [2],
             "input_names": ["X", "Z"], "output_names": ["Qm_1"], "input_units": ["m", "m"], "output_units": ["N"],
             "input_offset": np.array([0.01, 0.55]), "input_scale": np.array([0.05, 0.02]),
             "output_offset": np.array([24.0]), "output_scale": np.array([3.0])}
    n_x = 3 + 2   # u: X(k), X(k-1), Z(k-1); y: Qm_1(k-1), Qm_1(k-2)
    model.update(W1=rng.normal(size=(5, n_x)) * 0.5, b1=rng.normal(size=5) * 0.1,
                 W2=rng.normal(size=(1, 5)) * 0.5, b2=np.array([0.05]))
    assert narx_dimensions(model)["n_x"] == n_x
    return model


@functools.lru_cache(maxsize=None)
def _fmus():
    return build_narx_fmus(_weights(), "test", sample_period=TS)


def _data(n=120, seed=0):
    """Exogenous inputs and a 'measured' output that the network does not reproduce exactly."""
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    U = np.column_stack([0.01 + 0.05 * np.sin(0.2 * k), 0.55 + 0.02 * rng.uniform(-1, 1, n)])
    Y = 24.0 + 3.0 * np.sin(0.13 * k)[:, None] + 0.5 * rng.standard_normal((n, 1))
    return U, Y


def _network():
    return NARX.from_dict({"format": "pgk-cosim-narx", "version": 1, **_weights()})


def _signals(t, **columns):
    dtype = [("time", float)] + [(name, float) for name in columns]
    out = np.zeros(len(t), dtype=dtype)
    out["time"] = t
    for name, values in columns.items():
        out[name] = values
    return out


@pytest.mark.parametrize("version", VERSIONS)
def test_narx_fmu_validates_and_declares_no_direct_feedthrough(version):
    path = _fmus()[f"NARX_test_fmi{version}"]
    assert validate_fmu(str(path)) == []
    md = description(path)
    assert md.modelExchange is None
    names = {v.name: v for v in md.modelVariables}
    assert {"X", "Z", "Qm_1", "Qm_1_hat", "X_lag1", "Z_lag1", "Qm_1_lag1", "Qm_1_lag2", "free_run",
            "max_samples"} <= set(names)
    assert names["Qm_1_hat"].variability == "discrete" and names["Qm_1_hat"].initial == "exact"
    deps = {u.variable.name: [d.name for d in u.dependencies] for u in md.outputs}
    assert deps == {"Qm_1_hat": []}                     # y_hat(k) is held: it depends on no current input
    assert not any(v.name.startswith(("rel_tol", "solver", "n_substeps")) for v in md.modelVariables)


@pytest.mark.parametrize("version", VERSIONS)
def test_fmpy_simulate_fmu_gives_the_network_one_step_prediction(version):
    """The issue's done-when: fmpy.simulate_fmu on NARX_<name>.fmu matches NARX.predict to 1e-6. Its row at
    t_(k+1) holds y_hat(k), computed inside doStep from the inputs at t_k."""
    U, Y = _data()
    t = TS * np.arange(len(U))
    res = fmpy.simulate_fmu(str(_fmus()[f"NARX_test_fmi{version}"]), start_time=0.0, stop_time=t[-1], step_size=TS,
                            output_interval=TS, input=_signals(t, X=U[:, 0], Z=U[:, 1], Qm_1=Y[:, 0]),
                            output=["Qm_1_hat"])
    expected = _network().predict(U, Y)[:, 0]           # samples k0 .. N-1 (k0 = 2)
    k0 = len(U) - len(expected)
    got = res["Qm_1_hat"][k0 + 1:]                       # y_hat(k) is recorded at t_(k+1)
    assert res["Qm_1_hat"][0] == 0.0                     # the held start value before the first sample
    np.testing.assert_allclose(res["time"][k0 + 1:], t[k0 + 1:], rtol=1e-12)
    np.testing.assert_allclose(got, expected[:len(got)], rtol=0, atol=1e-6)
    assert len(got) == len(expected) - 1 and np.std(got) > 0.1
    assert np.max(np.abs(got - expected[:len(got)])) < 1e-10   # in fact to round-off


@pytest.mark.parametrize("version", VERSIONS)
def test_free_run_option_gives_the_network_free_run(version):
    """free_run = 1 and the delay line started from the measured history: fmpy gives NARX.predict(free-run)."""
    U, Y = _data()
    net = _network()
    expected = net.predict(U, Y, mode="free-run")[:, 0]
    k0 = len(U) - len(expected)
    history = {"X_lag1": U[k0 - 1, 0], "Z_lag1": U[k0 - 1, 1], "Qm_1_lag1": Y[k0 - 1, 0], "Qm_1_lag2": Y[k0 - 2, 0],
               "free_run": 1}
    t = TS * np.arange(len(U) - k0)
    garbage = np.full(len(t), 1e3)                       # the measured-output input is ignored in free run
    res = fmpy.simulate_fmu(str(_fmus()[f"NARX_test_fmi{version}"]), start_time=0.0, stop_time=t[-1], step_size=TS,
                            output_interval=TS, start_values=history,
                            input=_signals(t, X=U[k0:, 0], Z=U[k0:, 1], Qm_1=garbage), output=["Qm_1_hat"])
    got = res["Qm_1_hat"][1:]
    np.testing.assert_allclose(got, expected[:len(got)], rtol=0, atol=1e-6)
    one_step = net.predict(U, Y)[:, 0]
    assert np.max(np.abs(expected - one_step)) > 0.1    # free run is a different answer


def _run(path, U, y_in, switch_at=None):
    """Direct calls, one sample per doStep: outputs and Qm_1_lag1 after each step; free_run from ``switch_at`` on."""
    with instance(path) as (fmu, md, _):
        init(fmu, md)
        in_vr = vrs(md, ["X", "Z", "Qm_1"])
        got = []
        for k in range(len(U)):
            if k == switch_at:
                set_int(fmu, md, vrs(md, ["free_run"]), [1])
            set_real(fmu, md, in_vr, [U[k, 0], U[k, 1], y_in[k]])
            fmu.doStep(currentCommunicationPoint=TS * k, communicationStepSize=TS)
            got.append(get_real(fmu, md, vrs(md, ["Qm_1_hat", "Qm_1_lag1"])))
    return np.array(got)


@pytest.mark.parametrize("version", VERSIONS)
def test_free_run_switched_on_between_steps_ignores_the_measured_output(version):
    path = _fmus()[f"NARX_test_fmi{version}"]
    U, Y = _data(40)
    other = Y[:, 0].copy()
    other[10:] = -1e6                                           # a different measurement from sample 10 on
    a, b = _run(path, U, Y[:, 0], switch_at=10), _run(path, U, other, switch_at=10)
    np.testing.assert_array_equal(a, b)                         # free run from sample 10: it is ignored
    np.testing.assert_array_equal(a[10:, 1], a[10:, 0])         # the line holds the estimate as y(k-1)
    np.testing.assert_array_equal(a[:10, 1], Y[:10, 0])         # before: the measured output
    c = _run(path, U, other)                                    # without free run, the measurement counts
    assert np.all(c[11:, 0] != a[11:, 0])
    np.testing.assert_array_equal(c[:11, 0], a[:11, 0])


@pytest.mark.parametrize("version", VERSIONS)
def test_a_huge_step_advances_by_max_samples_whole_samples_then_discards(version):
    """The issue's hostile call doStep(0, 1e300): bounded work, Discard with the reason, usable afterwards."""
    with instance(_fmus()[f"NARX_test_fmi{version}"]) as (fmu, md, log):
        init(fmu, md)
        set_int(fmu, md, vrs(md, ["max_samples"]), [500])
        with pytest.raises(FMICallException) as err:
            fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e300)
        assert err.value.status == 2
        assert "more than max_samples = 500: it advanced 500 whole samples to t = 5" in log.text()
        if version == 2:
            assert fmu.getRealStatus(2) == pytest.approx(500 * TS, rel=1e-15)
        fmu.doStep(currentCommunicationPoint=500 * TS, communicationStepSize=TS)   # it goes on from there
        fmu.doStep(currentCommunicationPoint=501 * TS, communicationStepSize=3 * TS)
        with pytest.raises(FMICallException):
            fmu.doStep(currentCommunicationPoint=504 * TS, communicationStepSize=1.7e308)
        assert "is not a finite time" in log.text() or "more than max_samples" in log.text()


def test_narx_model_rejects_bad_names_periods_and_lags():
    with pytest.raises(ValueError, match="name must be a C identifier"):
        narx_model(_weights(), "bad name", 0.01)
    with pytest.raises(ValueError, match="sample_period must be a finite number > 0"):
        narx_model(_weights(), "ok", -1.0)
    with pytest.raises(ValueError, match=r"sample_period = 1e-12 s is outside \[1e-09, 1e\+09\] s"):
        narx_model(_weights(), "ok", 1e-12)
    with pytest.raises(ValueError, match="sample_period must be a number of seconds, got '0.01'"):
        narx_model(_weights(), "ok", "0.01")
    # each entry within MAX_LAG (the schema's bound), their reach beyond it: X(k-2) .. X(k - MAX_LAG - 1)
    long = dict(_weights(), input_lags=[MAX_LAG, 1], input_delay=[2, 1])
    long["W1"] = np.zeros((5, MAX_LAG + 1 + 2))
    with pytest.raises(ValueError, match=f"input lags reach {MAX_LAG + 1} samples"):
        narx_model(long, "ok", 0.01)
    with pytest.raises(ValueError, match=f"input_lags entries must be <= {MAX_LAG} samples"):
        narx_model(dict(_weights(), input_lags=[MAX_LAG + 2, 1]), "ok", 0.01)


def test_an_fmu_rebuilt_with_an_invalid_sample_period_refuses_to_instantiate(tmp_path):
    """Sample period checked at instantiation too: the shipped C rebuilt with Ts = -0.01 refuses to start."""
    from fmus.build import C_FLAGS, fmi_headers_dir

    path = _fmus()["NARX_test_fmi2"]
    src = tmp_path / "src"
    with zipfile.ZipFile(path) as zf:
        for name in zf.namelist():
            if name.startswith("sources/") and not name.endswith("/"):
                (src / name[8:]).parent.mkdir(parents=True, exist_ok=True)
                (src / name[8:]).write_bytes(zf.read(name))
    config = src / "model_config.h"
    text = config.read_text()
    assert "#define SAMPLE_PERIOD 0.01" in text
    config.write_text(text.replace("#define SAMPLE_PERIOD 0.01", "#define SAMPLE_PERIOD -0.01"))
    folder = tmp_path / "fmu"
    with zipfile.ZipFile(path) as zf:
        zf.extractall(folder)
    lib = folder / "binaries" / "linux64" / "NARX_test.so"
    subprocess.run(["cc", "-shared", "-fPIC", "-O1", *C_FLAGS, f"-I{src}", f"-I{fmi_headers_dir()}",
                    *(str(src / u) for u in ("model_unit.c", "fmi2_glue.c", "fmi3_glue.c")), "-o", str(lib), "-lm"],
                   check=True)
    from fmpy.fmi2 import FMU2Slave

    md = description(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(folder), modelIdentifier="NARX_test", instanceName="bad")
    messages = []
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, defaultCallbacks

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(lambda env, inst, status, cat, msg: messages.append(msg.decode()))
    callbacks.allocateMemory, callbacks.freeMemory = defaultCallbacks.allocateMemory, defaultCallbacks.freeMemory
    with pytest.raises(Exception):
        fmu.instantiate(callbacks=callbacks)
    assert any("the sample period -0.01 s is outside [1e-09, 1e+09] s" in m for m in messages), messages


@pytest.mark.parametrize("version", VERSIONS)
def test_documentation_describes_the_discrete_semantics_not_a_solver(version):
    with zipfile.ZipFile(_fmus()[f"NARX_test_fmi{version}"]) as zf:
        page = zf.read("documentation/index.html").decode()
    assert "RK4" not in page and "DOPRI" not in page and "rel_tol" not in page and "CS + ME" not in page
    for phrase in ("Sample period Ts = 0.01 s", "from the inputs at the step&#x27;s start", "max_samples",
                   "free_run", "the row at t_(k+1) therefore holds y_hat(k)", "(FMI %d.0, CS)" % version):
        assert phrase in page, phrase


@pytest.mark.parametrize("version", VERSIONS)
def test_a_deserialized_state_whose_sample_index_does_not_fit_its_time_is_refused(version):
    import struct
    import zlib

    with instance(_fmus()[f"NARX_test_fmi{version}"]) as (fmu, md, log):
        init(fmu, md)
        for k in range(7):
            fmu.doStep(currentCommunicationPoint=TS * k, communicationStepSize=TS)
        get, ser, deser = ((fmu.getFMUstate, fmu.serializeFMUstate, fmu.deSerializeFMUstate) if version == 2 else
                           (fmu.getFMUState, fmu.serializeFMUState, fmu.deserializeFMUState))
        blob = bytearray(ser(get()))
        n_real = max(v.valueReference for v in md.modelVariables if v.type in ("Real", "Float64")) + 1
        at = 88 + 8 * n_real + 8 + 24                       # header, r, m (one slot), three doubles
        assert struct.unpack_from("q", blob, at)[0] == 7
        struct.pack_into("q", blob, at, 10 ** 15)
        struct.pack_into("I", blob, 12, zlib.crc32(bytes(blob[88:])))
        with pytest.raises(FMICallException):
            deser(bytes(blob))
        assert "sample_index = 1000000000000000 does not belong to time 0.0699999" in log.text()
