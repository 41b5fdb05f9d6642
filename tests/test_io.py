"""Atomic outputs: an interrupted writer leaves the previous output intact."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from hactvq.io import atomic_path, write_json

from .conftest import REPO


def test_interrupted_file_write_keeps_previous(tmp_path) -> None:
    out = tmp_path / "metrics.json"
    write_json(out, {"v": 1})
    with pytest.raises(KeyboardInterrupt), atomic_path(out) as tmp:
        tmp.write_text('{"v": 2, "half')
        raise KeyboardInterrupt
    assert out.read_text().strip().endswith("}") and '"v": 1' in out.read_text()
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_interrupted_directory_write_keeps_previous(tmp_path) -> None:
    out = tmp_path / "store.zarr"
    with atomic_path(out) as tmp:
        tmp.mkdir()
        (tmp / "a").write_text("old")
    with pytest.raises(RuntimeError), atomic_path(out) as tmp:
        tmp.mkdir()
        (tmp / "a").write_text("new, half")
        raise RuntimeError("killed")
    assert (out / "a").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["store.zarr"]


def test_directory_is_replaced_whole(tmp_path) -> None:
    out = tmp_path / "store.zarr"
    for content in ("one", "two"):
        with atomic_path(out) as tmp:
            tmp.mkdir()
            (tmp / content).write_text(content)
    assert [p.name for p in out.iterdir()] == ["two"]


def test_writer_that_writes_nothing_is_an_error(tmp_path) -> None:
    with pytest.raises(FileNotFoundError), atomic_path(tmp_path / "x.json"):
        pass


def _dead_pid() -> int:
    proc = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    return int(proc.stdout)


def test_leftovers_of_dead_writers_are_removed_by_the_next_write(tmp_path) -> None:
    target = tmp_path / "m.json"
    dead = tmp_path / f".m.json.tmp-{_dead_pid()}-0123abcd"
    dead.write_bytes(b"")  # what a writer killed mid-write leaves
    old_dir = tmp_path / f".m.json.old-{_dead_pid()}-0123abcd"
    old_dir.mkdir()
    live = tmp_path / f".m.json.tmp-{os.getpid()}-0123abcd"  # a live writer's: kept
    live.write_bytes(b"")
    other = tmp_path / f".n.json.tmp-{_dead_pid()}-0123abcd"  # another target's: kept
    other.write_bytes(b"")
    write_json(target, {"a": 1})
    assert json.loads(target.read_text()) == {"a": 1}
    assert not dead.exists() and not old_dir.exists() and live.exists() and other.exists()


def test_dvcignore_hides_leftovers_and_checkpoints() -> None:
    patterns = (REPO / ".dvcignore").read_text().splitlines()
    assert {".*.tmp-*", ".*.old-*", "models/.checkpoints"} <= set(patterns)
