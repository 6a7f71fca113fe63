"""``cosim ssp run`` in a subprocess (a crash of an engine fails one test, not the session), read back as Results."""

from __future__ import annotations

import os
import subprocess
import sys

from cosim.runtime.results import Results


def cli_run(ssp, engine: str, tmp_path, *args: str) -> Results:
    """Run ``cosim ssp run SSP --engine ENGINE ARGS`` in a fresh interpreter and read its ``results.csv``.

    The environment has no ``LD_LIBRARY_PATH``: the command must find Ecos's oneTBB by itself.
    """
    out = tmp_path / f"run_{engine}"
    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}
    proc = subprocess.run([sys.executable, "-c", "import sys; from cosim.cli import main; sys.exit(main())",
                           "ssp", "run", str(ssp), "--engine", engine, "--out", str(out), *args],
                          capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, f"cosim ssp run --engine {engine} failed ({proc.returncode}):\n{proc.stderr[-3000:]}"
    return Results.from_csv(out / "results.csv")
