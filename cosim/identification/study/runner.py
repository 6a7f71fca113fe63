"""Where the study's tasks run and what survives an interruption: the Dask scheduler and client (or this process),
and the task store that lets an interrupted study resume.

A task is a dict handed to one task function together with the shared arrays (scattered once to
every worker). Its result, a dict of arrays, is saved under ``<store>/tasks/<key>.npz`` as soon as
it arrives, through a temporary file and a rename, so a killed study leaves only whole files; on
the next run a task whose key is in the store is loaded instead of computed, and a torn or
unreadable file is computed again.
"""

from __future__ import annotations

import io
import time
from pathlib import Path

import numpy as np

from cosim.io import atomic_write_bytes

__all__ = ["TaskStore", "Runner"]


class TaskStore:
    """Finished task results on disk, one NPZ file per task key in ``<root>/tasks``.

    Examples
    --------
    >>> import tempfile
    >>> store = TaskStore(tempfile.mkdtemp())
    >>> store.save("k1", {"snr": np.array([40.0, 41.5])})
    >>> store.load("k1")["snr"].tolist(), store.load("k2")
    ([40.0, 41.5], None)
    """

    def __init__(self, root):
        self.folder = Path(root) / "tasks"
        self.folder.mkdir(parents=True, exist_ok=True)

    def load(self, key: str) -> dict | None:
        """The stored result of ``key``, or ``None`` if there is none (or only a torn file)."""
        path = self.folder / f"{key}.npz"
        if not path.is_file():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except Exception:  # a torn or foreign file (numpy raises several kinds): compute the task again
            return None

    def save(self, key: str, result: dict) -> None:
        """Store ``result`` (a dict of arrays) under ``key``, all or nothing."""
        buf = io.BytesIO()
        np.savez(buf, **result)
        atomic_write_bytes(self.folder / f"{key}.npz", buf.getvalue())


class Runner:
    """Runs task lists in this process or on a Dask distributed cluster, reusing and filling a :class:`TaskStore`.

    Parameters
    ----------
    function : callable
        ``function(task, *shared, scaling) -> dict of arrays``, importable by the workers.
    shared : tuple of ndarray
        Arrays every task receives (scattered once to every worker).
    scaling : tuple of ndarray
        The default last argument of ``function``; :meth:`run` may pass another.
    key : callable
        ``key(task, scaling) -> str``, the identity of a task in the store.
    scheduler : {"local", "sync"} or str
        ``"local"`` starts a Dask cluster inside this process (one worker, two threads: the task
        function's time loops are C that releases the GIL, so threads use both cores without starting
        worker processes or sending them the data); ``"sync"`` runs the tasks one by one in this
        process; any other string is the address of a running scheduler (``tcp://host:port``),
        whose workers must have this package installed.
    store : TaskStore, optional
    progress : bool
        Show a tqdm progress bar per task list.
    warm_up : callable, optional
        Run once on every worker when the cluster starts, so that the first task does not pay for
        imports and set-up.

    Attributes
    ----------
    computed, reused : int
        Tasks computed and tasks loaded from the store so far.
    connect_time : float
        Seconds spent starting or joining the cluster (0 if none was needed).
    """

    def __init__(self, function, shared: tuple, scaling, key, *, scheduler="local", store: TaskStore | None = None,
                 progress: bool = True, warm_up=None):
        self.function = function
        self.shared = tuple(shared)
        self.scaling = scaling
        self.key = key
        self.scheduler = scheduler
        self.store = store
        self.progress = progress
        self.warm_up = warm_up
        self.client = None
        self.cluster = None
        self._futures = None
        self.computed = 0
        self.reused = 0
        self.connect_time = 0.0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
        return False

    def _connect(self):
        """Start or join the Dask cluster on first need (a fully resumed study starts none)."""
        if self.scheduler == "sync" or self.client is not None:
            return
        from dask.distributed import Client, LocalCluster

        t0 = time.perf_counter()
        if self.scheduler in (None, "local"):
            self.cluster = LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None,
                                        silence_logs=40)
            self.client = Client(self.cluster)
        else:
            self.client = Client(self.scheduler, timeout=10)
        self._futures = self.client.scatter([*self.shared, self.scaling], broadcast=True)
        if self.warm_up is not None:
            self.client.run(self.warm_up)
        self.connect_time = time.perf_counter() - t0

    def run(self, tasks: list[dict], label: str, scaling=None) -> list[dict]:
        """The results of ``tasks`` in their order: loaded from the store, or computed and stored as they arrive."""
        sc = self.scaling if scaling is None else scaling
        keys = [self.key(t, sc) for t in tasks]
        results = [None if self.store is None else self.store.load(k) for k in keys]
        todo = [i for i, r in enumerate(results) if r is None]
        self.reused += len(tasks) - len(todo)
        bar = _progress(self.progress, total=len(tasks), initial=len(tasks) - len(todo), desc=label, leave=False)
        if todo:
            self._connect()
        try:
            if self.client is None:
                for i in todo:
                    results[i] = self.function(tasks[i], *self.shared, sc)
                    self._keep(keys[i], results[i])
                    bar.update(1)
            else:
                from dask.distributed import as_completed

                *shared, sc_future = self._futures
                arg = sc_future if scaling is None else scaling
                futs = {self.client.submit(self.function, tasks[i], *shared, arg, pure=False): i for i in todo}
                for fut in as_completed(futs):
                    i = futs[fut]
                    results[i] = fut.result()
                    self._keep(keys[i], results[i])
                    bar.update(1)
        finally:
            bar.close()
        self.computed += len(todo)
        return results

    def _keep(self, key, result):
        if self.store is not None:
            self.store.save(key, result)


class _NoBar:
    def update(self, n=1):
        pass

    def close(self):
        pass


def _progress(show: bool, **kw):
    """A tqdm bar, or a stand-in when there is none to show (tqdm is imported only when a bar is: its import
    takes a noticeable part of a study that runs in seconds)."""
    if not show:
        return _NoBar()
    from tqdm.auto import tqdm

    return tqdm(**kw)
