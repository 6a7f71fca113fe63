"""The ``cosim`` console script: one parser, one sub-command group per module, one way to report errors and progress.

Every error of a command is one line on stderr, ``cosim <command>: error: <what> ...``, with exit
status 2 and no traceback unless ``--debug`` is given. Progress goes to stderr through
:mod:`logging` (the loggers ``cosim``, ``fmus`` and ``symbolic``, one line per stage) and tqdm bars
for long loops; ``-q`` keeps warnings and errors only.
"""

from __future__ import annotations

import logging
import sys
import zipfile

from cosim.cli import fmu as _fmu
from cosim.cli import identify as _identify
from cosim.cli import model as _model
from cosim.cli import onnx as _onnx
from cosim.cli import pam as _pam
from cosim.cli import run as _run
from cosim.cli import ssp as _ssp
from cosim.cli._common import Parser

__all__ = ["main", "build_parser"]

# Each command module exposes ``add_parser(subparsers)`` and sets ``func`` on
# its parsers; adding a command group is one line here.
_COMMAND_MODULES = [_model, _fmu, _identify, _run, _pam, _ssp, _onnx]
#: The packages whose log lines the command shows.
_LOGGERS = ("cosim", "fmus", "symbolic")
#: Errors that a user's input causes: reported by their message alone.
_USER_ERRORS = (ValueError, OSError, RuntimeError, zipfile.BadZipFile)


def build_parser() -> Parser:
    parser = Parser(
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


class _Formatter(logging.Formatter):
    """``HH:MM:SS message`` for progress, ``HH:MM:SS warning: message`` above it, the logger's name with --debug."""

    def __init__(self, debug: bool):
        super().__init__(datefmt="%H:%M:%S")
        self.debug = debug

    def format(self, record: logging.LogRecord) -> str:
        level = "" if record.levelno == logging.INFO else f"{record.levelname.lower()}: "
        where = f"[{record.name}] " if self.debug else ""
        return f"{self.formatTime(record, self.datefmt)} {where}{level}{record.getMessage()}"


def _configure_logging(quiet: bool, debug: bool):
    """Attach one stderr handler to the toolkit's loggers; returns a function that removes it again."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Formatter(debug))
    level = logging.DEBUG if debug else logging.WARNING if quiet else logging.INFO
    saved = []
    for name in _LOGGERS:
        log = logging.getLogger(name)
        saved.append((log, log.level))
        log.setLevel(level)
        log.addHandler(handler)

    def restore():
        for log, old in saved:
            log.removeHandler(handler)
            log.setLevel(old)

    return restore


def _command_name(args) -> str:
    parts = ["cosim", getattr(args, "command", None)]
    parts.append(getattr(args, f"{parts[1]}_command", None))
    return " ".join(p for p in parts if p)


def main(argv: list[str] | None = None) -> int:
    """Run the ``cosim`` command line ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    _headless_plots()
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, or an argument error argparse has printed
        return int(exc.code or 0)
    debug, quiet = getattr(args, "debug", False), getattr(args, "quiet", False)
    restore = _configure_logging(quiet, debug)
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # the reader of stdout (``| head``) has closed it: stop quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print(f"{_command_name(args)}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the one place that turns any error into a line
        if debug:
            import traceback

            traceback.print_exc()
        text = " ".join(str(exc).split()) or type(exc).__name__
        if not isinstance(exc, _USER_ERRORS):
            text = (f"internal error ({type(exc).__name__}): {text}; please report it"
                    + ("" if debug else ", and rerun with --debug for the traceback"))
        print(f"{_command_name(args)}: error: {text}", file=sys.stderr)
        return 2
    finally:
        restore()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
