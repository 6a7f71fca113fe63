"""The build cache never uses a bad artefact: each kind truncated, zeroed, garbled or replaced by a folder is
logged and rebuilt; wrong types and a killed builder's leftovers are repaired; concurrent builders build once."""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from unittest import mock

import casadi as ca
import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.validation import validate_fmu

from _fmu_helpers import parse_reference, pendulum_model
from fmus import build_fmu
from fmus.cache import CacheEntry, file_digest
from fmus.codegen import compile_functions

HERE = Path(__file__).parent
MODEL = "CachePendulum"          # a model of its own, so that no other test shares its cache entries
LIBRARY = "cache_probe_lib"


def _function() -> ca.Function:
    x = ca.SX.sym("x", 2)
    return ca.Function("cache_probe_f", [x], [ca.vertcat(ca.sin(x[0]) * x[1], x[1] ** 2)])


def _check_library() -> None:
    ev = compile_functions({"f": _function()}, LIBRARY)["f"]
    np.testing.assert_allclose(ev.call1(np.array([0.5, 3.0]))[0], [np.sin(0.5) * 3.0, 9.0], rtol=1e-14)


def _model():
    return pendulum_model(name=MODEL)


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """A cache holding the library, the FMI 2 FMU and its golden CSVs, built once; each test works on a copy."""
    root = tmp_path_factory.mktemp("cache_template")
    old = os.environ.get("PGK_COSIM_CACHE")
    os.environ["PGK_COSIM_CACHE"] = str(root)
    try:
        _check_library()
        build_fmu(_model(), 2)
    finally:
        if old is None:
            del os.environ["PGK_COSIM_CACHE"]
        else:
            os.environ["PGK_COSIM_CACHE"] = old
    return root


@pytest.fixture
def cache(template, tmp_path, monkeypatch):
    root = tmp_path / "cache"
    shutil.copytree(template, root, symlinks=True)
    monkeypatch.setenv("PGK_COSIM_CACHE", str(root))
    return root


def _artefact(root: Path, which: str) -> Path:
    lib = next((root / "lib").glob(f"{LIBRARY}-*"))
    fmu = next((root / "fmu").glob(f"{MODEL}-*"))
    fmu_lib = next((root / "lib").glob(f"{MODEL}-*"))
    return {"lib source": lib / "src" / f"{LIBRARY}.c", "lib header": lib / "src" / f"{LIBRARY}.h",
            "lib .so": lib / f"{LIBRARY}.so", "lib manifest": lib / "manifest.json",
            "fmu": fmu / f"{MODEL}_fmi2.fmu", "fmu reference csv": fmu / f"{MODEL}_fmi2_ref.csv",
            "golden csv": fmu / f"{MODEL}_ref.csv", "fmu manifest": fmu / "manifest.json",
            "fmu library .so": fmu_lib / f"{MODEL}.so"}[which]


def _corrupt(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif how == "zeroed":
        path.write_bytes(b"")
    elif how == "garbled":                                  # the same size: only the digest can tell
        mid = len(data) // 2
        path.write_bytes(data[:mid] + bytes(b ^ 0x5A for b in data[mid:mid + 64]) + data[mid + 64:])
    elif how == "a folder":
        path.unlink()
        path.mkdir()
        (path / "stray").write_text("not the artefact")
    else:
        raise AssertionError(how)


def _check_fmu(path: Path, reference_text: str) -> None:
    assert validate_fmu(str(path)) == []
    cols, rows = parse_reference(reference_text)
    res = simulate_fmu(str(path), start_values={"n_substeps": 4}, output=cols[1:])
    for k, name in enumerate(cols[1:], start=1):
        np.testing.assert_allclose(res[name], rows[:, k], rtol=0, atol=1e-8, err_msg=name)


def _warnings(caplog) -> str:
    return "\n".join(r.getMessage() for r in caplog.records if r.name == "fmus.cache" and r.levelno >= logging.WARNING)


CORRUPTIONS = ["truncated", "zeroed", "garbled", "a folder"]


@pytest.mark.parametrize("how", CORRUPTIONS)
@pytest.mark.parametrize("which", ["lib source", "lib header", "lib .so", "lib manifest"])
def test_a_bad_artefact_of_the_in_process_library_is_rebuilt(cache, which, how, caplog):
    path = _artefact(cache, which)
    original = path.read_bytes()
    _corrupt(path, how)
    with caplog.at_level(logging.WARNING, logger="fmus.cache"):
        _check_library()                                       # loads, evaluates, and is right
    assert str(path) in _warnings(caplog) or (which == "lib manifest" and "manifest.json" in _warnings(caplog))
    assert path.is_file() and path.read_bytes() == original   # rebuilt (the build is deterministic)
    entry = _artefact(cache, "lib manifest").parent
    manifest = json.loads((entry / "manifest.json").read_text())
    assert len(manifest["files"]) == 3
    for rel, record in manifest["files"].items():
        assert file_digest(entry / rel) == record["sha256"], rel


@pytest.mark.parametrize("how", CORRUPTIONS)
@pytest.mark.parametrize("which", ["fmu", "fmu reference csv", "golden csv", "fmu manifest"])
def test_a_bad_artefact_of_a_cached_fmu_is_rebuilt(cache, which, how, caplog):
    reference = _artefact(cache, "fmu reference csv").read_text()
    path = _artefact(cache, which)
    _corrupt(path, how)
    # the golden CSV is read when another FMI version is packed (the FMI 2 FMU holds its own copy)
    version = 3 if which == "golden csv" else 2
    with caplog.at_level(logging.WARNING, logger="fmus.cache"):
        fmu = build_fmu(_model(), version)
    assert str(path) in _warnings(caplog), "the bad artefact was not reported"
    assert fmu.is_file() and fmu.name == f"{MODEL}_fmi{version}.fmu"
    assert _artefact(cache, "fmu reference csv").read_text() == reference
    assert _artefact(cache, "golden csv").read_text() == reference
    assert fmu.with_name(f"{MODEL}_fmi{version}_ref.csv").read_text() == reference
    _check_fmu(fmu, reference)


@pytest.mark.parametrize("how", CORRUPTIONS)
def test_a_bad_library_is_never_packed_into_an_fmu(cache, how, caplog):
    """The issue's bus error: a truncated cached .so packed into a new FMU. The FMI 3 FMU needs the library."""
    reference = _artefact(cache, "fmu reference csv").read_text()
    lib = _artefact(cache, "fmu library .so")
    original = lib.read_bytes()
    _corrupt(lib, how)
    with caplog.at_level(logging.WARNING, logger="fmus.cache"):
        fmu3 = build_fmu(_model(), 3)
    assert str(lib) in _warnings(caplog)
    assert lib.read_bytes() == original
    _check_fmu(fmu3, reference)


def test_a_cache_root_that_is_a_file_is_left_alone_and_the_build_succeeds(tmp_path, monkeypatch, caplog):
    root = tmp_path / "cache"
    root.write_text("my notes, not a cache")
    monkeypatch.setenv("PGK_COSIM_CACHE", str(root))
    with caplog.at_level(logging.WARNING, logger="fmus.cache"):
        _check_library()
    assert f"build cache {root} is a file, not a folder" in _warnings(caplog)
    assert root.read_text() == "my notes, not a cache"


@pytest.mark.parametrize("where", ["lib", "entry"])
def test_a_file_where_a_cache_folder_belongs_is_replaced(cache, where, caplog):
    lib_entry = _artefact(cache, "lib .so").parent
    target = cache / "lib" if where == "lib" else lib_entry
    shutil.rmtree(target)
    target.write_text("in the way")
    with caplog.at_level(logging.WARNING, logger="fmus.cache"):
        _check_library()
    assert f"{target} is not a folder" in _warnings(caplog)
    assert target.is_dir()


def test_a_cache_folder_that_is_a_link_to_a_folder_is_kept(cache, tmp_path, caplog):
    """A user may move part of the cache elsewhere and link it: that is a folder, not a wrong type."""
    elsewhere = tmp_path / "elsewhere"
    shutil.move(str(cache / "lib"), elsewhere)
    (cache / "lib").symlink_to(elsewhere, target_is_directory=True)
    with caplog.at_level(logging.WARNING, logger="fmus.cache"):
        _check_library()
    assert _warnings(caplog) == "" and (cache / "lib").is_symlink()


def test_a_manifest_of_another_key_is_not_trusted(cache, caplog):
    manifest = _artefact(cache, "lib manifest")
    data = json.loads(manifest.read_text())
    data["key"] = "0" * 64                                   # e.g. two keys with the same 20-digit prefix
    manifest.write_text(json.dumps(data))
    with caplog.at_level(logging.WARNING, logger="fmus.cache"):
        _check_library()
    assert "records key '00000000000000000000'" in _warnings(caplog)
    assert json.loads(manifest.read_text())["key"] != "0" * 64


def test_an_artefact_the_manifest_does_not_record_is_not_used(tmp_path, caplog):
    entry = CacheEntry("demo", "x", "k" * 64, root=tmp_path)
    entry.folder.mkdir(parents=True)
    (entry.folder / "a.txt").write_text("renamed into place, but the writer died before the manifest")
    with caplog.at_level(logging.WARNING, logger="fmus.cache"):
        # without the lock this is what a reader sees while a live builder is between the rename and
        # the manifest: not usable, and not worth a warning (the builder is about to record it)
        assert not entry.ready("a.txt")
        assert _warnings(caplog) == ""
        built = []
        paths = entry.obtain(["a.txt"], lambda e: built.append(e.write_text("a.txt", "complete")))
    assert built and paths["a.txt"].read_text() == "complete"
    # under the lock nobody else is writing, so the unrecorded file is a dead builder's: reported once
    assert _warnings(caplog).count("a.txt: not recorded in the manifest") == 1


def test_a_reader_racing_a_builder_between_rename_and_record_logs_nothing(tmp_path, caplog):
    """The race that a concurrent first build hits: the artefact is in place, its record not yet."""
    entry = CacheEntry("demo", "race", "r" * 64, root=tmp_path)
    reader = CacheEntry("demo", "race", "r" * 64, root=tmp_path)
    seen = []
    original = CacheEntry._write_manifest

    def look_then_record(self, files):
        if self is entry and "a.txt" in files and not seen:
            seen.append(reader.ready("a.txt"))              # the file is renamed into place, unrecorded
        original(self, files)

    with caplog.at_level(logging.WARNING, logger="fmus.cache"), \
            mock.patch.object(CacheEntry, "_write_manifest", look_then_record):
        entry.obtain(["a.txt"], lambda e: e.write_text("a.txt", "complete"))
        assert seen == [False] and (entry.folder / "a.txt").read_text() == "complete"
        assert reader.ready("a.txt")
    assert _warnings(caplog) == ""


_BUILDER = textwrap.dedent("""
    import logging, os, sys, time
    sys.path.insert(0, {tests!r})
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s", stream=sys.stderr)
    import numpy as np
    from fmpy import simulate_fmu
    from fmus import build_fmu
    from test_build_cache import _check_library, _model
    go = {go!r}
    while not os.path.exists(go):           # all builders start at once
        time.sleep(0.01)
    _check_library()
    path = build_fmu(_model(), 2)
    res = simulate_fmu(str(path), stop_time=0.1)
    print("OK", path, float(res["phi"][-1]))
""")


def test_concurrent_builders_on_an_empty_cache_all_succeed_with_one_build(tmp_path):
    n = 4
    env = dict(os.environ, PGK_COSIM_CACHE=str(tmp_path / "cache"))
    go = tmp_path / "go"
    script = _BUILDER.format(tests=str(HERE), go=str(go))
    procs = [subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(n)]
    time.sleep(1.0)
    go.write_text("go")
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0 and out.startswith("OK"), err[-3000:]
    assert len({out.split()[1] for out, _ in outs}) == 1                # one FMU, the same for everybody
    assert len({out.split()[2] for out, _ in outs}) == 1
    logs = "\n".join(err for _, err in outs)
    assert logs.count(f"{LIBRARY}: compiling") == 1, logs
    assert logs.count(f"{MODEL}: compiling") == 1, logs
    assert logs.count(f"{MODEL}: golden run") == 1 and logs.count(f"{MODEL}: packing") == 1, logs
    # nobody saw a half-written artefact (that would be a warning of fmus.cache); the others waited
    assert [ln for ln in logs.splitlines() if ln.startswith("fmus.cache:") and "waiting for another" not in ln] == []
    assert not list((tmp_path / "cache").rglob("*.partial-*"))


def test_a_killed_builder_leaves_nothing_that_is_used_and_its_leftovers_are_removed(tmp_path, monkeypatch):
    root = tmp_path / "cache"
    monkeypatch.setenv("PGK_COSIM_CACHE", str(root))
    script = textwrap.dedent(f"""
        import logging, sys
        sys.path.insert(0, {str(HERE)!r})
        logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s", stream=sys.stderr)
        from fmus import build_fmu
        from test_build_cache import _model
        build_fmu(_model(), 2)
    """)
    # its own process group, so that the compiler it runs is killed with it
    proc = subprocess.Popen([sys.executable, "-c", script], stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        for line in proc.stderr:
            if f"{MODEL}: compiling" in line:
                time.sleep(0.3)                                         # the compiler is writing its output
                break
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    fmu = build_fmu(_model(), 2)
    assert validate_fmu(str(fmu)) == []
    assert not list(root.rglob("*.partial-*"))
