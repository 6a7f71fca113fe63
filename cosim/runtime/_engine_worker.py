"""The child process of :func:`cosim.runtime.engines.run_ssp`: one unpacked SSP run by Ecos or libcosim, rows to a file.

Run by file path (``python _engine_worker.py SPEC.json``), so that it imports numpy and the engine
only, and so that an engine that aborts (libcosim throws C++ exceptions past its C API) ends this
process, not the caller's. SPEC holds ``engine``, ``folder`` (an unpacked SSP), ``t0``, ``h``, ``n``,
``outputs`` (``[component, variable, kind, value reference]``, kind ``"real"`` / ``"integer"``),
``starts`` (per component ``[variable, value reference, FMI type, value]``: the archive's bound
values), ``parameter_set`` (the name of the archive's parameter sets, or null) and ``result`` (the
``.npy`` file to write, ``n + 1`` rows by one column per output). An error is printed as one line
``ERROR <message>`` on stderr, with exit status 3.
"""

from __future__ import annotations

import ctypes
import importlib
import importlib.metadata
import json
import sys
import time

import numpy as np

__all__ = ["import_ecospy"]

_TBB = "libtbb.so.12"


class EngineError(RuntimeError):
    """What an engine refused or failed at, in one line."""


def import_ecospy():
    """Import and return ``ecospy``, first loading oneTBB from PyPI's ``tbb`` package where the system has none.

    ``ecospy``'s library needs ``libtbb.so.12``. The ``tbb`` wheel puts it in the environment's
    ``lib`` folder, where the dynamic loader does not look. Once it is loaded (``RTLD_GLOBAL``),
    the loader resolves ``ecospy``'s dependency by its soname, so no ``LD_LIBRARY_PATH`` is needed.

    Raises
    ------
    ImportError
        ``ecospy`` is not installed, or oneTBB is found neither on the system nor in ``tbb``.
    """
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(_TBB, mode=ctypes.RTLD_GLOBAL)
        except OSError:
            _load_pip_tbb()
    try:
        return importlib.import_module("ecospy")
    except OSError as exc:
        raise ImportError(f"ecospy is installed but its library does not load: {exc}; install oneTBB "
                          "(pip install tbb, or the system package libtbb12)") from None


def _load_pip_tbb() -> None:
    try:
        files = importlib.metadata.files("tbb") or []
    except importlib.metadata.PackageNotFoundError:
        return  # importing ecospy then names the missing library
    for f in files:
        if f.name == _TBB:
            ctypes.CDLL(str(f.locate()), mode=ctypes.RTLD_GLOBAL)
            return


def run_ecos(spec: dict) -> np.ndarray:
    """Rows of every output at ``t0 + k h``, ``k = 0..n``, from Ecos."""
    ecospy = import_ecospy()
    outputs, n = spec["outputs"], int(spec["n"])
    rows = np.empty((n + 1, len(outputs)))
    with ecospy.EcosSimulation(ssp_path=spec["folder"], step_size=float(spec["h"])) as sim:
        getters = [(sim.get_real if kind == "real" else sim.get_integer, f"{b}::{v}") for b, v, kind, _ in outputs]
        if not sim.init(start_time=float(spec["t0"]), parameter_set=spec["parameter_set"]):
            raise EngineError(f"Ecos could not initialise the system: {ecospy.lib.EcosLib.get_last_error()}")
        _check_ecos_starts(sim, spec["starts"])
        rows[0] = [get(ident) for get, ident in getters]
        for k in range(1, n + 1):
            sim.step()
            rows[k] = [get(ident) for get, ident in getters]
        sim.terminate()
    return rows


def _check_ecos_starts(sim, starts: dict) -> None:
    """Ecos applies a parameter set without checking the FMU's status: read every bound number back, so that a
    value the FMU refused (out of its range, say) is an error here instead of a run with the default."""
    for comp, values in starts.items():
        for name, _, kind, value in values:
            if kind not in ("Real", "Integer", "Boolean"):
                continue
            get = {"Real": sim.get_real, "Integer": sim.get_integer, "Boolean": sim.get_bool}[kind]
            got = get(f"{comp}::{name}")
            if got != value and not (kind == "Real" and abs(got - value) <= 1e-15 * abs(value)):
                raise EngineError(f"Ecos did not apply {comp}.{name} = {value!r} (the FMU reads {got!r}); "
                                  "the FMU refused the value: its log says why")


def run_libcosim(spec: dict) -> np.ndarray:
    """Rows of every output at ``t0 + k h``, ``k = 0..n``, from libcosim."""
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    n = int(spec["n"])
    ex = CosimExecution.from_ssp_file(spec["folder"], step_size=int(spec["step_ns"]))
    index = {b: ex.slave_index_from_instance_name(b) for b in spec["starts"]}
    _libcosim_starts(ex, index, spec["starts"])
    observer = CosimObserver.create_time_series(buffer_size=n + 1)
    ex.add_observer(observer)
    types = {"real": CosimVariableType.REAL, "integer": CosimVariableType.INTEGER}
    for b, _, kind, vr in spec["outputs"]:
        observer.start_time_series(index[b], vr, types[kind])
    if not ex.step(n):
        raise EngineError("libcosim failed to step the system (its log above names the component)")
    rows = np.empty((n + 1, len(spec["outputs"])))
    for j, (b, v, kind, vr) in enumerate(spec["outputs"]):
        rows[:, j] = _time_series(observer, index[b], vr, kind, n, f"{b}.{v}")
    return rows


def _libcosim_starts(ex, index: dict, starts: dict) -> None:
    """Apply every bound value of the archive by hand.

    libcosim's SSP loader applies parameter sets to parameters only; a binding of an output's or
    a state's start value (``initial="exact"``, such as the plant's initial pose) is left out,
    while Ecos and this toolkit's master apply it. Setting them all as initial values makes the
    three engines start from the same values.
    """
    setters = {"Real": (ex.real_initial_value, float), "Boolean": (ex.boolean_initial_value, bool),
               "String": (ex.string_initial_value, str)}
    for comp, values in starts.items():
        for name, vr, kind, value in values:
            setter, cast = setters.get(kind, (ex.integer_initial_value, int))
            if not setter(index[comp], vr, cast(value)):
                raise EngineError(f"libcosim refused the start value {comp}.{name} = {value!r}")


def _time_series(observer, index: int, vr: int, kind: str, n: int, what: str) -> np.ndarray:
    """Samples of steps 0..n, placed by their step number.

    libcosimpy trims a read by the number of step numbers that are 0, which drops one sample of
    any read that includes step 0; reading step 0 alone and then steps 1..n keeps every sample.
    """
    read = observer.time_series_real_samples if kind == "real" else observer.time_series_integer_samples
    values = np.full(n + 1, np.nan)
    seen = np.zeros(n + 1, dtype=bool)
    for first, count in ((0, 2), (1, n)):
        _, steps, samples = read(index, vr, from_step=first, sample_count=count)
        for s, x in zip(steps, samples):
            if (s == 0) if first == 0 else 1 <= s <= n:
                values[s], seen[s] = x, True
    if not seen.all():
        raise EngineError(f"libcosim recorded no sample of {what} at steps {np.flatnonzero(~seen)[:5].tolist()}")
    return values


def main(argv: list[str]) -> int:
    with open(argv[0]) as fh:
        spec = json.load(fh)
    try:
        start = time.perf_counter()
        rows = {"ecos": run_ecos, "libcosim": run_libcosim}[spec["engine"]](spec)
        wall = time.perf_counter() - start
    except Exception as exc:  # ecospy raises bare Exceptions, libcosimpy AssertionErrors: one line for the caller
        print(f"ERROR {type(exc).__name__}: {exc}".replace("\n", " "), file=sys.stderr)
        return 3
    np.save(spec["result"], rows)
    print(json.dumps({"wall_time_s": wall}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
