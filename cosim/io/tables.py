"""Tables of named signals, the one data-file dialect: CSV with ``name [unit]`` headers, and NPZ, read and written here.

CSV layout: one header line of ``name [unit]`` fields (``[-]`` for dimensionless; element ``i`` of a
vector signal is the column ``name[i] [unit]``), then one row per sample (at least one), comma-separated,
full double precision. NPZ layout: one numeric array per signal name, plus a ``__units__`` array of
``name=unit`` strings; other ``__name__`` arrays are metadata, not signals. Both are written to a
temporary file first and then renamed, so an interrupted write never leaves a partial file.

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
import zipfile
from pathlib import Path

import numpy as np

from cosim.io.outputs import atomic_write_bytes

__all__ = ["write_csv", "read_table", "write_npz", "read_npz_meta"]

# a name may end in an index written without a space (``ref.pose[0] [m]``, as System results write it)
_HEADER = re.compile(r"^\s*(?P<name>[^\[\]]*?[^\[\]\s](?:\[\d+\])?)\s*(\[(?P<unit>[^\]]*)\])?\s*$")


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


def write_npz(path: str | Path, columns: dict[str, np.ndarray], units: dict[str, str] | None = None,
              meta: dict[str, str] | None = None) -> Path:
    """Write ``columns`` (any shapes) into one NPZ file, with their units and, if given, ``meta``
    (strings such as the robot's name) as a ``__meta__`` array of ``key=value`` strings (:func:`read_npz_meta`)."""
    units = units or {}
    extra = {} if not meta else {"__meta__": np.array([f"{k}={v}" for k, v in meta.items()])}
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in columns.items()},
             __units__=np.array([f"{k}={units.get(k, '-')}" for k in columns]), **extra)
    return atomic_write_bytes(Path(path), buf.getvalue())


def read_table(path: str | Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Read a CSV (``name [unit]`` headers) or NPZ file into ``(columns, units)``.

    Raises
    ------
    FileNotFoundError
        No such file.
    ValueError
        An unknown extension, a file that is not UTF-8 text (CSV) or not an NPZ archive, a
        malformed header or ``__units__`` entry, duplicate names, no data rows, non-numeric or
        ragged data, or an NPZ array that is not numeric; the message names the file and the
        column.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"data file not found: {path}")
    if path.suffix.lower() == ".npz":
        return _read_npz(path)
    if path.suffix.lower() != ".csv":
        raise ValueError(f"{path}: expected a .csv or .npz file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a text (UTF-8) CSV file: {exc.reason} at byte {exc.start}") from None
    lines = text.lstrip("\ufeff").splitlines()
    header = lines[0].strip() if lines else ""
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
    rows = [line for line in lines[1:] if line.strip()]
    if not rows:
        raise ValueError(f"{path}: no data rows under the header {header!r}")
    try:
        data = np.loadtxt(rows, delimiter=",", comments=None, ndmin=2, dtype=float)
    except ValueError as exc:
        _raise_row_error(path, rows, names)
        raise ValueError(f"{path}: non-numeric or ragged data: {exc}") from None
    if data.shape[1] != len(names):
        raise ValueError(f"{path}: {len(names)} header columns but {data.shape[1]} data columns")
    return {n: data[:, i] for i, n in enumerate(names)}, units


def read_npz_meta(path: str | Path) -> dict[str, str]:
    """The ``__meta__`` strings of an NPZ file written by :func:`write_npz` (``{}`` if it has none).

    Raises
    ------
    ValueError
        Not an NPZ file, or a ``__meta__`` array that is not ``key=value`` strings.
    """
    path = Path(path)
    _check_zip(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            entries = z["__meta__"] if "__meta__" in z.files else None
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile, RuntimeError, NotImplementedError,
            UnicodeError) as exc:
        raise ValueError(f"{path}: not a valid NPZ file: {exc}") from None
    if entries is None:
        return {}
    if entries.dtype.kind != "U" or entries.ndim != 1 or not all("=" in e for e in entries.tolist()):
        raise ValueError(f"{path}: __meta__ must be a 1-D array of 'key=value' strings")
    return dict(e.split("=", 1) for e in entries.tolist())


def _check_zip(path: Path) -> None:
    """Refuse a file that is not a zip archive before numpy looks at it (numpy would try it as a pickle)."""
    with path.open("rb") as fh:
        magic = fh.read(4)
    if magic not in (b"PK\x03\x04", b"PK\x05\x06") or not zipfile.is_zipfile(path):
        raise ValueError(f"{path}: not a valid NPZ file (not a zip archive of .npy arrays)")


def _raise_row_error(path: Path, rows: list[str], names: list[str]) -> None:
    """Raise the error that names the first row and column numpy could not read (if this finds it)."""
    for k, line in enumerate(rows):
        fields = line.split(",")
        if len(fields) != len(names):
            raise ValueError(f"{path}: data row {k + 1} has {len(fields)} fields, the header {len(names)} columns")
        for j, value in enumerate(fields):
            try:
                float(value)
            except ValueError:
                raise ValueError(f"{path}: data row {k + 1}, column {names[j]!r}: {value.strip()[:40]!r} is not a "
                                 f"number") from None


def _read_npz(path: Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """The arrays of an NPZ file and the units of its ``__units__`` array, every entry checked."""
    _check_zip(path)
    arrays = {}
    try:
        with np.load(path, allow_pickle=False) as z:
            for k in z.files:
                try:
                    arrays[k] = z[k]
                except ValueError as exc:  # an object array: numpy would need pickle to read it
                    arrays[k] = exc
    except (ValueError, OSError, EOFError, KeyError, zipfile.BadZipFile, RuntimeError, NotImplementedError,
            UnicodeError) as exc:
        raise ValueError(f"{path}: not a valid NPZ file: {type(exc).__name__}: {exc}") from None
    for k, a in arrays.items():
        if isinstance(a, Exception):
            raise ValueError(f"{path}: array {k!r} is not a plain numeric array ({a})")
        if not isinstance(a, np.ndarray):  # numpy hands out a member that is no .npy file as bytes
            raise ValueError(f"{path}: member {k!r} is not a .npy array")
    units_entries = arrays.pop("__units__", None)
    for k in [k for k in arrays if k.startswith("__") and k.endswith("__")]:
        del arrays[k]  # other metadata (the __meta__ of write_npz) is not a signal
    units = {}
    if units_entries is not None:
        if units_entries.dtype.kind != "U" or units_entries.ndim != 1:
            raise ValueError(f"{path}: __units__ must be a 1-D array of 'name=unit' strings, got dtype "
                             f"{units_entries.dtype} and shape {units_entries.shape}")
        for entry in units_entries.tolist():
            if "=" not in entry:
                raise ValueError(f"{path}: __units__ entry {entry!r} is not 'name=unit'")
            name, unit = entry.split("=", 1)
            units[name] = unit
    for k, a in arrays.items():
        if a.dtype.kind not in "biuf":
            raise ValueError(f"{path}: array {k!r} has dtype {a.dtype}; expected numbers")
    return arrays, units
