"""Parameter sets as TOML files: the ones shipped in a model package's ``data/`` folder, and reading one.

Each model family keeps its schema and validation (:mod:`symbolic.pgk6.parameters`,
:mod:`symbolic.pam2.parameters`); the file handling they share lives here once. Files are only
read, never written.

>>> path = shipped_file("symbolic.pam2", "pam2.toml")
>>> path.name, read_toml(path, "PAM parameter file", ValueError)["name"]
('pam2.toml', 'PAM2-A')
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

__all__ = ["shipped_file", "read_toml"]


def shipped_file(package: str, name: str) -> Path:
    """The path of ``data/<name>`` inside the installed package ``package`` (e.g. ``"symbolic.pgk6"``)."""
    return Path(str(resources.files(package) / "data" / name))


def read_toml(path: str | Path, what: str, error: type[ValueError]) -> dict:
    """The parsed TOML document at ``path``.

    Parameters
    ----------
    path : path
        The file.
    what : str
        What the file is, for the messages (``"robot parameter file"``).
    error : type
        The exception raised for a file that is not valid TOML (the model family's ``ValueError``).

    Raises
    ------
    FileNotFoundError
        ``path`` is not a file: ``"<what> not found: <path>"``.
    error
        Not valid TOML: ``"<path>: not valid TOML: <reason>"``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from exc
