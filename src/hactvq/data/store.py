"""`EpisodeStore`: the one reader and writer of the zarr 3 episode layout (diffusion_policy's).

```
root attrs: schema_version, fps, task, dist, versions, render{...}, ...
data/<key>         arrays concatenated over time, first axis = frame (N)
data/images/<cam>  (N, H, W, 3) uint8, one frame per chunk, sharded, compressed
meta/episode_ends  (E,) int64, cumulative exclusive ends: episode e is [ends[e-1], ends[e])
meta/<key>         (E,) per-episode values (speed, seed, ...)
```

A store is buffered in RAM and written once (appending episode by episode to zarr is ~40x
slower), atomically: to a temporary directory renamed into place. Opening checks the layout
and names the key and path of anything missing or inconsistent (`StoreError`).

Zarr reads a missing chunk as the fill value (zeros) without complaint, so a store also holds
`manifest.json`: the size and SHA-256 of every file, written when the store is closed. Opening
checks it and a missing, truncated or altered chunk is an error naming the store and the
array. A chunk-count check against the array shapes would catch a missing file but not a
truncated or corrupted one (nor a lost chunk inside an image shard); the manifest catches all
three, and its hash (`EpisodeStore.digest`) identifies the data a model was trained on.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BloscCodec, BloscShuffle

from hactvq.io import atomic_path, file_sha256, one_line

SCHEMA_VERSION = 2  # 2: manifest.json of file checksums
MANIFEST = "manifest.json"
DEMO_KEYS = ("qpos", "qvel", "action", "env_state")
DEMO_META = ("speed", "seed", "success_step")
# Rows per chunk of a low-dimensional array: ~1 MB for 14 float32 columns at 20k rows.
_ROWS_PER_CHUNK = 16384
_FRAMES_PER_SHARD = 512  # images: one frame per chunk (random access), few files (DVC hashing)


class StoreError(ValueError):
    """A missing, corrupt or inconsistent episode store; the message names path and key."""


@dataclass
class EpisodeStore:
    data: dict[str, np.ndarray]  # "qpos", "images/top", ... -> (N, ...)
    episode_ends: np.ndarray  # (E,) int64
    meta: dict[str, np.ndarray] = field(default_factory=dict)  # (E,) per-episode values
    attrs: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None  # where it was read from, for error messages
    digest: str | None = None  # SHA-256 of the manifest it was read with; None: not on disk

    def __post_init__(self) -> None:
        self.episode_ends = np.asarray(self.episode_ends, dtype=np.int64)
        self.validate()

    # ------------------------------------------------------------------ shape of the data

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ends)

    @property
    def n_frames(self) -> int:
        return int(self.episode_ends[-1]) if self.n_episodes else 0

    @property
    def episode_starts(self) -> np.ndarray:
        return np.concatenate([[0], self.episode_ends[:-1]]).astype(np.int64)

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(np.concatenate([[0], self.episode_ends])).astype(np.int64)

    @property
    def cameras(self) -> list[str]:
        return sorted(k.removeprefix("images/") for k in self.data if k.startswith("images/"))

    def episode(self, e: int) -> dict[str, np.ndarray]:
        start, end = int(self.episode_starts[e]), int(self.episode_ends[e])
        return {k: v[start:end] for k, v in self.data.items()}

    # ------------------------------------------------------------------ building

    @classmethod
    def from_episodes(
        cls,
        episodes: Iterable[Mapping[str, np.ndarray]],
        meta: Mapping[str, Iterable[Any]],
        attrs: Mapping[str, Any],
    ) -> EpisodeStore:
        """Concatenate per-episode arrays ({"qpos": (T, 14), "images/top": (T, H, W, 3), ...})."""
        episodes = list(episodes)
        if not episodes:
            raise StoreError("no episodes to store")
        keys = list(episodes[0])
        for i, ep in enumerate(episodes):
            if list(ep) != keys:
                raise StoreError(f"episode {i} has keys {sorted(ep)}, episode 0 has {sorted(keys)}")
        lengths = [len(ep[keys[0]]) for ep in episodes]
        data = {k: np.concatenate([ep[k] for ep in episodes]) for k in keys}
        meta_arrays = {k: np.asarray(list(v)) for k, v in meta.items()}
        return cls(data, np.cumsum(lengths), meta_arrays, dict(attrs))

    def with_data(self, new: Mapping[str, np.ndarray], **attrs: Any) -> EpisodeStore:
        """A new store with the same episodes, extra per-frame arrays and updated attributes.

        Label and code stores are built this way: the demo store is never edited in place.
        """
        return EpisodeStore(
            {**self.data, **new}, self.episode_ends.copy(), dict(self.meta), {**self.attrs, **attrs}
        )

    # ------------------------------------------------------------------ checks

    def validate(self, required: Iterable[str] = (), required_meta: Iterable[str] = ()) -> None:
        where = str(self.path) if self.path else "episode store"
        ends = self.episode_ends
        if ends.ndim != 1 or len(ends) == 0:
            raise StoreError(f"{where}: meta/episode_ends must be a non-empty 1-D array")
        if np.any(np.diff(np.concatenate([[0], ends])) <= 0):
            raise StoreError(f"{where}: meta/episode_ends must be strictly increasing from > 0")
        for k in required:
            if k not in self.data:
                raise StoreError(f"{where}: missing key data/{k}")
        for k in required_meta:
            if k not in self.meta:
                raise StoreError(f"{where}: missing key meta/{k}")
        for k, v in self.data.items():
            if len(v) != ends[-1]:
                raise StoreError(
                    f"{where}: data/{k} has {len(v)} frames, meta/episode_ends says {ends[-1]}"
                )
        for k, v in self.meta.items():
            if len(v) != len(ends):
                raise StoreError(f"{where}: meta/{k} has {len(v)} entries for {len(ends)} episodes")

    # ------------------------------------------------------------------ disk

    def write(self, path: str | Path) -> None:
        """Write the whole store at once, atomically (temp directory, then rename)."""
        with atomic_path(path) as tmp:
            root = zarr.open_group(zarr.storage.LocalStore(tmp), mode="w", zarr_format=3)
            for k, v in self.data.items():
                _create(root, f"data/{k}", v)
            _create(root, "meta/episode_ends", self.episode_ends)
            for k, v in self.meta.items():
                _create(root, f"meta/{k}", np.asarray(v))
            root.attrs.update({**_jsonable(self.attrs), "schema_version": SCHEMA_VERSION})
            write_manifest(tmp)

    @classmethod
    def open(
        cls,
        path: str | Path,
        required: Iterable[str] = DEMO_KEYS,
        required_meta: Iterable[str] = DEMO_META,
        load_images: bool = True,
    ) -> EpisodeStore:
        """Read a store into RAM, checking schema version, keys and lengths."""
        path = Path(path)
        if not path.exists():
            raise StoreError(f"{path}: no such episode store")
        try:
            root = zarr.open_group(zarr.storage.LocalStore(path, read_only=True), mode="r")
        except Exception as e:  # zarr raises several types for a broken or foreign store
            raise StoreError(f"{path}: not a readable zarr store ({one_line(e)})") from e
        attrs = dict(root.attrs)
        version = attrs.get("schema_version")
        if version != SCHEMA_VERSION:
            raise StoreError(
                f"{path}: schema_version is {version!r}, this code reads {SCHEMA_VERSION}: "
                "rerun the stage that wrote it"
            )
        digest = check_manifest(path, skip_prefix=None if load_images else "data/images/")
        data, meta = {}, {}
        for group, out in (("data", data), ("meta", meta)):
            if group not in root:
                raise StoreError(f"{path}: missing group {group}/")
            for name in _array_names(root[group]):
                if not load_images and name.startswith("images/"):
                    continue
                try:
                    out[name] = root[group][name][...]
                except Exception as e:
                    raise StoreError(f"{path}: cannot read {group}/{name} ({one_line(e)})") from e
        if "episode_ends" not in meta:
            raise StoreError(f"{path}: missing key meta/episode_ends")
        ends = meta.pop("episode_ends")
        store = cls.__new__(cls)
        store.data, store.episode_ends, store.meta, store.attrs = (
            data,
            np.asarray(ends, dtype=np.int64),
            meta,
            attrs,
        )
        store.path, store.digest = path, digest
        store.validate(required, required_meta)
        return store


def write_manifest(root: Path) -> None:
    """`manifest.json`: {"files": {relative path: [size, sha256]}} of every file in the store."""
    files = {
        f.relative_to(root).as_posix(): [f.stat().st_size, file_sha256(f)]
        for f in sorted(root.rglob("*"))
        if f.is_file() and f.name != MANIFEST
    }
    (root / MANIFEST).write_text(json.dumps({"files": files}, indent=0, sort_keys=True) + "\n")


def check_manifest(root: Path, skip_prefix: str | None = None) -> str:
    """Check every file against the manifest; returns the manifest's SHA-256.

    Files under `skip_prefix` (images not being loaded) are checked for presence and size only.
    """
    try:
        text = (root / MANIFEST).read_text()
        files = json.loads(text)["files"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise StoreError(f"{root}: no readable {MANIFEST} ({one_line(e)})") from e
    for rel, (size, sha) in files.items():
        f, where = root / rel, f"{root}: {rel} ({_array_of(rel)})"
        if not f.is_file():
            raise StoreError(f"{where} is missing: the store lost data")
        if (got := f.stat().st_size) != size:
            raise StoreError(f"{where} is truncated or altered ({got} of {size} bytes)")
        if (skip_prefix is None or not rel.startswith(skip_prefix)) and file_sha256(f) != sha:
            raise StoreError(f"{where} fails its checksum: the chunk is corrupt")
    return hashlib.sha256(text.encode()).hexdigest()


def _array_of(rel: str) -> str:
    """`data/action/c/0/0` -> `array data/action`; `zarr.json` -> `the root group`."""
    parts = rel.split("/")
    if "c" in parts:
        return "array " + "/".join(parts[: parts.index("c")])
    return "array " + "/".join(parts[:-1]) if len(parts) > 1 else "the root group"


def _array_names(group: zarr.Group, prefix: str = "") -> list[str]:
    names = []
    for name, node in sorted(group.members()):
        if isinstance(node, zarr.Group):
            names += _array_names(node, f"{prefix}{name}/")
        else:
            names.append(f"{prefix}{name}")
    return names


def _create(root: zarr.Group, name: str, v: np.ndarray) -> None:
    if v.dtype == np.uint8 and v.ndim == 4:  # images: one frame per chunk, sharded
        chunks = (1, *v.shape[1:])
        shards = (min(_FRAMES_PER_SHARD, len(v)), *v.shape[1:])
        comp = BloscCodec(cname="zstd", clevel=3, shuffle=BloscShuffle.shuffle)
    else:
        chunks = (min(_ROWS_PER_CHUNK, max(len(v), 1)), *v.shape[1:])
        shards = None
        comp = BloscCodec(cname="zstd", clevel=3, shuffle=BloscShuffle.bitshuffle)
    root.create_array(name, data=v, chunks=chunks, shards=shards, compressors=comp)


def _jsonable(d: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out[k] = _jsonable(v)
        elif isinstance(v, np.generic):
            out[k] = v.item()
        elif isinstance(v, tuple):
            out[k] = list(v)
        else:
            out[k] = v
    return out
