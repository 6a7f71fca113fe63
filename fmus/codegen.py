"""C generation, the compiler and its flags per target, the cached compiled libraries: the one way C is built.

This is where the build writes files and runs processes (:mod:`symbolic` never does): CasADi's
code generator emits each Function (built with common subexpression elimination, ``cse=True``)
together with two batch entry points of one signature, ``(n, args, strides, res)``, with stride
0 for inputs shared by all samples:

- ``<f>_batch``, the per-sample driver: CasADi's C called once per sample (single calls, small
  batches);
- ``<f>_lanes``, the lane kernel: C generated here from the Function's instruction list, which
  evaluates blocks of :data:`LANES` samples with every operation applied across the samples of
  a block, so that the compiler turns it into SIMD instructions (:func:`_lane_kernel`).
  :class:`CompiledFunction` runs it for batches of at least :data:`LANES` samples.

:func:`compiled_library` compiles a set of C sources once per
content hash into the verified build cache (:mod:`fmus.cache`, ``cache_dir()/lib/<name>-<hash>/``),
so a second build of the same code is a file lookup. Both users go through it:
:func:`compile_functions` (the evaluators of :class:`symbolic.pgk6.Robot` and the on-line NARX
update, loaded with ctypes) and the FMU build (:mod:`fmus.build`, the generated model with the FMI
glue, which has neither batch entry point).

Build targets (:data:`TARGETS`), each with its own flags and its own cache key:

``"native"``
    The in-process library, used only on the machine that compiled it: ``-O3 -march=native
    -ffp-contract=off -fno-semantic-interposition -fvisibility=hidden``. The cache key
    holds the compiler's own expansion of ``-march=native`` (its predefined macros: ISA extensions
    and version), so a cache shared between machines (a network home, a copied folder) never
    loads a library built for another CPU. Only the batch entry points are exported; CasADi's helpers
    (``casadi_sq`` ...) are hidden and inlined instead of being called through the PLT. The
    floating-point semantics are IEEE, operation by operation: ``-ffp-contract=off`` keeps GNU C
    from fusing a multiply and an add into one FMA (rounded once instead of twice), so that the
    per-sample code, the lane kernels, CasADi's interpreter and the portable FMU binaries (whose
    baseline ISA has no FMA) all give the same bits. No ``-ffast-math`` family flag: linking a shared library with
    one pulls in ``crtfastmath.o``, which switches the whole process to flush-to-zero when the
    library loads (found by the property tests: numpy then loses its subnormal numbers), and
    ``-ffinite-math-only`` would let the compiler fold away the NaN of an unreachable pose.
``"portable"``
    The shipped FMU binaries: ``-O2`` and an explicit baseline ISA (:data:`BASELINE_ISA`,
    ``-march=x86-64 -mtune=generic`` on x86-64: SSE2, as every x86-64 CPU has it), never
    ``-march=native``, so that an FMU runs on any machine of its platform.
``"win64"``
    The same portable C and baseline cross-compiled for 64-bit Windows with mingw-w64
    (``x86_64-w64-mingw32-gcc``, Debian package ``gcc-mingw-w64-x86-64``) into a ``.dll``, when
    that compiler is installed (:func:`cross_compiler`); optional.

>>> import casadi as ca, numpy as np
>>> x = ca.SX.sym("x", 2)
>>> ev = compile_functions({"sq": ca.Function("doc_sq", [x], [x * x])}, "doc_sq")["sq"]
>>> ev.call1(np.array([3.0, -2.0]))[0].tolist()
[9.0, 4.0]
>>> ev(np.array([[1.0, 2.0], [3.0, 4.0]]), n=2)[0].tolist()
[[1.0, 4.0], [9.0, 16.0]]
"""

from __future__ import annotations

import ctypes
import functools
import logging
import os
import platform
import shutil
import subprocess
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from fmus.cache import CacheEntry, cache_dir, content_hash  # cache_dir, content_hash: re-exported (were defined here)

__all__ = [
    "cache_dir",
    "c_compiler",
    "cross_compiler",
    "generate_sources",
    "generate_c",
    "compile_shared",
    "compiled_library",
    "content_hash",
    "target_flags",
    "toolchain",
    "BASELINE_ISA",
    "TARGETS",
    "LANES",
    "CompiledFunction",
    "compile_functions",
]

log = logging.getLogger("fmus.codegen")

TARGETS = ("native", "portable", "win64")
_CACHE_FORMAT = "4"  # bump when the library cache layout changes, to invalidate old entries
_COMMON = ("-fno-math-errno",)  # sqrt/exp never set errno: no call into libm for the error path
# The flags of the in-process library (the machine that compiled it runs it). No -ffast-math family
# flag: at link time it adds crtfastmath.o, which sets flush-to-zero for the whole process on load.
# -ffp-contract=off: no fused multiply-add, so that the per-sample code, the lane kernels, CasADi's interpreter and
# the FMU binaries (whose baseline ISA has no FMA) give the same bits. -fno-builtin-fmin/fmax: GCC takes its fmin and
# fmax builtins for commutative and may swap their operands, which changes the sign of fmin(0., -0.); as plain
# calls they run in the order written.
_NATIVE = ("-O3", "-march=native", "-ffp-contract=off", "-fno-builtin-fmin", "-fno-builtin-fmax",
           "-fno-semantic-interposition", "-fvisibility=hidden", "-fPIC", "-shared")
_WIN64_CC = "x86_64-w64-mingw32-gcc"
# Only what must be visible: the batch drivers of the in-process library (built with -fvisibility=hidden).
_EXPORT = ('#if defined(_WIN32)\n#define PGK_EXPORT __declspec(dllexport)\n'
           '#elif defined(__GNUC__)\n#define PGK_EXPORT __attribute__((visibility("default")))\n'
           '#else\n#define PGK_EXPORT\n#endif\n')


def _baseline_isa() -> tuple[str, ...]:
    machine = platform.machine().lower()
    if machine in ("x86_64", "amd64"):
        return ("-march=x86-64", "-mtune=generic")
    if machine in ("aarch64", "arm64"):
        return ("-march=armv8-a",)
    return ()  # another CPU: the compiler's default target, which is its distribution's baseline


#: The explicit instruction-set baseline of the portable FMU binaries (x86-64: SSE2, no AVX/FMA).
BASELINE_ISA = _baseline_isa()


def c_compiler() -> str:
    """The C compiler command: ``$CC`` or the first of ``cc``, ``gcc``, ``clang`` on PATH."""
    cc = os.environ.get("CC")
    if cc:
        return cc
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return name
    raise RuntimeError("no C compiler found: install gcc or clang, or set $CC")


def cross_compiler(target: str = "win64") -> str | None:
    """The mingw-w64 cross compiler for ``target`` (``x86_64-w64-mingw32-gcc`` on PATH), or None when absent."""
    if target != "win64":
        raise ValueError(f"cross_compiler: target must be 'win64', got {target!r}")
    return shutil.which(_WIN64_CC)


def target_flags(target: str) -> tuple[str, ...]:
    """The compiler flags of a build target (see the module docstring), without warnings or includes."""
    if target == "native":
        return _NATIVE + _COMMON
    if target == "portable":
        return ("-O2", *BASELINE_ISA, "-fPIC", "-shared") + _COMMON
    if target == "win64":
        # -static-libgcc: the DLL needs nothing beyond the Windows system DLLs
        return ("-O2", "-march=x86-64", "-mtune=generic", "-shared", "-static-libgcc") + _COMMON
    raise ValueError(f"build target must be one of {TARGETS}, got {target!r}")


def _compiler_for(target: str) -> str:
    if target == "win64":
        cc = cross_compiler("win64")
        if cc is None:
            raise RuntimeError(f"the win64 target needs the mingw-w64 cross compiler {_WIN64_CC} "
                               "(Debian package gcc-mingw-w64-x86-64)")
        return cc
    return c_compiler()


@functools.lru_cache(maxsize=None)
def _compiler_identity(compiler: str, flags: tuple[str, ...]) -> str:
    """What the compiler makes of ``flags``: its predefined macros (version, target ISA extensions).

    For ``-march=native`` this is the host CPU as the compiler sees it, so it is part of the
    cache key of native libraries.
    """
    try:
        proc = subprocess.run([compiler, *[f for f in flags if f.startswith(("-m", "-O", "-f"))],
                               "-E", "-dM", "-x", "c", os.devnull], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise RuntimeError(f"C compiler {compiler!r} cannot be run: {exc}") from exc
    if proc.returncode != 0:
        raise RuntimeError(f"C compiler {compiler!r} rejects {' '.join(flags)}:\n{proc.stderr}")
    return "\n".join(sorted(proc.stdout.splitlines()))


def toolchain(target: str, extra_flags: Sequence[str] = ()) -> str:
    """A text that changes with the compiler, its version, its flags and (``"native"``) the host CPU.

    The part of a cache key that stands for "how the C was compiled".
    """
    compiler = _compiler_for(target)
    flags = (*target_flags(target), *extra_flags)
    return "\n".join([target, compiler, *flags, _compiler_identity(compiler, flags)])


def _batch_driver(function: ca.Function) -> str:
    """C source of ``<name>_batch(n, args, strides, res)`` looping ``function`` over ``n`` samples.

    The work arrays have the sizes CasADi reports for the Function, known here, so the driver
    holds no variable-length array.
    """
    name = function.name()
    out_sizes = [function.nnz_out(i) for i in range(function.n_out())]
    lines = [
        f"/* batch driver for {name}: inputs row-major (n x nnz_in), stride 0 = shared by all samples */",
        f"PGK_EXPORT int {name}_batch(long n, const casadi_real** args, const long* strides, casadi_real** res) {{",
        f"  const casadi_real* arg[{max(function.sz_arg(), 1)}];",
        f"  casadi_real* out[{max(function.sz_res(), 1)}];",
        f"  casadi_int iw[{max(function.sz_iw(), 1)}];",
        f"  casadi_real w[{max(function.sz_w(), 1)}];",
        "  for (long k = 0; k < n; ++k) {",
    ]
    for i in range(function.n_in()):
        lines.append(f"    arg[{i}] = args[{i}] + k * strides[{i}];")
    for j, size in enumerate(out_sizes):
        lines.append(f"    out[{j}] = res[{j}] + k * {size};")
    lines += [
        f"    if ({name}(arg, out, iw, w, 0)) return (int)(k + 1);",
        "  }",
        "  return 0;",
        "}",
        "",
    ]
    return "\n".join(lines)


#: Samples evaluated together by a lane kernel ``<f>_lanes`` (one block).
LANES = 8
_VECTOR = 4  # doubles per vector variable of a lane kernel: one AVX register, two SSE2 registers
_LANE_TYPE = "pgk_lanes_v"
_LANE_HEADER = (f"#if defined(__GNUC__)\n/* lane kernels: {LANES} samples per block, GCC/Clang vector extensions */\n"
                f"typedef double {_LANE_TYPE} __attribute__((vector_size({8 * _VECTOR})));\n")
# CasADi operations on whole vectors (the compiler emits one SIMD instruction per vector), printed as CasADi prints
# them (a scalar operand stands for a vector of it, as GCC's vector extensions define).
_VECTOR_OPS = {
    ca.OP_ASSIGN: "{0}", ca.OP_ADD: "{0} + {1}", ca.OP_SUB: "{0} - {1}", ca.OP_MUL: "{0} * {1}",
    ca.OP_DIV: "{0} / {1}", ca.OP_NEG: "-{0}", ca.OP_SQ: "{0} * {0}", ca.OP_TWICE: "2. * {0}", ca.OP_INV: "1. / {0}",
}
# CasADi operations evaluated lane by lane with the C that CasADi's code generator prints for them (C99 <math.h>:
# casadi_fabs, casadi_fmin ... are these functions), so that a lane gives the bits of the per-sample code.
_LANE_OPS = {
    ca.OP_SQRT: "sqrt({0})", ca.OP_EXP: "exp({0})", ca.OP_LOG: "log({0})",
    ca.OP_POW: "pow({0}, {1})", ca.OP_CONSTPOW: "pow({0}, {1})", ca.OP_SIN: "sin({0})", ca.OP_COS: "cos({0})",
    ca.OP_TAN: "tan({0})", ca.OP_ASIN: "asin({0})", ca.OP_ACOS: "acos({0})", ca.OP_ATAN: "atan({0})",
    ca.OP_ATAN2: "atan2({0}, {1})", ca.OP_SINH: "sinh({0})", ca.OP_COSH: "cosh({0})", ca.OP_TANH: "tanh({0})",
    ca.OP_ASINH: "asinh({0})", ca.OP_ACOSH: "acosh({0})", ca.OP_ATANH: "atanh({0})", ca.OP_FABS: "fabs({0})",
    ca.OP_FLOOR: "floor({0})", ca.OP_CEIL: "ceil({0})", ca.OP_FMOD: "fmod({0}, {1})",
    ca.OP_REMAINDER: "remainder({0}, {1})", ca.OP_COPYSIGN: "copysign({0}, {1})", ca.OP_FMIN: "fmin({0}, {1})",
    ca.OP_FMAX: "fmax({0}, {1})", ca.OP_HYPOT: "hypot({0}, {1})", ca.OP_ERF: "erf({0})",
    ca.OP_LOG1P: "log1p({0})", ca.OP_EXPM1: "expm1({0})", ca.OP_SIGN: "({0} < 0 ? -1 : {0} > 0 ? 1 : {0})",
    ca.OP_LT: "({0} < {1})", ca.OP_LE: "({0} <= {1})", ca.OP_EQ: "({0} == {1})", ca.OP_NE: "({0} != {1})",
    ca.OP_NOT: "(!{0})", ca.OP_AND: "({0} && {1})", ca.OP_OR: "({0} || {1})", ca.OP_IF_ELSE_ZERO: "({0} ? {1} : 0)",
}


def _c_double(value: float) -> str:
    value = float(value)
    if value != value:
        return "NAN"
    if value in (float("inf"), float("-inf")):
        return "INFINITY" if value > 0 else "(-INFINITY)"
    return repr(value)  # the shortest text that reads back as the same double


def _lane_kernel(function: ca.Function) -> str | None:
    """C source of ``<name>_lanes(n, args, strides, res)``: ``function`` on blocks of :data:`LANES` samples.

    Generated from the Function's instruction list, one C statement per CasADi operation applied
    to all the samples of a block at once: each value is an array of vectors (``[work value][lane]``),
    so that every arithmetic operation becomes SIMD instructions across samples. Operations without
    a vector form (``sin``, ``sqrt`` ...) run lane by lane with the C function CasADi's own code
    calls (a ``sin`` and a ``cos`` of one value in one loop, which the compiler turns into
    ``sincos``). The last block repeats its last sample in the unused lanes and stores only the
    valid ones. Every lane performs the same IEEE operations as the per-sample code, in the same
    order, so that with FMA contraction off (the native target) the results are the same bits.
    Same signature and strides as ``<name>_batch``. None when the Function has an operation
    outside :data:`_VECTOR_OPS` and :data:`_LANE_OPS` (its batch calls stay per sample).
    """
    name = function.name()
    out_sizes = [function.nnz_out(j) for j in range(function.n_out())]
    units = LANES // _VECTOR
    instructions = [(function.instruction_id(k), function.instruction_input(k), function.instruction_output(k))
                    for k in range(function.n_instructions())]
    # value numbering: value k is the output of instruction k; a work slot holds the value written last
    slot_value: dict[int, int] = {}
    operands: list[list[int]] = []
    trig: dict[tuple[int, int], int] = {}
    for k, (op, ins, outs) in enumerate(instructions):
        if op == ca.OP_INPUT or op == ca.OP_CONST:
            operands.append([])
        elif op == ca.OP_OUTPUT:
            operands.append([slot_value[ins[0]]])
        elif op in _VECTOR_OPS or op in _LANE_OPS:
            operands.append([slot_value[i] for i in ins])
            if op in (ca.OP_SIN, ca.OP_COS):
                trig.setdefault((operands[-1][0], op), k)
        else:
            return None
        if op != ca.OP_OUTPUT:
            slot_value[outs[0]] = k

    def lane(value: int) -> str:
        return f"v{value}[l / {_VECTOR}][l % {_VECTOR}]"

    body = [f"  long kk[{LANES}];", "  int l;",
            f"  for (l = 0; l < {LANES}; ++l) kk[l] = k0 + (l < m ? l : m - 1);  /* a partial block repeats its last "
            "sample */"]
    done: set[int] = set()  # the cos (sin) computed with its sin (cos)
    for k, (op, ins, outs) in enumerate(instructions):
        if k in done:
            continue
        args = operands[k]
        if op == ca.OP_OUTPUT:
            body.append(f"  for (l = 0; l < m; ++l) res[{outs[0]}][(k0 + l) * {out_sizes[outs[0]]} + {outs[1]}] = "
                        f"{lane(args[0])};")
            continue
        body.append(f"  {_LANE_TYPE} v{k}[{units}];")
        if op == ca.OP_INPUT:
            body.append(f"  for (l = 0; l < {LANES}; ++l) {lane(k)} = "
                        f"args[{ins[0]}][kk[l] * strides[{ins[0]}] + {ins[1]}];")
        elif op == ca.OP_CONST:
            c = _c_double(function.instruction_constant(k))
            body.append(f"  for (l = 0; l < {LANES}; ++l) {lane(k)} = {c};")
        elif op in _VECTOR_OPS:
            body.append("  " + " ".join(f"v{k}[{u}] = " + _VECTOR_OPS[op].format(*[f"v{a}[{u}]" for a in args]) + ";"
                                        for u in range(units)))
        elif op in (ca.OP_SIN, ca.OP_COS) and trig[args[0], op] == k and (args[0], ca.OP_SIN + ca.OP_COS - op) in trig:
            other = trig[args[0], ca.OP_SIN + ca.OP_COS - op]
            sin_v, cos_v = (k, other) if op == ca.OP_SIN else (other, k)
            done.add(other)
            body.append(f"  {_LANE_TYPE} v{other}[{units}];")
            body.append(f"  for (l = 0; l < {LANES}; ++l) {{ double x = {lane(args[0])}; {lane(sin_v)} = sin(x); "
                        f"{lane(cos_v)} = cos(x); }}")
        else:
            body.append(f"  for (l = 0; l < {LANES}; ++l) {lane(k)} = " + _LANE_OPS[op].format(*map(lane, args)) + ";")
    return "\n".join([
        f"/* lane kernel for {name}: {LANES} samples per block, inputs and strides as {name}_batch */",
        f"static void {name}_lanes_block(const casadi_real** args, const long* strides, casadi_real** res, long k0, "
        "long m) {",
        *body,
        "}",
        f"PGK_EXPORT int {name}_lanes(long n, const casadi_real** args, const long* strides, casadi_real** res) {{",
        f"  for (long k0 = 0; k0 < n; k0 += {LANES}) {name}_lanes_block(args, strides, res, k0, n - k0 < {LANES} ? "
        f"n - k0 : {LANES});",
        "  return 0;",
        "}",
        "",
    ])


def generate_sources(functions: Sequence[ca.Function], name: str, with_forward: bool = False,
                     batch: bool = True, lanes: bool = True) -> dict[str, str]:
    """The C of ``functions`` and their batch drivers: ``{"<name>.c": text, "<name>.h": text}``.

    Parameters
    ----------
    functions : sequence of casadi.Function
        Named SX Functions; their names become the C symbols.
    name : str
        Base name of the files (a valid C identifier).
    with_forward : bool
        Also emit the first-order forward-mode derivative ``fwd1_<f>`` of each Function.
    batch : bool
        Append the batch drivers ``<f>_batch`` (the in-process evaluators); the FMU sources leave them out.
    lanes : bool
        With ``batch``, also append the lane kernels ``<f>_lanes`` (:func:`_lane_kernel`) of the
        Functions that have one, for compilers with GCC's vector extensions (GCC, Clang).
    """
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": "double", "casadi_int": "long long int"})
    for f in functions:
        gen.add(f)
        if with_forward:
            gen.add(f.forward(1))
    with tempfile.TemporaryDirectory() as tmp:  # CasADi writes files only; they are read back at once
        gen.generate(tmp + os.sep)
        c_text = (Path(tmp) / f"{name}.c").read_text()
        h_text = (Path(tmp) / f"{name}.h").read_text()
    if batch:
        c_text += ("\n/* ---- batch drivers (pgk-cosim) ---- */\n" + _EXPORT
                   + "".join(_batch_driver(f) for f in functions))
        kernels = [k for k in (_lane_kernel(f) for f in functions) if k] if lanes else []
        if kernels:
            c_text += "\n/* ---- lane kernels (pgk-cosim) ---- */\n" + _LANE_HEADER + "".join(kernels) + "#endif\n"
    return {f"{name}.c": c_text, f"{name}.h": h_text}


def generate_c(
    functions: list[ca.Function], name: str, directory: Path, with_forward: bool = False, lanes: bool = True
) -> Path:
    """Write :func:`generate_sources` into ``directory`` (created if needed); returns ``<directory>/<name>.c``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for fname, text in generate_sources(functions, name, with_forward, lanes=lanes).items():
        (directory / fname).write_text(text)
    return directory / f"{name}.c"


def _compile(compiler: str, flags: Sequence[str], sources: Sequence[Path], output: Path,
             include_dirs: Sequence[Path]) -> None:
    cmd = [compiler, *flags, *[f"-I{d}" for d in include_dirs], *[str(s) for s in sources], "-o", str(output), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"C compilation failed ({' '.join(cmd)}):\n{proc.stderr}")


def compile_shared(
    sources: list[Path], output: Path, include_dirs=(), extra_flags=(), target: str = "portable"
) -> Path:
    """Compile C ``sources`` into the shared library ``output`` with the flags of ``target`` (no cache).

    Raises
    ------
    RuntimeError
        The compiler failed; the message holds its command line and stderr.
    """
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    _compile(_compiler_for(target), (*target_flags(target), *extra_flags), sources, output, include_dirs)
    return output


def compiled_library(name: str, sources: Mapping[str, str], units: Sequence[str] | None = None,
                     include_dirs: Sequence[Path] = (), extra_flags: Sequence[str] = (),
                     target: str = "portable") -> Path:
    """The shared library compiled from ``sources``, once per content hash: ``cache_dir()/lib/<name>-<hash>/<name>.so``.

    Parameters
    ----------
    name : str
        Library name (a C identifier).
    sources : mapping
        File name -> C text of every source and header; they are kept beside the library in ``src/``.
    units : sequence of str, optional
        The translation units to compile (names in ``sources``); every ``.c`` file by default.
    include_dirs : sequence of Path
        Include folders besides ``src/`` (e.g. the FMI headers).
    extra_flags : sequence of str
        Compiler flags added to those of ``target`` (:func:`target_flags`).
    target : {"portable", "native", "win64"}
        The build target (module docstring); ``"win64"`` gives ``<name>.dll``.

    The hash covers the sources, the translation units, the compiler command, what the compiler
    makes of the target flags (for ``"native"``: the host CPU) and the CasADi version. The sources
    and the library are written atomically into a verified cache entry (:mod:`fmus.cache`): a
    corrupted or truncated file is rebuilt, never loaded, and concurrent builders compile once.

    Raises
    ------
    RuntimeError
        The compiler failed (the message holds its stderr), or the target's compiler is absent.
    """
    units = [n for n in sources if n.endswith(".c")] if units is None else list(units)
    missing = [u for u in units if u not in sources]
    if missing:
        raise ValueError(f"{name}: translation units {missing} are not among the sources {sorted(sources)}")
    compiler = _compiler_for(target)
    flags = (*target_flags(target), *extra_flags)
    key = content_hash(_CACHE_FORMAT, name, *units, toolchain(target, extra_flags), ca.__version__,
                       *(f"{fname}\0{text}" for fname, text in sorted(sources.items())))
    entry = CacheEntry("lib", name, key)
    lib_rel = f"{name}{'.dll' if target == 'win64' else '.so'}"
    src_rels = {fname: f"src/{fname}" for fname in sources}

    def build(e: CacheEntry) -> None:
        for fname, text in sources.items():
            if not e.ready(src_rels[fname]):
                e.write_text(src_rels[fname], text)
        src = e.path("src")
        log.info("%s: compiling %d C file%s for the %s target (%s)", name, len(units), "s"[:len(units) != 1],
                 target, " ".join(flags))
        start = time.perf_counter()
        e.write_with(lib_rel, lambda tmp: _compile(compiler, flags, [src / u for u in units], tmp,
                                                   (src, *include_dirs)))
        log.debug("%s: compiled in %.1f s", name, time.perf_counter() - start)

    return entry.obtain([*src_rels.values(), lib_rel], build)[lib_rel]


_ONE = ctypes.c_long(1)  # the sample count of one-sample calls, made once (read-only)


class CompiledFunction:
    """A casadi Function evaluated through its generated, compiled C, one sample or a batch per call.

    Parameters
    ----------
    library : ctypes.CDLL
        The loaded shared library holding ``<name>_batch`` (and ``<name>_lanes`` when generated).
    function : casadi.Function
        The symbolic Function (for names and sizes); all inputs and outputs must be dense.

    Notes
    -----
    *Two C entry points.* A batch of at least :data:`LANES` samples runs through the lane kernel
    ``<name>_lanes`` (SIMD across samples, :func:`_lane_kernel`) when the library has one; single
    samples, smaller batches and :meth:`bind` run the per-sample driver ``<name>_batch``. Both
    perform the same IEEE operations per sample, and the native target compiles without FMA
    contraction, so the two give the same bits: which one ran never shows in a result.

    *Threads.* One instance may be shared by any number of threads. Each :meth:`__call__` builds
    its own pointer arrays and output arrays; :meth:`call1` copies through buffers private to the
    calling thread (``threading.local``, made on a thread's first call); the generated C keeps its
    work values on the C stack. No lock is taken, and ctypes releases the GIL during the C call,
    so threads evaluating batches run in parallel. The zero-argument call made by :meth:`bind`
    works on the caller's own buffers: one thread at a time may use it.
    """

    def __init__(self, library: ctypes.CDLL, function: ca.Function):
        self.function = function
        self.name = function.name()
        self.n_in = function.n_in()
        self.n_out = function.n_out()
        self.in_sizes = [function.nnz_in(i) for i in range(self.n_in)]
        self.out_shapes = [function.size_out(j) for j in range(self.n_out)]
        self.out_sizes = [function.nnz_out(j) for j in range(self.n_out)]
        for i in range(self.n_in):
            if not function.sparsity_in(i).is_dense():
                raise ValueError(f"{self.name}: input {function.name_in(i)} must be dense")
        for j in range(self.n_out):
            if not function.sparsity_out(j).is_dense():
                raise ValueError(f"{self.name}: output {function.name_out(j)} must be dense")
        #: the shared library file the evaluator runs (``ctypes.CDLL._name``)
        self.library_path = getattr(library, "_name", None)
        signature = [ctypes.c_long, ctypes.POINTER(ctypes.c_void_p), ctypes.POINTER(ctypes.c_long),
                     ctypes.POINTER(ctypes.c_void_p)]
        self._batch = getattr(library, f"{self.name}_batch")
        self._batch.restype, self._batch.argtypes = ctypes.c_int, signature
        # the one-sample entry without argtypes: called only with ctypes objects made here, it skips
        # ctypes' per-argument conversion (half the cost of a one-sample call)
        self._batch1 = library[f"{self.name}_batch"]
        self._batch1.restype = ctypes.c_int
        try:
            self._lanes = getattr(library, f"{self.name}_lanes")
            self._lanes.restype, self._lanes.argtypes = ctypes.c_int, signature
        except AttributeError:       # an operation without a lane form, or a compiler without vector extensions
            self._lanes = None
        #: samples per block of the lane kernel (batches of at least this many use it); 0 without one
        self.lanes = LANES if self._lanes is not None else 0
        self._in_ptrs = ctypes.c_void_p * max(self.n_in, 1)
        self._out_ptrs = ctypes.c_void_p * max(self.n_out, 1)
        self._stride_array = ctypes.c_long * max(self.n_in, 1)
        self._local = threading.local()  # call1's buffers, one set per thread

    def bind(self, inputs, outputs):
        """A zero-argument call evaluating one sample on the caller's fixed buffers, with no copies.

        ``inputs`` and ``outputs`` are C-contiguous float64 arrays of sizes ``nnz_in`` and
        ``nnz_out``; their addresses are taken once, so the caller updates them in place
        between calls (the fastest path, e.g. for per-sample loops in a co-simulation step).
        The buffers are the caller's: one thread at a time may use the returned call.
        """
        inputs, outputs = list(inputs), list(outputs)
        if len(inputs) != self.n_in or len(outputs) != self.n_out:
            raise TypeError(f"{self.name} binds {self.n_in} inputs and {self.n_out} outputs, "
                            f"got {len(inputs)} and {len(outputs)}")
        arrays = inputs + outputs
        for a, size in zip(arrays, self.in_sizes + self.out_sizes):
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous
                    and a.size == size):
                raise ValueError(f"{self.name}: buffers must be C-contiguous float64 arrays of sizes "
                                 f"{self.in_sizes + self.out_sizes}, got "
                                 f"{[getattr(b, 'size', None) for b in arrays]}")
        args = self._in_ptrs(*[a.ctypes.data for a in inputs])
        res = self._out_ptrs(*[a.ctypes.data for a in outputs])
        strides = self._stride_array()
        entry, name = self._batch1, self.name

        def call() -> None:
            status = entry(_ONE, args, strides, res)
            if status:
                raise RuntimeError(f"{name}: generated C returned status {status}")

        call.buffers = (arrays, args, res, strides)  # kept alive as long as the call
        return call

    def _buffers1(self):
        """This thread's fixed buffers for :meth:`call1` (inputs, outputs, pointer arrays), made on first use."""
        ins = [np.empty(s) for s in self.in_sizes]
        outs = [np.empty(s) for s in self.out_sizes]
        one = (ins, outs, self._in_ptrs(*[a.ctypes.data for a in ins]),
               self._out_ptrs(*[o.ctypes.data for o in outs]), self._stride_array())
        self._local.one = one
        return one

    def call1(self, *inputs) -> list[np.ndarray]:
        """Evaluate one sample through this thread's fixed buffers (the low-overhead path); returns fresh arrays."""
        if len(inputs) != self.n_in:
            raise TypeError(f"{self.name} takes {self.n_in} inputs, got {len(inputs)}")
        try:
            ins, outs, args, res, strides = self._local.one
        except AttributeError:
            ins, outs, args, res, strides = self._buffers1()
        for buf, x in zip(ins, inputs):
            buf[...] = x
        status = self._batch1(_ONE, args, strides, res)
        if status != 0:
            raise RuntimeError(f"{self.name}: generated C returned status {status}")
        return [o.copy() for o in outs]

    def __call__(self, *inputs: np.ndarray, n: int | None = None) -> list[np.ndarray]:
        """Evaluate for ``n`` samples (``None``: one sample).

        Each input is either ``(nnz_in,)`` (shared by all samples) or ``(n, nnz_in)``; the
        arrays are used as given when they are C-contiguous float64. Returns one array per
        output, shaped ``(n, nnz_out)`` (or ``(nnz_out,)`` for one sample), column-major
        flattening for matrix outputs as in CasADi. Batches of at least :attr:`lanes` samples
        run through the lane kernel (class notes).

        Raises
        ------
        ValueError
            An input of another shape (the message names it, the shapes allowed and the one given).
        """
        if len(inputs) != self.n_in:
            raise TypeError(f"{self.name} takes {self.n_in} inputs, got {len(inputs)}")
        count = 1 if n is None else int(n)
        if count < 1:
            raise ValueError(f"{self.name}: n must be >= 1, got {n!r}")
        keep = [np.ascontiguousarray(x, dtype=np.float64) for x in inputs]
        strides = self._stride_array()
        for i, (a, size) in enumerate(zip(keep, self.in_sizes)):
            if a.size == size and (a.ndim <= 1 or n is None):
                continue                                  # one value shared by all samples: stride 0
            if n is not None and a.ndim == 2 and a.shape == (count, size):
                strides[i] = size
                continue
            allowed = f"({size},)" + ("" if n is None else f" or ({count}, {size})")
            raise ValueError(f"{self.name}: input {i} ({self.function.name_in(i)}) must have shape {allowed}, "
                             f"got {a.shape}")
        outs = [np.empty((count, size) if n is not None else size) for size in self.out_sizes]
        entry = self._lanes if self._lanes is not None and count >= LANES else self._batch
        status = entry(count, self._in_ptrs(*[a.ctypes.data for a in keep]), strides,
                       self._out_ptrs(*[o.ctypes.data for o in outs]))
        if status != 0:
            raise RuntimeError(f"{self.name}: generated C returned status {status}")
        return outs


def compile_functions(functions: dict[str, ca.Function], name: str) -> dict[str, CompiledFunction]:
    """Generate, compile for this machine (the ``"native"`` target, cached by content hash and CPU,
    :func:`compiled_library`) and load ``functions``.

    The evaluator backend ``compiled`` of :mod:`symbolic.evaluation`.

    Parameters
    ----------
    functions : dict
        Name -> casadi.Function; each Function's own name is its C symbol.
    name : str
        A label for the library file (a C identifier).

    Returns
    -------
    dict
        Name -> :class:`CompiledFunction`.
    """
    log.info("%s: generating C for %d function%s", name, len(functions), "s"[:len(functions) != 1])
    sources = generate_sources(list(functions.values()), name)
    # the in-process target; CasADi's entry points hidden too, so that only the batch drivers are exported
    lib_path = compiled_library(name, sources, target="native", extra_flags=("-DCASADI_SYMBOL_EXPORT=",))
    library = ctypes.CDLL(str(lib_path))
    return {key: CompiledFunction(library, f) for key, f in functions.items()}
