"""Generated C against the symbolic Functions, the batch driver and the build cache."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from conftest import random_states
from fmus import codegen as compiled


def _random_inputs(robot, name, n, rng):
    f = robot.functions[name]
    pose, vel, acc = random_states(robot, n, seed=int(rng.integers(1 << 30)))
    by_name = {"pose": pose, "vel": vel, "acc": acc, "Qm": 20 + 5 * rng.standard_normal((n, 6)),
               "q": robot.ik(pose) + 1e-3 * rng.standard_normal((n, 6)),
               "payload_mass": rng.uniform(0.5, 4.0, (n, 1)), "viscous": rng.uniform(0, 5, (n, 6)),
               "coulomb": rng.uniform(0, 2, (n, 6))}
    return [by_name[f.name_in(i)] for i in range(f.n_in())]


@pytest.mark.parametrize("name", ["in_out", "ik", "jacobian", "actuators", "fk_residual", "mass_matrix", "energy",
                                  "inverse_dynamics", "forward_dynamics"])
def test_generated_c_equals_symbolic_bit_for_bit(robot, name):
    """The lane kernel (a batch of 2 blocks and a partial one), the per-sample C and CasADi's interpreter give the
    same bits: every path performs the same IEEE operations, and the native target fuses no multiply-add."""
    rng = np.random.default_rng(abs(hash(name)) % 1000)
    ev = robot.evaluators[name]
    assert ev.lanes == compiled.LANES
    n = 2 * compiled.LANES + 3
    inputs = _random_inputs(robot, name, n, rng)
    f = robot.functions[name]
    c_out = ev(*inputs, n=n)                                             # lane kernel
    small = ev(*[x[:3] for x in inputs], n=3)                            # per-sample driver (n < LANES)
    for k in range(n):
        sym = f(*[x[k] for x in inputs])
        sym = sym if isinstance(sym, (list, tuple)) else [sym]
        one = ev.call1(*[x[k] for x in inputs])
        for j, s in enumerate(sym):
            np.testing.assert_array_equal(c_out[j][k], np.array(s).ravel(order="F"))
            np.testing.assert_array_equal(one[j], c_out[j][k])
            if k < 3:
                np.testing.assert_array_equal(small[j][k], c_out[j][k])


def _every_operation() -> ca.Function:
    """A Function of (x, y) using every operation the lane kernel knows (checked against its tables)."""
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    exprs = [x + y, x - y, x * y, x / y, -x, x * x, 2 * x, 1 / x, ca.sqrt(x), ca.exp(x), ca.log(x), x ** y, x ** 3.5,
             ca.sin(x), ca.cos(x), ca.cos(y), ca.tan(x), ca.asin(x), ca.acos(x), ca.atan(x), ca.atan2(x, y),
             ca.sinh(x), ca.cosh(x), ca.tanh(x), ca.asinh(x), ca.acosh(x), ca.atanh(x), ca.fabs(x), ca.floor(x),
             ca.ceil(x), ca.fmod(x, y), ca.remainder(x, y), ca.copysign(x, y), ca.fmin(x, y), ca.fmax(x, y),  # 33, 34
             ca.hypot(x, y), ca.erf(x), ca.log1p(x), ca.expm1(x), ca.sign(x), x < y, x <= y, x == y, x != y,
             ca.logic_not(x), ca.logic_and(x, y), ca.logic_or(x, y), ca.if_else(x, y, 0), 3.25 * x - 0.5]
    return ca.Function("every_op", [x, y], [ca.vertcat(*exprs)], ["x", "y"], ["z"])


def test_lane_kernel_covers_every_operation_with_the_bits_of_the_per_sample_code(tmp_path, monkeypatch):
    """Special values included (signed zeros, infinities, NaN, out-of-domain arguments): each operation of the lane
    kernel gives the per-sample C's bits and CasADi's interpreter's, in full blocks and in the partial last one."""
    monkeypatch.setenv("PGK_COSIM_CACHE", str(tmp_path))
    f = _every_operation()
    used = {f.instruction_id(k) for k in range(f.n_instructions())}
    known = set(compiled._VECTOR_OPS) | set(compiled._LANE_OPS)
    assert known - {ca.OP_ASSIGN} <= used <= known | {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST}
    ev = compiled.compile_functions({"f": f}, "every_op")["f"]
    assert ev.lanes == compiled.LANES
    special = [0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 2.0, -3.0, 1e-310, 1e300, -1e300, np.inf, -np.inf, np.nan]
    xy = np.array([(a, b) for a in special for b in special])
    rng = np.random.default_rng(7)
    xy = np.vstack([xy, rng.uniform(-4, 4, (37, 2))])        # 233 samples: 29 full blocks and a partial one
    n = xy.shape[0]
    assert n % compiled.LANES
    lanes = ev(xy[:, :1], xy[:, 1:], n=n)[0]
    interp = np.array(f.map(n)(xy[:, 0], xy[:, 1])).T
    # CasADi's interpreter answers fmin(0., -0.) = 0. where C's fmin (CasADi's generated code) answers -0.
    fmin_fmax = np.isin(np.arange(interp.shape[1]), [33, 34])
    with np.errstate(all="ignore"):
        for k in range(n):
            one = ev.call1(xy[k, :1], xy[k, 1:])[0]
            for got, label in ((lanes[k], "lane kernel"), (interp[k], "CasADi's interpreter")):
                same = (got.view(np.uint64) == one.view(np.uint64)) | (np.isnan(got) & np.isnan(one))
                if label != "lane kernel":
                    same |= fmin_fmax & (got == one)
                assert same.all(), (f"{label} differs from the per-sample C at x, y = {xy[k].tolist()} in outputs "
                                    f"{np.flatnonzero(~same).tolist()}: {got[~same]} != {one[~same]}")


def test_lane_kernel_blocks_partial_blocks_and_small_batches(robot):
    """Every batch size around the block (per-sample below LANES, lane kernel from LANES on) gives each sample the
    bits of its one-sample call; a NaN in one sample stays in its own row, inside a block."""
    ev = robot.evaluators["inverse_dynamics"]
    pose, vel, acc = random_states(robot, 3 * compiled.LANES + 1, seed=21)
    prm = (np.array([robot.params.payload_mass]), robot.params.viscous, robot.params.coulomb)
    one = np.array([ev.call1(pose[k], vel[k], acc[k], *prm)[0] for k in range(pose.shape[0])])
    for n in range(1, pose.shape[0] + 1):
        np.testing.assert_array_equal(ev(pose[:n], vel[:n], acc[:n], *prm, n=n)[0], one[:n], err_msg=f"n = {n}")
    bad = acc.copy()
    bad[compiled.LANES + 3, 2] = np.nan
    out = ev(pose, vel, bad, *prm, n=pose.shape[0])[0]
    assert np.isnan(out[compiled.LANES + 3]).all()
    others = np.arange(pose.shape[0]) != compiled.LANES + 3
    np.testing.assert_array_equal(out[others], one[others])


def test_a_function_without_a_lane_form_runs_per_sample(tmp_path, monkeypatch):
    """A call of another Function (an operation the lane kernel does not have) leaves the batch per sample."""
    monkeypatch.setenv("PGK_COSIM_CACHE", str(tmp_path))
    x = ca.SX.sym("x")
    inner = ca.Function("inner_op", [x], [ca.sin(x)], {"never_inline": True})
    f = ca.Function("outer_op", [x], [2 * inner(x)])
    assert ca.OP_CALL in {f.instruction_id(k) for k in range(f.n_instructions())}
    assert compiled._lane_kernel(f) is None
    ev = compiled.compile_functions({"f": f}, "no_lanes")["f"]
    assert ev.lanes == 0
    xs = np.linspace(-1, 1, 3 * compiled.LANES)[:, None]
    np.testing.assert_array_equal(ev(xs, n=xs.shape[0])[0][:, 0], 2 * np.sin(xs[:, 0]))


def test_batch_inputs_of_another_shape_are_an_error(robot):
    ev = robot.evaluators["ik"]
    with pytest.raises(ValueError, match=r"ik: input 0 \(pose\) must have shape \(6,\) or \(4, 6\), got \(3, 6\)"):
        ev(np.zeros((3, 6)), n=4)
    with pytest.raises(ValueError, match=r"ik: input 0 \(pose\) must have shape \(6,\), got \(5,\)"):
        ev(np.zeros(5))
    with pytest.raises(ValueError, match=r"ik: n must be >= 1, got 0"):
        ev(np.zeros(6), n=0)


def test_batch_shares_stride_zero_inputs(robot):
    pose, vel, acc = random_states(robot, 5, seed=3)
    f = robot.evaluators["inverse_dynamics"]
    z = np.zeros(6)
    shared = f(pose, vel, acc, np.array([2.5]), z, z, n=5)[0]
    per_sample = f(pose, vel, acc, np.full((5, 1), 2.5), np.zeros((5, 6)), np.zeros((5, 6)), n=5)[0]
    np.testing.assert_array_equal(shared, per_sample)


def test_cache_is_reused_and_keyed_by_content(tmp_path, monkeypatch):
    monkeypatch.setenv("PGK_COSIM_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 2)
    f = ca.Function("sq_test", [x], [x * x], ["x"], ["y"])
    first = compiled.compile_functions({"sq": f}, "cache_probe")
    libs = list((tmp_path / "lib").glob("cache_probe-*/cache_probe.so"))
    assert len(libs) == 1
    mtime = libs[0].stat().st_mtime_ns
    again = compiled.compile_functions({"sq": f}, "cache_probe")
    assert libs[0].stat().st_mtime_ns == mtime  # no recompilation
    np.testing.assert_allclose(again["sq"](np.array([3.0, -2.0]))[0], [9.0, 4.0])
    np.testing.assert_allclose(first["sq"].call1([1.5, 2.0])[0], [2.25, 4.0])
    g = ca.Function("sq_test", [x], [x * x + 1], ["x"], ["y"])
    compiled.compile_functions({"sq": g}, "cache_probe")
    assert len(list((tmp_path / "lib").glob("cache_probe-*/cache_probe.so"))) == 2


def test_compiler_error_is_reported(tmp_path):
    bad = tmp_path / "bad.c"
    bad.write_text("int f( { return 0; }\n")
    with pytest.raises(RuntimeError, match=r"C compilation failed .*bad.c"):
        compiled.compile_shared([bad], tmp_path / "bad.so")


def test_wrong_input_count(robot):
    with pytest.raises(TypeError, match="ik takes 1 inputs, got 2"):
        robot.evaluators["ik"](np.zeros(6), np.zeros(6))
    with pytest.raises(TypeError, match="ik takes 1 inputs, got 2"):
        robot.evaluators["ik"].call1(np.zeros(6), np.zeros(6))


def test_bind_evaluates_in_place_on_fixed_buffers(robot):
    f = robot.evaluators["ik"]
    pose = robot.params.home_pose.copy()
    q = np.empty(6)
    call = f.bind([pose], [q])
    call()
    np.testing.assert_array_equal(q, robot.ik(pose))
    pose[2] += 0.01  # updated in place: the next call sees it
    call()
    np.testing.assert_array_equal(q, robot.ik(pose))
    with pytest.raises(ValueError, match=r"ik: buffers must be C-contiguous float64 arrays of sizes \[6, 6\]"):
        f.bind([np.zeros(5)], [q])
    with pytest.raises(TypeError, match="ik binds 1 inputs and 1 outputs, got 2 and 1"):
        f.bind([pose, pose], [q])


def test_one_library_cache_serves_evaluators_and_fmus(tmp_path, monkeypatch):
    """compiled_library is the one compile path: keyed by sources and flags, used by the FMU build too."""
    monkeypatch.setenv("PGK_COSIM_CACHE", str(tmp_path))
    sources = {"k.c": "double k_twice(double x) { return 2.0 * x; }\n"}
    plain = compiled.compiled_library("k", sources)
    assert plain.parent.parent == tmp_path / "lib" and (plain.parent / "src" / "k.c").read_text() == sources["k.c"]
    assert compiled.compiled_library("k", sources) == plain                           # a file lookup
    assert compiled.compiled_library("k", sources, extra_flags=("-DUNUSED=1",)) != plain   # flags are in the key
    with pytest.raises(ValueError, match=r"k: translation units \['other.c'\] are not among the sources \['k.c'\]"):
        compiled.compiled_library("k", sources, units=("other.c",))

    from _fmu_helpers import discrete_model
    from fmus import build_fmu

    fmu = build_fmu(discrete_model(), 2, golden=False)
    assert fmu.parent.parent == tmp_path / "fmu"
    assert list((tmp_path / "lib").glob("Filter2-*/Filter2.so"))                       # compiled in the same cache
    assert not list(fmu.parent.glob("*.so"))


# -- build flags per target ------------------------------------------------------------------------

def _tool(name):
    import shutil

    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} (binutils) is needed to inspect a shared library")
    return path


def _dynamic_symbols(lib) -> set:
    import subprocess

    out = subprocess.run([_tool("nm"), "-D", "--defined-only", str(lib)], capture_output=True, text=True,
                         check=True).stdout
    return {line.split()[-1] for line in out.splitlines() if line.strip()}


def _calls(lib) -> list[str]:
    import re
    import subprocess

    text = subprocess.run([_tool("objdump"), "-d", str(lib)], capture_output=True, text=True, check=True).stdout
    return re.findall(r"\bcall\w*\s+[0-9a-f]+\s+<([^>]+)>", text)


def test_native_library_exports_the_batch_entry_points_only_and_inlines_casadi_helpers(tmp_path, monkeypatch):
    """The issue's 24 calls of casadi_sq through the PLT: gone with -fvisibility=hidden -fno-semantic-interposition."""
    monkeypatch.setenv("PGK_COSIM_CACHE", str(tmp_path))
    x = ca.SX.sym("x", 3)
    f = ca.Function("sqsum", [x], [ca.vertcat(x[0] ** 2 + x[1] ** 2, x[2] ** 2 * x[0] ** 2)])
    ev = compiled.compile_functions({"f": f}, "inline_probe")["f"]
    np.testing.assert_allclose(ev.call1(np.array([1.0, 2.0, 3.0]))[0], [5.0, 9.0], rtol=1e-15)
    (lib,) = (tmp_path / "lib").glob("inline_probe-*/inline_probe.so")
    source = next((tmp_path / "lib").glob("inline_probe-*/src/inline_probe.c")).read_text()
    assert "casadi_sq(" in source                                    # the generated C calls the helper
    helper = "inline_probe_sq"                                       # casadi_sq, prefixed by CasADi
    assert _dynamic_symbols(lib) == {"sqsum_batch", "sqsum_lanes"}
    assert not [c for c in _calls(lib) if helper in c]
    # the same C with the flags used before (global helpers in a -fPIC library): called through the PLT
    before = compiled.compile_shared([lib.parent / "src" / "inline_probe.c"], tmp_path / "before.so")
    assert helper in _dynamic_symbols(before)
    assert f"{helper}@plt" in _calls(before)


def test_target_flags_are_explicit(monkeypatch):
    native, portable = compiled.target_flags("native"), compiled.target_flags("portable")
    assert {"-O3", "-march=native", "-fno-semantic-interposition", "-fvisibility=hidden"} <= set(native)
    # IEEE operation by operation (no FMA), fmin/fmax in their written order: lane kernels give per-sample bits
    assert {"-ffp-contract=off", "-fno-builtin-fmin", "-fno-builtin-fmax"} <= set(native)
    # no -ffast-math family flag: it would let the compiler drop NaN/inf, and crtfastmath.o would set
    # flush-to-zero for the whole process (test_loading_the_native_library_keeps_subnormal_numbers)
    fast = {"-ffast-math", "-funsafe-math-optimizations", "-ffinite-math-only", "-Ofast"}
    assert not fast & set(native) and not fast & set(portable)
    assert "-march=native" not in portable and set(compiled.BASELINE_ISA) <= set(portable)
    assert "-march=native" not in compiled.target_flags("win64")
    with pytest.raises(ValueError, match=r"build target must be one of \('native', 'portable', 'win64'\), got 'arm'"):
        compiled.target_flags("arm")


def test_native_cache_key_holds_the_host_cpu(tmp_path, monkeypatch):
    monkeypatch.setenv("PGK_COSIM_CACHE", str(tmp_path))
    native = compiled.toolchain("native")
    assert "__x86_64__" in native or "__aarch64__" in native
    import pathlib

    flags = pathlib.Path("/proc/cpuinfo").read_text() if pathlib.Path("/proc/cpuinfo").is_file() else ""
    if " avx2 " in flags:                                   # the host's ISA is in the key, not in the portable one
        assert "__AVX2__" in native and "__AVX2__" not in compiled.toolchain("portable")
    sources = {"k.c": "double k_twice(double x) { return 2.0 * x; }\n"}
    here = compiled.compiled_library("k", sources, target="native")
    real = compiled._compiler_identity

    def other_cpu(compiler, flags):                         # the same cache seen from another CPU
        text = real(compiler, flags)
        return text + "\n#define __OTHER_CPU__ 1" if "-march=native" in flags else text

    monkeypatch.setattr(compiled, "_compiler_identity", other_cpu)
    there = compiled.compiled_library("k", sources, target="native")
    assert there != here and there.parent.parent == here.parent.parent
    assert compiled.compiled_library("k", sources, target="portable") not in (here, there)


def test_loading_the_native_library_keeps_subnormal_numbers(robot):
    """A library linked with a -ffast-math family flag sets flush-to-zero for the whole process when it
    loads (crtfastmath.o); the native target must leave the importer's floating-point environment alone."""
    import subprocess
    import sys

    code = ("import numpy as np; from symbolic.pgk6 import Robot; r = Robot.default(); r.ik(r.params.home_pose); "
            "x = np.float64(1e-308) * np.float64(1e-10); print(repr(float(x)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert float(out) > 0.0, f"subnormal result flushed to zero after loading the native library: {out!r}"


def test_nan_and_inf_still_reach_the_callers_of_the_native_library(robot):
    """The native flags must not fold away the NaN of an unreachable pose or an inf input."""
    from symbolic.errors import WorkspaceError

    z = np.zeros(6)
    prm = (np.array([robot.params.payload_mass]), robot.params.viscous, robot.params.coulomb)
    far = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])                   # beyond every rod's reach
    ev = robot.evaluators
    assert np.isnan(ev["ik"].call1(far)[0]).all()
    assert not np.isfinite(ev["inverse_dynamics"].call1(far, z, z, *prm)[0]).any()
    bad = robot.params.home_pose.copy()
    bad[3] = np.nan
    assert not np.isfinite(ev["inverse_dynamics"].call1(bad, z, z, *prm)[0]).any()
    assert not np.isfinite(ev["forward_dynamics"].call1(robot.params.home_pose, z, np.full(6, np.inf), *prm)[0]).all()
    with pytest.raises(WorkspaceError, match="leg 1 cannot reach pose"):
        robot.ik(far)
    with pytest.raises(WorkspaceError):
        robot.inverse_dynamics(far, z, z)
    with pytest.raises(WorkspaceError):
        robot.forward_dynamics(far, z, z)
