"""Third-party FMUs through the master: the Modelica Association's Reference-FMUs (FMI 2.0 and 3.0).

Every Reference-FMU that fmpy can simulate runs through the master as co-simulation (against
fmpy and the model's reference result, 1e-9) and as model exchange (CVODE at tight tolerance
against fmpy's CVode, 1e-5), alone and in systems of two FMUs. The built FMUs are a shared
fixture, looked up beside the repository (``<root>/../shared/fixtures/reference-fmus``, else
``/work/shared/fixtures/reference-fmus``); without it the tests skip, naming the folder.

Quirks of the fixture: Roberts has no usable reference result (its ``_out.csv`` is another
model's) and a default stop time of 1e8 s; Feedthrough's ``_out.csv`` is all zeros (it was made
without inputs); Clocks has only scheduled execution, which fmpy cannot simulate either.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from cosim.runtime.blocks import FMUBlock, ModelExchangeBlock, Port, PythonBlock
from cosim.runtime.blocks.fmi import UnsupportedFeature
from cosim.runtime.system import AlgebraicLoopError, System, WiringError

ROOT = Path(__file__).resolve().parents[1]
CANDIDATES = [ROOT.parent / "shared" / "fixtures" / "reference-fmus", Path("/work/shared/fixtures/reference-fmus")]
FIXTURES = next((p for p in CANDIDATES if p.is_dir()), None)
pytestmark = pytest.mark.skipif(FIXTURES is None, reason=f"Reference-FMU fixtures not found: "
                                                         f"{' or '.join(str(p) for p in CANDIDATES)} is missing")

#: model -> (stop time of the test, macro step): short runs; Stair runs to its terminate request at 9 s
RUNS = {"BouncingBall": (3.0, 0.01), "Dahlquist": (10.0, 0.1), "Feedthrough": (2.0, 0.1), "Resource": (1.0, 1.0),
        "Stair": (10.0, 0.2), "VanDerPol": (5.0, 0.01), "StateSpace": (10.0, 1.0), "Roberts": (1.0, 0.1)}
MODELS = [(v, m) for v in ("2.0", "3.0") for m in RUNS if not (v == "2.0" and m in ("StateSpace", "Roberts"))]


def fmu(version: str, model: str) -> Path:
    return FIXTURES / version / f"{model}.fmu"


def start_time(path) -> float:
    from fmpy import read_model_description

    de = read_model_description(str(path)).defaultExperiment
    return float(de.startTime) if de is not None and de.startTime not in (None, "") else 0.0


def fmpy_run(path, kind, t0, t_end, h, **kw):
    from fmpy import simulate_fmu

    return simulate_fmu(str(path), fmi_type=kind, start_time=t0, stop_time=t_end, output_interval=h,
                        record_events=False, **kw)


def at_grid(res, ref, names):
    """Our values and fmpy's at fmpy's output times (each of which is on our grid)."""
    idx = [int(np.argmin(np.abs(res.time - t))) for t in ref["time"]]
    np.testing.assert_allclose(res.time[idx], ref["time"], rtol=0, atol=1e-9)
    return {n: (np.asarray(res[f"m.{n}"])[idx], ref[n]) for n in names}


def numeric(a):
    return np.array([[float(x) for x in np.ravel(v)] if np.ndim(v) else float(v) for v in a], dtype=float)


def compare(pairs, atol):
    for name, (ours, theirs) in pairs.items():
        if np.asarray(theirs).dtype.kind in "OSUV":  # strings, binaries
            assert [bytes(x) if isinstance(x, (bytes, bytearray)) else x for x in ours] == \
                   [bytes(x) if isinstance(x, (bytes, bytearray)) else x for x in theirs], name
            continue
        a, b = numeric(ours), numeric(theirs)
        np.testing.assert_allclose(a, b, rtol=0, atol=atol * (1.0 + np.max(np.abs(b))), err_msg=name)


@pytest.mark.parametrize("version, model", MODELS)
def test_co_simulation_matches_fmpy_and_the_reference_result(version, model):
    path = fmu(version, model)
    t_stop, h = RUNS[model]
    t0 = start_time(path)
    res = System([FMUBlock(path, "m")]).run(t_end=t0 + t_stop, h=h, t0=t0)
    ref = fmpy_run(path, "CoSimulation", t0, t0 + t_stop, h)
    compare(at_grid(res, ref, ref.dtype.names[1:]), 1e-9)
    if model in ("Roberts", "Feedthrough"):
        return  # no usable reference result (see the module docstring)
    with open(FIXTURES / version / f"{model}_out.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    times = np.array([float(r[0]) for r in body])
    keep = [i for i, t in enumerate(times) if t <= res.time[-1] + 1e-9]
    for j, name in enumerate(header[1:], start=1):
        # a reference row per communication point; at an event the last row of that time counts
        last = {}
        for i in keep:
            last[round(times[i] / h)] = body[i][j]
        k = np.array(sorted(last))
        expected = np.array([[float(x) for x in last[i].split()] for i in k])
        ours = numeric(np.asarray(res[f"m.{name}"])[k]).reshape(expected.shape)
        np.testing.assert_allclose(ours, expected, rtol=0, atol=1e-9 * (1 + np.max(np.abs(expected))), err_msg=name)


@pytest.mark.parametrize("version, model", MODELS)
def test_model_exchange_matches_fmpy_cvode_at_tight_tolerance(version, model):
    path = fmu(version, model)
    t_stop, h = RUNS[model]
    t0 = start_time(path)
    blk = ModelExchangeBlock(path, "m", integrator="cvode", rtol=1e-10, atol=1e-10)
    res = System([blk]).run(t_end=t0 + t_stop, h=h, t0=t0)
    ref = fmpy_run(path, "ModelExchange", t0, t0 + t_stop, h, relative_tolerance=1e-10)
    compare(at_grid(res, ref, ref.dtype.names[1:]), 1e-5)
    if model == "BouncingBall":
        assert blk.events["state"] >= 2  # bounces located by CVODE's root finding
    if model == "Stair":
        assert blk.events["time"] == 9 and res.terminated["time"] == pytest.approx(9.0)


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_a_terminate_request_ends_the_run_as_a_result_not_an_error(version):
    for blk in (FMUBlock(fmu(version, "Stair"), "stair"),
                ModelExchangeBlock(fmu(version, "Stair"), "stair", integrator="rk4")):
        res = System([blk]).run(t_end=10.0, h=0.2)
        assert res.time[-1] == pytest.approx(9.0) and res["stair.counter"][-1] == 10
        assert res.terminated["block"] == "stair" and res.terminated["time"] == pytest.approx(9.0)
        s = res.summary()
        assert s["completed"] is False and s["terminated"]["block"] == "stair"


def test_rk4_model_exchange_locates_bounces_to_its_step_and_converges():
    path = fmu("3.0", "BouncingBall")
    ref = fmpy_run(path, "ModelExchange", 0.0, 1.0, 0.01, relative_tolerance=1e-10)
    errs = []
    for sub in (4, 16):
        blk = ModelExchangeBlock(path, "m", integrator="rk4", substeps=sub)
        res = System([blk]).run(t_end=1.0, h=0.01)
        assert blk.events["state"] >= 1
        errs.append(np.max(np.abs(res["m.h"] - ref["h"])))
    # a bounce is handled at the end of the RK4 step that crosses h = 0: first order in the step
    assert errs[1] < errs[0] / 2 and errs[1] < 5e-3, errs


def test_feedthrough_chain_carries_every_type_exactly():
    """Two Feedthrough FMUs in a chain, fed every FMI 3 type at its extreme values (Feedthrough_in.csv)."""
    with open(FIXTURES / "3.0" / "Feedthrough_in.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    ints = ["Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64"]
    values = {t: int(rows[1][f"{t}_input"]) for t in ints}
    outs = [Port(f"{t}_input", type=t) for t in ints] + [
        Port("Float32_continuous_input", type="Float32"), Port("Float64_continuous_input", type="Float64"),
        Port("Boolean_input", type="Boolean"), Port("String_input", type="String"),
        Port("Binary_input", type="Binary"), Port("Enumeration_input", type="Enumeration")]
    src = PythonBlock("src", outfcn=lambda t, x, u, p: [values[t_] for t_ in ints] + [0.5, math.pi, True, "héllo",
                                                                                       b"\x00\xffbin", 2],
                      outputs=outs, feedthrough=False)
    a, b = FMUBlock(fmu("3.0", "Feedthrough"), "a"), FMUBlock(fmu("3.0", "Feedthrough"), "b")
    names = [p.name for p in outs]
    conns = [(f"src.{n}", f"a.{n}") for n in names]
    conns += [(f"a.{n.replace('_input', '_output')}", f"b.{n}") for n in names]
    res = System([src, a, b], conns).run(t_end=0.3, h=0.1)
    for t_ in ints:
        assert res[f"b.{t_}_output"].tolist() == [values[t_]] * 4, t_  # 2**64 - 1 and -2**63 exactly
    assert res["b.String_output"].tolist() == ["héllo"] * 4
    assert res["b.Binary_output"].tolist() == [b"\x00\xffbin"] * 4
    assert res["b.Boolean_output"].tolist() == [1.0] * 4 and res["b.Enumeration_output"].tolist() == [2.0] * 4
    np.testing.assert_array_equal(res["b.Float32_continuous_output"], 0.5)
    np.testing.assert_allclose(res["b.Float64_continuous_output"], math.pi, rtol=1e-15)


@pytest.mark.parametrize("version", ["2.0", "3.0"])
@pytest.mark.parametrize("kind", [FMUBlock, ModelExchangeBlock])
def test_feedback_through_an_fmu_and_a_python_integrator(version, kind):
    """x' = -y with y = x through a Feedthrough FMU, y held over each macro step: x_k = (1 - h)^k exactly."""
    ft = kind(fmu(version, "Feedthrough"), "ft")
    plant = PythonBlock("plant", updfcn=lambda t, x, u, p: -u, outfcn=lambda t, x, u, p: x, inputs=["y"],
                        outputs=["x"], x0=[1.0], feedthrough=False, substeps=4)
    res = System([plant, ft], [("plant.x", "ft.Float64_continuous_input"),
                               ("ft.Float64_continuous_output", "plant.y")]).run(t_end=2.0, h=0.05)
    np.testing.assert_allclose(res["plant.x"], (1 - 0.05) ** np.arange(41), rtol=1e-12)
    np.testing.assert_allclose(res["ft.Float64_continuous_output"], res["plant.x"], rtol=0, atol=0)


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_an_algebraic_loop_through_an_fmu_is_refused_or_iterated(version):
    ft = FMUBlock(fmu(version, "Feedthrough"), "ft")
    gain = PythonBlock("gain", outfcn=lambda t, x, u, p: 0.5 * u + 1.0, inputs=["u"], outputs=["y"])
    sys_ = System([ft, gain], [("ft.Float64_continuous_output", "gain.u"), ("gain.y", "ft.Float64_continuous_input")])
    with pytest.raises(AlgebraicLoopError, match="ft.Float64_continuous_input -> ft.Float64_continuous_output"):
        sys_.run(t_end=0.2, h=0.1)
    res = sys_.run(t_end=0.2, h=0.1, loops="iterate")
    np.testing.assert_allclose(res["gain.y"], 2.0, rtol=1e-9)  # y = 0.5 y + 1


def test_two_fmus_in_a_chain_me_and_cs():
    """VanDerPol (ME, CVODE) feeds a Feedthrough (CS): the chain's output is the oscillator's, as fmpy has it."""
    vdp = ModelExchangeBlock(fmu("3.0", "VanDerPol"), "vdp", integrator="cvode", rtol=1e-10, atol=1e-10)
    ft = FMUBlock(fmu("3.0", "Feedthrough"), "ft")
    res = System([vdp, ft], [("vdp.x0", "ft.Float64_continuous_input")]).run(t_end=2.0, h=0.01)
    ref = fmpy_run(fmu("3.0", "VanDerPol"), "ModelExchange", 0.0, 2.0, 0.01, relative_tolerance=1e-10)
    np.testing.assert_allclose(res["ft.Float64_continuous_output"], ref["x0"], rtol=0, atol=1e-5)


def test_wiring_checks_types_and_names_both_ports():
    stair = FMUBlock(fmu("3.0", "Stair"), "stair")
    real = PythonBlock("p", outfcn=lambda t, x, u, p: u, inputs=["u"], outputs=["y"])
    with pytest.raises(WiringError, match=r"type mismatch: 'stair.counter' is Int32, 'p.u' expects Real"):
        System([stair, real], [("stair.counter", "p.u")]).check()
    typed = PythonBlock("q", outfcn=lambda t, x, u, p: u, inputs=[Port("u", type="Int32")], outputs=["y"])
    res = System([stair, typed], [("stair.counter", "q.u")]).run(t_end=2.0, h=0.2)
    assert res["q.y"].tolist() == res["stair.counter"].tolist()


def test_unsupported_features_are_refused_at_load_with_the_feature_named():
    with pytest.raises(UnsupportedFeature, match=r"declares clocks \['inClock1'.*scheduled execution"):
        FMUBlock(fmu("3.0", "Clocks"))
    with pytest.raises(UnsupportedFeature, match="event_mode needs an FMI 3 FMU that declares hasEventMode"):
        FMUBlock(fmu("2.0", "BouncingBall"), event_mode=True)
    with pytest.raises(UnsupportedFeature, match="early_return needs .* canReturnEarlyAfterIntermediateUpdate"):
        FMUBlock(fmu("2.0", "Stair"), early_return=True)


def test_fmi3_event_mode_and_early_return_give_the_same_result():
    path = fmu("3.0", "BouncingBall")
    plain = System([FMUBlock(path, "m")]).run(t_end=2.0, h=0.1)
    calls = []
    blk = FMUBlock(path, "m", event_mode=True, early_return=True,
                   intermediate_update=lambda t, can_return: calls.append(t) or False)
    res = System([blk]).run(t_end=2.0, h=0.1)
    assert blk.events >= 2 and blk.early_returns >= 2 and calls
    np.testing.assert_allclose(res.data, plain.data, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", [FMUBlock, ModelExchangeBlock])
def test_parameters_by_causality_and_variability(kind):
    path = fmu("3.0", "BouncingBall")
    with pytest.raises(ValueError, match=r"'v_min' \(causality local, variability constant\) is a constant"):
        kind(path, parameters={"v_min": 0.2})
    with pytest.raises(ValueError, match="parameter 'e' is a number \\(Float64\\), got 'x'"):
        kind(path, parameters={"e": "x"})
    with pytest.raises(ValueError, match=r"'time' \(causality independent, variability continuous\) is not a parameter"):
        kind(path, parameters={"time": 1.0})
    blk = kind(path, "ball", parameters={"g": -9.81, "h": 2.0})
    blk.setup(0.0, 0.01, 100)
    try:
        with pytest.raises(ValueError, match=r"'g' \(causality parameter, variability fixed\) cannot be set after "
                                             "initialisation"):
            blk.set_parameters({"g": -1.0})
        blk.set_parameters({"e": 0.5})  # tunable: between steps
        v, k = [], 0
        while k < 150:
            assert blk.step(k * 0.01, 0.01) == 0
            v.append(blk.y[blk.out_slices["v"]][0])
            k += 1
        v = np.array(v)
        i = int(np.argmax(v > 0))  # the first step after the bounce
        # v after / v before the bounce = e (the last falling value, extrapolated over part of one step)
        assert 0.45 < v[i] / -v[i - 1] < 0.55
    finally:
        blk.close()


def test_structural_parameters_size_the_array_ports():
    """StateSpace's m, n, r size its array ports (this build's UInt64 setter rejects every value, so it is not run)."""
    eye = [1.0, 0.0, 0.0, 1.0]
    params = {"m": 2, "n": 2, "r": 2, "A": eye, "B": eye, "C": eye, "D": eye, "x0": [0.0, 0.0]}
    blk = ModelExchangeBlock(fmu("3.0", "StateSpace"), "ss", parameters=params)
    assert blk.input_port("u").size == 2 and blk.output_port("y").size == 2 and blk.n_x == 2
    assert FMUBlock(fmu("3.0", "StateSpace"), "ss").output_port("y").size == 3  # the default r = 3
    with pytest.raises(ValueError, match=r"parameter 'A' \(Float64\) has 4 values, got 9"):
        ModelExchangeBlock(fmu("3.0", "StateSpace"), parameters={**params, "A": [0.0] * 9})


def test_a_structural_parameter_is_set_in_configuration_mode():
    """Roberts' dae = true leaves y3 at its start value instead of 1 - y1 - y2, as fmpy has it."""
    path = fmu("3.0", "Roberts")
    t0 = start_time(path)
    runs = {}
    for dae in (False, True):
        blk = ModelExchangeBlock(path, "m", parameters={"dae": dae}, integrator="cvode", rtol=1e-10, atol=1e-10)
        runs[dae] = System([blk]).run(t_end=t0 + 1.0, h=0.1, t0=t0)
    ref = fmpy_run(path, "ModelExchange", t0, t0 + 1.0, 0.1, relative_tolerance=1e-10, start_values={"dae": True})
    compare(at_grid(runs[True], ref, ["y1", "y2", "y3"]), 1e-5)
    assert np.all(runs[True]["m.y3"] == 0.0) and runs[False]["m.y3"][-1] > 1e-2


def test_ssp_export_writes_typed_connectors_and_refuses_what_ssp_cannot_hold(tmp_path):
    import zipfile

    from fmpy.ssp.ssd import read_ssd

    from cosim.runtime.ssp import export_ssp, import_ssp

    sys_ = System([FMUBlock(fmu("2.0", "Stair"), "stair"), FMUBlock(fmu("2.0", "Resource"), "res")])
    ssp = export_ssp(sys_, tmp_path / "typed.ssp", stop_time=2.0, step_size=0.2)
    read_ssd(str(ssp), validate=True)  # the SSP 1.0 schema
    xml = zipfile.ZipFile(ssp).read("SystemStructure.ssd").decode()
    assert '<ssd:Connector name="counter" kind="output"><ssc:Integer /></ssd:Connector>' in xml
    back, _, _ = import_ssp(ssp, extract_to=tmp_path / "x")
    a, b = sys_.run(t_end=2.0, h=0.2), back.run(t_end=2.0, h=0.2)
    assert a["stair.counter"].tolist() == b["stair.counter"].tolist() and b["res.y"].tolist() == [97] * 11
    with pytest.raises(ValueError, match=r"port ft.Enumeration_input has type Enumeration, which this export does "
                                         "not write"):
        export_ssp(System([FMUBlock(fmu("2.0", "Feedthrough"), "ft")]), tmp_path / "enum.ssp")
    with pytest.raises(ValueError, match=r"port ss.u is an FMI 3 array of 3 values; SSP 1.0 connectors are scalars"):
        export_ssp(System([FMUBlock(fmu("3.0", "StateSpace"), "ss")]), tmp_path / "array.ssp")


def with_flags(tmp_path, path, **flags) -> Path:
    """A copy of an FMU whose CoSimulation element declares other capability flags."""
    import re
    import zipfile

    out = tmp_path / f"{path.stem}_flags.fmu"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                xml = data.decode()
                for key, val in flags.items():
                    xml = re.sub(rf'\s{key}="[^"]*"', "", xml)
                    xml = xml.replace("<CoSimulation", f'<CoSimulation {key}="{val}"', 1)
                data = xml.encode()
            dst.writestr(item, data)
    return out


def test_capabilities_the_run_would_violate_are_refused_with_the_flag_named(tmp_path):
    once = with_flags(tmp_path, fmu("2.0", "Dahlquist"), canBeInstantiatedOnlyOncePerProcess="true")
    with pytest.raises(WiringError, match=r"can be instantiated only once per process .* blocks \['a', 'b'\]"):
        System([FMUBlock(once, "a"), FMUBlock(once, "b")]).check()
    res = System([FMUBlock(once, "a")]).run(t_end=1.0, h=0.1)  # one instance is fine
    np.testing.assert_allclose(res["a.x"][-1], 0.9 ** 10, rtol=1e-12)  # forward Euler inside the FMU
    fixed = with_flags(tmp_path, fmu("2.0", "Dahlquist"), canHandleVariableCommunicationStepSize="false")
    with pytest.raises(ValueError, match=r"\['a'\]: their FMUs cannot handle variable communication step sizes"):
        System([FMUBlock(fixed, "a")]).run(t_end=1.0, h=0.1, discard_retries=2)


def as_parameters(tmp_path, path, names) -> Path:
    """A copy of an FMU in which the named inputs are declared tunable parameters instead."""
    import re
    import zipfile

    out = tmp_path / f"{path.stem}_params.fmu"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                xml = data.decode()
                for n in names:
                    xml = re.sub(rf'(name="{n}"[^>]*?)causality="input"', r'\1causality="parameter" variability="tunable"',
                                 xml)
                data = xml.encode()
            dst.writestr(item, data)
    return out


def test_strings_and_binaries_as_parameters(tmp_path):
    path = as_parameters(tmp_path, fmu("3.0", "Feedthrough"), ["String_input", "Binary_input"])
    blk = FMUBlock(path, "ft", parameters={"String_input": "from a parameter", "Binary_input": b"\x01\x02"})
    assert "String_input" not in blk.in_slices
    res = System([blk]).run(t_end=0.2, h=0.1)
    assert res["ft.String_output"].tolist() == ["from a parameter"] * 3
    assert res["ft.Binary_output"].tolist() == [b"\x01\x02"] * 3
    with pytest.raises(ValueError, match="parameter 'Binary_input'.* a Binary start value must be bytes, got 3"):
        FMUBlock(path, parameters={"Binary_input": 3})
