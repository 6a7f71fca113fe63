"""An SSP file run by a co-simulation engine: this toolkit's master, Ecos (ecospy) or libcosim (libcosimpy).

:func:`run_ssp` imports the archive with :func:`cosim.runtime.ssp.import_ssp` (which checks it and
unpacks it into a folder), then hands that folder to the chosen engine, so that an independent
engine never unpacks an unchecked archive itself. Every engine records every Real and Integer
output of every component at ``t_k = t0 + k h`` (``k = 0..n``), into a
:class:`~cosim.runtime.results.Results` whose signals are named ``<component>.<variable>`` like
the imported system's, so that the three engines' results compare column by column.

Ecos and libcosim are master algorithms of the Jacobi kind, and neither orders its components by
their direct feedthrough: after every component has stepped, each output is read once and passed
on. An output with direct feedthrough therefore reaches the next component one macro step later
than in this master, which resolves feedthrough at every communication point (see
:mod:`cosim.runtime.algorithm`). On systems without feedthrough between components the three agree
to rounding; on feedthrough paths they differ by that one-step delay.

Ecos's library links oneTBB (``libtbb.so.12``); :func:`import_ecospy` loads the copy of PyPI's
``tbb`` package first where the system has none, so no library path has to be set by hand.
"""

from __future__ import annotations

import ctypes
import importlib
import importlib.metadata
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim.runtime.results import Results
from cosim.runtime.ssp import import_ssp

__all__ = ["ENGINES", "run_ssp", "import_ecospy"]

#: The engines :func:`run_ssp` knows.
ENGINES = ("cosim", "ecos", "libcosim")
_TBB = "libtbb.so.12"
#: The output families the independent engines record (the FMI types they read as numbers).
_NUMERIC = {"float": "real", **{t: "integer" for t in ("Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32")}}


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


def run_ssp(path, *, engine: str = "cosim", t_end: float | None = None, h: float | None = None,
            method: str = "gauss-seidel", extract_to=None) -> Results:
    """Run an SSP 1.0 file in one engine and record every Real and Integer output of every component.

    Parameters
    ----------
    path : path-like
        The ``.ssp`` archive (checked and unpacked by :func:`~cosim.runtime.ssp.import_ssp`).
    engine : {"cosim", "ecos", "libcosim"}
        This toolkit's master, Ecos (``ecospy``, FMI 2.0 and 3.0) or libcosim (``libcosimpy``,
        FMI 2.0 only).
    t_end, h : float, optional
        End time and macro step (s); by default the archive's ``DefaultExperiment`` stop time and
        step size. ``(t_end - t0) / h`` must be a whole number; the start time ``t0`` is the
        archive's.
    method : {"gauss-seidel", "jacobi"}
        The master algorithm of engine ``"cosim"`` (the other engines have their own).
    extract_to : path-like, optional
        Where to unpack the archive (default: a temporary folder, removed afterwards).

    Returns
    -------
    cosim.runtime.results.Results
        ``info`` holds ``engine``, ``t0``, ``h``, ``n_steps`` and ``wall_time_s``.

    Raises
    ------
    ValueError
        Unknown engine, no stop time or step size (in the archive or given), a non-integer number
        of steps, a method given to another engine, an FMI 3.0 component for libcosim.
    ImportError
        The engine's package is not installed.
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {list(ENGINES)}, got {engine!r}")
    if engine != "cosim" and method != "gauss-seidel":
        raise ValueError(f"method={method!r} applies to engine 'cosim' only; {engine} has its own master algorithm")
    tmp = None if extract_to is not None else Path(tempfile.mkdtemp(prefix="cosim_ssp_run_"))
    try:
        system, exp, folder = import_ssp(path, extract_to=tmp if extract_to is None else extract_to)
        t0 = exp.start_time
        t_end = exp.stop_time if t_end is None else float(t_end)
        h = exp.step_size if h is None else float(h)
        for name, val in (("t_end", t_end), ("h", h)):
            if val is None:
                raise ValueError(f"{str(path)!r} gives no {'stop time' if name == 't_end' else 'step size'}; "
                                 f"pass {name}")
        if not h > 0 or not t_end > t0:
            raise ValueError(f"need h > 0 and t_end > t0 = {t0} s, got h = {h} s, t_end = {t_end} s")
        n = int(round((t_end - t0) / h))
        if abs(t0 + n * h - t_end) > 1e-9 * max(1.0, abs(t_end)):
            raise ValueError(f"(t_end - t0) / h must be a whole number of steps, got ({t_end} - {t0}) / {h}")
        if engine == "cosim":
            res = system.run(t_end=t0 + n * h, h=h, t0=t0, method=method)
            res.info["engine"] = engine
            return res
        outputs = _outputs(system)
        start = time.perf_counter()
        rows = (_ecos if engine == "ecos" else _libcosim)(folder, system, outputs, t0, h, n)
        info = {"engine": engine, "t0": t0, "h": h, "n_steps": n, "wall_time_s": time.perf_counter() - start,
                "completed": True}
        return Results(t0 + h * np.arange(n + 1), rows, [(f"{b}.{v}", u, 1) for b, v, u, _, _ in outputs], info)
    finally:
        system = None  # the FMU blocks hold no instance after a run; their files go with the folder
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def _outputs(system) -> list[tuple[str, str, str, str, int]]:
    """``(component, variable, unit, kind, value reference)`` of every Real and Integer output."""
    out = []
    for b in system.blocks.values():
        refs = {v.name: v.valueReference for v in b.model_description.modelVariables}
        for port in b.outputs:
            kind = _NUMERIC.get(port.family)
            if kind is not None:
                for var in b.port_variables[port.name]:
                    out.append((b.name, var, port.unit if isinstance(port.unit, str) else "", kind, refs[var]))
    return out


def _ecos(folder: Path, system, outputs, t0: float, h: float, n: int) -> np.ndarray:
    ecospy = import_ecospy()
    names = _parameter_set_names(folder)
    rows = np.empty((n + 1, len(outputs)))
    with ecospy.EcosSimulation(ssp_path=str(folder), step_size=h) as sim:
        getters = [(sim.get_real if kind == "real" else sim.get_integer, f"{b}::{v}") for b, v, _, kind, _ in outputs]
        sim.init(start_time=t0, parameter_set=names)
        rows[0] = [get(ident) for get, ident in getters]
        for k in range(1, n + 1):
            sim.step()
            rows[k] = [get(ident) for get, ident in getters]
        sim.terminate()
    return rows


def _parameter_set_names(folder: Path) -> str | None:
    """The name of the components' parameter sets, which Ecos applies by name at initialisation
    (:func:`~cosim.runtime.ssp.export_ssp` gives every set the same name); None when there is none.

    Raises
    ------
    ValueError
        Components whose sets have different names: Ecos would apply only one of them.
    """
    from cosim.runtime.ssp import NS, read_ssd_root

    root = read_ssd_root(folder)
    names = {p.get("name") for p in root.iterfind(".//ssv:ParameterSet", NS)}
    if len(names) > 1:
        raise ValueError(f"the components' parameter sets have different names {sorted(map(str, names))}; Ecos "
                         "applies one set by name, so they cannot all be applied")
    return names.pop() if names else None


def _libcosim(folder: Path, system, outputs, t0: float, h: float, n: int) -> np.ndarray:
    try:
        from libcosimpy.CosimEnums import CosimVariableType
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
    except ImportError as exc:
        raise ImportError(f"engine 'libcosim' needs libcosimpy (pip install libcosimpy): {exc}") from None
    fmi3 = [b.name for b in system.blocks.values() if b.model_description.fmiVersion.startswith("3")]
    if fmi3:
        raise ValueError(f"libcosim imports FMI 1.0 and 2.0 FMUs only; these components are FMI 3.0: {fmi3}")
    step_ns = int(round(h * 1e9))  # libcosim counts time in integer nanoseconds
    if abs(step_ns * 1e-9 - h) > 1e-15 * max(1.0, h):
        raise ValueError(f"libcosim needs a step that is a whole number of nanoseconds, got h = {h} s")
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(str(folder), step_size=step_ns)
    index = {b: ex.slave_index_from_instance_name(b) for b in system.blocks}
    _libcosim_start_values(ex, system, index)
    observer = CosimObserver.create_time_series(buffer_size=n + 1)
    ex.add_observer(observer)
    types = {"real": CosimVariableType.REAL, "integer": CosimVariableType.INTEGER}
    for b, _, _, kind, vr in outputs:
        observer.start_time_series(index[b], vr, types[kind])
    if not ex.step(n):
        raise RuntimeError(f"libcosim failed to step {str(folder)!r} (its log names the component)")
    rows = np.empty((n + 1, len(outputs)))
    for j, (b, v, _, kind, vr) in enumerate(outputs):
        rows[:, j] = _time_series(observer, index[b], vr, kind, n, f"{b}.{v}")
    return rows


def _libcosim_start_values(ex, system, index) -> None:
    """Apply every bound value of the archive by hand.

    libcosim's SSP loader applies parameter sets to parameters only; a binding of an output's or
    a state's start value (``initial="exact"``, such as the plant's initial pose) is left out,
    while Ecos and this master apply it. Setting them all again as initial values makes the
    three engines start from the same values.
    """
    for b in system.blocks.values():
        refs = {v.name: v for v in b.model_description.modelVariables}
        for name, value in b.parameters.items():
            vr, kind = refs[name].valueReference, refs[name].type
            if kind == "Real":
                ok = ex.real_initial_value(index[b.name], vr, float(value))
            elif kind == "Boolean":
                ok = ex.boolean_initial_value(index[b.name], vr, bool(value))
            elif kind == "String":
                ok = ex.string_initial_value(index[b.name], vr, str(value))
            else:
                ok = ex.integer_initial_value(index[b.name], vr, int(value))
            if not ok:
                raise RuntimeError(f"libcosim refused the start value {name} = {value!r} of component {b.name!r}")


def _time_series(observer, index: int, vr: int, kind: str, n: int, what: str) -> np.ndarray:
    """Samples of steps 0..n, placed by their step number.

    libcosimpy trims a read by the number of step numbers that are 0, which drops one sample of
    any read that includes step 0; reading step 0 alone and then steps 1..n keeps every sample.
    """
    read = observer.time_series_real_samples if kind == "real" else observer.time_series_integer_samples
    values = np.full(n + 1, np.nan)
    for first, count in ((0, 2), (1, n)):
        _, steps, samples = read(index, vr, from_step=first, sample_count=count)
        for s, x in zip(steps, samples):
            if first <= s <= min(n, first + count - 1) and (first > 0 or s == 0):
                values[s] = x
    if np.isnan(values).any():
        missing = np.flatnonzero(np.isnan(values))
        raise RuntimeError(f"libcosim recorded no sample of {what} at steps {missing[:5].tolist()}")
    return values
