"""Recorded signals of a run: a table (numpy structured array), CSV, plots and the run summary."""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from cosim.io import read_table, save_figure, write_csv

__all__ = ["Results", "tracking_rms"]

_ELEMENT = re.compile(r"^(?P<signal>.+)\[(?P<i>\d+)\]$")


def tracking_rms(reference, measured, axis: int = 0) -> np.ndarray:
    """Root-mean-square tracking error ``sqrt(mean((reference - measured)^2))`` per column.

    Parameters
    ----------
    reference, measured : array_like, shape (N,) or (N, m)
        Same shape, same unit.

    Returns
    -------
    numpy.ndarray
        RMS error per column (unit of the inputs).
    """
    r, m = np.asarray(reference, dtype=float), np.asarray(measured, dtype=float)
    if r.shape != m.shape or r.size == 0:
        raise ValueError(f"reference and measured must have the same non-empty shape, got {r.shape} and {m.shape}")
    return np.sqrt(np.mean((r - m) ** 2, axis=axis))


class Results:
    """Signals recorded by :meth:`cosim.runtime.system.System.run`.

    Parameters
    ----------
    time : numpy.ndarray, shape (N,)
        Communication points ``t0 + k*h`` (s).
    data : numpy.ndarray, shape (N, n_columns)
        Scalar columns in the order of ``columns``.
    columns : sequence of (str, str, int)
        ``(signal name, unit, size)``; a signal of size ``n > 1`` spans ``n`` columns named
        ``"<signal>[i]"``, ``i = 0..n-1``.
    info : dict, optional
        Run information (``t0``, ``h``, ``n_steps``, ``wall_time_s``, ``block_time_s``,
        ``completed``, and ``terminated`` when a block ended the run: its name, time and reason).
    objects : (numpy.ndarray, sequence of (str, str, int)), optional
        Signals whose values a double cannot hold exactly (String, Binary, 64-bit integers): an
        object array of shape (N, n_object_columns) and its columns, as ``data`` and ``columns``.

    Examples
    --------
    >>> r = Results(np.array([0.0, 0.1]), np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]),
    ...             [("a.y", "m", 1), ("b.v", "N", 2)])
    >>> r["b.v"].tolist()
    [[2.0, 3.0], [5.0, 6.0]]
    >>> r.table.dtype.names
    ('time', 'a.y', 'b.v[0]', 'b.v[1]')
    """

    def __init__(self, time, data, columns: Sequence[tuple[str, str, int]], info: dict | None = None, *,
                 objects: tuple | None = None):
        self.time = np.asarray(time, dtype=float)
        self.data = np.asarray(data, dtype=float)
        self.signals = [(str(n), u if isinstance(u, tuple) else str(u), int(s)) for n, u, s in columns]
        width = sum(s for _, _, s in self.signals)
        if self.data.shape != (self.time.size, width):
            raise ValueError(f"data must have shape ({self.time.size}, {width}), got {self.data.shape}")
        self.info = dict(info or {})
        self._slices, off = {}, 0
        for n, _, s in self.signals:
            self._slices[n] = (slice(off, off + s), s)
            off += s
        obj_data, obj_columns = objects if objects is not None else (np.empty((self.time.size, 0), object), [])
        self.object_signals = [(str(n), u, int(s)) for n, u, s in obj_columns]
        self.object_data = np.asarray(obj_data, dtype=object).reshape(self.time.size, -1)
        self._object_slices, off = {}, 0
        for n, _, s in self.object_signals:
            self._object_slices[n] = (slice(off, off + s), s)
            off += s

    @property
    def column_names(self) -> list[str]:
        """Scalar column names (``"time"`` excluded)."""
        return [n if s == 1 else f"{n}[{i}]" for n, _, s in self.signals for i in range(s)]

    @property
    def units(self) -> dict[str, str]:
        """Unit per signal name."""
        return {n: u for n, u, _ in self.signals}

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "time":
            return self.time
        if name in self._object_slices:
            sl, s = self._object_slices[name]
            col = self.object_data[:, sl]
        else:
            try:
                sl, s = self._slices[name]
            except KeyError:
                raise KeyError(f"no recorded signal {name!r}; recorded are "
                               f"{list(self._slices) + list(self._object_slices)}") from None
            col = self.data[:, sl]
        return col[:, 0] if s == 1 else col

    def __contains__(self, name) -> bool:
        return name == "time" or name in self._slices or name in self._object_slices

    def __len__(self) -> int:
        return self.time.size

    @property
    def table(self) -> np.ndarray:
        """The results as a numpy structured array (``pandas.DataFrame(results.table)`` works)."""
        names = ["time"] + self.column_names
        arr = np.empty(self.time.size, dtype=[(n, "f8") for n in names])
        arr["time"] = self.time
        for j, n in enumerate(names[1:]):
            arr[n] = self.data[:, j]
        return arr

    # -- files ----------------------------------------------------------------------------------
    def to_csv(self, path, *, every: int = 1) -> Path:
        """Write ``time`` and every column to a CSV file of the toolkit's one dialect (:mod:`cosim.io.tables`).

        A header is ``name [unit]`` (element ``i`` of a vector signal: ``name[i] [unit]``). ``every``
        keeps one row in ``every`` (e.g. 10: a 1 kHz run written at 100 Hz), the last row always
        included. The file is written atomically. Object-valued signals (String, Binary, 64-bit
        integers) have no column in this numeric dialect: they are left out with a warning that
        names them.
        """
        if not isinstance(every, int) or isinstance(every, bool) or every < 1:
            raise ValueError(f"every must be an integer >= 1, got {every!r}")
        rows = list(range(0, len(self.time), every))
        if rows and rows[-1] != len(self.time) - 1:
            rows.append(len(self.time) - 1)
        columns, units = {"time": self.time[rows]}, {"time": "s"}
        j = 0
        for n, u, s in self.signals:
            for i in range(s):
                name = n if s == 1 else f"{n}[{i}]"
                columns[name] = self.data[rows, j]
                ui = u[i] if isinstance(u, tuple) else u
                if ui:
                    units[name] = ui
                j += 1
        if self.object_signals:
            import warnings

            warnings.warn(f"{str(path)!r}: the CSV dialect is numeric; left out the object-valued signals "
                          f"{[n for n, _, _ in self.object_signals]}", stacklevel=2)
        return write_csv(path, columns, units)

    @classmethod
    def from_csv(cls, path) -> Results:
        """Read a file written by :meth:`to_csv` (element columns ``name[i]`` become one vector signal)."""
        columns, units = read_table(path)
        names = list(columns)
        if not names or names[0] != "time":
            raise ValueError(f"{str(path)!r} is not a results CSV (first header must be 'time [s]')")
        signals, data = [], []
        for name in names[1:]:
            unit = "" if units[name] == "-" else units[name]
            m = _ELEMENT.match(name)
            base = m.group("signal") if m else name
            if m and signals and signals[-1][0] == base and int(m.group("i")) == signals[-1][2]:
                signals[-1][1].append(unit)
                signals[-1][2] += 1
            else:
                signals.append([base, [unit], 1])
            data.append(columns[name])
        out = [(base, units_[0] if len(set(units_)) == 1 else tuple(units_), size) for base, units_, size in signals]
        body = np.column_stack(data) if data else np.empty((columns["time"].size, 0))
        return cls(columns["time"], body, out)

    # -- summary --------------------------------------------------------------------------------
    def summary(self, *, tracking: Mapping[str, tuple[str, str]] | None = None,
                metrics: Mapping[str, tuple[Callable, str, str]] | None = None) -> dict:
        """Run statistics: steps, simulated and wall time, real-time factor, us per macro step, per block.

        Parameters
        ----------
        tracking : mapping, optional
            ``label -> (reference signal, measured signal)``: adds the tracking RMS error per
            column (unit of the signals) under ``"tracking_rms"``.
        metrics : mapping, optional
            ``label -> (function, target signal, estimate signal)``: adds
            ``function(target, estimate)`` per column under ``"metrics"``. The caller brings its
            own measures (e.g. the SNR of Eq. (6) of the 6-PGK paper,
            :func:`cosim.identification.metrics.snr`), so the runtime depends on none of them.

        Examples
        --------
        >>> r = Results(np.array([0.0, 1.0]), np.array([[1.0, 1.5], [2.0, 2.0]]), [("a.y", "", 1), ("b.y", "", 1)])
        >>> s = r.summary(tracking={"y": ("a.y", "b.y")}, metrics={"max": (lambda a, b: np.max(a - b), "a.y", "b.y")})
        >>> s["steps"], round(s["tracking_rms"]["y"][0], 4), s["metrics"]["max"]
        (1, 0.3536, [0.0])
        """
        n = max(len(self) - 1, 0)
        wall = float(self.info.get("wall_time_s", float("nan")))
        sim = float(self.time[-1] - self.time[0]) if len(self) else 0.0
        out = {
            "completed": bool(self.info.get("completed", True)),
            "method": self.info.get("method"),
            "macro_step_s": self.info.get("h"),
            "steps": n,
            "simulated_time_s": sim,
            "wall_time_s": wall,
            "real_time_factor": sim / wall if wall > 0 else float("nan"),
            "us_per_step": 1e6 * wall / n if n else float("nan"),
            "warnings": self.info.get("warnings", 0),
        }
        if self.info.get("terminated"):
            out["terminated"] = dict(self.info["terminated"])
        bt = self.info.get("block_time_s")
        if bt:
            out["us_per_step_by_block"] = {k: 1e6 * v / n if n else float("nan") for k, v in bt.items()}
        if tracking:
            out["tracking_rms"] = {label: np.atleast_1d(tracking_rms(self[r], self[m])).tolist()
                                   for label, (r, m) in tracking.items()}
        if metrics:
            out["metrics"] = {}
            for label, spec in metrics.items():
                if not (isinstance(spec, tuple) and len(spec) == 3 and callable(spec[0])):
                    raise ValueError(f"metrics[{label!r}] must be (function, target signal, estimate signal), "
                                     f"got {spec!r}")
                fn, target, estimate = spec
                out["metrics"][label] = np.atleast_1d(np.asarray(fn(self[target], self[estimate]),
                                                                 dtype=float)).tolist()
        return out

    # -- plots ----------------------------------------------------------------------------------
    def plot(self, path, signals: Sequence[str], *, reference: Sequence[str | None] | None = None,
             title: str | None = None) -> Path:
        """Plot signals against time into a PNG file, one panel per signal.

        Parameters
        ----------
        path : path-like
            Output PNG.
        signals : sequence of str
            Recorded signal names.
        reference : sequence of str or None, optional
            Per panel, a signal drawn dashed on top (e.g. the reference trajectory).
        """
        import matplotlib.pyplot as plt

        signals = list(signals)
        if not signals:
            raise ValueError("signals must name at least one recorded signal")
        reference = list(reference) if reference is not None else [None] * len(signals)
        if len(reference) != len(signals):
            raise ValueError(f"reference must have one entry per signal ({len(signals)}), got {len(reference)}")
        for s in signals + [r for r in reference if r]:
            if s not in self:
                raise KeyError(f"no recorded signal {s!r}; recorded are {list(self._slices)}")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig, axes = plt.subplots(len(signals), 1, figsize=(8, 2.2 * len(signals)), sharex=True, squeeze=False)
        for ax, s, r in zip(axes[:, 0], signals, reference):
            y = self[s]
            ax.plot(self.time, y, lw=1.0)
            if r:
                ax.plot(self.time, self[r], "k--", lw=0.8)
            unit = self.units[s]
            unit = ", ".join(dict.fromkeys(unit)) if isinstance(unit, tuple) else unit
            ax.set_ylabel(f"{s}\n[{unit}]" if unit else s, fontsize=8)
            ax.grid(True, alpha=0.3)
        axes[-1, 0].set_xlabel("time [s]")
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        save_figure(fig, path, dpi=110)
        return path

    @property
    def terminated(self) -> dict | None:
        """``{"block", "time", "reason"}`` when a block ended the run before ``t_end`` (a terminate request), else None."""
        return self.info.get("terminated")

    def __repr__(self):
        names = [n for n, _, _ in self.signals] + [n for n, _, _ in self.object_signals]
        return f"Results({len(self)} rows, signals={names})"

