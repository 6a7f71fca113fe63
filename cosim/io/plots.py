"""Figures: matplotlib imported only when a figure is made, never a backend switch, one colour-blind-safe palette.

The library never calls ``matplotlib.use``: a notebook keeps its backend. The ``cosim`` command
chooses the non-interactive Agg backend itself (:mod:`cosim.cli`).
"""

from __future__ import annotations

import io
from pathlib import Path

from cosim.io.outputs import atomic_write_bytes

__all__ = ["PALETTE", "new_figure", "save_figure", "series_colors"]

#: Okabe-Ito colours (safe for the common colour-vision deficiencies), black first.
PALETTE = ("#000000", "#E69F00", "#56B4E9", "#009E73", "#F0E442", "#0072B2", "#D55E00", "#CC79A7")


def series_colors(n: int, highlight: int | None = None) -> list[str]:
    """``n`` distinct colours of :data:`PALETTE` for series that share an axis; the series ``highlight``
    gets vermillion, as the paper draws its training trajectory in red."""
    # orange (next to vermillion) and yellow (faint on white) come last
    order = ["#000000", "#56B4E9", "#009E73", "#0072B2", "#CC79A7", "#E69F00", "#F0E442"]
    colors = [order[k % len(order)] for k in range(n)]
    if highlight is not None:
        rest = iter(order)
        colors = ["#D55E00" if k == highlight else next(rest) for k in range(n)]
    return colors


def new_figure(nrows: int = 1, ncols: int = 1, **kwargs):
    """``matplotlib.pyplot.subplots`` with the palette as colour cycle; returns ``(fig, axes)``."""
    import matplotlib.pyplot as plt
    from cycler import cycler

    with plt.rc_context({"axes.prop_cycle": cycler(color=PALETTE)}):
        fig, axes = plt.subplots(nrows, ncols, **kwargs)
    for ax in (axes.ravel() if hasattr(axes, "ravel") else [axes]):
        ax.set_prop_cycle(color=PALETTE)
    return fig, axes


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Write a matplotlib figure as PNG through a temporary file and a rename, then close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi)
    finally:
        plt.close(fig)
    return atomic_write_bytes(Path(path), buf.getvalue())
