"""Source blocks: :class:`TableSource`, a sampled signal resampled once onto the master's grid."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from cosim.runtime.blocks.base import Block, Port, Status

__all__ = ["TableSource"]


class TableSource(Block):
    """A sampled signal, linearly interpolated once onto the master's grid ``t0 + k*h``.

    Parameters
    ----------
    name : str
    t : array_like, shape (N,)
        Strictly increasing sample times (s).
    signals : mapping of str to array_like
        Output port name -> samples of shape (N,) or (N, size).
    units : mapping of str to str, optional
        Output port name -> unit.

    Notes
    -----
    Outside ``[t[0], t[-1]]`` the end values are held. The output at base step ``k`` is the
    resampled row ``k``, so the block costs one row copy per step.

    Examples
    --------
    >>> from cosim.runtime.system import System
    >>> src = TableSource("ramp", [0.0, 1.0], {"y": [0.0, 2.0]}, units={"y": "m"})
    >>> System([src]).run(t_end=1.5, h=0.5)["ramp.y"].tolist()
    [0.0, 1.0, 2.0, 2.0]
    """

    def __init__(self, name: str, t, signals: Mapping[str, object], *, units: Mapping[str, str] | None = None,
                 rate: int = 1):
        t = np.asarray(t, dtype=float)
        if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
            raise ValueError(f"block {name!r}: t must be a strictly increasing 1-D array of >= 2 samples, "
                             f"got shape {t.shape}")
        units = dict(units or {})
        ports, data = [], []
        for key, v in signals.items():
            v = np.asarray(v, dtype=float)
            v = v[:, None] if v.ndim == 1 else v
            if v.ndim != 2 or v.shape[0] != t.size:
                raise ValueError(f"block {name!r}: signal {key!r} must have {t.size} rows, got shape {v.shape}")
            ports.append(Port(key, v.shape[1], units.pop(key, "")))
            data.append(v)
        if units:
            raise ValueError(f"block {name!r}: units given for unknown signals {sorted(units)}")
        super().__init__(name, (), ports, feedthrough=False, rate=rate)
        self.t_samples = t
        self.samples = np.hstack(data)
        self._grid = None
        self._t0 = 0.0
        self._h = 1.0

    def setup(self, t0, h, n_steps):
        tg = t0 + h * np.arange(n_steps + 1)
        self._grid = np.column_stack([np.interp(tg, self.t_samples, c) for c in self.samples.T])
        self._t0, self._h = t0, h
        self.y[:] = self._grid[0]

    def step(self, t, h):
        k = int(round((t + h - self._t0) / self._h))
        self.y[:] = self._grid[min(k, self._grid.shape[0] - 1)]
        return Status.OK

    def native_kernel(self):
        """The same row copy in C (:func:`cosim.runtime.native.table_kernel`), for the compiled run loop."""
        from cosim.runtime.native import table_kernel

        return None if self._grid is None else table_kernel(self._grid, self._t0, self._h, self.y)
