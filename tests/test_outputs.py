"""All-or-nothing output folders (cosim/io/outputs.py): replace, merge, failure, leftovers, and folders that are never removed."""

from __future__ import annotations

import os

import pytest

from cosim.io.outputs import MARK, atomic_output_dir, relocate, write_json


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_a_folder_built_before_is_replaced_as_a_whole(tmp_path):
    out = tmp_path / "run"
    with atomic_output_dir(out) as tmp:
        (tmp / "old.csv").write_text("1")
        (tmp / "sub").mkdir()
    assert _names(out) == [MARK, "old.csv", "sub"]
    with atomic_output_dir(out) as tmp:
        (tmp / "new.csv").write_text("2")
    assert _names(out) == [MARK, "new.csv"]                       # nothing of the earlier run survives
    assert _names(tmp_path) == ["run"]                            # no staging or replaced folder is left


def test_a_failed_run_changes_nothing(tmp_path):
    out = tmp_path / "run"
    with atomic_output_dir(out) as tmp:
        write_json(tmp / "summary.json", {"rms": 1.0})
    before = (out / "summary.json").read_bytes()
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_output_dir(out) as tmp:
            write_json(tmp / "summary.json", {"rms": 2.0})
            raise RuntimeError("boom")
    assert (out / "summary.json").read_bytes() == before and _names(tmp_path) == ["run"]
    with pytest.raises(RuntimeError):
        with atomic_output_dir(tmp_path / "never") as tmp:
            raise RuntimeError("boom")
    assert not (tmp_path / "never").exists()


def test_a_folder_not_built_here_is_merged_into_and_never_removed(tmp_path, monkeypatch):
    own = tmp_path / "mine"
    own.mkdir()
    (own / "notes.txt").write_text("keep me")
    (own / "result.csv").write_text("old")
    with atomic_output_dir(own) as tmp:
        (tmp / "result.csv").write_text("new")
    assert _names(own) == ["notes.txt", "result.csv"] and (own / "result.csv").read_text() == "new"
    # the current folder, even when an earlier run marked it, is merged into, not swapped away
    with atomic_output_dir(own / "run") as tmp:
        (tmp / "a").write_text("1")
    monkeypatch.chdir(own / "run")
    with atomic_output_dir(".") as tmp:
        (tmp / "b").write_text("2")
    assert _names(own / "run") == [MARK, "a", "b"] and os.getcwd() == str(own / "run")


def test_merge_replaces_namesakes_and_keeps_the_rest(tmp_path):
    out = tmp_path / "dist"
    with atomic_output_dir(out, merge=True) as tmp:
        (tmp / "A.fmu").write_text("a1")
        (tmp / "docs").mkdir()
        (tmp / "docs" / "x").write_text("x1")
    with atomic_output_dir(out, merge=True) as tmp:
        (tmp / "B.fmu").write_text("b1")
        (tmp / "docs").mkdir()
        (tmp / "docs" / "y").write_text("y1")
        written = [tmp / "B.fmu"]
    assert _names(out) == ["A.fmu", "B.fmu", "docs"]                # no mark: a shared folder is never replaced
    assert _names(out / "docs") == ["y"]                             # a staged folder replaces its namesake
    assert relocate(written, tmp, out) == [out / "B.fmu"]
    with pytest.raises(RuntimeError):
        with atomic_output_dir(out, merge=True) as tmp:
            (tmp / "A.fmu").write_text("a2")
            raise RuntimeError("boom")
    assert (out / "A.fmu").read_text() == "a1" and _names(out) == ["A.fmu", "B.fmu", "docs"]
    with pytest.raises(RuntimeError):
        with atomic_output_dir(tmp_path / "fresh", merge=True):
            raise RuntimeError("boom")
    assert not (tmp_path / "fresh").exists()


def test_keep_carries_entries_of_the_replaced_folder_over(tmp_path):
    out = tmp_path / "study"
    with atomic_output_dir(out) as tmp:
        (tmp / "tasks").mkdir()
        (tmp / "tasks" / "1.json").write_text("done")
        (tmp / "report.md").write_text("old")
    with atomic_output_dir(out, keep=("tasks",)) as tmp:
        (tmp / "report.md").write_text("new")
    assert _names(out) == [MARK, "report.md", "tasks"] and (out / "tasks" / "1.json").read_text() == "done"


def test_an_output_path_that_is_a_file_is_refused_before_the_run(tmp_path):
    (tmp_path / "f").write_text("")
    for merge in (False, True):
        with pytest.raises(NotADirectoryError, match="exists and is not a folder"):
            with atomic_output_dir(tmp_path / "f", merge=merge):
                raise AssertionError("the block must not run")
