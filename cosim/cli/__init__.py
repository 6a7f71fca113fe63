"""The ``cosim`` console script: one parser, one sub-command group per module."""

from __future__ import annotations

import argparse
import sys

from cosim.cli import fmu as _fmu
from cosim.cli import identify as _identify
from cosim.cli import model as _model
from cosim.cli import pam as _pam
from cosim.cli import run as _run
from cosim.cli import ssp as _ssp

__all__ = ["main", "build_parser"]

# Each command module exposes ``add_parser(subparsers)`` and sets ``func`` on
# its parsers; adding a command group is one line here.
_COMMAND_MODULES = [_model, _fmu, _identify, _run, _pam, _ssp]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cosim",
        description="FMU-based co-simulation of robot dynamics with neural inverse models.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in _COMMAND_MODULES:
        module.add_parser(sub)
    return parser


def _headless_plots() -> None:
    """The command writes figures to files: use matplotlib's Agg backend unless the user chose one."""
    import os

    if not os.environ.get("MPLBACKEND"):
        import matplotlib

        matplotlib.use("Agg")


def main(argv: list[str] | None = None) -> int:
    _headless_plots()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        print(f"cosim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
