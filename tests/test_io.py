"""Atomic outputs: an interrupted writer leaves the previous output intact."""

from __future__ import annotations

import pytest

from hactvq.io import atomic_path, write_json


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
