"""Episode stores in the layouts other tools read: LeRobot's dataset (v3.0) and diffusion_policy's
replay buffer (zarr 2). `hactvq export --format lerobot|replay-buffer --store S --out DIR`.

Replay buffer: the layout `ReplayBuffer.copy_from_path` of diffusion_policy
(https://github.com/real-stanford/diffusion_policy, diffusion_policy/common/replay_buffer.py)
opens with zarr 2: one root group, ``data/<key>`` arrays concatenated over frames and
``meta/episode_ends``; our stores are zarr 3, which zarr 2 cannot open. Images become
``data/<camera>_image`` (robomimic's key names): the reader loads every member of ``data`` as
an array, so there is no nested group. Blosc compression, which numcodecs reads since its
first releases.

LeRobot: the v3.0 layout of LeRobot's `LeRobotDataset`
(https://github.com/huggingface/lerobot, src/lerobot/datasets/), one parquet file of frames, one
of episodes, the tasks, ``meta/info.json`` and ``meta/stats.json``. ``observation.state`` is
``qpos``, ``observation.velocity`` ``qvel``, ``observation.environment_state`` the object poses
(``env_state``), ``action`` the joint targets, in ALOHA's joint order. Images are not exported
(a store with images needs ``images=False``): LeRobot stores them as videos and its reader
decodes them with torchvision, which cannot be installed beside this project's CPU torch, so
an export with images could not be checked against the reader.

Reading an export back with LeRobot's own code: PyPI's ``lerobot-dataset`` (the ``export``
extra; the full ``lerobot`` package pins an older torch) installs the module ``ledataset``, and
:func:`read_lerobot` opens a dataset with its ``LeRobotDataset``.
"""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path
from typing import Any

import numpy as np

from hactvq.data.store import EpisodeStore, _jsonable
from hactvq.io import atomic_path

FORMATS = ("lerobot", "replay-buffer")
LEROBOT_VERSION = "v3.0"  # LeRobot's CODEBASE_VERSION of this layout
ARM = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper")
JOINTS = [f"{side}_{j}" for side in ("left", "right") for j in ARM]  # the 14-dim layout
LEROBOT_KEYS = {  # store key -> LeRobot feature, its names
    "qpos": ("observation.state", JOINTS),
    "qvel": ("observation.velocity", JOINTS),
    "env_state": ("observation.environment_state", None),
    "action": ("action", JOINTS),
}
CHUNK = "chunk-000/file-000"  # LeRobot's CHUNK_FILE_PATTERN for the first (here only) file


def export(store: EpisodeStore, fmt: str, out: str | Path, images: bool = True) -> Path:
    """Write `store` to `out` (a new directory) in `fmt`, atomically: all of it or nothing."""
    if fmt not in FORMATS:
        raise ValueError(f"--format {fmt!r}: choose one of {', '.join(FORMATS)}")
    out = Path(out)
    if out.exists():
        raise ValueError(f"{out} exists: export into a new directory")
    with atomic_path(out) as tmp:
        tmp.mkdir(parents=True)
        if fmt == "replay-buffer":
            write_replay_buffer(store, tmp, images)
        else:
            write_lerobot(store, tmp, images)
    return out


# ---------------------------------------------------------------------------- replay buffer


def write_replay_buffer(store: EpisodeStore, root_dir: Path, images: bool = True) -> None:
    """diffusion_policy's zarr 2 layout: data/<key> (N, ...), meta/episode_ends (E,), meta/<key>."""
    import numcodecs
    import zarr

    root = zarr.open_group(zarr.storage.LocalStore(root_dir), mode="w", zarr_format=2)
    blosc = numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.BITSHUFFLE)
    data = root.create_group("data")
    for key, v in store.data.items():
        if key.startswith("images/"):
            if not images:
                continue
            key = f"{key.removeprefix('images/')}_image"
            chunks = (1, *v.shape[1:])  # one frame per chunk: random access, as theirs
        else:
            chunks = (min(len(v), 16384), *v.shape[1:])
        data.create_array(key, data=v, chunks=chunks, compressors=blosc)
    meta = root.create_group("meta")
    meta.create_array("episode_ends", data=store.episode_ends.astype(np.int64), compressors=blosc)
    for key, v in store.meta.items():
        meta.create_array(key, data=np.asarray(v), compressors=blosc)
    root.attrs.update(_jsonable(store.attrs))


# ---------------------------------------------------------------------------- LeRobot


def write_lerobot(store: EpisodeStore, root: Path, images: bool = True) -> None:
    """LeRobot's v3.0 dataset of the low-dimensional keys (see the module docstring)."""
    cams = [k for k in store.data if k.startswith("images/")]
    if cams and images:
        raise ValueError(
            f"{store.path}: has images ({', '.join(cams)}), which the LeRobot export does not "
            "write: pass --no-images to export the rest"
        )
    missing = [k for k in LEROBOT_KEYS if k not in store.data]
    if missing:
        raise ValueError(f"{store.path}: missing data/{missing[0]} (a demo store has it)")
    task = str(store.attrs.get("task", "task"))
    fps = int(store.attrs["fps"])
    features = _lerobot_features(store)
    _write_parquet(root / "data" / f"{CHUNK}.parquet", _frame_table(store, fps))
    _write_parquet(root / "meta" / "episodes" / f"{CHUNK}.parquet", _episode_table(store, task))
    import pandas as pd

    pd.DataFrame({"task_index": [0]}, index=[task]).to_parquet(root / "meta" / "tasks.parquet")
    _write_json(
        root / "meta" / "info.json",
        {
            "codebase_version": LEROBOT_VERSION,
            "robot_type": "aloha",
            "total_episodes": store.n_episodes,
            "total_frames": store.n_frames,
            "total_tasks": 1,
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": fps,
            "splits": {"train": f"0:{store.n_episodes}"},
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": None,
            "features": features,
        },
    )
    _write_json(
        root / "meta" / "stats.json",
        {LEROBOT_KEYS[k][0]: _stats(store.data[k]) for k in LEROBOT_KEYS},
    )


def _lerobot_features(store: EpisodeStore) -> dict[str, Any]:
    feats: dict[str, Any] = {}
    for key, (name, names) in LEROBOT_KEYS.items():
        feats[name] = {"dtype": "float32", "shape": [int(store.data[key].shape[1])], "names": names}
    feats["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for name in ("frame_index", "episode_index", "index", "task_index"):
        feats[name] = {"dtype": "int64", "shape": [1], "names": None}
    return feats


def _frame_table(store: EpisodeStore, fps: int) -> Any:
    import pyarrow as pa

    starts, lengths = store.episode_starts, store.episode_lengths
    episode = np.repeat(np.arange(store.n_episodes), lengths)  # (N,)
    frame = np.arange(store.n_frames) - np.repeat(starts, lengths)  # (N,) index in its episode
    cols: dict[str, Any] = {}
    for key, (name, _) in LEROBOT_KEYS.items():
        v = np.ascontiguousarray(store.data[key], dtype=np.float32)  # (N, D)
        cols[name] = pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1)), v.shape[1])
    cols["timestamp"] = pa.array((frame / fps).astype(np.float32))
    cols["frame_index"] = pa.array(frame.astype(np.int64))
    cols["episode_index"] = pa.array(episode.astype(np.int64))
    cols["index"] = pa.array(np.arange(store.n_frames, dtype=np.int64))
    cols["task_index"] = pa.array(np.zeros(store.n_frames, dtype=np.int64))
    return pa.table(cols)


def _episode_table(store: EpisodeStore, task: str) -> Any:
    import pyarrow as pa

    e = store.n_episodes
    zeros = np.zeros(e, dtype=np.int64)
    cols: dict[str, Any] = {
        "episode_index": np.arange(e, dtype=np.int64),
        "tasks": [[task]] * e,
        "length": store.episode_lengths,
        "data/chunk_index": zeros,
        "data/file_index": zeros,
        "dataset_from_index": store.episode_starts,
        "dataset_to_index": store.episode_ends,
        "meta/episodes/chunk_index": zeros,
        "meta/episodes/file_index": zeros,
    }
    cols |= {k: np.asarray(v) for k, v in store.meta.items()}  # speed, seed, success_step
    return pa.table({k: pa.array(v) for k, v in cols.items()})


def _stats(v: np.ndarray) -> dict[str, list[float]]:
    x = np.asarray(v, dtype=np.float64)  # (N, D)
    return {
        "min": x.min(0).tolist(),
        "max": x.max(0).tolist(),
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "count": [len(x)],
    }


def _write_parquet(path: Path, table: Any) -> None:
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def _write_json(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2) + "\n")


def read_lerobot(root: str | Path, repo_id: str | None = None) -> Any:
    """A LeRobot export opened by LeRobot's own reader: ``ledataset``'s ``LeRobotDataset``
    (PyPI's ``lerobot-dataset``, the ``export`` extra), offline, from the folder ``root``;
    ``repo_id`` only names it (default: ``hactvq/<folder name>``).

    That reader imports torchvision at the top, for images and videos; torchvision's PyPI
    wheels fail to load beside the CPU torch (``operator torchvision::nms does not exist``),
    and a state-only export never calls it. Where torchvision cannot be imported, a stand-in
    module whose every use raises takes its place in ``sys.modules`` (for this process), so
    a reader that did touch it would say so instead of reading wrong data."""
    import os

    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a file the reader misses is an error
    import datasets  # noqa: F401  # first: it records torchvision as absent, and never uses it

    try:
        import torchvision  # noqa: F401
    except Exception:  # absent, or a CUDA build that cannot load beside the CPU torch
        sys.modules["torchvision"] = _Unavailable("torchvision")
    try:
        from ledataset.datasets.lerobot_dataset import LeRobotDataset
    except ModuleNotFoundError as e:
        raise ValueError(
            f"LeRobot's reader is not installed ({e}): pip install -e '.[export]' "
            "(PyPI's lerobot-dataset, imported as ledataset)"
        ) from None
    root = Path(root)
    return LeRobotDataset(repo_id or f"hactvq/{root.resolve().name}", root=root)


class _Unavailable(types.ModuleType):
    """A module that cannot be used: every attribute is another such module, every call an
    error naming it (what stands in for torchvision where it cannot load)."""

    def __getattr__(self, name: str) -> _Unavailable:
        if name.startswith("__"):
            raise AttributeError(name)
        return _Unavailable(f"{self.__name__}.{name}")

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        raise RuntimeError(
            f"{self.__name__} is not importable here (torchvision beside the CPU "
            "torch): a LeRobot export with images cannot be read"
        )
