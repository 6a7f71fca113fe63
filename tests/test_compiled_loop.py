"""The compiled run loop (engine="compiled") against the Python loop: the same rows, statuses, errors and terminations,
with blocks called in C (kernels) and in Python (callbacks); plans it cannot run are refused or left to Python."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.runtime.blocks import Block, Port, PythonBlock, Status, TableSource
from cosim.runtime.system import CosimError, System


def gain(name, k, rate=1, feedthrough=True):
    return PythonBlock(name, outfcn=lambda t, x, u, p: k * u, inputs=["u"], outputs=["y"], feedthrough=feedthrough,
                       rate=rate)


def lag(name, tau, rate=1):
    """A first-order lag integrated by RK4 (continuous state, no feedthrough)."""
    return PythonBlock(name, updfcn=lambda t, x, u, p: (u - x) / tau, outfcn=lambda t, x, u, p: x, inputs=["u"],
                       outputs=["y"], x0=[0.0], substeps=3, feedthrough=False, rate=rate)


def both(make, **kw):
    """The results of the same system run by the Python loop and by the compiled loop."""
    out = {}
    for engine in ("python", "compiled"):
        out[engine] = make().run(engine=engine, **kw)
        assert out[engine].info["engine"] == engine
    return out["python"], out["compiled"]


def same(a, b):
    np.testing.assert_array_equal(a.time, b.time)
    np.testing.assert_array_equal(a.data, b.data)  # bit for bit, NaN where NaN
    assert [s[0] for s in a.signals] == [s[0] for s in b.signals]


@pytest.mark.parametrize("method", ["gauss-seidel", "jacobi"])
def test_feedback_loop_with_slow_blocks_is_the_same_bit_for_bit(method):
    t = np.linspace(0.0, 2.0, 41)

    def make():
        src = TableSource("ref", t, {"r": np.sin(3 * t)})
        return System([src, gain("ctrl", 4.0), lag("plant", 0.2), lag("slow", 0.5, rate=3), gain("hold", 2.0, rate=4),
                       PythonBlock("err", outfcn=lambda t_, x, u, p: [u[0] - u[1]], inputs=["r", "y"], outputs=["e"])],
                      [("ref.r", "err.r"), ("plant.y", "err.y"), ("err.e", "ctrl.u"), ("ctrl.y", "plant.u"),
                       ("plant.y", "slow.u"), ("slow.y", "hold.u")])

    py, c = both(make, t_end=2.0, h=0.01, method=method)
    same(py, c)
    assert np.ptp(c["slow.y"]) > 0.1 and np.ptp(c["hold.y"]) > 0.1  # the slow blocks did move
    np.testing.assert_array_equal(c["hold.y"][1:4], c["hold.y"][1])  # held between its steps of 4 h


def test_every_recorded_input_and_output():
    def make():
        return System([TableSource("s", [0.0, 1.0], {"v": [0.0, 2.0]}), gain("g", 3.0)], [("s.v", "g.u")])

    py, c = both(make, t_end=1.0, h=0.125, record=["g.u", "g.y", "s.v"])
    same(py, c)
    np.testing.assert_allclose(c["g.y"], 3.0 * c["g.u"], rtol=0, atol=0)


class Counter(Block):
    """Counts its steps; returns WARNING at odd steps and TERMINATED at ``stop`` (s)."""

    def __init__(self, name, stop=None, reached=None):
        super().__init__(name, (), [Port("n")], feedthrough=False)
        self.stop, self.reached = stop, reached

    def setup(self, t0, h, n_steps):
        self.y[:] = 0.0

    def step(self, t, h):
        self.y[0] += 1.0
        if self.stop is not None and t + h >= self.stop - 1e-12:
            self.terminated_at = self.reached if self.reached is not None else t + h
            self.terminate_reason = "done"
            return Status.TERMINATED
        return Status.WARNING if int(self.y[0]) % 2 else Status.OK


@pytest.mark.parametrize("reached", [None, 0.25])
def test_a_terminate_request_ends_both_loops_alike(reached):
    py, c = both(lambda: System([Counter("c", stop=0.5, reached=reached), gain("g", 2.0)], [("c.n", "g.u")]),
                 t_end=1.0, h=0.1)
    same(py, c)
    assert c.info["terminated"] == py.info["terminated"] and c.info["terminated"]["block"] == "c"
    assert len(c) == (6 if reached is None else 5)  # to t_{k+1} when the block reached it, else t_k
    assert c.info["warnings"] == py.info["warnings"] == 2 and c.info["completed"] is False  # steps 1 and 3


def raising(t_fail, exc=FloatingPointError("sensor saturated")):
    def out(t, x, u, p):
        if t > t_fail + 1e-12:
            raise exc
        return [t]

    return PythonBlock("boom", outfcn=out, inputs=["u"], outputs=["y"])


@pytest.mark.parametrize("phase", ["resolve", "step"])
def test_a_block_that_raises_is_reported_alike(phase):
    def make():
        blocks = [PythonBlock("src", outfcn=lambda t, x, u, p: [1.0], outputs=["y"], feedthrough=False), raising(0.3)]
        if phase == "step":  # outfcn runs at the end of its step: the step from 0.3 s raises
            blocks[1] = PythonBlock("boom", updfcn=lambda t, x, u, p: x, outfcn=raising(0.3).outfcn, inputs=["u"],
                                    outputs=["y"], x0=[0.0], kind="discrete", feedthrough=False)
        return System(blocks, [("src.y", "boom.u")])

    errors = {}
    for engine in ("python", "compiled"):
        with pytest.raises(CosimError) as e:
            make().run(t_end=1.0, h=0.1, engine=engine)
        errors[engine] = e.value
    py, c = errors["python"], errors["compiled"]
    assert (c.block, c.status, c.time) == (py.block, py.status, py.time) == ("boom", "EXCEPTION", py.time)
    assert str(c) == str(py) and "sensor saturated" in str(c)
    assert isinstance(c.__cause__, FloatingPointError)
    same(py.results, c.results)


def test_an_error_status_is_reported_alike():
    class Failing(Counter):
        def step(self, t, h):
            return Status.ERROR if t >= 0.2 - 1e-12 else Status.OK

    errors = []
    for engine in ("python", "compiled"):
        with pytest.raises(CosimError) as e:
            System([Failing("f")]).run(t_end=1.0, h=0.1, engine=engine)
        errors.append(e.value)
    py, c = errors
    assert str(c) == str(py) and c.status == "ERROR" and c.time == pytest.approx(0.2)
    same(py.results, c.results)


def test_keyboard_interrupt_in_a_python_block_is_not_wrapped():
    for engine in ("python", "compiled"):
        with pytest.raises(KeyboardInterrupt):
            System([PythonBlock("src", outfcn=lambda t, x, u, p: [1.0], outputs=["y"], feedthrough=False),
                    raising(0.2, KeyboardInterrupt())], [("src.y", "boom.u")]).run(t_end=1.0, h=0.1, engine=engine)


def test_profile_times_every_block():
    res = System([TableSource("s", [0.0, 1.0], {"v": [0.0, 1.0]}), gain("g", 2.0)], [("s.v", "g.u")]).run(
        t_end=1.0, h=0.01, profile=True, engine="compiled")
    assert set(res.info["block_time_s"]) == {"s", "g"} and all(v > 0 for v in res.info["block_time_s"].values())


def test_plans_the_compiled_loop_cannot_run():
    def loop():
        return System([gain("g1", 0.5), gain("g2", 0.4)], [("g1.y", "g2.u"), ("g2.y", "g1.u")])

    with pytest.raises(ValueError, match="engine='compiled' cannot run this system: an algebraic loop"):
        loop().run(t_end=0.2, h=0.1, loops="iterate", engine="compiled")
    assert loop().run(t_end=0.2, h=0.1, loops="iterate").info["engine"] == "python"  # auto: Python
    strings = PythonBlock("s", outfcn=lambda t, x, u, p: ["a"], outputs=[Port("txt", type="String")],
                          feedthrough=False)
    with pytest.raises(ValueError, match="String, Binary or 64-bit integer signals are recorded"):
        System([strings]).run(t_end=0.2, h=0.1, engine="compiled")
    with pytest.raises(ValueError, match="engine must be one of"):
        System([strings]).run(t_end=0.2, h=0.1, engine="c")


# -- third-party FMUs: the Modelica Reference-FMUs (the fixture of test_reference_fmus.py) ---------------------------
def _reference_fmus():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    for p in (root.parent / "shared" / "fixtures" / "reference-fmus", Path("/work/shared/fixtures/reference-fmus")):
        if p.is_dir():
            return p
    return None


REFERENCE = _reference_fmus()


@pytest.mark.skipif(REFERENCE is None, reason="Reference-FMU fixtures not found (see tests/test_reference_fmus.py)")
@pytest.mark.parametrize("version, model, t_end, h, options", [
    ("2.0", "BouncingBall", 3.0, 0.01, {}), ("3.0", "BouncingBall", 3.0, 0.01, {}),
    ("3.0", "BouncingBall", 3.0, 0.05, {"event_mode": True, "early_return": True}),  # events and early returns in C
    ("2.0", "Stair", 10.0, 0.2, {}), ("3.0", "Stair", 10.0, 0.2, {}),  # terminate requests
    ("2.0", "VanDerPol", 2.0, 0.01, {}), ("3.0", "Dahlquist", 5.0, 0.1, {}),
])
def test_reference_fmus_run_alike_in_both_loops(version, model, t_end, h, options):
    from cosim.runtime.blocks import FMUBlock

    path = REFERENCE / version / f"{model}.fmu"
    blocks = {}

    def make():
        blocks["m"] = FMUBlock(path, "m", **options)
        return System([blocks["m"]])

    out = {}
    for engine in ("python", "compiled"):
        out[engine] = make().run(t_end=t_end, h=h, engine=engine)
        out[engine, "events"] = (blocks["m"].events, blocks["m"].early_returns)
    same(out["python"], out["compiled"])
    assert out["python"].info.get("terminated") == out["compiled"].info.get("terminated")
    assert out["python", "events"] == out["compiled", "events"]
    if options:
        assert out["compiled", "events"][0] >= 2 and out["compiled", "events"][1] >= 2


@pytest.mark.skipif(REFERENCE is None, reason="Reference-FMU fixtures not found (see tests/test_reference_fmus.py)")
def test_an_fmu_with_string_ports_steps_through_its_python_method_in_the_compiled_loop():
    from cosim.runtime.blocks import FMUBlock

    t = np.linspace(0.0, 1.0, 11)
    record = ["m.Float64_continuous_output", "m.Int32_output", "m.Boolean_output", "m.Float32_continuous_output"]

    with FMUBlock(REFERENCE / "3.0" / "Feedthrough.fmu", "m") as m:
        m.setup(0.0, 0.1, 10)
        assert m.native_kernel() is None  # its String and Binary ports go through Python channels

    def make():
        m = FMUBlock(REFERENCE / "3.0" / "Feedthrough.fmu", "m")
        src = PythonBlock("src", outfcn=lambda tk, x, u, p: [3.0 * tk, np.floor(10 * tk + 1e-9), float(tk > 0.5)],
                          outputs=[Port("x"), Port("n", type="Int32"), Port("b", type="Boolean")], feedthrough=False)
        return System([src, m], [("src.x", "m.Float64_continuous_input"), ("src.x", "m.Float32_continuous_input"),
                                 ("src.n", "m.Int32_input"), ("src.b", "m.Boolean_input")])

    py, c = both(make, t_end=1.0, h=0.1, record=record)
    same(py, c)
    np.testing.assert_array_equal(c["m.Int32_output"], np.floor(10 * t + 1e-9))
    np.testing.assert_array_equal(c["m.Boolean_output"], (t > 0.5).astype(float))
    np.testing.assert_allclose(c["m.Float32_continuous_output"], 3.0 * t, rtol=1e-7)


def test_the_identifier_kernel_learns_alike_and_reports_a_non_finite_sample():
    from cosim.identification.blocks import IdentifierBlock
    from cosim.identification.narx import NARX

    t = np.arange(80, dtype=float)
    U = np.column_stack([np.sin(0.1 * t), np.cos(0.07 * t)])
    Y = np.column_stack([U[:, 0] + 0.3 * U[:, 1] ** 2, 0.5 * U[:, 1]])

    def make(Yd=Y):
        blk = IdentifierBlock("ident", NARX(input_lags=2, output_lags=1, hidden=3, learning_rate=0.2, method="online",
                                            scaling="none", random_state=1),
                              input_range=(U.min(0) - 0.1, U.max(0) + 0.1), output_range=(Y.min(0) - 0.1, Y.max(0) + 0.1),
                              chunk=5)
        make.blk = blk
        return System([TableSource("src", t, {"u": U, "y": Yd}), blk], [("src.u", "ident.u"), ("src.y", "ident.y")])

    runs = {}
    for engine in ("python", "compiled"):
        runs[engine] = make().run(t_end=t[-1], h=1.0, engine=engine)
        runs[engine, "w"] = make.blk.fitted_model().weights_
    same(runs["python"], runs["compiled"])
    assert np.isfinite(runs["compiled"]["ident.y_hat"][5:]).all()
    for k, v in runs["python", "w"].items():
        np.testing.assert_array_equal(runs["compiled", "w"][k], v)
    bad = Y.copy()
    bad[40:, 0] = np.nan
    messages = []
    for engine in ("python", "compiled"):
        with pytest.raises(CosimError) as e:
            make(bad).run(t_end=t[-1], h=1.0, engine=engine)
        messages.append(str(e.value))
    assert messages[0] == messages[1] and "non-finite sample" in messages[1] and "'ident'" in messages[1]


@pytest.mark.parametrize("source, includes", [("cosim/runtime/native.c", True),
                                              ("cosim/identification/study/engine.c", False)])
def test_the_native_c_compiles_without_warnings(source, includes):
    # the libraries are built without -Werror (another compiler's new warning must not break them): the
    # warnings are caught here instead
    import os
    import subprocess
    from pathlib import Path

    from fmus.build import fmi_headers_dir
    from fmus.codegen import c_compiler

    path = Path(__file__).resolve().parents[1] / source
    cmd = [c_compiler(), "-O2", "-Wall", "-Wextra", "-Werror", "-c", "-o", os.devnull, f"-I{path.parent}", str(path)]
    if includes:
        cmd.insert(-1, f"-I{fmi_headers_dir()}")
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
