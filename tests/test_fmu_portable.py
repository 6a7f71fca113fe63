"""Portable FMUs: the shipped C rebuilds the binary in another tool (fmpy's CMake build), the binaries target the
documented baseline ISA, and the optional win64 binary (mingw-w64) is a Windows DLL exporting the FMI functions."""

from __future__ import annotations

import platform
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.model_description import read_build_description
from fmpy.validation import validate_fmu

from _fmu_helpers import built, pendulum_model
from fmus import build_fmu
from fmus.build import fmi_headers_dir
from fmus.codegen import BASELINE_ISA, cross_compiler
from fmus.package import SOURCE_UNITS

needs_cmake = pytest.mark.skipif(shutil.which("cmake") is None,
                                 reason="fmpy.build.build_platform_binary (what `fmpy compile` runs) needs cmake")
needs_mingw = pytest.mark.skipif(
    cross_compiler("win64") is None,
    reason="optional feature: the mingw-w64 cross compiler x86_64-w64-mingw32-gcc is not installed "
           "(apt-get install gcc-mingw-w64-x86-64)")


@pytest.mark.parametrize("name", ["Pendulum", "PGK6_Plant"])
@pytest.mark.parametrize("version", [2, 3])
def test_the_build_description_lists_the_shipped_translation_units(name, version):
    path = built(name, version)
    md = read_model_description(str(path))                # FMI 3: reads and validates buildDescription.xml
    configs = md.buildConfigurations if version == 2 else read_build_description(str(path))
    assert len(configs) == 1 and configs[0].modelIdentifier == md.coSimulation.modelIdentifier
    files = configs[0].sourceFileSets[0].sourceFiles
    assert tuple(files) == SOURCE_UNITS[version]
    with zipfile.ZipFile(path) as zf:
        shipped = {n[len("sources/"):] for n in zf.namelist() if n.startswith("sources/")}
    assert set(files) <= shipped
    if version == 2 and md.modelExchange is not None:    # FMI 2: declared in both interfaces
        assert "<SourceFiles>" in zipfile.ZipFile(path).read("modelDescription.xml").decode().split(
            "<CoSimulation")[0]


def _rebuild_with_fmpy(path: Path, tmp_path: Path) -> Path:
    """What a user of another tool does: delete binaries/, rebuild them from sources/ with fmpy, zip again."""
    from fmpy.build import build_platform_binary
    from fmpy.util import create_zip_archive

    folder = Path(extract(str(path), unzipdir=str(tmp_path / "unzipped")))
    shutil.rmtree(folder / "binaries")
    (tmp_path / "build").mkdir()
    build_platform_binary(folder, build_dir=tmp_path / "build")
    rebuilt = tmp_path / path.name
    create_zip_archive(str(rebuilt), str(folder))
    return rebuilt


@needs_cmake
@pytest.mark.parametrize("name, version", [("Pendulum", 2), ("PGK6_Plant", 3)])
def test_binary_rebuilt_from_the_sources_by_fmpy_gives_the_same_results(name, version, tmp_path):
    path = built(name, version)
    rebuilt = _rebuild_with_fmpy(path, tmp_path)
    assert validate_fmu(str(rebuilt)) == []
    md = read_model_description(str(path))
    if name == "PGK6_Plant":   # off the rest state (the defaults hold it), so that the run tests the dynamics
        start = {f"Qm_{i}": 1.02 * float(v.start) for i in range(1, 7)
                 for v in md.modelVariables if v.name == f"Qm_{i}"}
    else:
        start = {"torque": 0.5}
    kinds = ["CoSimulation", "ModelExchange"] if md.modelExchange is not None else ["CoSimulation"]
    for kind in kinds:
        opts = dict(solver="CVode", relative_tolerance=1e-10) if kind == "ModelExchange" else {}
        ref = simulate_fmu(str(path), fmi_type=kind, start_values=start, **opts)
        got = simulate_fmu(str(rebuilt), fmi_type=kind, start_values=start, **opts)
        assert max(np.ptp(ref[c]) for c in ref.dtype.names[1:]) > 1e-3    # it moves
        for col in ref.dtype.names:
            # the same C with another tool's flags (CMake Release: -O3, no -march): the same IEEE arithmetic
            np.testing.assert_allclose(got[col], ref[col], rtol=1e-12, atol=1e-14, err_msg=f"{kind}: {col}")


def _mnemonics(lib: Path) -> set:
    objdump = shutil.which("objdump")
    if objdump is None:
        pytest.skip("objdump (binutils) is needed to inspect the instructions of a binary")
    text = subprocess.run([objdump, "-d", "--no-show-raw-insn", str(lib)], capture_output=True, text=True,
                          check=True).stdout
    return set(re.findall(r"^\s+[0-9a-f]+:\s+([a-z][a-z0-9]*)", text, flags=re.M))


def _host_has_avx() -> bool:
    try:
        return " avx " in Path("/proc/cpuinfo").read_text() + " "
    except OSError:
        return False


@pytest.mark.skipif(platform.machine() != "x86_64", reason="the baseline ISA checked here is x86-64's")
def test_fmu_binaries_use_the_baseline_isa_only(robot, tmp_path):
    """No AVX (VEX-encoded, v*) or FMA instruction in a shipped binary, although the build host may have them;
    the in-process library of the same host uses them (so the check can see them)."""
    assert BASELINE_ISA == ("-march=x86-64", "-mtune=generic")
    path = built("PGK6_Plant", 2)
    ident = read_model_description(str(path)).coSimulation.modelIdentifier
    with zipfile.ZipFile(path) as zf:
        lib = tmp_path / "plant.so"
        lib.write_bytes(zf.read(f"binaries/linux64/{ident}.so"))
    ops = _mnemonics(lib)
    assert len(ops) > 20 and "mulsd" in ops
    assert sorted(m for m in ops if m.startswith("v")) == []
    if _host_has_avx():
        from fmus.cache import cache_dir

        robot.ik(robot.params.home_pose)          # the native library is built and cached
        native = Path(robot.evaluators["ik"].library_path)   # the library this robot loaded
        assert native.is_relative_to(cache_dir())
        assert any(m.startswith("v") for m in _mnemonics(native))
    index = (Path(extract(str(path), unzipdir=str(tmp_path / "u"))) / "documentation" / "index.html").read_text()
    assert "-march=x86-64 -mtune=generic" in index and "SourceFiles" in index and "model_unit.c" in index


def _exports_and_imports(dll: Path) -> tuple[set, set]:
    objdump = shutil.which("x86_64-w64-mingw32-objdump")
    assert objdump is not None, "binutils-mingw-w64-x86-64 comes with gcc-mingw-w64-x86-64"
    text = subprocess.run([objdump, "-p", str(dll)], capture_output=True, text=True, check=True).stdout
    assert "file format pei-x86-64" in text
    exports = set(re.findall(r"^\s*\[\s*\d+\]\s+(fmi[23]\w+)\s*$", text, flags=re.M))
    imports = set(re.findall(r"DLL Name: (\S+)", text))
    return exports, imports


def _declared(version: int) -> set:
    header = (fmi_headers_dir() / f"fmi{version}Functions.h").read_text()
    return set(re.findall(rf"FMI{version}_Export\s+\w+TYPE\s+(fmi{version}\w+)\s*;", header))


@needs_mingw
@pytest.mark.parametrize("version", [2, 3])
def test_win64_binary_is_a_windows_dll_with_every_fmi_function(version, tmp_path):
    path = build_fmu(pendulum_model(), version, win64=True)
    folder = {2: "win64", 3: "x86_64-windows"}[version]
    with zipfile.ZipFile(path) as zf:
        names = zf.namelist()
        dll = tmp_path / "Pendulum.dll"
        dll.write_bytes(zf.read(f"binaries/{folder}/Pendulum.dll"))
        linux = zf.read(f"binaries/{'linux64' if version == 2 else 'x86_64-linux'}/Pendulum.so")
    assert dll.read_bytes()[:2] == b"MZ"
    exports, imports = _exports_and_imports(dll)
    declared = _declared(version)
    assert len(declared) > 20 and declared <= exports, sorted(declared - exports)
    # nothing beyond the Windows system DLLs (libgcc linked statically)
    assert {i.lower() for i in imports} <= {"kernel32.dll", "msvcrt.dll"}, imports
    assert validate_fmu(str(path)) == []
    assert sorted(n for n in names if n.startswith("binaries/")) == sorted(
        [f"binaries/{folder}/Pendulum.dll", f"binaries/{'linux64' if version == 2 else 'x86_64-linux'}/Pendulum.so"])
    assert linux[:4] == b"\x7fELF"
    # the Linux binary beside it (its own token) runs as the one of the Linux-only FMU
    got, ref = simulate_fmu(str(path)), simulate_fmu(str(built("Pendulum", version)))
    for col in ref.dtype.names:
        np.testing.assert_array_equal(got[col], ref[col], err_msg=col)


def test_win64_without_mingw_is_a_clear_error(monkeypatch):
    import fmus.build
    import fmus.codegen

    monkeypatch.setattr(fmus.codegen, "cross_compiler", lambda target="win64": None)
    monkeypatch.setattr(fmus.build, "cross_compiler", lambda target="win64": None)
    with pytest.raises(RuntimeError, match="needs the mingw-w64 cross compiler x86_64-w64-mingw32-gcc"):
        build_fmu(pendulum_model(), 2, win64=True)
