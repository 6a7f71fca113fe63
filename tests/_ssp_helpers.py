"""``cosim ssp run`` on an SSP file, read back as Results (Ecos and libcosim run in the command's child process,
so a crash of an engine fails one test, not the session)."""

from __future__ import annotations

import os
from unittest import mock

from cosim.cli import main
from cosim.runtime.results import Results


def cli_run(ssp, engine: str, tmp_path, *args: str) -> Results:
    """Run ``cosim ssp run SSP --engine ENGINE ARGS`` and read its ``results.csv``.

    The environment has no ``LD_LIBRARY_PATH``: the command must find Ecos's oneTBB by itself.
    """
    out = tmp_path / f"run_{engine}"
    env = {k: v for k, v in os.environ.items() if k != "LD_LIBRARY_PATH"}
    with mock.patch.dict(os.environ, env, clear=True):
        status = main(["ssp", "run", str(ssp), "--engine", engine, "--out", str(out), *args])
    assert status == 0, f"cosim ssp run --engine {engine} failed with status {status}"
    return Results.from_csv(out / "results.csv")
