"""Files and folders written all-or-nothing: atomic files, atomic output folders, and the JSON / Markdown summaries.

Every file goes through a temporary name in its own folder and a rename, so a reader never sees
half of it. A command's whole output goes through :func:`atomic_output_dir`: it is built in a
hidden staging folder and moved into place only when everything in it was written, so a failed or
killed run leaves the previous results untouched (and the next run removes its leftovers).

>>> import tempfile
>>> root = Path(tempfile.mkdtemp())
>>> with atomic_output_dir(root / "run") as tmp:
...     _ = write_json(tmp / "summary.json", {"rms_m": np.float64(0.5)})
>>> sorted(p.name for p in (root / "run").iterdir())
['.cosim-output', 'summary.json']
>>> try:
...     with atomic_output_dir(root / "run") as tmp:
...         _ = write_json(tmp / "partial.json", {})
...         raise RuntimeError("the run failed")
... except RuntimeError:
...     pass
>>> sorted(p.name for p in (root / "run").iterdir())     # the failed run left nothing
['.cosim-output', 'summary.json']
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

__all__ = ["atomic_write_bytes", "atomic_output_dir", "check_output_dir", "output_path", "relocate", "write_json", "write_markdown",
           "jsonable", "MARK"]

#: Written into a folder that :func:`atomic_output_dir` built as a whole; only such a folder is ever replaced.
MARK = ".cosim-output"
_TMP_TAG = ".partial-"
_OLD_TAG = ".replaced-"
_LEFTOVER_AGE_S = 3600.0  # a staging folder younger than this may belong to a run still in progress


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


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _remove_leftovers(folder: Path, pattern: str) -> None:
    """Remove hidden staging folders that a killed run left in ``folder``."""
    now = time.time()
    for p in folder.glob(pattern):
        try:
            if now - p.stat().st_mtime >= _LEFTOVER_AGE_S:
                _remove(p)
        except OSError:
            pass


def _replaceable(out: Path) -> bool:
    """A folder may be replaced as a whole if it does not exist, or if an earlier run built it and the
    process is not inside it (a user's own folder, or the current one, is never removed)."""
    if not out.exists():
        return True
    if not (out / MARK).is_file():
        return False
    cwd = Path.cwd().resolve()
    target = out.resolve()
    return not (cwd == target or target in cwd.parents)


def check_output_dir(out: str | Path, what: str = "output folder") -> Path:
    """``out`` as a :class:`~pathlib.Path` once it is known that it can become a folder: call it before long work.

    Raises
    ------
    NotADirectoryError
        ``out``, or a folder above it, exists and is not a folder; the message starts with ``what``
        (e.g. ``"--out"``).
    """
    out = Path(out)
    for p in (out, *Path(os.path.abspath(out)).parents):
        if p.exists():
            if not p.is_dir():
                which = "" if p == out else f" (its parent {str(p)!r} is a file)"
                raise NotADirectoryError(f"{what} {str(out)!r} must be a folder (created if missing), but it "
                                         f"{'is a file' if p == out else 'cannot be made'}{which}")
            break
    return out


@contextlib.contextmanager
def atomic_output_dir(out: str | Path, *, keep: tuple[str, ...] = (), merge: bool = False) -> Iterator[Path]:
    """Build an output folder all-or-nothing.

    Yields a fresh hidden staging folder; everything the ``with`` block writes goes there. When
    the block ends without an error, the staged entries land in ``out``; on an error nothing of
    ``out`` changes and the staging folder is removed.

    - By default the folder is the command's own: a folder that this function built before (it
      holds :data:`MARK`) is replaced as a whole, so no file of an earlier run survives. Any other
      existing folder (a user's own, the current folder) is never removed: the entries are merged
      into it as with ``merge=True``.
    - ``merge=True`` is for a folder that several commands fill (``dist/``, a PAM folder): each
      staged entry replaces its namesake and everything else in ``out`` stays.

    Parameters
    ----------
    out : path-like
        The final folder. It may exist but must not be a file.
    keep : tuple of str
        When a folder is replaced: names of entries of the old one that are carried over into the
        new one when the block did not write them itself (e.g. a resumable task store).
    merge : bool
        Merge into ``out`` instead of replacing it.

    Raises
    ------
    NotADirectoryError
        ``out`` exists and is not a folder (raised before the block runs).
    """
    out = Path(os.path.abspath(out))
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"output folder {str(out)!r} exists and is not a folder")
    if merge or not _replaceable(out):
        with _merged(out) as tmp:
            yield tmp
        return
    parent = out.parent
    parent.mkdir(parents=True, exist_ok=True)
    for tag in (_TMP_TAG, _OLD_TAG):
        _remove_leftovers(parent, f".{out.name}{tag}*")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}{_TMP_TAG}", dir=parent))
    try:
        yield tmp
        _swap(tmp, out, keep)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _swap(tmp: Path, out: Path, keep: tuple[str, ...]) -> None:
    """Put the staged folder ``tmp`` in the place of ``out``; on a failure, ``out`` is as it was."""
    carried, old = [], None
    try:
        for name in keep:
            if (out / name).exists() and not (tmp / name).exists():
                os.replace(out / name, tmp / name)
                carried.append(name)
        (tmp / MARK).write_text("built by cosim (cosim.io.atomic_output_dir): the next run replaces this folder\n")
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}{_OLD_TAG}", dir=out.parent))
            os.replace(out, old / out.name)
        os.replace(tmp, out)
    except BaseException:
        if old is not None and not out.exists():
            os.replace(old / out.name, out)
        for name in carried:
            os.replace(tmp / name, out / name)
        raise
    finally:
        if old is not None and out.exists():  # the old folder was replaced, or put back
            shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def _merged(out: Path) -> Iterator[Path]:
    """Stage inside ``out`` (same file system, so every move is a rename), then move each entry into place."""
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    _remove_leftovers(out, f"{_TMP_TAG}*")
    tmp = Path(tempfile.mkdtemp(prefix=_TMP_TAG, dir=out))
    try:
        yield tmp
        for entry in sorted(tmp.iterdir()):
            dst = out / entry.name
            if dst.is_dir() and not dst.is_symlink():
                # os.replace cannot overwrite a non-empty folder: move the old one into the staging area
                os.replace(dst, tmp / f"{_OLD_TAG}{entry.name}")
            os.replace(entry, dst)
    except BaseException:
        if created:
            shutil.rmtree(tmp, ignore_errors=True)
            with contextlib.suppress(OSError):
                out.rmdir()  # only if the failed run left it empty
        raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def output_path(out, name: str) -> Path:
    """The output folder of command ``name``: ``out``, or ``out/<name>`` by default (nothing is created)."""
    return Path("out") / name if out is None else Path(out)


def relocate(paths: Iterable[str | Path], staging: str | Path, out: str | Path) -> list[Path]:
    """Where files written in the ``staging`` folder of :func:`atomic_output_dir` are once it has landed in ``out``."""
    staging, out = Path(staging), Path(out)
    return [out / Path(p).relative_to(staging) for p in paths]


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
