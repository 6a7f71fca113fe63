"""The master algorithm on Python blocks: ordering, Jacobi vs Gauss-Seidel against exact discrete
solutions, algebraic loops, multi-rate, faults, discard retries and wiring errors."""

import numpy as np
import pytest
import scipy.linalg

from cosim.runtime.blocks import Block, Port, PythonBlock, Status, StepDiscarded, TableSource
from cosim.runtime.system import AlgebraicLoopError, CosimError, System, WiringError
from cosim.runtime.results import Results


def gain(name, k, feedthrough=True, unit=""):
    return PythonBlock(name, outfcn=lambda t, x, u, p: k * u, inputs=[Port("u", 1, unit)],
                       outputs=[Port("y", 1, unit)], feedthrough=feedthrough)


def ramp(name, slope=1.0):
    return PythonBlock(name, outfcn=lambda t, x, u, p: [slope * t], outputs=["y"], feedthrough=False)


def zoh_first_order(name, a, b, h, x0):
    """Exact ZOH discretisation of x' = a x + b u as a discrete block, y = x."""
    phi = np.exp(a * h)
    gam = (phi - 1.0) / a * b
    return PythonBlock(name, updfcn=lambda t, x, u, p: phi * x + gam * u,
                       outfcn=lambda t, x, u, p: x, inputs=["u"], outputs=["y"], x0=[x0],
                       kind="discrete", feedthrough=False)


def test_evaluation_order_follows_feedthrough_not_declaration():
    sys_ = System([gain("c", 2.0), gain("b", 3.0), ramp("a")], [("b.y", "c.u"), ("a.y", "b.u")])
    assert sys_.evaluation_order() == [["a"], ["b"], ["c"]]
    res = sys_.run(t_end=1.0, h=0.25)
    np.testing.assert_allclose(res["c.y"], 6.0 * res["a.y"], rtol=0, atol=1e-15)


def test_time_is_t0_plus_k_h_exactly_as_seen_by_blocks():
    seen = []

    def out(t, x, u, p):
        seen.append(t)
        return [t]

    # a feedthrough block is evaluated at every communication point t_k, never at an accumulated time
    blk = PythonBlock("clock", outfcn=out, inputs=["u"], outputs=["t"], feedthrough=True)
    t0, h, n = 0.1, 0.001, 1000
    res = System([blk]).run(t_end=t0 + n * h, h=h, t0=t0)
    expected = t0 + h * np.arange(n + 1)
    np.testing.assert_array_equal(res.time, expected)
    np.testing.assert_array_equal(res["clock.t"], expected)
    assert set(expected) <= set(seen)


def test_feedback_through_integrator_matches_exact_recursion():
    # plant x' = u (RK4 is exact for constant u), controller u = -K x: x_k = (1 - K h)^k x0
    plant = PythonBlock("plant", updfcn=lambda t, x, u, p: u.copy(), outfcn=lambda t, x, u, p: x,
                        inputs=["u"], outputs=["x"], x0=[1.0], feedthrough=False)
    ctrl = gain("ctrl", -4.0)
    sys_ = System([plant, ctrl], [("plant.x", "ctrl.u"), ("ctrl.y", "plant.u")])
    assert sys_.algebraic_loops() == []
    h = 0.01
    res = sys_.run(t_end=1.0, h=h)
    np.testing.assert_allclose(res["plant.x"], (1 - 4.0 * h) ** np.arange(101), rtol=1e-12)


@pytest.mark.parametrize("method", ["jacobi", "gauss-seidel"])
def test_coupled_linear_blocks_match_exact_discrete_solution(method):
    a, b, c, d, h, n = -1.0, 2.0, -3.0, -1.5, 0.05, 60
    A = zoh_first_order("A", a, b, h, 1.0)
    B = zoh_first_order("B", c, d, h, -0.5)
    res = System([A, B], [("B.y", "A.u"), ("A.y", "B.u")]).run(t_end=n * h, h=h, method=method)
    pa, ga = np.exp(a * h), (np.exp(a * h) - 1) / a * b
    pc, gc = np.exp(c * h), (np.exp(c * h) - 1) / c * d
    x1, x2 = [1.0], [-0.5]
    for _ in range(n):
        n1 = pa * x1[-1] + ga * x2[-1]
        n2 = pc * x2[-1] + gc * (n1 if method == "gauss-seidel" else x1[-1])
        x1.append(n1)
        x2.append(n2)
    np.testing.assert_allclose(res["A.y"], x1, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(res["B.y"], x2, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("method", ["jacobi", "gauss-seidel"])
def test_both_methods_converge_first_order_to_the_continuous_solution(method):
    a, b, c, d = -1.0, 2.0, -3.0, -1.5
    M = np.array([[a, b], [d, c]])
    T = 1.0
    exact = scipy.linalg.expm(M * T) @ np.array([1.0, -0.5])
    errs = []
    for h in (0.02, 0.01, 0.005):
        A = zoh_first_order("A", a, b, h, 1.0)
        B = zoh_first_order("B", c, d, h, -0.5)
        res = System([A, B], [("B.y", "A.u"), ("A.y", "B.u")]).run(t_end=T, h=h, method=method)
        errs.append(abs(res["A.y"][-1] - exact[0]) + abs(res["B.y"][-1] - exact[1]))
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 1.8) & (ratios < 2.2)), (errs, ratios)


def test_algebraic_loop_refused_with_its_signals_named():
    sys_ = System([gain("g1", 0.5), gain("g2", 0.4)], [("g1.y", "g2.u"), ("g2.y", "g1.u")])
    with pytest.raises(AlgebraicLoopError) as e:
        sys_.run(t_end=1.0, h=0.1)
    for name in ("g1.y", "g2.u", "g2.y", "g1.u"):
        assert name in str(e.value)


def test_algebraic_loop_solved_by_fixed_point_iteration():
    # y1 = a u1 + b1, y2 = c u2 + b2 with u1 = y2, u2 = y1  =>  y1 = (a b2 + b1) / (1 - a c)
    a, b1, c, b2 = 0.5, 1.0, -0.8, 2.0
    g1 = PythonBlock("g1", outfcn=lambda t, x, u, p: a * u + b1, inputs=["u"], outputs=["y"])
    g2 = PythonBlock("g2", outfcn=lambda t, x, u, p: c * u + b2, inputs=["u"], outputs=["y"])
    res = System([g1, g2], [("g1.y", "g2.u"), ("g2.y", "g1.u")]).run(t_end=0.3, h=0.1, loops="iterate")
    y1 = (a * b2 + b1) / (1 - a * c)
    np.testing.assert_allclose(res["g1.y"], y1, rtol=1e-9)
    np.testing.assert_allclose(res["g2.y"], c * y1 + b2, rtol=1e-9)


def test_divergent_loop_raises_naming_blocks_and_time():
    g1 = PythonBlock("g1", outfcn=lambda t, x, u, p: 2.0 * u + 1.0, inputs=["u"], outputs=["y"])
    g2 = PythonBlock("g2", outfcn=lambda t, x, u, p: 1.5 * u, inputs=["u"], outputs=["y"])
    with pytest.raises(CosimError) as e:
        System([g1, g2], [("g1.y", "g2.u"), ("g2.y", "g1.u")]).run(t_end=0.3, h=0.1, loops="iterate",
                                                                    loop_max_iter=30)
    assert e.value.status == "LOOP_DIVERGED" and "g1" in str(e.value) and "g2" in str(e.value)
    assert e.value.time == 0.0


def test_block_cycle_without_port_cycle_is_not_a_loop():
    # two independent channels: a.y1 = u1 ; a.y2 = const. b.y = u. wiring a.y2 -> b.u -> a.u1: no port cycle
    a = PythonBlock("a", outfcn=lambda t, x, u, p: [u[0], 7.0], inputs=["u1"], outputs=["y1", "y2"],
                    feedthrough={"y1": ["u1"]})
    b = gain("b", 3.0)
    sys_ = System([a, b], [("a.y2", "b.u"), ("b.y", "a.u1")])
    assert sys_.algebraic_loops() == []
    res = sys_.run(t_end=0.2, h=0.1)
    np.testing.assert_allclose(res["a.y1"], 21.0)


def test_multirate_block_holds_and_publishes_at_its_own_steps():
    counter = PythonBlock("slow", updfcn=lambda t, x, u, p: x + 1.0, outfcn=lambda t, x, u, p: x,
                          outputs=["n"], x0=[0.0], kind="discrete", feedthrough=False, rate=3)
    sampler = PythonBlock("fast", outfcn=lambda t, x, u, p: u, inputs=["u"], outputs=["y"])
    res = System([counter, sampler], [("slow.n", "fast.u")]).run(t_end=1.0, h=0.1)
    k = np.arange(11)
    np.testing.assert_array_equal(res["slow.n"], k // 3)
    np.testing.assert_array_equal(res["fast.y"], k // 3)


def test_multirate_continuous_block_is_sampled_exactly():
    # slow integrator of a ramp input u = t sampled by ZOH at its own rate 4h
    plant = PythonBlock("p", updfcn=lambda t, x, u, p: u.copy(), outfcn=lambda t, x, u, p: x,
                        inputs=["u"], outputs=["x"], x0=[0.0], feedthrough=False, rate=4)
    h = 0.05
    res = System([ramp("r"), plant], [("r.y", "p.u")]).run(t_end=2.0, h=h)
    H = 4 * h
    # x(jH) = sum_i (iH) * H ; published at k = 4j and held until k = 4j + 3
    j = np.arange(41) // 4
    expected = H * H * j * (j - 1) / 2.0
    np.testing.assert_allclose(res["p.x"], expected, rtol=1e-12, atol=1e-14)


class Closing(PythonBlock):
    closed = 0

    def close(self):
        Closing.closed += 1


def test_block_raising_mid_run_names_block_and_time_saves_partial_results(tmp_path):
    def bad(t, x, u, p):
        if t > 0.3 + 1e-12:
            raise FloatingPointError("sensor saturated")
        return [t]

    Closing.closed = 0
    ok = Closing("ok", outfcn=lambda t, x, u, p: [1.0], outputs=["y"], feedthrough=False)
    boom = Closing("boom", outfcn=bad, inputs=["u"], outputs=["y"])
    out = tmp_path / "partial.csv"
    with pytest.raises(CosimError) as e:
        System([ok, boom], [("ok.y", "boom.u")]).run(t_end=1.0, h=0.1, out=out)
    err = e.value
    assert err.block == "boom" and err.status == "EXCEPTION"
    # outfcn(0.4) is called at the end of the step that starts at t = 0.3
    assert err.time == pytest.approx(0.3) and "step from t = 0.3 s to 0.4 s" in str(err)
    assert "sensor saturated" in str(err)
    assert Closing.closed == 2
    assert len(err.results) == 4  # rows t = 0.0 .. 0.3
    back = Results.from_csv(out)
    np.testing.assert_allclose(back.time, np.arange(4) * 0.1)
    np.testing.assert_allclose(back["boom.y"][:4], np.arange(4) * 0.1)


def test_an_unwritable_out_never_replaces_the_error_that_ended_the_run(tmp_path):
    def bad(t, x, u, p):
        if t > 0.15:
            raise FloatingPointError("sensor saturated")
        return [t]

    (tmp_path / "a_file").write_text("not a folder")
    out = tmp_path / "a_file" / "partial.csv"  # its parent is a file: the CSV cannot be written
    with pytest.raises(CosimError) as e:
        System([PythonBlock("boom", outfcn=bad, outputs=["y"], feedthrough=False)]).run(t_end=1.0, h=0.1, out=out)
    err = e.value
    assert err.block == "boom" and "sensor saturated" in str(err) and len(err.results) == 2
    assert any("partial results could not be written" in n and "partial.csv" in n for n in err.__notes__)


class ErrorAt(Block):
    def __init__(self, name, t_err, status):
        super().__init__(name, (), ["y"], feedthrough=False)
        self.t_err, self.status, self.closed = t_err, status, False

    def step(self, t, h):
        return self.status if t >= self.t_err - 1e-12 else Status.OK

    def close(self):
        self.closed = True


@pytest.mark.parametrize("status", [Status.ERROR, Status.FATAL, Status.DISCARD])
def test_error_status_stops_run_naming_block_time_status(status):
    blk = ErrorAt("fmu_like", 0.2, status)
    with pytest.raises(CosimError) as e:
        System([blk]).run(t_end=1.0, h=0.1, discard_retries=3)
    assert e.value.block == "fmu_like" and e.value.status == status.name
    assert e.value.time == pytest.approx(0.2) and status.name in str(e.value)
    assert blk.closed
    if status == Status.DISCARD:
        assert "cannot roll back" in str(e.value)


def stiff_block(h_max):
    """Integrator x' = u that rejects steps longer than h_max (like an FMU returning Discard)."""

    def f(t, x, u, p):
        return u.copy()

    def upd(t, x, u, p):
        raise AssertionError

    blk = PythonBlock("stiff", updfcn=f, outfcn=lambda t, x, u, p: x, inputs=["u"], outputs=["x"], x0=[0.0],
                      feedthrough=False)
    original = blk.step

    def step(t, h):
        if h > h_max + 1e-15:
            return Status.DISCARD
        return original(t, h)

    blk.step = step
    return blk


def test_discard_is_retried_with_smaller_steps_after_rollback():
    h = 0.04
    res = System([ramp("r"), stiff_block(0.01)], [("r.y", "stiff.u")]).run(t_end=0.4, h=h, discard_retries=3,
                                                                          method="jacobi")
    # ZOH of u = t over each macro step, integrated exactly by any sub-division
    k = np.arange(11)
    np.testing.assert_allclose(res["stiff.x"], h * h * k * (k - 1) / 2, rtol=1e-12, atol=1e-15)
    with pytest.raises(CosimError) as e:
        System([ramp("r"), stiff_block(0.01)], [("r.y", "stiff.u")]).run(t_end=0.4, h=h, discard_retries=1)
    assert e.value.status == "DISCARD" and "1 halvings" in str(e.value) and e.value.block == "stiff"


def test_python_block_step_discarded_exception_returns_discard():
    def upd(t, x, u, p):
        raise StepDiscarded
    blk = PythonBlock("d", updfcn=upd, outfcn=lambda t, x, u, p: x, outputs=["x"], x0=[0.0], feedthrough=False)
    blk.setup(0.0, 0.1, 1)
    assert blk.step(0.0, 0.1) == Status.DISCARD and blk.x[0] == 0.0


def test_wiring_errors_are_all_listed_with_names():
    a = PythonBlock("a", outfcn=lambda t, x, u, p: [0.0, 0.0, 0.0], outputs=[Port("pos", 2, "m"), Port("f", 1, "N")],
                    feedthrough=False)
    b = PythonBlock("b", outfcn=lambda t, x, u, p: [0.0], inputs=[Port("pos", 3, "m"), Port("f", 1, "m"),
                                                                   Port("g", 1)], outputs=["y"])
    sys_ = System([a, b], [("a.pos", "b.pos"), ("a.f", "b.f"), ("a.nope", "b.g"), ("c.y", "b.g"),
                           ("b.y", "a.f"), ("a.f", "b.y")])
    with pytest.raises(WiringError) as e:
        sys_.run(t_end=1.0, h=0.1)
    text = str(e.value)
    assert "size mismatch: 'a.pos' has size 2, 'b.pos' has size 3" in text
    assert "unit mismatch: 'a.f' is in 'N', 'b.f' expects 'm'" in text
    assert "block 'a' has no output 'nope'" in text
    assert "no block named 'c'" in text
    assert "'b.g' is connected twice" in text
    assert "'a.f' is an input" not in text and "'b.y' is an output of 'b'" in text
    assert len(e.value.problems) >= 6


@pytest.mark.parametrize("bad, match", [
    (dict(h=0.0), "macro step h"), (dict(h=0.3), "must be an integer"), (dict(method="rk"), "method"),
    (dict(loops="ignore"), "loops"), (dict(t_end=-1.0), "t_end"), (dict(discard_retries=-1), "discard_retries"),
    (dict(record=["r.nope"]), "has no port 'nope'"),
])
def test_bad_run_arguments_raise(bad, match):
    kw = dict(t_end=1.0, h=0.1)
    kw.update(bad)
    with pytest.raises(ValueError, match=match):
        System([ramp("r")]).run(**kw)


@pytest.mark.parametrize("make, match", [
    (lambda: Port("a.b"), "without '.'"), (lambda: Port("a", 0), "size must be an integer >= 1"),
    (lambda: PythonBlock("x.y", outfcn=abs), "block name"),
    (lambda: PythonBlock("x", outfcn=abs, rate=0), "rate must be an integer >= 1"),
    (lambda: PythonBlock("x", outfcn=abs, outputs=["y"], feedthrough={"z": []}), "unknown output 'z'"),
    (lambda: PythonBlock("x", outfcn=abs, inputs=["u", "u"]), "duplicate inputs"),
    (lambda: PythonBlock("x", outfcn=abs, kind="hybrid"), "kind must be"),
    (lambda: TableSource("s", [0.0, 0.0], {"y": [1.0, 2.0]}), "strictly increasing"),
    (lambda: TableSource("s", [0.0, 1.0], {"y": [1.0, 2.0, 3.0]}), "must have 2 rows"),
])
def test_bad_block_definitions_raise(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_table_source_resamples_linear_signal_exactly_and_duplicate_block_refused():
    t = np.linspace(0.0, 1.0, 11)
    src = TableSource("traj", t, {"pose": np.column_stack([2 * t, -t])}, units={"pose": "m"})
    res = System([src]).run(t_end=1.0, h=0.04)
    np.testing.assert_allclose(res["traj.pose"], np.column_stack([2 * res.time, -res.time]), atol=1e-14)
    assert res.units["traj.pose"] == "m"
    with pytest.raises(WiringError, match="duplicate block name 'traj'"):
        System([src, src])


def test_results_table_and_csv_round_trip(tmp_path):
    t = np.linspace(0.0, 1.0, 5)
    src = TableSource("s", t, {"v": np.column_stack([t, t ** 2]), "w": np.sin(t)}, units={"v": "N"})
    res = System([src]).run(t_end=1.0, h=0.25)
    tab = res.table
    assert tab.dtype.names == ("time", "s.v[0]", "s.v[1]", "s.w")
    np.testing.assert_array_equal(tab["s.v[1]"], res["s.v"][:, 1])
    back = Results.from_csv(res.to_csv(tmp_path / "r.csv"))
    np.testing.assert_array_equal(back.data, res.data)
    np.testing.assert_array_equal(back.time, res.time)
    assert back.units == res.units
    s = res.summary()
    assert s["steps"] == 4 and s["real_time_factor"] > 0
    thin = Results.from_csv(res.to_csv(tmp_path / "thin.csv", every=3))
    np.testing.assert_array_equal(thin.time, res.time[[0, 3, 4]])  # the last row is always kept
    with pytest.raises(ValueError, match="every must be an integer >= 1"):
        res.to_csv(tmp_path / "x.csv", every=0)


def test_summary_reports_tracking_rms_and_callers_metrics_by_their_definitions():
    from cosim.identification.metrics import snr

    t = np.linspace(0.0, 1.0, 11)
    ref = np.column_stack([np.sin(t), np.cos(t)])
    meas = ref + np.array([0.1, -0.2])  # constant offsets: RMS = |offset|
    src = TableSource("s", t, {"ref": ref, "meas": meas})
    res = System([src]).run(t_end=1.0, h=0.1)
    s = res.summary(tracking={"pos": ("s.ref", "s.meas")}, metrics={"snr_db": (snr, "s.ref", "s.meas")})
    np.testing.assert_allclose(s["tracking_rms"]["pos"], [0.1, 0.2], rtol=1e-12)
    # the SNR of Eq. (6), brought by the caller: the runtime imports no identification code
    expected = 10 * np.log10(np.sum(ref ** 2, axis=0) / (11 * np.array([0.01, 0.04])))
    np.testing.assert_allclose(s["metrics"]["snr_db"], expected, rtol=1e-12)
    with pytest.raises(ValueError, match=r"metrics\['bad'\] must be \(function, target signal, estimate signal\)"):
        res.summary(metrics={"bad": ("s.ref", "s.meas")})


def test_a_block_without_rollback_says_so():
    from cosim.runtime.blocks import Block, RollbackError

    class Plain(Block):
        pass

    blk = Plain("plain", [], [])
    assert not blk.can_rollback
    with pytest.raises(RollbackError, match="block 'plain' \\(Plain\\) cannot roll back"):
        blk.save()
    with pytest.raises(RollbackError, match="cannot roll back"):
        blk.restore()


def test_an_input_and_an_output_of_the_same_name_are_no_loop():
    src = PythonBlock("src", outfcn=lambda t, x, u, p: [t], outputs=["x"], feedthrough=False)
    sat = PythonBlock("sat", outfcn=lambda t, x, u, p: [min(u[0], 0.5)], inputs=["x"], outputs=["x"])
    s = System([src, sat], [("src.x", "sat.x")])
    assert s.algebraic_loops() == []
    np.testing.assert_array_equal(s.run(t_end=1.0, h=0.5)["sat.x"], [0.0, 0.5, 0.5])


def test_a_block_feeding_its_own_feedthrough_input_sees_the_current_value():
    """u1 -> y1 -> u2 -> y2 inside one block, no cycle: y2 = 10 y1 at every communication point."""
    b = PythonBlock("b", outfcn=lambda t, x, u, p: [u[0] + 1.0, 10.0 * u[1]], inputs=["u1", "u2"],
                    outputs=["y1", "y2"], feedthrough={"y1": ["u1"], "y2": ["u2"]})
    src = PythonBlock("src", outfcn=lambda t, x, u, p: [t], outputs=["y"], feedthrough=False)
    s = System([src, b], [("src.y", "b.u1"), ("b.y1", "b.u2")])
    assert s.algebraic_loops() == []
    for method in ("jacobi", "gauss-seidel"):
        r = s.run(t_end=3.0, h=1.0, method=method)
        np.testing.assert_array_equal(r["b.y1"], [1.0, 2.0, 3.0, 4.0])
        np.testing.assert_array_equal(r["b.y2"], 10.0 * r["b.y1"])
    # a real self-loop is still refused, with its signals named
    loop = PythonBlock("c", outfcn=lambda t, x, u, p: [0.5 * u[0]], inputs=["u"], outputs=["y"])
    with pytest.raises(AlgebraicLoopError, match=r"c\.(u|y).*c\.(u|y)"):
        System([loop], [("c.y", "c.u")]).run(t_end=1.0, h=0.5)


def test_discrete_python_update_receives_the_block_step_h():
    """A discrete update that declares ``h`` gets the block's own step (rate x macro step); one that does not is
    called as before."""
    from cosim.runtime.blocks import PythonBlock
    from cosim.runtime.system import System

    seen = []

    def update(t, x, u, p, h):
        seen.append((t, h))
        return x + h * u

    one = PythonBlock("one", outfcn=lambda t, x, u, p: [1.0], outputs=["y"], feedthrough=False)
    fast = PythonBlock("fast", kind="discrete", updfcn=update, outfcn=lambda t, x, u, p: x, inputs=["u"],
                       outputs=["y"], x0=[0.0], feedthrough=False)
    slow = PythonBlock("slow", kind="discrete", updfcn=lambda t, x, u, p, **kw: x + kw["h"] * u,
                       outfcn=lambda t, x, u, p: x, inputs=["u"], outputs=["y"], x0=[0.0], feedthrough=False, rate=4)
    plain = PythonBlock("plain", kind="discrete", updfcn=lambda t, x, u, p: x + u, outfcn=lambda t, x, u, p: x,
                        inputs=["u"], outputs=["y"], x0=[0.0], feedthrough=False)
    res = System([one, fast, slow, plain], [("one.y", "fast.u"), ("one.y", "slow.u"), ("one.y", "plain.u")]).run(
        t_end=0.8, h=0.1)
    np.testing.assert_allclose(res["fast.y"][-1], 0.8, rtol=0, atol=1e-12)   # the integral of 1 over 0.8 s
    np.testing.assert_allclose(res["slow.y"][-1], 0.8, rtol=0, atol=1e-12)   # two steps of 0.4 s
    np.testing.assert_allclose(res["plain.y"][-1], 8.0, rtol=0, atol=1e-12)  # eight steps, no h
    assert [round(h, 12) for _, h in seen] == [0.1] * 8
    np.testing.assert_allclose([t for t, _ in seen], 0.1 * np.arange(8), rtol=0, atol=1e-12)
