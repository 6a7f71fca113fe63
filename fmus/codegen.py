"""C generation, the compiler and the content-hash cache of compiled libraries: the one way generated C is built.

This is where the build writes files and runs processes (:mod:`symbolic` never does): CasADi's
code generator emits each Function (built with common subexpression elimination, ``cse=True``)
together with a batch driver ``<f>_batch`` that evaluates ``N`` samples in one call, with stride
0 for inputs shared by all samples; :func:`compiled_library` compiles a set of C sources once,
with the system C compiler (``$CC`` or ``cc``), into ``cache_dir()/lib/<name>-<hash>/``, keyed by
a hash of the sources and the compiler command, so a second build of the same code is a file
lookup. Both users go through it: :func:`compile_functions` (the evaluators of
:class:`symbolic.pgk6.Robot` and the on-line NARX update, loaded with ctypes) and the FMU build
(:mod:`fmus.build`, the generated model with the FMI glue).

>>> import casadi as ca, numpy as np
>>> x = ca.SX.sym("x", 2)
>>> ev = compile_functions({"sq": ca.Function("doc_sq", [x], [x * x])}, "doc_sq")["sq"]
>>> ev.call1(np.array([3.0, -2.0]))[0].tolist()
[9.0, 4.0]
>>> ev(np.array([[1.0, 2.0], [3.0, 4.0]]), n=2)[0].tolist()
[[1.0, 4.0], [9.0, 16.0]]
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = [
    "cache_dir",
    "c_compiler",
    "generate_sources",
    "generate_c",
    "compile_shared",
    "compiled_library",
    "content_hash",
    "file_lock",
    "CompiledFunction",
    "compile_functions",
]

_CFLAGS = ("-O2", "-fPIC", "-shared", "-fno-math-errno")
_CACHE_FORMAT = "2"  # bump when the library cache layout changes, to invalidate old entries


def cache_dir() -> Path:
    """The build cache: ``$PGK_COSIM_CACHE`` or ``~/.cache/pgk-cosim`` (created on demand)."""
    path = Path(os.environ.get("PGK_COSIM_CACHE", Path.home() / ".cache" / "pgk-cosim"))
    path.mkdir(parents=True, exist_ok=True)
    return path


def c_compiler() -> str:
    """The C compiler command: ``$CC`` or the first of ``cc``, ``gcc``, ``clang`` on PATH."""
    cc = os.environ.get("CC")
    if cc:
        return cc
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return name
    raise RuntimeError("no C compiler found: install gcc or clang, or set $CC")


def _batch_driver(function: ca.Function) -> str:
    """C source of ``<name>_batch(n, args, strides, res)`` looping ``function`` over ``n`` samples."""
    name = function.name()
    out_sizes = [function.nnz_out(i) for i in range(function.n_out())]
    lines = [
        f"/* batch driver for {name}: inputs row-major (n x nnz_in), stride 0 = shared by all samples */",
        f"int {name}_batch(long n, const casadi_real** args, const long* strides, casadi_real** res) {{",
        "  casadi_int sz_arg, sz_res, sz_iw, sz_w;",
        f"  {name}_work(&sz_arg, &sz_res, &sz_iw, &sz_w);",
        "  const casadi_real* arg[sz_arg > 0 ? sz_arg : 1];",
        "  casadi_real* out[sz_res > 0 ? sz_res : 1];",
        "  casadi_int iw[sz_iw > 0 ? sz_iw : 1];",
        "  casadi_real w[sz_w > 0 ? sz_w : 1];",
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


def generate_sources(functions: Sequence[ca.Function], name: str, with_forward: bool = False) -> dict[str, str]:
    """The C of ``functions`` and their batch drivers: ``{"<name>.c": text, "<name>.h": text}``.

    Parameters
    ----------
    functions : sequence of casadi.Function
        Named SX Functions; their names become the C symbols.
    name : str
        Base name of the files (a valid C identifier).
    with_forward : bool
        Also emit the first-order forward-mode derivative ``fwd1_<f>`` of each Function.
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
    c_text += "\n/* ---- batch drivers (pgk-cosim) ---- */\n" + "".join(_batch_driver(f) for f in functions)
    return {f"{name}.c": c_text, f"{name}.h": h_text}


def generate_c(
    functions: list[ca.Function], name: str, directory: Path, with_forward: bool = False
) -> Path:
    """Write :func:`generate_sources` into ``directory`` (created if needed); returns ``<directory>/<name>.c``."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    for fname, text in generate_sources(functions, name, with_forward).items():
        (directory / fname).write_text(text)
    return directory / f"{name}.c"


def compile_shared(
    sources: list[Path], output: Path, include_dirs=(), extra_flags=()
) -> Path:
    """Compile C ``sources`` into the shared library ``output`` with the system compiler (no cache).

    Raises
    ------
    RuntimeError
        The compiler failed; the message holds its command line and stderr.
    """
    output = Path(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    cmd = _compiler_command(extra_flags)
    cmd += [f"-I{d}" for d in include_dirs]
    cmd += [str(s) for s in sources] + ["-o", str(output), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"C compilation failed ({' '.join(cmd)}):\n{proc.stderr}")
    return output


def content_hash(*parts: str) -> str:
    """The SHA-256 hex digest of ``parts``, each terminated by a NUL (so that ``("ab", "c") != ("a", "bc")``)."""
    hasher = hashlib.sha256()
    for part in parts:
        hasher.update(part.encode())
        hasher.update(b"\0")
    return hasher.hexdigest()


def _compiler_command(extra_flags=()) -> list[str]:
    return [c_compiler(), *_CFLAGS, *extra_flags]


@contextlib.contextmanager
def file_lock(folder: Path):
    """An exclusive lock on ``folder`` (a ``.lock`` file in it): parallel processes build its content once."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def compiled_library(name: str, sources: Mapping[str, str], units: Sequence[str] | None = None,
                     include_dirs: Sequence[Path] = (), extra_flags: Sequence[str] = ()) -> Path:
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
        Compiler flags added to ``-O2 -fPIC -shared -fno-math-errno``.

    The hash covers the sources, the translation units, the compiler command and the CasADi
    version. The library is compiled under a lock and renamed into place, so concurrent builders
    compile it once and never see a partial file.

    Raises
    ------
    RuntimeError
        The compiler failed (the message holds its stderr).
    """
    units = [n for n in sources if n.endswith(".c")] if units is None else list(units)
    missing = [u for u in units if u not in sources]
    if missing:
        raise ValueError(f"{name}: translation units {missing} are not among the sources {sorted(sources)}")
    key = content_hash(_CACHE_FORMAT, name, *units, " ".join(_compiler_command(extra_flags)), ca.__version__,
                       *(f"{fname}\0{text}" for fname, text in sorted(sources.items())))
    folder = cache_dir() / "lib" / f"{name}-{key[:20]}"
    lib = folder / f"{name}.so"
    if lib.is_file():
        return lib
    with file_lock(folder):
        if not lib.is_file():
            src = folder / "src"
            src.mkdir(exist_ok=True)
            for fname, text in sources.items():
                (src / fname).write_text(text)
            tmp_lib = folder / f".{name}.{os.getpid()}.so"
            compile_shared([src / u for u in units], tmp_lib, include_dirs=(src, *include_dirs),
                           extra_flags=extra_flags)
            os.replace(tmp_lib, lib)
    return lib


class CompiledFunction:
    """A casadi Function evaluated through its generated, compiled C, one sample or a batch per call.

    Parameters
    ----------
    library : ctypes.CDLL
        The loaded shared library holding ``<name>`` and ``<name>_batch``.
    function : casadi.Function
        The symbolic Function (for names and sizes); all inputs and outputs must be dense.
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
        self._batch = getattr(library, f"{self.name}_batch")
        self._batch.restype = ctypes.c_int
        self._batch.argtypes = [
            ctypes.c_long,
            ctypes.POINTER(ctypes.c_void_p),
            ctypes.POINTER(ctypes.c_long),
            ctypes.POINTER(ctypes.c_void_p),
        ]
        self._args = (ctypes.c_void_p * max(self.n_in, 1))()
        self._res = (ctypes.c_void_p * max(self.n_out, 1))()
        self._strides = (ctypes.c_long * max(self.n_in, 1))()
        # Fixed buffers for the one-sample fast path: their addresses never change.
        self._in1 = [np.empty(s) for s in self.in_sizes]
        self._out1 = [np.empty(s) for s in self.out_sizes]
        self._args1 = (ctypes.c_void_p * max(self.n_in, 1))(*[a.ctypes.data for a in self._in1])
        self._res1 = (ctypes.c_void_p * max(self.n_out, 1))(*[o.ctypes.data for o in self._out1])
        self._strides1 = (ctypes.c_long * max(self.n_in, 1))()

    def bind(self, inputs, outputs):
        """A zero-argument call evaluating one sample on the caller's fixed buffers, with no copies.

        ``inputs`` and ``outputs`` are C-contiguous float64 arrays of sizes ``nnz_in`` and
        ``nnz_out``; their addresses are taken once, so the caller updates them in place
        between calls (the fastest path, e.g. for per-sample loops in a co-simulation step).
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
        args = (ctypes.c_void_p * max(self.n_in, 1))(*[a.ctypes.data for a in inputs])
        res = (ctypes.c_void_p * max(self.n_out, 1))(*[a.ctypes.data for a in outputs])
        strides = (ctypes.c_long * max(self.n_in, 1))()
        entry, name = self._batch, self.name

        def call() -> None:
            status = entry(1, args, strides, res)
            if status:
                raise RuntimeError(f"{name}: generated C returned status {status}")

        call.buffers = (arrays, args, res, strides)  # kept alive as long as the call
        return call

    def call1(self, *inputs) -> list[np.ndarray]:
        """Evaluate one sample through fixed buffers (the low-overhead path); returns fresh arrays."""
        if len(inputs) != self.n_in:
            raise TypeError(f"{self.name} takes {self.n_in} inputs, got {len(inputs)}")
        for buf, x in zip(self._in1, inputs):
            buf[:] = x
        status = self._batch(1, self._args1, self._strides1, self._res1)
        if status != 0:
            raise RuntimeError(f"{self.name}: generated C returned status {status}")
        return [o.copy() for o in self._out1]

    def __call__(self, *inputs: np.ndarray, n: int | None = None) -> list[np.ndarray]:
        """Evaluate for ``n`` samples (``None``: one sample).

        Each input is either ``(nnz_in,)`` (shared by all samples) or ``(n, nnz_in)``; the
        arrays are used as given when they are C-contiguous float64. Returns one array per
        output, shaped ``(n, nnz_out)`` (or ``(nnz_out,)`` for one sample), column-major
        flattening for matrix outputs as in CasADi.
        """
        if len(inputs) != self.n_in:
            raise TypeError(f"{self.name} takes {self.n_in} inputs, got {len(inputs)}")
        count = 1 if n is None else int(n)
        keep = []
        for i, x in enumerate(inputs):
            a = np.ascontiguousarray(x, dtype=np.float64)
            keep.append(a)
            self._args[i] = a.ctypes.data
            self._strides[i] = 0 if a.ndim <= 1 else self.in_sizes[i]
        outs = []
        for j in range(self.n_out):
            o = np.empty((count, self.out_sizes[j]) if n is not None else self.out_sizes[j])
            outs.append(o)
            self._res[j] = o.ctypes.data
        status = self._batch(count, self._args, self._strides, self._res)
        if status != 0:
            raise RuntimeError(f"{self.name}: generated C returned status {status}")
        return outs


def compile_functions(functions: dict[str, ca.Function], name: str) -> dict[str, CompiledFunction]:
    """Generate, compile (cached by content hash, :func:`compiled_library`) and load ``functions``.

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
    lib_path = compiled_library(name, generate_sources(list(functions.values()), name))
    library = ctypes.CDLL(str(lib_path))
    return {key: CompiledFunction(library, f) for key, f in functions.items()}
