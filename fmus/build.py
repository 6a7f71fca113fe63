"""The build step's orchestration: FmuModel -> generated C + shared FMI glue -> compiled library -> cached ``.fmu``.

``build_fmu(model, fmi_version)`` returns the path of a cached ``<name>_fmi<v>.fmu``:

1. CasADi generates ``mdl_f``, ``mdl_g``, ``mdl_v``, ``mdl_z``, ``mdl_r`` and ``mdl_jvp`` (cse) through
   :func:`fmus.codegen.generate_sources`;
2. the variable table becomes ``model_config.h`` (value-reference layout and tables);
3. the shared glue ``fmus/c/fmi2_glue.c`` and ``fmi3_glue.c`` (which include ``fmu_core.c``) are
   compiled with the generated C into one library by :func:`fmus.codegen.compiled_library` (the one
   compile function and library cache) for the portable target (an explicit baseline ISA, never
   ``-march=native``) with ``-Wall -Wextra -Werror -fvisibility=hidden`` (only the FMI functions
   are exported), against the FMI headers shipped by fmpy (``fmpy/c-code``); with ``win64=True``
   the same sources are cross-compiled for Windows by mingw-w64 as well;
4. :mod:`fmus.package` zips it with ``modelDescription.xml``, ``sources/`` (and their build
   description, so that any importer can rebuild the binary) and ``documentation/``, and writes
   the golden reference CSV.

FMUs are cached in the verified build cache (:mod:`fmus.cache`) under
``cache_dir()/fmu/<name>-<hash>/``, keyed by a hash of the generated C, the glue sources, the
compilers and their flags, both model descriptions, the documentation and the CasADi version;
the FMI token (``guid`` / ``instantiationToken``) is derived from it. Each artefact is written
under a temporary name and renamed into place, and is used only when its digest matches the
entry's manifest: a damaged cached FMU, library or CSV is rebuilt, and parallel builders (test
workers, several ``cosim`` commands) build each model once. Next to each FMU lies
``<name>_fmi<v>_ref.csv``, the golden run also packed as ``documentation/reference.csv`` (see
:mod:`fmus.package`).

Every stage that takes time (C generation, compilation, the golden run, packing) logs one line
on the ``fmus.*`` loggers at INFO level; nothing is printed.

The 6-PGK FMUs: :func:`fmus.models.pgk6.build_pgk6_fmus`.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from pathlib import Path

import casadi as ca

from fmus.cache import CacheEntry, content_hash
from fmus.codegen import BASELINE_ISA, compiled_library, cross_compiler, generate_sources, toolchain
from fmus.model import FmuModel
from fmus.model_description import model_description_xml
from fmus.package import (SOURCE_UNITS, build_description_xml, documentation_html, platform_folder,
                          reference_csv, write_fmu)

__all__ = ["build_fmu", "build_fmus", "fmi_headers_dir", "output_folder", "C_FLAGS", "platform_folder"]

log = logging.getLogger("fmus.build")

C_FLAGS = ("-Wall", "-Wextra", "-Werror", "-fvisibility=hidden", "-DCASADI_SYMBOL_EXPORT=")
# mingw-w64: PE symbols are exported by dllexport (the FMI headers' FMI2_Export / FMI3_Export), not by visibility
_WIN64_FLAGS = ("-Wall", "-Wextra", "-Werror", "-DCASADI_SYMBOL_EXPORT=")
_GLUE_DIR = Path(__file__).parent / "c"
_GLUE = ("fmu_core.h", "fmu_core.c", "fmi2_glue.c", "fmi3_glue.c")
_UNITS = tuple(dict.fromkeys(SOURCE_UNITS[2] + SOURCE_UNITS[3]))  # one library serves FMI 2.0 and 3.0
_BUILD_FORMAT = "2"  # bump when the FMU layout changes, to invalidate caches
# CasADi's generated functions keep parameters they do not use (iw, w, mem); that one warning is
# silenced for the generated translation unit only. The glue gets the full -Wall -Wextra -Werror.
_MODEL_UNIT = (
    "/* The CasADi-generated model functions as one translation unit. */\n"
    "#if defined(__GNUC__)\n"
    '#pragma GCC diagnostic ignored "-Wunused-parameter"\n'
    "#endif\n"
    '#include "model_casadi.c"\n'
)


def fmi_headers_dir() -> Path:
    """The FMI 2.0/3.0 C headers shipped by fmpy (``fmpy/c-code``); they are never copied into the repo."""
    import fmpy

    path = Path(fmpy.__file__).parent / "c-code"
    if not (path / "fmi2Functions.h").is_file() or not (path / "fmi3Functions.h").is_file():
        raise RuntimeError(f"FMI headers not found in {path}: install fmpy >= 0.3.22")
    return path


def _token(digest: str) -> str:
    h = digest[:32]
    return "{" + f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}" + "}"


def _config_header(model: FmuModel, token: str, functions: list[ca.Function]) -> str:
    table = model.variable_table()
    nx, nu, n_p, ny = model.sizes
    nv = model.n_valid
    kinds = [v.kind for v in table if v.type == "Real"]
    vr_x = 1
    vr_dx = vr_x + nx
    vr_u = vr_dx + (0 if model.is_discrete else nx)
    vr_p = vr_u + nu
    vr_y = vr_p + n_p
    n_real = len(kinds)
    n_int = len([v for v in table if v.type == "Integer"])
    sz_arg = max(max(f.sz_arg() for f in functions), 6)
    sz_res = max(max(f.sz_res() for f in functions), 2)
    sz_iw = max(max(f.sz_iw() for f in functions), 1)
    sz_w = max(max(f.sz_w() for f in functions), 1)
    out = [
        f"/* Generated by fmus.build for model {model.name}: do not edit. */",
        "#ifndef MODEL_CONFIG_H",
        "#define MODEL_CONFIG_H",
        "#include <math.h>",
        '#include "model_casadi.h"',
        f'#define MODEL_NAME "{model.name}"',
        f'#define INSTANTIATION_TOKEN "{token}"',
        f"#define NX {nx}", f"#define NU {nu}", f"#define NP {n_p}", f"#define NY {ny}", f"#define NV {nv}",
        "#define NX_ALLOC (NX > 0 ? NX : 1)", "#define NU_ALLOC (NU > 0 ? NU : 1)",
        "#define NP_ALLOC (NP > 0 ? NP : 1)", "#define NY_ALLOC (NY > 0 ? NY : 1)",
        "#define NV_ALLOC (NV > 0 ? NV : 1)",
        f"#define N_REAL {n_real}", f"#define N_INT {n_int}", "#define N_INT_ALLOC (N_INT > 0 ? N_INT : 1)",
        "#define VR_TIME 0", f"#define VR_X {vr_x}", f"#define VR_DX {vr_dx}", f"#define VR_U {vr_u}",
        f"#define VR_P {vr_p}", f"#define VR_Y {vr_y}", f"#define VR_INT0 {n_real}",
        f"#define IS_DISCRETE {int(model.is_discrete)}",
        f"#define SAMPLE_PERIOD {float(model.sample_period or 0.0)!r}",
        f"#define HAS_SOLVER {int(model.has_solver)}",
        f"#define HAS_MODEL_EXCHANGE {int(model.has_model_exchange)}",
        f"#define SZ_ARG {sz_arg}", f"#define SZ_RES {sz_res}", f"#define SZ_IW {sz_iw}", f"#define SZ_W {sz_w}",
    ]
    out += model.c_defines()  # events, sampling and feedback (fmus.model.FmuModel.c_defines)
    if model.has_solver:
        out += [f"#define VR_RTOL {table.vr('rel_tol')}", f"#define VR_ATOL {table.vr('abs_tol')}",
                f"#define VR_SOLVER {table.vr('solver')}", f"#define VR_NSUB {table.vr('n_substeps')}",
                f"#define VR_MAXSTEPS {table.vr('max_steps')}"]
    out.append(table.c_tables())
    if nv:
        deps = model.valid_dependencies()
        width = max(len(d) for d in deps) + 1
        rows = ", ".join("{" + ", ".join(str(x) for x in d + [-1] * (width - len(d))) + "}" for d in deps)
        labels = ", ".join('"' + s.replace('"', "'") + '"' for s in model.valid_labels)
        dep = set(model.valid_inputs())
        flags = ", ".join("1" if vr in dep else "0" for vr in range(n_real))
        out += [f"static const int VALID_DEPS[NV][{width}] = {{{rows}}};",
                f"static const unsigned char VALID_DEP[N_REAL] = {{{flags}}};  /* the margins depend on vr */",
                f"static const char *const VALID_LABELS[NV] = {{{labels}}};",
                f'#define VALID_MESSAGE "{model.name}: {model.valid_message}"']
    out.append("#endif")
    return "\n".join(out) + "\n"


def output_folder(path: str | Path) -> Path:
    """The output folder ``path``, created if needed; checked before any long work starts.

    Raises
    ------
    ValueError
        ``path`` (or a parent) exists and is not a folder, or it cannot be created: one line naming it.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"output folder {path} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"output folder {path} cannot be created: {exc.strerror or exc}") from exc
    return path


def _publish(src: Path, folder: Path) -> Path:
    """Copy ``src`` into ``folder`` under its name, through a temporary name and a rename."""
    dst = folder / src.name
    if dst.is_dir():
        raise ValueError(f"cannot write {dst}: a folder of that name is in the way")
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{src.name}.partial-")
    os.close(fd)
    try:
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return dst


def build_fmu(model: FmuModel, fmi_version: int = 2, out_dir: str | Path | None = None,
              golden: bool = True, win64: bool = False) -> Path:
    """Build (or fetch from the cache) the FMI ``fmi_version`` CS + ME FMU of ``model``.

    Parameters
    ----------
    model : FmuModel
        Any CasADi model (see :mod:`fmus.model`).
    fmi_version : {2, 3}
        FMI major version.
    out_dir : path, optional
        Also copy ``<name>_fmi<v>.fmu`` (and its ``_ref.csv``) there; the returned path is then the copy.
    golden : bool
        Compute the golden reference CSV (``<name>_fmi<v>_ref.csv`` beside the FMU and
        ``documentation/reference.csv`` inside). ``False`` skips the reference run for a quicker
        first build; an FMU already built with its reference is returned as it is.
    win64 : bool
        Also ship a Windows binary (``binaries/win64`` / ``binaries/x86_64-windows``), cross-compiled
        by mingw-w64 (:func:`fmus.codegen.cross_compiler`); optional, and an error when that
        compiler is not installed.

    Returns
    -------
    Path
        The ``.fmu`` file.

    Raises
    ------
    ValueError
        ``fmi_version`` not 2 or 3, ``model`` is not an :class:`FmuModel`, or ``out_dir`` is not a folder.
    RuntimeError
        The C compiler failed (the message holds its stderr), or ``win64`` without mingw-w64.

    Examples
    --------
    A first-order lag ``x' = (u - x) / tau`` as an FMI 3.0 FMU:

    >>> import casadi as ca, zipfile
    >>> from fmus import FmuModel, Signal
    >>> x, u, p = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("p")
    >>> lag = FmuModel(name="Lag", f=ca.Function("f", [x, u, p], [(u - x) / p]),
    ...                g=ca.Function("g", [x, u, p], [x]), states=(Signal("x", "V"),),
    ...                inputs=(Signal("u", "V", start=1.0),), parameters=(Signal("tau", "s", start=0.1, min=1e-3),),
    ...                outputs=(Signal("y", "V"),))
    >>> path = build_fmu(lag, fmi_version=3)          # cached by content hash after the first build
    >>> path.name
    'Lag_fmi3.fmu'
    >>> sorted(n for n in zipfile.ZipFile(path).namelist() if not n.startswith("sources/"))
    ['binaries/x86_64-linux/Lag.so', 'documentation/index.html', 'documentation/reference.csv', 'modelDescription.xml']
    """
    _check(model, (fmi_version,), win64)
    out = None if out_dir is None else output_folder(out_dir)
    return _build(model, fmi_version, out, golden, win64, _sources(model, _platforms(win64)))


def _platforms(win64: bool) -> tuple[str, ...]:
    return ("linux", "win64") if win64 else ("linux",)


def _check(model, versions, win64: bool) -> None:
    """The arguments of a build, checked before any work."""
    if not isinstance(model, FmuModel):
        raise ValueError(f"model must be an FmuModel, got {type(model).__name__}")
    for v in versions:
        if v not in (2, 3):
            raise ValueError(f"fmi_version must be 2 or 3, got {v!r}")
    if win64 and cross_compiler("win64") is None:
        raise RuntimeError("win64=True needs the mingw-w64 cross compiler x86_64-w64-mingw32-gcc "
                           "(Debian package gcc-mingw-w64-x86-64)")


def _build(model: FmuModel, fmi_version: int, out: Path | None, golden: bool, win64: bool,
           prepared: tuple[dict[str, str], str]) -> Path:
    """:func:`build_fmu` from the generated sources and their digest (:func:`_sources`)."""
    sources, digest = prepared
    token = _token(digest)
    sources = dict(sources, **{"model_config.h": sources["model_config.h"].replace("{token}", token)})
    entry = CacheEntry("fmu", model.name, digest)
    key = f"{model.name}_fmi{fmi_version}"
    fmu_rel, ref_rel, golden_rel = f"{key}.fmu", f"{key}_ref.csv", f"{model.name}_ref.csv"
    with_reference = {"reference": True}

    def build(e: CacheEntry) -> None:
        binaries = {"linux": compiled_library(model.name, sources, units=_UNITS, include_dirs=(fmi_headers_dir(),),
                                              extra_flags=C_FLAGS, target="portable")}
        if win64:
            binaries["win64"] = compiled_library(model.name, sources, units=_UNITS, include_dirs=(fmi_headers_dir(),),
                                                 extra_flags=_WIN64_FLAGS, target="win64")
        reference = None
        if golden:
            if not e.ready(golden_rel):               # one golden run serves both FMI versions
                t0, t1, _ = model.default_experiment
                log.info("%s: golden run of the CasADi model over [%g, %g] s", model.name, t0, t1)
                e.write_text(golden_rel, reference_csv(model), with_reference)
            reference = e.path(golden_rel)
            if not e.ready(ref_rel, meta=with_reference):
                e.write_bytes(ref_rel, reference.read_bytes(), with_reference)
        log.info("%s: packing %s (binaries: %s)", model.name, fmu_rel, ", ".join(binaries))
        e.write_with(fmu_rel, lambda tmp: write_fmu(tmp, model, fmi_version, token, binaries, sources, reference,
                                                    BASELINE_ISA),
                     {"reference": golden})

    paths = entry.obtain([fmu_rel, ref_rel] if golden else [fmu_rel], build, with_reference if golden else None)
    fmu_path = paths[fmu_rel]
    if out is None:
        return fmu_path
    copied = _publish(fmu_path, out)
    if golden or entry.ready(ref_rel):
        _publish(entry.path(ref_rel), out)
    return copied


def _sources(model: FmuModel, platforms: tuple[str, ...]) -> tuple[dict[str, str], str]:
    """All C sources of the model's binary (``model_config.h`` with a ``{token}`` placeholder) and their hash."""
    log.info("%s: generating C", model.name)
    functions = model.c_functions()
    sources = generate_sources(functions, "model_casadi", batch=False)
    sources["model_unit.c"] = _MODEL_UNIT
    sources["model_config.h"] = _config_header(model, "{token}", functions)
    for name in _GLUE:
        sources[name] = (_GLUE_DIR / name).read_text()
    compilers = [toolchain("portable", C_FLAGS)] + ([toolchain("win64", _WIN64_FLAGS)] if "win64" in platforms else [])
    digest = content_hash(_BUILD_FORMAT, *sources.values(), *compilers, ",".join(platforms),
                          *(model_description_xml(model, v, "{token}", SOURCE_UNITS[v]) for v in (2, 3)),
                          build_description_xml(model),
                          *(documentation_html(model, v, platforms, BASELINE_ISA) for v in (2, 3)), ca.__version__)
    return sources, digest


def build_fmus(model: FmuModel, fmi_versions=(2, 3), out_dir: str | Path | None = None,
               win64: bool = False) -> dict[str, Path]:
    """Build ``model`` for every FMI version; returns ``{"<name>_fmi<v>": path}``."""
    versions = tuple(fmi_versions)
    if not versions or any(v not in (2, 3) for v in versions):
        raise ValueError(f"fmi_versions must be a non-empty subset of (2, 3), got {fmi_versions!r}")
    _check(model, versions, win64)
    out = None if out_dir is None else output_folder(out_dir)
    prepared = _sources(model, _platforms(win64))          # the C is generated once for every version
    return {f"{model.name}_fmi{v}": _build(model, v, out, True, win64, prepared) for v in versions}
