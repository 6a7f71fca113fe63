"""Tables of named signals, the one data-file dialect: CSV with ``name [unit]`` headers, and NPZ, read and written here.

CSV layout: one header line of ``name [unit]`` fields (``[-]`` for dimensionless; element ``i`` of a
vector signal is the column ``name[i] [unit]``), then one row per sample, comma-separated, full
double precision. NPZ layout: one array per signal name, plus a ``__units__`` array of ``name=unit``
strings. Both are written to a temporary file first and then renamed, so an interrupted write never
leaves a partial file.

>>> import tempfile
>>> path = Path(tempfile.mkdtemp()) / "run.csv"
>>> _ = write_csv(path, {"t": [0.0, 0.5], "Z": [0.55, 0.56]}, {"t": "s", "Z": "m"})
>>> path.read_text().splitlines()[0]
't [s],Z [m]'
>>> columns, units = read_table(path)
>>> columns["Z"].tolist(), units
([0.55, 0.56], {'t': 's', 'Z': 'm'})
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np

from cosim.io.outputs import atomic_write_bytes

__all__ = ["write_csv", "read_table", "write_npz"]

# a name may end in an element index, ``pose[2]``: one column of a vector signal
_HEADER = re.compile(r"^\s*(?P<name>[^\[\]]+?(\[\d+\])?)\s*(\[(?P<unit>[^\]]*)\])?\s*$")


def write_csv(path: str | Path, columns: dict[str, np.ndarray], units: dict[str, str] | None = None) -> Path:
    """Write equally long 1-D ``columns`` as a CSV with ``name [unit]`` headers.

    Raises
    ------
    ValueError
        Columns of different lengths, or a column that is not 1-D.
    """
    units = units or {}
    names = list(columns)
    arrays = [np.asarray(columns[n], dtype=float) for n in names]
    for n, a in zip(names, arrays):
        if a.ndim != 1:
            raise ValueError(f"column {n!r} must be 1-D, got shape {a.shape}")
    lengths = {a.shape[0] for a in arrays}
    if len(lengths) > 1:
        raise ValueError(f"columns have different lengths: { {n: a.shape[0] for n, a in zip(names, arrays)} }")
    header = ",".join(f"{n} [{units.get(n, '-')}]" for n in names)
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack(arrays) if arrays else np.empty((0, 0)), delimiter=",",
               header=header, comments="", fmt="%.17g")
    return atomic_write_bytes(Path(path), buf.getvalue().encode())


def write_npz(path: str | Path, columns: dict[str, np.ndarray], units: dict[str, str] | None = None) -> Path:
    """Write ``columns`` (any shapes) into one NPZ file, with their units."""
    units = units or {}
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in columns.items()},
             __units__=np.array([f"{k}={units.get(k, '-')}" for k in columns]))
    return atomic_write_bytes(Path(path), buf.getvalue())


def read_table(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Read a CSV (``name [unit]`` headers) or NPZ file into ``(columns, units)``.

    Raises
    ------
    FileNotFoundError
        No such file.
    ValueError
        An unknown extension, a malformed header, duplicate names or non-numeric data; the
        message names the file and the column.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"data file not found: {path}")
    if path.suffix.lower() == ".npz":
        with np.load(path, allow_pickle=False) as z:
            cols = {k: z[k] for k in z.files if k != "__units__"}
            units = dict(s.split("=", 1) for s in z["__units__"]) if "__units__" in z.files else {}
        return cols, units
    if path.suffix.lower() != ".csv":
        raise ValueError(f"{path}: expected a .csv or .npz file")
    with path.open() as fh:
        header = fh.readline().strip()
    names, units = [], {}
    for field in header.split(","):
        m = _HEADER.match(field)
        if not m:
            raise ValueError(f"{path}: malformed column header {field!r}; expected 'name [unit]'")
        name = m.group("name")
        if name in units:
            raise ValueError(f"{path}: duplicate column {name!r}")
        names.append(name)
        units[name] = m.group("unit") or "-"
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as exc:
        raise ValueError(f"{path}: non-numeric or ragged data: {exc}") from exc
    if data.size and data.shape[1] != len(names):
        raise ValueError(f"{path}: {len(names)} header columns but {data.shape[1]} data columns")
    return {n: data[:, i] for i, n in enumerate(names)}, units
