"""What every ``cosim`` command shares: the parser class (``-q``, ``--debug``, one-line errors with "did you
mean"), the help formatter, and the checks of output paths that run before any long work."""

from __future__ import annotations

import argparse
import difflib
import re
from pathlib import Path

__all__ = ["Parser", "HelpFormatter", "did_you_mean", "quiet", "output_folder"]

_CHOICE = re.compile(r"invalid choice: '(?P<got>[^']*)' \(choose from (?P<choices>.*)\)$")


def did_you_mean(got: str, choices) -> str:
    """``" (did you mean 'x'?)"`` for the closest of ``choices`` to ``got``, or ``""`` if none is close."""
    close = difflib.get_close_matches(str(got), [str(c) for c in choices], n=1, cutoff=0.5)
    return f" (did you mean {close[0]!r}?)" if close else ""


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Appends ``(default: X)`` only where there is a default worth printing.

    Not for a required option, a flag, a default of None (the help says what happens then) or a
    help text that already names its default.
    """

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or action.default in (None, False, argparse.SUPPRESS) or action.required
                or isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))
                or not (action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE))):
            return text
        return text + " (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An argument parser whose every sub-command takes ``-q/--quiet`` and ``--debug`` and whose errors are one line.

    The flags are accepted before and after the sub-command (``cosim -q study`` and ``cosim study
    -q``). A mistyped sub-command or choice gets the closest valid one ("did you mean"). Errors
    exit with status 2, as argparse's do.
    """

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)
        group = self.add_argument_group("output")
        # SUPPRESS: a sub-command's parser leaves the value set before the sub-command alone
        group.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                           help="no progress bars or progress lines; warnings and errors only")
        group.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                           help="log everything, and show the traceback of an error")

    def error(self, message: str):
        m = _CHOICE.search(message)
        if m:
            choices = re.findall(r"'([^']*)'", m.group("choices"))
            message += did_you_mean(m.group("got"), choices)
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def quiet(args) -> bool:
    """``-q`` was given (commands called with a plain ``argparse`` namespace are not quiet)."""
    return bool(getattr(args, "quiet", False))


def output_folder(path, flag: str = "--out") -> Path:
    """``path`` as an output folder, checked before the command starts its work.

    Raises
    ------
    NotADirectoryError
        ``path``, or a folder above it, exists and is a file.
    """
    from cosim.io import check_output_dir

    return check_output_dir(path, flag)
