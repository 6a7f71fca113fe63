"""Progress of a long training: one log line at most every few seconds, through :mod:`logging`.

Training by Levenberg-Marquardt, back-propagation, L-BFGS or Adam can run for minutes on a large
network. The estimators report their iterations to a :class:`TrainingProgress`, which writes a line
(iteration, loss, elapsed time) to the logger ``cosim.identification`` no more often than every
``interval`` seconds. The ``cosim`` command shows these lines (``-q`` hides them); in a library
session they appear only where the caller configured logging.
"""

from __future__ import annotations

import logging
import time

__all__ = ["TrainingProgress"]

_log = logging.getLogger("cosim.identification")


class TrainingProgress:
    """Throttled progress lines of one training run.

    Parameters
    ----------
    what : str
        What is trained, as the lines name it (``"NARX lm"``).
    total : int
        The iteration budget.
    interval : float, optional
        Seconds between two lines at least (default :attr:`default_interval`).

    Examples
    --------
    >>> p = TrainingProgress("NARX lm", 100, interval=0.0)
    >>> p.update(1, 0.5)   # where INFO is enabled for cosim.identification: "NARX lm: iteration 1/100, loss 0.5, 0.0 s"
    >>> p.total, p.interval
    (100, 0.0)
    """

    #: Seconds between two lines when no ``interval`` is given.
    default_interval = 5.0

    def __init__(self, what: str, total: int, interval: float | None = None):
        self.what, self.total = what, int(total)
        self.interval = float(self.default_interval if interval is None else interval)
        self.t0 = time.perf_counter()
        self._last = self.t0
        self.lines = 0

    def update(self, iteration: int, loss: float) -> None:
        """Report ``iteration`` (1-based) with its ``loss``; writes a line if ``interval`` has passed since the last."""
        now = time.perf_counter()
        if now - self._last < self.interval or not _log.isEnabledFor(logging.INFO):
            return
        self._last = now
        self.lines += 1
        _log.info(f"{self.what}: iteration {iteration}/{self.total}, loss {loss:.4g}, {now - self.t0:.1f} s")
