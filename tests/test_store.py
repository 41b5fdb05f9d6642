"""EpisodeStore: the zarr layout round-trips, and a broken store is reported by path and key."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hactvq.data.labels import label_store, time_bin, time_remaining
from hactvq.data.store import SCHEMA_VERSION, EpisodeStore, StoreError


def _episodes(lengths=(5, 3), cam=True) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(0)
    eps = []
    for t in lengths:
        ep = {k: rng.normal(size=(t, 14)).astype(np.float32) for k in ("qpos", "qvel", "action")}
        ep["env_state"] = rng.normal(size=(t, 7)).astype(np.float32)
        if cam:
            ep["images/top"] = rng.integers(0, 255, size=(t, 6, 8, 3), dtype=np.uint8)
        eps.append(ep)
    return eps


def _store(lengths=(5, 3)) -> EpisodeStore:
    return EpisodeStore.from_episodes(
        _episodes(lengths),
        {
            "speed": [1.0, 2.0][: len(lengths)],
            "seed": range(len(lengths)),
            "success_step": [3, 2][: len(lengths)],
        },
        {"fps": 50, "task": "transfer_cube", "render": {"shadows": False}},
    )


def test_round_trip(tmp_path) -> None:
    s = _store()
    s.write(tmp_path / "d.zarr")
    r = EpisodeStore.open(tmp_path / "d.zarr")
    assert r.n_episodes == 2 and r.n_frames == 8 and r.cameras == ["top"]
    np.testing.assert_array_equal(r.episode_ends, [5, 8])
    for k in s.data:
        np.testing.assert_array_equal(r.data[k], s.data[k])
        assert r.data[k].dtype == s.data[k].dtype
    assert r.attrs["schema_version"] == SCHEMA_VERSION and r.attrs["render"] == {"shadows": False}
    np.testing.assert_array_equal(r.episode(1)["qpos"], s.data["qpos"][5:8])


def test_same_data_gives_identical_files(tmp_path) -> None:
    _store().write(tmp_path / "a.zarr")
    _store().write(tmp_path / "b.zarr")
    files_a = sorted(
        p.relative_to(tmp_path / "a.zarr") for p in (tmp_path / "a.zarr").rglob("*") if p.is_file()
    )
    for rel in files_a:
        assert (tmp_path / "a.zarr" / rel).read_bytes() == (tmp_path / "b.zarr" / rel).read_bytes()


def test_images_are_sharded_into_few_files(tmp_path) -> None:
    meta = {"speed": [1, 1], "seed": [0, 1], "success_step": [1, 1]}
    EpisodeStore.from_episodes(_episodes((400, 400)), meta, {"fps": 50}).write(tmp_path / "d.zarr")
    files = list((tmp_path / "d.zarr" / "data" / "images").rglob("*"))
    assert len([f for f in files if f.is_file()]) < 10  # not one file per frame


def test_missing_key_is_named(tmp_path) -> None:
    eps = _episodes()
    for ep in eps:
        del ep["qvel"]
    meta = {"speed": [1, 2], "seed": [0, 1], "success_step": [1, 1]}
    store = EpisodeStore.from_episodes(eps, meta, {})
    store.write(tmp_path / "d.zarr")
    with pytest.raises(StoreError, match=r"d\.zarr: missing key data/qvel"):
        EpisodeStore.open(tmp_path / "d.zarr")


def test_mismatched_lengths_are_named() -> None:
    s = _store()
    s.data["qpos"] = s.data["qpos"][:-1]
    with pytest.raises(StoreError, match="data/qpos has 7 frames, meta/episode_ends says 8"):
        s.validate()


def test_wrong_schema_version_is_named(tmp_path) -> None:
    _store().write(tmp_path / "d.zarr")
    meta = tmp_path / "d.zarr" / "zarr.json"
    doc = json.loads(meta.read_text())
    doc["attributes"]["schema_version"] = 99
    meta.write_text(json.dumps(doc))
    with pytest.raises(StoreError, match="schema_version is 99"):
        EpisodeStore.open(tmp_path / "d.zarr")


def _first_chunk(store: Path, array: str) -> Path:
    chunk = next((store / array).rglob("c/*"))
    while chunk.is_dir():
        chunk = next(chunk.iterdir())
    return chunk


@pytest.mark.parametrize(
    ("damage", "needle"),
    [
        (lambda f: f.unlink(), "is missing: the store lost data"),
        (lambda f: f.write_bytes(f.read_bytes()[:-5]), "is truncated or altered"),
        (lambda f: f.write_bytes(bytes(b ^ 1 for b in f.read_bytes())), "fails its checksum"),
    ],
    ids=["removed", "truncated", "same-size corruption"],
)
def test_damaged_chunk_is_an_error_naming_store_and_array(tmp_path, damage, needle) -> None:
    """Zarr reads a missing chunk as zeros: the manifest must catch it before any read."""
    _store().write(tmp_path / "d.zarr")
    damage(_first_chunk(tmp_path / "d.zarr", "data/action"))
    with pytest.raises(StoreError, match=needle) as err:
        EpisodeStore.open(tmp_path / "d.zarr")
    msg = str(err.value)
    assert "d.zarr: data/action/c/" in msg and "(array data/action)" in msg and "\n" not in msg


def test_lost_image_chunk_is_caught_even_when_images_are_not_loaded(tmp_path) -> None:
    store = _store()
    n = store.n_frames
    images = {"images/top": np.arange(n * 4 * 6 * 3, dtype=np.uint8).reshape(n, 4, 6, 3)}
    store.with_data(images).write(tmp_path / "i.zarr")
    opened = EpisodeStore.open(tmp_path / "i.zarr")
    np.testing.assert_array_equal(opened.data["images/top"], images["images/top"])
    _first_chunk(tmp_path / "i.zarr", "data/images/top").unlink()  # a whole shard
    with pytest.raises(StoreError, match=r"\(array data/images/top\) is missing"):
        EpisodeStore.open(tmp_path / "i.zarr", load_images=False)


def test_store_without_manifest_is_refused(tmp_path) -> None:
    _store().write(tmp_path / "d.zarr")
    (tmp_path / "d.zarr" / "manifest.json").unlink()
    with pytest.raises(StoreError, match=r"d\.zarr: no readable manifest\.json"):
        EpisodeStore.open(tmp_path / "d.zarr")


def test_same_data_same_digest(tmp_path) -> None:
    _store().write(tmp_path / "a.zarr")
    _store().write(tmp_path / "b.zarr")
    a, b = EpisodeStore.open(tmp_path / "a.zarr"), EpisodeStore.open(tmp_path / "b.zarr")
    assert a.digest == b.digest and a.digest is not None
    other = _store()
    other.data["action"][0, 0] += 1
    other.write(tmp_path / "c.zarr")
    assert EpisodeStore.open(tmp_path / "c.zarr").digest != a.digest


def test_not_a_store_is_reported(tmp_path) -> None:
    with pytest.raises(StoreError, match="no such episode store"):
        EpisodeStore.open(tmp_path / "missing.zarr")
    (tmp_path / "junk.zarr").mkdir()
    with pytest.raises(StoreError, match=r"junk\.zarr"):
        EpisodeStore.open(tmp_path / "junk.zarr")


def test_time_labels() -> None:
    t = time_remaining(np.array([3, 5]))
    np.testing.assert_array_equal(t, [3, 2, 1, 2, 1])
    np.testing.assert_array_equal(time_bin(np.array([0, 9, 10, 25, 1000]), 10, 3), [0, 0, 1, 2, 2])
    labeled = label_store(_store(), bin_size=2, n_bins=2)
    np.testing.assert_array_equal(labeled.data["time_remaining"], [5, 4, 3, 2, 1, 3, 2, 1])
    np.testing.assert_array_equal(labeled.data["time_bin"], [1, 1, 1, 1, 0, 1, 1, 0])
    assert labeled.attrs["time_label"] == {"bin_size": 2, "n_bins": 2}
