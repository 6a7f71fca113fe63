"""The build cache: content-addressed folders whose artefacts are written atomically and verified before every use.

Every build product (generated C, a compiled library, an ``.fmu``, a golden CSV) lives in an entry
folder ``cache_dir()/<kind>/<name>-<key[:20]>/`` named by the content hash ``key`` of what went into
it. An entry holds its artefacts and ``manifest.json``, which records the SHA-256 digest and the size
of each artefact (and the full key). The rules:

- an artefact is written to a temporary name in its own folder, flushed to disk and renamed into
  place, and only then recorded in the manifest (itself replaced the same way), so that a reader
  never sees half a file and a killed writer leaves nothing that passes for an artefact;
- an artefact is used only when its digest and size match the manifest. A mismatch, a truncation,
  a manifest that does not parse or names another key, or a wrong type (a folder where a file is
  expected, a file where a folder is expected, a cache root that is a plain file) is logged as a
  warning on the ``fmus.cache`` logger and rebuilt: never loaded, never a traceback;
- a look without the lock is not conclusive: it can catch a concurrent builder between renaming an
  artefact into place and recording it. Such a look only decides to take the lock; the artefacts
  found unusable under the lock are the ones reported;
- builders of one entry hold a file lock (:mod:`filelock`, beside the entry folder), check again
  once they hold it, and so reuse the result of a concurrent builder that won the race; the
  temporary files of a killed builder are removed by the next one.

>>> import tempfile
>>> entry = CacheEntry("demo", "greeting", content_hash("hello"), root=tempfile.mkdtemp())
>>> paths = entry.obtain(["hello.txt"], lambda e: e.write_text("hello.txt", "hello\\n"))
>>> paths["hello.txt"].read_text()
'hello\\n'
>>> _ = paths["hello.txt"].write_text("garbled")              # corrupted behind the cache's back
>>> entry.ready("hello.txt")                                   # not used
False
>>> entry.obtain(["hello.txt"], lambda e: e.write_text("hello.txt", "hello\\n"))["hello.txt"].read_text()
'hello\\n'
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import filelock

__all__ = ["cache_dir", "content_hash", "file_digest", "CacheEntry", "CACHE_ENV"]

#: The environment variable naming the cache root (default ``~/.cache/pgk-cosim``).
CACHE_ENV = "PGK_COSIM_CACHE"
_MANIFEST = "manifest.json"
_MANIFEST_FORMAT = 1
_TMP_MARK = ".partial-"        # temporary names: ".<name>.partial-<random>"

log = logging.getLogger("fmus.cache")


def content_hash(*parts: str) -> str:
    """The SHA-256 hex digest of ``parts``, each terminated by a NUL (so that ``("ab", "c") != ("a", "bc")``)."""
    hasher = hashlib.sha256()
    for part in parts:
        hasher.update(part.encode())
        hasher.update(b"\0")
    return hasher.hexdigest()


def file_digest(path: Path) -> str:
    """The SHA-256 hex digest of the bytes of the file at ``path``."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def cache_dir() -> Path:
    """The cache root: ``$PGK_COSIM_CACHE`` or ``~/.cache/pgk-cosim``, created on demand.

    A root that cannot be a folder (a plain file is in the way, or it cannot be created) is never
    touched: a warning names it and this process builds in a private temporary cache instead.
    """
    root = Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "pgk-cosim")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError:
        pass
    if root.is_dir():
        return root
    return _fallback_root(str(root))


@functools.lru_cache(maxsize=None)
def _fallback_root(wanted: str) -> Path:
    reason = "is a file, not a folder" if Path(wanted).exists() else "cannot be created"
    fallback = Path(tempfile.mkdtemp(prefix="pgk-cosim-cache-"))
    log.warning("build cache %s %s (set $%s to a folder); building in %s for this process",
                wanted, reason, CACHE_ENV, fallback)
    return fallback


def _remove(path: Path) -> None:
    """Remove a file, link or folder tree at ``path`` (nothing if absent)."""
    if path.is_symlink() or path.is_file():
        path.unlink(missing_ok=True)
    elif path.is_dir():
        shutil.rmtree(path, ignore_errors=True)
    elif os.path.lexists(path):
        path.unlink(missing_ok=True)


def _make_folder(path: Path, root: Path) -> None:
    """Create ``path`` (under ``root``), replacing anything that is not a folder on the way, with a warning."""
    rel = path.relative_to(root)
    current = root
    for part in rel.parts:
        current = current / part
        if os.path.lexists(current) and not current.is_dir():     # a link to a folder is a folder
            log.warning("build cache: %s is not a folder; removing it and rebuilding", current)
            _remove(current)
        current.mkdir(exist_ok=True)


class CacheEntry:
    """One content-addressed entry ``cache_dir()/<kind>/<name>-<key[:20]>/`` (see the module docstring).

    Parameters
    ----------
    kind : str
        The family of artefacts (``"lib"``, ``"fmu"``): the first folder level.
    name : str
        A readable label (the library or model name).
    key : str
        The content hash of everything that determines the artefacts (:func:`content_hash`).
    root : path, optional
        The cache root; :func:`cache_dir` by default.
    """

    def __init__(self, kind: str, name: str, key: str, root: str | Path | None = None):
        self.kind, self.name, self.key = kind, name, key
        self.root = cache_dir() if root is None else Path(root)
        self.folder = self.root / kind / f"{name}-{key[:20]}"
        self._lock_path = self.root / kind / f".{name}-{key[:20]}.lock"
        self._reported: set[str] = set()      # the artefacts already logged as unusable (one warning each)
        self._locked = False                  # this object holds the entry's lock (its looks are conclusive)

    def __repr__(self) -> str:
        return f"CacheEntry({str(self.folder)!r})"

    def path(self, rel: str) -> Path:
        """Where the artefact ``rel`` (a relative path such as ``"src/a.c"``) lives."""
        return self.folder / rel

    # -- reading ---------------------------------------------------------------------------------
    def _manifest(self, quiet: bool = False) -> dict | None:
        """The recorded files ``{rel: {"sha256", "size", "meta"}}``, ``{}`` if none yet, None if broken."""
        path = self.folder / _MANIFEST
        try:
            if not os.path.lexists(path):
                return {}
            data = json.loads(path.read_bytes())
            if data.get("format") != _MANIFEST_FORMAT or data.get("key") != self.key:
                raise ValueError(f"it records key {str(data.get('key'))[:20]!r}, format {data.get('format')!r}")
            files = data["files"]
            if not isinstance(files, dict) or not all(isinstance(v, dict) for v in files.values()):
                raise ValueError("its file table is malformed")
            return files
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            if not quiet:
                log.warning("build cache: %s is unreadable (%s); rebuilding %s", path, exc, self.name)
            return None

    def _check(self, rel: str, record: dict | None, meta: Mapping | None) -> str | None:
        """Why the artefact ``rel`` cannot be used (None when it can)."""
        path = self.folder / rel
        if record is None:
            return "not built" if not os.path.lexists(path) else "not recorded in the manifest"
        if meta and any(record.get("meta", {}).get(k) != v for k, v in meta.items()):
            return "built with other options"
        try:
            if path.is_symlink() or not path.is_file():
                return "missing" if not os.path.lexists(path) else "not a regular file"
            size = path.stat().st_size
            if size != record.get("size"):
                return f"{size} bytes where the manifest records {record.get('size')} (truncated or altered)"
            if file_digest(path) != record.get("sha256"):
                return "its SHA-256 digest does not match the manifest (corrupted)"
        except OSError as exc:
            return f"unreadable ({exc})"
        return None

    def ready(self, *rels: str, meta: Mapping | None = None) -> bool:
        """True when every artefact of ``rels`` is present and matches its recorded digest and ``meta``.

        Under the lock (inside :meth:`building`), a present but unusable artefact is logged as a
        warning (it will be rebuilt); one never built is not. Without the lock nothing is logged for
        an artefact: a concurrent builder may be between renaming it into place and recording it.
        """
        files = self._manifest()
        if files is None:
            return False
        ok = True
        for rel in rels:
            why = self._check(rel, files.get(rel), meta)
            if why is not None:
                ok = False
                if self._locked:
                    self._report(rel, why)
        return ok

    def _report(self, rel: str, why: str) -> None:
        if why not in ("not built", "built with other options") and rel not in self._reported:
            self._reported.add(rel)
            log.warning("build cache: %s: %s; rebuilding it", self.folder / rel, why)

    # -- writing ---------------------------------------------------------------------------------
    @contextlib.contextmanager
    def building(self):
        """Hold the entry's lock, with its folder made sound: wrong types, leftovers and broken records removed."""
        _make_folder(self.root / self.kind, self.root)
        if self._lock_path.is_dir() and not self._lock_path.is_symlink():
            _remove(self._lock_path)
        lock = filelock.FileLock(str(self._lock_path))
        try:
            lock.acquire(timeout=0)
        except filelock.Timeout:
            log.info("%s: waiting for another process that is building it", self.name)
            lock.acquire()
        self._locked = True
        try:
            _make_folder(self.folder, self.root)
            for leftover in self.folder.rglob(f".*{_TMP_MARK}*"):   # a killed builder's temporary files
                _remove(leftover)
            files = self._manifest(quiet=True)
            if files is None:                                     # nothing in a broken entry is trusted
                for child in list(self.folder.iterdir()):
                    _remove(child)
                files = {}
            bad = []
            for rel, record in files.items():
                why = self._check(rel, record, None)
                if why is not None:
                    self._report(rel, why)
                    bad.append(rel)
            if bad:
                for rel in bad:
                    _remove(self.folder / rel)
                    files.pop(rel)
                self._write_manifest(files)
            yield self
        finally:
            self._locked = False
            lock.release()

    def _temporary(self, rel: str) -> Path:
        target = self.folder / rel
        _make_folder(target.parent, self.root)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}{_TMP_MARK}")
        os.close(fd)
        return Path(tmp)

    def _commit(self, rel: str, tmp: Path, meta: Mapping | None) -> Path:
        """Flush ``tmp``, rename it to ``rel`` and record its digest (call inside :meth:`building`)."""
        target = self.folder / rel
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        if os.path.lexists(target) and (target.is_dir() or target.is_symlink()):
            _remove(target)
        digest, size = file_digest(tmp), tmp.stat().st_size
        os.replace(tmp, target)
        files = self._manifest(quiet=True) or {}
        files[rel] = {"sha256": digest, "size": size, "meta": dict(meta or {})}
        self._write_manifest(files)
        return target

    def _write_manifest(self, files: dict) -> None:
        tmp = self._temporary(_MANIFEST)
        tmp.write_text(json.dumps({"format": _MANIFEST_FORMAT, "kind": self.kind, "name": self.name,
                                   "key": self.key, "files": files}, indent=1, sort_keys=True))
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, self.folder / _MANIFEST)

    def write_bytes(self, rel: str, data: bytes, meta: Mapping | None = None) -> Path:
        """Write the artefact ``rel`` atomically and record it (inside :meth:`building`)."""
        tmp = self._temporary(rel)
        try:
            tmp.write_bytes(data)
            return self._commit(rel, tmp, meta)
        finally:
            tmp.unlink(missing_ok=True)

    def write_text(self, rel: str, text: str, meta: Mapping | None = None) -> Path:
        """:meth:`write_bytes` of ``text`` in UTF-8."""
        return self.write_bytes(rel, text.encode(), meta)

    def write_with(self, rel: str, produce: Callable[[Path], object], meta: Mapping | None = None) -> Path:
        """Let ``produce(tmp_path)`` write the artefact ``rel`` (a compiler, a zip writer), then commit it."""
        tmp = self._temporary(rel)
        try:
            produce(tmp)
            return self._commit(rel, tmp, meta)
        finally:
            tmp.unlink(missing_ok=True)

    def obtain(self, rels: Iterable[str], build: Callable[["CacheEntry"], object],
               meta: Mapping | None = None) -> dict[str, Path]:
        """The verified artefacts ``rels``, built by ``build(entry)`` under the lock when any is unusable.

        ``build`` writes through :meth:`write_text`, :meth:`write_bytes` and :meth:`write_with`;
        it may find some artefacts already :meth:`ready` and skip them.

        Raises
        ------
        RuntimeError
            ``build`` returned without producing every artefact of ``rels``.
        """
        rels = list(rels)
        if not self.ready(*rels, meta=meta):
            with self.building():
                if not self.ready(*rels, meta=meta):      # a concurrent builder may have won meanwhile
                    build(self)
                    missing = [r for r in rels if self._check(r, (self._manifest() or {}).get(r), meta)]
                    if missing:
                        raise RuntimeError(f"{self.name}: the build did not produce {missing} in {self.folder}")
        return {rel: self.folder / rel for rel in rels}
