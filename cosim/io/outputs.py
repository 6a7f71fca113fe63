"""Output folders of the commands and scenarios, and the small JSON / Markdown summaries written into them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cosim.io.datafiles import atomic_write_bytes

__all__ = ["output_dir", "write_json", "write_markdown", "jsonable"]


def output_dir(out, name: str) -> Path:
    """The folder ``out`` (default ``out/<name>``), created if needed."""
    path = Path("out") / name if out is None else Path(out)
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


def write_json(path: Path, data: dict) -> Path:
    """Write ``data`` as indented JSON, atomically."""
    return atomic_write_bytes(Path(path), (json.dumps(jsonable(data), indent=2) + "\n").encode())


def write_markdown(path: Path, title: str, lines: list[str]) -> Path:
    """Write a Markdown file with a ``# title`` heading and ``lines``, atomically."""
    return atomic_write_bytes(Path(path), (f"# {title}\n\n" + "\n".join(lines) + "\n").encode())
