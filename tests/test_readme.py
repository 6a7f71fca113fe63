"""Every code block of the README runs: the Python snippets, and each ``cosim`` command line of the shell blocks.

The two quick-start commands (a fresh venv, then the main job or the test suite) are the blocks that create
a virtual environment; ``.ci/run`` runs both of them from a clean clone, so they are skipped here.
Everything else runs in order, in one temporary working folder, as a reader would type it.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
_FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)


def _blocks():
    text = README.read_text(encoding="utf-8")
    out = []
    for m in _FENCE.finditer(text):
        lang, body = m.group(1), m.group(2)
        line = text[: m.start()].count("\n") + 1
        out.append((line, lang, body))
    return out


def _quick_start(body: str) -> bool:
    return "python3 -m venv" in body


def _shell_lines(body: str):
    """The command lines of a shell block (comments dropped, continuation lines joined); every one is a ``cosim``
    command, so that none is skipped unnoticed."""
    joined = body.replace("\\\n", " ")
    for raw in joined.splitlines():
        line = raw.split(" #", 1)[0].strip()
        if not line or line.startswith("#"):
            continue
        assert line.startswith("cosim "), f"README shell line {line!r} is not a cosim command: the test cannot run it"
        yield line


def _run_cosim(line: str) -> None:
    from cosim.cli import main

    words = shlex.split(line)
    target = None
    if ">" in words:
        i = words.index(">")
        target, words = words[i + 1], words[:i]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(words[1:])
    assert code == 0, f"README command {line!r} exited with {code}:\n{buf.getvalue()[-2000:]}"
    if target is not None:
        Path(target).write_text(buf.getvalue())


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("readme")
    old = os.getcwd()
    os.chdir(folder)
    try:
        yield folder
    finally:
        os.chdir(old)


def test_the_readme_has_code_blocks():
    langs = {lang for _, lang, _ in _blocks()}
    assert {"python", "bash"} <= langs


def test_every_readme_code_block_runs(workdir):
    """In order, as a reader would: later blocks use the files earlier ones wrote (``dist/``, ``out/id``)."""
    ran = 0
    for line, lang, body in _blocks():
        if lang == "bash" and not _quick_start(body):
            for cmd in _shell_lines(body):
                _run_cosim(cmd)
            ran += 1
        elif lang == "python":
            code = compile(body, f"README.md:{line}", "exec")
            exec(code, {"__name__": "__readme__"})
            ran += 1
        elif lang not in ("bash",):
            raise AssertionError(f"README.md:{line}: a ```{lang} block that the test does not know how to run")
    assert ran >= 10


def test_ci_runs_both_quick_start_commands_verbatim():
    """The two commands this test skips are the ones ``.ci/run`` runs, character for character."""
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    commands = [body.strip() for _, lang, body in _blocks() if lang == "bash" and _quick_start(body)]
    assert len(commands) == 2 and "pytest" in commands[1] and "cosim run model-based-control" in commands[0]
    for command in commands:
        assert command in ci.splitlines(), f"the README's quick-start command {command!r} is not in .ci/run"
