"""The architecture is checked by tools, not by reviewers: import direction (import-linter) and the package layout."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_import_contracts_are_kept():
    # the contracts (symbolic <- fmus <- cosim; inside cosim cli -> experiments -> identification | control ->
    # runtime -> io) are declared in pyproject.toml
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.fail("lint-imports (import-linter) is not installed in this environment; install the test extras")
    proc = subprocess.run([exe, str(ROOT / "pyproject.toml")], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]


def test_cosim_root_holds_few_modules():
    modules = sorted(p.name for p in (ROOT / "cosim").glob("*.py"))
    assert len(modules) <= 6, f"cosim/ has {len(modules)} modules at its root: {modules}; concerns go in sub-packages"


def test_symbolic_starts_no_process_and_writes_no_file():
    # the pure core: no subprocess, no file writes, no compiler, no ctypes loading anywhere in symbolic/
    forbidden = ("subprocess", "ctypes", "tempfile", "os.replace", "write_text(", "write_bytes(", "open(", "shutil")
    offenders = []
    for path in sorted((ROOT / "symbolic").rglob("*.py")):
        text = path.read_text()
        offenders += [f"{path.relative_to(ROOT)}: {word}" for word in forbidden if word in text]
    assert not offenders, offenders
