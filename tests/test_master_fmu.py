"""FMU blocks (FMI 2.0 / 3.0, co-simulation and model exchange) in the master: exact discrete solutions,
feedthrough from ModelStructure, loops solved with rollback, Discard retries, FMI errors, freeing."""

import casadi as ca
import numpy as np
import pytest

from cosim.runtime.blocks import FMUBlock, ModelExchangeBlock, Port, PythonBlock
from cosim.runtime.system import AlgebraicLoopError, CosimError, System
from fmus.build import build_fmu
from fmus.model import FmuModel
from fmus.variables import Signal


def first_order():
    x, u, p = ca.SX.sym("x", 1), ca.SX.sym("u", 1), ca.SX.sym("p", 2)
    return FmuModel(name="FirstOrder", f=ca.Function("f", [x, u, p], [p[0] * x + p[1] * u]),
                    g=ca.Function("g", [x, u, p], [x]),
                    states=(Signal("x", "m", start=1.0),), inputs=(Signal("u", "m", min=-100, max=100),),
                    parameters=(Signal("a", "1/s", start=-1.0, min=-100, max=100),
                                Signal("b", "1/s", start=2.0, min=-100, max=100)),
                    outputs=(Signal("y", "m"),))


def static_gain():
    """y = k u + c: an FMU with direct feedthrough (its decaying state does not reach the output)."""
    u, p = ca.SX.sym("u", 1), ca.SX.sym("p", 2)
    x = ca.SX.sym("x", 1)
    return FmuModel(name="StaticGain", g=ca.Function("g", [x, u, p], [p[0] * u + p[1]]),
                    f=ca.Function("f", [x, u, p], [-x]), states=(Signal("z", "m", start=0.0),),
                    inputs=(Signal("u", "m", min=-1e3, max=1e3),),
                    parameters=(Signal("k", None, start=0.5, min=-10, max=10), Signal("c", "m", start=1.0, min=-10, max=10)),
                    outputs=(Signal("y", "m"),))


@pytest.fixture(scope="session")
def fmu_paths():
    return {(name, v): build_fmu(model(), v, golden=False)
            for name, model in (("first", first_order), ("gain", static_gain)) for v in (2, 3)}


def exact(method, h, n, a=-1.0, b=2.0, c=-3.0, d=-1.5):
    pa, ga = np.exp(a * h), (np.exp(a * h) - 1) / a * b
    pc, gc = np.exp(c * h), (np.exp(c * h) - 1) / c * d
    x1, x2 = [1.0], [1.0]
    for _ in range(n):
        n1 = pa * x1[-1] + ga * x2[-1]
        x2.append(pc * x2[-1] + gc * (n1 if method == "gauss-seidel" else x1[-1]))
        x1.append(n1)
    return np.array(x1), np.array(x2)


ACCURATE = {"solver": 2, "rel_tol": 1e-12, "abs_tol": 1e-14}


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("method", ["jacobi", "gauss-seidel"])
def test_two_coupled_cs_fmus_match_exact_zoh_solution(fmu_paths, version, method):
    path = fmu_paths[("first", version)]
    A = FMUBlock(path, "A", parameters=dict(ACCURATE, a=-1.0, b=2.0))
    B = FMUBlock(path, "B", parameters=dict(ACCURATE, a=-3.0, b=-1.5))
    assert A.feedthrough == {"y": frozenset()} and A.can_rollback
    assert A.input_port("u").unit == "m"
    h, n = 0.05, 40
    res = System([A, B], [("B.y", "A.u"), ("A.y", "B.u")]).run(t_end=n * h, h=h, method=method)
    x1, x2 = exact(method, h, n)
    np.testing.assert_allclose(res["A.y"], x1, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res["B.y"], x2, rtol=1e-9, atol=1e-12)
    assert A._fmu is None and A._unzip is None  # freed after the run


@pytest.mark.parametrize("version", [2, 3])
def test_model_exchange_block_converges_to_cs_result_fourth_order(fmu_paths, version):
    path = fmu_paths[("first", version)]
    h, n = 0.1, 10
    ref = System([FMUBlock(path, "A", parameters=dict(ACCURATE, a=-2.0, b=0.0))]).run(t_end=n * h, h=h)
    errs = []
    for sub in (1, 2):
        me = ModelExchangeBlock(path, "A", parameters={"a": -2.0, "b": 0.0}, substeps=sub)
        errs.append(abs(System([me]).run(t_end=n * h, h=h)["A.y"][-1] - ref["A.y"][-1]))
    np.testing.assert_allclose(ref["A.y"], np.exp(-2.0 * h * np.arange(n + 1)), rtol=1e-10)
    assert 12 < errs[0] / errs[1] < 20  # RK4: halving the step divides the error by ~16


@pytest.mark.parametrize("version", [2, 3])
def test_feedthrough_from_model_structure_and_loop_solved_with_rollback(fmu_paths, version):
    path = fmu_paths[("gain", version)]
    g1 = FMUBlock(path, "g1", parameters={"k": 0.5, "c": 1.0})
    g2 = FMUBlock(path, "g2", parameters={"k": -0.8, "c": 2.0})
    assert g1.feedthrough == {"y": frozenset({"u"})}
    sys_ = System([g1, g2], [("g1.y", "g2.u"), ("g2.y", "g1.u")])
    with pytest.raises(AlgebraicLoopError, match="g1.y -> g2.u -> g2.y -> g1.u"):
        sys_.run(t_end=0.2, h=0.1)
    res = sys_.run(t_end=0.2, h=0.1, loops="iterate")
    y1 = (0.5 * 2.0 + 1.0) / (1 + 0.5 * 0.8)
    np.testing.assert_allclose(res["g1.y"], y1, rtol=1e-9)


def test_fmu_discard_is_retried_on_sub_steps(fmu_paths):
    path = fmu_paths[("first", 2)]
    params = {"solver": 2, "rel_tol": 1e-10, "abs_tol": 1e-12, "max_steps": 3, "a": -1.0, "b": 0.0}
    with pytest.raises(CosimError) as e:
        System([FMUBlock(path, "A", parameters=params)]).run(t_end=2.0, h=1.0)
    assert e.value.status == "DISCARD" and e.value.block == "A" and e.value.time == 0.0
    res = System([FMUBlock(path, "A", parameters=params)]).run(t_end=2.0, h=1.0, discard_retries=6)
    np.testing.assert_allclose(res["A.y"], np.exp(-np.arange(3.0)), rtol=1e-8)


def test_fmi_error_mid_run_names_block_time_and_status_and_frees(fmu_paths):
    path = fmu_paths[("first", 3)]
    plant = FMUBlock(path, "plant", parameters={"a": 1.0, "b": 0.0})  # x = exp(t) ; u max 100
    amp = PythonBlock("amp", outfcn=lambda t, x, u, p: 50.0 * u, inputs=[Port("u", 1, "m")],
                      outputs=[Port("y", 1, "m")])
    with pytest.raises(CosimError) as e:
        System([plant, amp], [("plant.y", "amp.u"), ("amp.y", "plant.u")]).run(t_end=1.0, h=0.01)
    err = e.value
    assert err.block == "plant" and err.status == "ERROR" and "fmi3SetFloat64" in str(err)
    assert "FMU log: variable u = " in str(err) and "outside its range [-100, 100]" in str(err)
    # 50 x(t) > 100 first when x > 2
    assert 0.0 < err.time < 1.0 and np.all(50 * err.results["plant.y"][:-1] <= 100 + 1e-9)
    assert plant._fmu is None and plant._unzip is None


def test_fmu_block_refuses_bad_arguments(fmu_paths, tmp_path):
    path = fmu_paths[("first", 2)]
    with pytest.raises(FileNotFoundError, match="does not exist"):
        FMUBlock(tmp_path / "missing.fmu")
    with pytest.raises(ValueError, match="'zeta' is not a parameter or a state start value of FirstOrder"):
        FMUBlock(path, parameters={"zeta": 1.0})
    with pytest.raises(ValueError, match="parameter 'n_substeps' is an integer"):
        FMUBlock(path, parameters={"n_substeps": 2.5})
    with pytest.raises(ValueError, match="port 'v' names unknown variables"):
        FMUBlock(path, ports={"v": ["u", "w"]})
    blk = FMUBlock(path)
    assert blk.name == "FirstOrder" and [p.name for p in blk.inputs] == ["u"]


def test_blocks_and_systems_close_as_context_managers(fmu_paths):
    path = fmu_paths[("first", 2)]
    with FMUBlock(path, "A") as blk:
        blk.setup(0.0, 0.1, 1)
        assert blk._fmu is not None and blk.step(0.0, 0.1) == 0
    assert blk._fmu is None and blk._unzip is None
    b2 = FMUBlock(path, "B")
    with System([b2]) as sys_:
        b2.setup(0.0, 0.1, 1)
    assert b2._fmu is None and sys_.blocks == {"B": b2}


def test_ports_and_parameters_keep_their_fmi_types():
    """FMI 2 value references are unique per type only: each parameter goes through its own type's setter."""
    path = build_fmu(first_order(), 2, golden=False)
    with pytest.raises(ValueError, match=r"port 'bad' groups variables that are not inputs or outputs "
                                         r"\['solver \(parameter\)'\]"):
        FMUBlock(path, "A", ports={"bad": ["solver"]})
    blk = FMUBlock(path, "A", parameters={"solver": 2, "a": -1.0})
    assert blk.integer_parameters == {"solver"} and blk.boolean_parameters == frozenset()
    with pytest.raises(ValueError, match="parameter 'solver' is an integer, got 1.5"):
        FMUBlock(path, "A", parameters={"solver": 1.5})


def test_an_error_inside_an_iterated_loop_names_the_fmu_that_rejected_the_value(fmu_paths):
    """The block named is the one whose call failed, not the last block resolved before the loop."""
    ref = PythonBlock("ref", outfcn=lambda t, x, u, p: [2000.0 * t], outputs=[Port("y", 1, "m")],
                      feedthrough=False)
    amp = PythonBlock("amp", outfcn=lambda t, x, u, p: [u[0] + 0.1 * u[1]],
                      inputs=[Port("r", 1, "m"), Port("fb", 1, "m")], outputs=[Port("y", 1, "m")])
    motor = FMUBlock(fmu_paths[("gain", 2)], "motor", parameters={"k": 0.5, "c": 0.0})  # u in [-1000, 1000]
    sys_ = System([ref, amp, motor], [("ref.y", "amp.r"), ("amp.y", "motor.u"), ("motor.y", "amp.fb")])
    with pytest.raises(CosimError) as e:
        sys_.run(t_end=1.0, h=0.25, loops="iterate")
    err = e.value
    assert err.block == "motor" and err.status == "ERROR", str(err)
    assert "block 'motor'" in str(err) and "fmi2SetReal" in str(err) and "outside its range" in str(err)
    # the loop's solution u = 2000 t / (1 - 0.1 * 0.5) first leaves [-1000, 1000] at t = 0.5 s (u = 1052.6)
    assert err.time == pytest.approx(0.5)


@pytest.mark.parametrize("version", [2, 3])
def test_model_exchange_discard_of_a_trial_state_is_retried(version):
    """The pendulum's ME FMU discards trial states beyond |phi| = 3 rad; the true swing stays below (Discard retry).

    From phi = 2.5 rad, omega = 1.5 rad/s gravity turns the pendulum back near 2.7 rad, but RK4's second stage over a
    1 s step tries phi = 2.5 + 0.5 * 1.5 = 3.25 rad.
    """
    from _fmu_helpers import built

    path = built("Pendulum", version)
    start = {"phi": 2.5, "omega": 1.5}
    with pytest.raises(CosimError) as e:
        System([ModelExchangeBlock(path, "p", parameters=start)]).run(t_end=2.0, h=1.0)
    assert e.value.status == "DISCARD" and e.value.block == "p" and "outside the valid domain" in str(e.value)
    res = System([ModelExchangeBlock(path, "p", parameters=start)]).run(t_end=2.0, h=1.0, discard_retries=4)
    # the retry ran the first 1 s step as two RK4 steps of 0.5 s after rolling back: as two sub-steps do
    halves = System([ModelExchangeBlock(path, "p", parameters=start, substeps=2)]).run(t_end=2.0, h=1.0)
    np.testing.assert_allclose(res.data[:2], halves.data[:2], rtol=1e-12, atol=1e-12)
    assert res.summary()["completed"]
    cvode = System([ModelExchangeBlock(path, "p", parameters=start, integrator="cvode", rtol=1e-10, atol=1e-12)]
                   ).run(t_end=2.0, h=1.0)  # CVODE retries a discarded trial point itself
    assert np.all(np.abs(res["p.phi"]) < 3.0) and np.all(np.abs(cvode["p.phi"]) < 3.0)
