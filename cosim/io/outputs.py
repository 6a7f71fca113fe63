"""Files and folders written all-or-nothing: atomic files, atomic output folders, and the JSON / Markdown summaries.

Every file goes through a temporary name in its own folder and a rename, so a reader never sees
half of it. A command's whole output folder goes through :func:`atomic_output_dir`: it is built in
a hidden sibling folder and swapped into place only when everything in it was written, so a failed
or killed run leaves the previous results untouched (and the next run removes its leftovers).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

__all__ = ["atomic_write_bytes", "atomic_output_dir", "output_dir", "write_json", "write_markdown", "jsonable"]

_TMP_TAG = ".partial-"
_OLD_TAG = ".replaced-"


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def _remove_leftovers(parent: Path, name: str, older_than_s: float = 0.0) -> None:
    """Remove hidden folders that a killed run of ``name`` left in ``parent``."""
    now = time.time()
    for tag in (_TMP_TAG, _OLD_TAG):
        for p in parent.glob(f".{name}{tag}*"):
            try:
                if now - p.stat().st_mtime >= older_than_s:
                    shutil.rmtree(p) if p.is_dir() else p.unlink()
            except OSError:
                pass


@contextlib.contextmanager
def atomic_output_dir(out: str | Path, *, keep: tuple[str, ...] = ()) -> Iterator[Path]:
    """Build an output folder all-or-nothing.

    Yields a fresh hidden folder beside ``out``; when the ``with`` block ends without an error it
    replaces ``out`` (the old folder is renamed away, then removed). On an error nothing of
    ``out`` changes and the temporary folder is removed.

    Parameters
    ----------
    out : path-like
        The final folder. It may exist (it is replaced) but must not be a file.
    keep : tuple of str
        Names of entries of an existing ``out`` that are carried over into the new folder when the
        block did not write them itself (e.g. a resumable task store).

    Raises
    ------
    NotADirectoryError
        ``out`` exists and is not a folder (raised before the block runs).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"output folder {str(out)!r} exists and is not a folder")
    parent = out.parent
    parent.mkdir(parents=True, exist_ok=True)
    _remove_leftovers(parent, out.name, older_than_s=3600.0)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}{_TMP_TAG}", dir=parent))
    try:
        yield tmp
        for name in keep:
            src = out / name
            if src.exists() and not (tmp / name).exists():
                os.replace(src, tmp / name)
        old = None
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}{_OLD_TAG}", dir=parent))
            os.replace(out, old / out.name)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def output_dir(out, name: str) -> Path:
    """The folder ``out`` (default ``out/<name>``), created if needed."""
    path = Path("out") / name if out is None else Path(out)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"output folder {str(path)!r} exists and is not a folder")
    path.mkdir(parents=True, exist_ok=True)
    return path


def jsonable(x):
    """``x`` with numpy scalars and arrays turned into JSON types; non-finite floats become strings."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if np.isfinite(v) else str(v)
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_json(path: str | Path, data) -> Path:
    """Write ``data`` as indented JSON, atomically."""
    return atomic_write_bytes(Path(path), (json.dumps(jsonable(data), indent=2) + "\n").encode())


def write_markdown(path: str | Path, title: str, lines: list[str]) -> Path:
    """Write a Markdown file with a ``# title`` heading and ``lines``, atomically."""
    return atomic_write_bytes(Path(path), (f"# {title}\n\n" + "\n".join(lines) + "\n").encode())
