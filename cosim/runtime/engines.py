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

Ecos and libcosim run in a child process (:mod:`cosim.runtime._engine_worker`): libcosim throws C++
exceptions past its C API, which abort the process that holds it. Ecos's library links oneTBB
(``libtbb.so.12``); :func:`import_ecospy` loads the copy of PyPI's ``tbb`` package first where the
system has none, so no library path has to be set by hand.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from cosim.runtime._engine_worker import import_ecospy
from cosim.runtime.results import Results
from cosim.runtime.ssp import NS, import_ssp, read_ssd_root

__all__ = ["ENGINES", "run_ssp", "import_ecospy"]

#: The engines :func:`run_ssp` knows.
ENGINES = ("cosim", "ecos", "libcosim")
#: The output families the independent engines record (the FMI types they read as numbers).
_NUMERIC = {"float": "real", **{t: "integer" for t in ("Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32")}}
_WORKER = Path(__file__).with_name("_engine_worker.py")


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
    RuntimeError
        The engine is not installed, refused the system (a start value the FMU refused, say),
        failed or crashed: Ecos and libcosim run in a child process, and the error names the
        engine, the archive and the reason (the signal of a crash).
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
        if engine == "libcosim":
            _check_libcosim(system, h)
        outputs = _outputs(system)
        spec = {"engine": engine, "folder": str(folder), "t0": t0, "h": h, "n": n, "step_ns": int(round(h * 1e9)),
                "outputs": [[b, v, kind, vr] for b, v, _, kind, vr in outputs], "starts": _starts(system),
                "parameter_set": _parameter_set_name(folder) if engine == "ecos" else None}
        rows, wall = _in_child(spec, folder, str(path))
        info = {"engine": engine, "t0": t0, "h": h, "n_steps": n, "wall_time_s": wall, "completed": True}
        return Results(t0 + h * np.arange(n + 1), rows, [(f"{b}.{v}", u, 1) for b, v, u, _, _ in outputs], info)
    finally:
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


def _starts(system) -> dict:
    """Per component, ``[variable, value reference, FMI type, value]`` of every value the archive binds."""
    out = {}
    for b in system.blocks.values():
        refs = {v.name: v for v in b.model_description.modelVariables}
        out[b.name] = [[name, refs[name].valueReference, refs[name].type, value] for name, value in b.parameters.items()]
    return out


def _parameter_set_name(folder: Path) -> str | None:
    """The name of the components' parameter sets, which Ecos applies by name at initialisation
    (:func:`~cosim.runtime.ssp.export_ssp` gives every set the same name); None when there is none.

    Raises
    ------
    ValueError
        Components whose sets have different names: Ecos would apply only one of them.
    """
    names = {p.get("name") for p in read_ssd_root(folder).iterfind(".//ssv:ParameterSet", NS)}
    if len(names) > 1:
        raise ValueError(f"the components' parameter sets have different names {sorted(map(str, names))}; Ecos "
                         "applies one set by name, so they cannot all be applied")
    return names.pop() if names else None


def _check_libcosim(system, h: float) -> None:
    fmi3 = [b.name for b in system.blocks.values() if b.model_description.fmiVersion.startswith("3")]
    if fmi3:
        raise ValueError(f"libcosim imports FMI 1.0 and 2.0 FMUs only; these components are FMI 3.0: {fmi3}")
    if abs(round(h * 1e9) * 1e-9 - h) > 1e-15 * max(1.0, h):  # libcosim counts time in integer nanoseconds
        raise ValueError(f"libcosim needs a step that is a whole number of nanoseconds, got h = {h} s")


def _in_child(spec: dict, folder: Path, label: str) -> tuple[np.ndarray, float]:
    """Run the engine in a child process (:mod:`cosim.runtime._engine_worker`): an engine that aborts ends
    the child, and the caller gets an error that names the engine, the archive and the reason."""
    spec["result"] = str(folder / f".{spec['engine']}_rows.npy")
    spec_path = folder / f".{spec['engine']}_spec.json"
    spec_path.write_text(json.dumps(spec))
    try:
        proc = subprocess.run([sys.executable, str(_WORKER), str(spec_path)], capture_output=True, text=True)
        rows = np.load(spec["result"]) if proc.returncode == 0 else None
    finally:  # the folder may be the caller's (extract_to): leave only what import_ssp put there
        spec_path.unlink(missing_ok=True)
        Path(spec["result"]).unlink(missing_ok=True)
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        errors = [ln[len("ERROR "):] for ln in lines if ln.startswith("ERROR ")]
        if proc.returncode < 0:
            why = f"crashed ({signal.Signals(-proc.returncode).name})"
        else:
            why = f"failed (exit status {proc.returncode})"
        detail = errors[-1] if errors else (lines[-1] if lines else "no message")
        raise RuntimeError(f"{spec['engine']} {why} on {label!r}: {detail}")
    return rows, float(json.loads(proc.stdout.strip().splitlines()[-1])["wall_time_s"])
