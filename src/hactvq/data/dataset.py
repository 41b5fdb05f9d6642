"""Training samples for both levels, built from episode arrays held in RAM.

Sample i of episode [start, end) (paper Sec. III-A, with a fixed subgoal offset instead of the
authors' uniform j over the whole remaining episode, https://github.com/SamsungLabs/hierarchical-act):

```
    s_i ──────── a_i  a_i+1 ... a_end-1  a_end-1 ... a_end-1      action (k = chunk_size rows)
                  0    0         0        1          1            action_is_pad
    j = min(i + subgoal_offset, end - 1)  ──>  s_j                goal_* (the subgoal state)
```

Batches follow docs/contracts.md ("Training batch"): raw units, torch tensors. They are built by
vectorised fancy indexing over the whole batch (`sample_batch`), which on 2 cores is far faster
than per-item `Dataset.__getitem__` plus DataLoader collation.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Literal

import numpy as np
import torch
from torch import Tensor

from hactvq.config import n_val_episodes

# image_features: a high level's view with high.image_encoder=shared: qpos and the GC-ACT's
# frozen image features of every frame (the code store's data/image_features), no images.
ObsType = Literal["state", "image", "image_features"]
Sampling = Literal["frame", "episode"]

# Integer labels the dataset can carry through (per frame, (N,) arrays); all become int64.
# Per-frame targets a sample may carry: class indices, and the embeddings HACT regresses.
LABEL_KEYS = ("time_remaining", "time_bin", "h_index", "z_index", "h_embed", "z_embed")


def episode_bounds(episode_ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) of every episode from cumulative exclusive `episode_ends`."""
    ends = np.asarray(episode_ends, dtype=np.int64)
    starts = np.concatenate([np.zeros(1, dtype=np.int64), ends[:-1]])
    return starts, ends


def episode_frames(episode_ends: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """Global frame indices of `episodes`, concatenated in the given order."""
    starts, ends = episode_bounds(episode_ends)
    episodes = np.asarray(episodes, dtype=np.int64)
    if len(episodes) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.concatenate([np.arange(starts[e], ends[e], dtype=np.int64) for e in episodes])


def split_episodes(
    n_episodes: int, val_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Split episode indices into (train, val), both sorted, disjoint, by whole episodes.

    At least one validation episode when `val_fraction > 0`, and at least one training episode.
    """
    if n_episodes < 1:
        raise ValueError(f"split_episodes needs at least 1 episode, got n_episodes={n_episodes}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    n_val = n_val_episodes(n_episodes, val_fraction)
    if n_val >= n_episodes:
        raise ValueError(
            f"val_fraction={val_fraction} leaves no training episode out of n_episodes={n_episodes}"
        )
    perm = np.random.default_rng(seed).permutation(n_episodes)
    return np.sort(perm[n_val:]).astype(np.int64), np.sort(perm[:n_val]).astype(np.int64)


class ChunkDataset:
    """Action-chunk samples over a subset of episodes, batched by `sample_batch`.

    Args:
        arrays: the episode arrays of docs/contracts.md, concatenated over time (N frames).
        episode_ends: (E,) cumulative exclusive ends.
        episodes: indices of the episodes in this split (sorted; duplicates are an error).
        chunk_size: k, the number of actions a_{i:i+k} per sample.
        subgoal_offset: j - i, the goal frame is s_j with j = min(i + subgoal_offset, end - 1).
        obs_type: "state" (qpos + env_state), "image" (qpos + camera images) or
            "image_features" (qpos + `arrays["image_features"]`, (N, N_img, D) per frame).
        cameras: camera names for image mode, read from `arrays["images/<cam>"]`.
        label_keys: per-frame labels to carry (subset of LABEL_KEYS).
        sampling: how `random_indices` draws: "frame" (every frame equally likely) or "episode"
            (an episode uniformly, then a frame in it; the authors' one-sample-per-episode rule).

    `frame_index[p]` is the global frame of sample position p; sequential passes
    (`iter_sequential`, `full_pass`) return rows in this order.
    """

    def __init__(
        self,
        arrays: dict[str, np.ndarray],
        episode_ends: np.ndarray,
        episodes: np.ndarray,
        chunk_size: int,
        subgoal_offset: int,
        obs_type: ObsType = "state",
        cameras: Sequence[str] = (),
        label_keys: tuple[str, ...] = (),
        sampling: Sampling = "frame",
    ) -> None:
        _check_settings(obs_type, sampling, chunk_size, subgoal_offset, cameras, label_keys)
        self.obs_type = obs_type
        self.cameras = list(cameras) if obs_type == "image" else []
        self.label_keys = tuple(label_keys)
        self.chunk_size = int(chunk_size)
        self.subgoal_offset = int(subgoal_offset)
        self.sampling = sampling

        if obs_type == "image":
            seen = [f"images/{c}" for c in self.cameras]
        else:
            seen = ["env_state" if obs_type == "state" else "image_features"]
        self._obs_keys = ["qpos", *seen]
        self.arrays = _pick_arrays(
            arrays,
            [*self._obs_keys, "action", *self.label_keys],
            f"obs_type={obs_type!r}, label_keys={list(self.label_keys)}",
        )
        ends_all = _check_ends(episode_ends, self.arrays)
        starts_all, _ = episode_bounds(ends_all)
        self.episodes = _check_episodes(episodes, len(ends_all))

        ep_start, ep_end = starts_all[self.episodes], ends_all[self.episodes]
        ep_len = ep_end - ep_start
        shortest = int(ep_len.argmin())
        if self.chunk_size > ep_len[shortest]:
            raise ValueError(
                f"chunk_size={self.chunk_size} is longer than the shortest episode "
                f"(episode {int(self.episodes[shortest])}, {int(ep_len[shortest])} frames)"
            )

        # Per sample position p: its global frame and the exclusive end of its episode.
        self.frame_index = episode_frames(ends_all, self.episodes)  # (M,)
        self.frame_end = np.repeat(ep_end, ep_len)  # (M,)
        # Position of each episode's first sample, for episode-uniform sampling.
        self._ep_first = np.concatenate([np.zeros(1, dtype=np.int64), np.cumsum(ep_len)[:-1]])
        self._ep_len = ep_len
        self._offsets = np.arange(self.chunk_size, dtype=np.int64)  # (k,)

    def __len__(self) -> int:
        return len(self.frame_index)

    @property
    def n_episodes(self) -> int:
        return len(self.episodes)

    def sample_batch(self, idx: np.ndarray) -> dict[str, Tensor]:
        """The batch of docs/contracts.md for sample positions `idx` (B,) in [0, len(self))."""
        idx = np.asarray(idx, dtype=np.int64)
        i = self.frame_index[idx]  # (B,)
        end = self.frame_end[idx]  # (B,)
        t = i[:, None] + self._offsets[None, :]  # (B, k)
        is_pad = t >= end[:, None]  # (B, k)
        t = np.minimum(t, end[:, None] - 1)  # (B, k): past the end, repeat the last action
        j = np.minimum(i + self.subgoal_offset, end - 1)  # (B,)

        batch: dict[str, Tensor] = {}
        for prefix, frames in (("", i), ("goal_", j)):
            batch[f"{prefix}qpos"] = torch.from_numpy(self.arrays["qpos"][frames])  # (B, 14)
            if self.obs_type == "image":
                batch[f"{prefix}images"] = self._images(frames)  # (B, n_cam, 3, H, W)
            else:  # env_state (B, S) or image_features (B, N_img, D)
                key = self._obs_keys[1]
                batch[f"{prefix}{key}"] = torch.from_numpy(self.arrays[key][frames])
        batch["action"] = torch.from_numpy(self.arrays["action"][t])  # (B, k, 14)
        batch["action_is_pad"] = torch.from_numpy(is_pad)  # (B, k)
        for key in self.label_keys:
            label = self.arrays[key][i]  # (B,) class index or (B, D) regression target
            is_index = np.issubdtype(label.dtype, np.integer)
            batch[key] = torch.from_numpy(label.astype(np.int64 if is_index else np.float32))
        return batch

    def _images(self, frames: np.ndarray) -> Tensor:
        cams = [self.arrays[f"images/{c}"][frames] for c in self.cameras]  # n_cam x (B, H, W, 3)
        stacked = torch.from_numpy(np.stack(cams, axis=1))  # (B, n_cam, H, W, 3) uint8
        return stacked.permute(0, 1, 4, 2, 3).float().div_(255.0)  # (B, n_cam, 3, H, W)

    def random_indices(self, batch_size: int, seed: int, step: int, rank: int = 0) -> np.ndarray:
        """Sample positions for training step `step` on process `rank`.

        A pure function of (seed, rank, step): a resumed run draws exactly the batches the
        uninterrupted run would have, with no iterator state to checkpoint.
        """
        rng = np.random.default_rng((seed, rank, step))
        if self.sampling == "frame":
            return rng.integers(0, len(self), size=batch_size)
        ep = rng.integers(0, self.n_episodes, size=batch_size)
        within = (rng.random(batch_size) * self._ep_len[ep]).astype(np.int64)
        return self._ep_first[ep] + within

    def iter_random(
        self, batch_size: int, seed: int, *, start_step: int = 0, rank: int = 0
    ) -> Iterator[dict[str, Tensor]]:
        """Infinite seeded random batches, step `start_step` onwards."""
        step = start_step
        while True:
            yield self.sample_batch(self.random_indices(batch_size, seed, step, rank))
            step += 1

    def iter_sequential(self, batch_size: int) -> Iterator[dict[str, Tensor]]:
        """Every sample once, in `frame_index` order; the last batch may be smaller."""
        for lo in range(0, len(self), batch_size):
            yield self.sample_batch(np.arange(lo, min(lo + batch_size, len(self))))


def _check_settings(
    obs_type: str,
    sampling: str,
    chunk_size: int,
    subgoal_offset: int,
    cameras: Sequence[str],
    label_keys: tuple[str, ...],
) -> None:
    if obs_type not in ("state", "image", "image_features"):
        raise ValueError(f"obs_type must be 'state', 'image' or 'image_features', got {obs_type!r}")
    if sampling not in ("frame", "episode"):
        raise ValueError(f"sampling must be 'frame' or 'episode', got {sampling!r}")
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    if subgoal_offset < 1:
        raise ValueError(f"subgoal_offset must be >= 1, got {subgoal_offset}")
    if obs_type == "image" and not cameras:
        raise ValueError("obs_type='image' needs at least one camera in cameras")
    unknown = [k for k in label_keys if k not in LABEL_KEYS]
    if unknown:
        raise ValueError(f"unknown label_keys {unknown}; known: {list(LABEL_KEYS)}")


def _pick_arrays(
    arrays: dict[str, np.ndarray], needed: list[str], why: str
) -> dict[str, np.ndarray]:
    """The `needed` arrays, each a numpy array in RAM with as many frames as 'action'."""
    for key in needed:
        if key not in arrays:
            raise ValueError(f"missing array key {key!r} ({why}); present: {sorted(arrays)}")
        if not isinstance(arrays[key], np.ndarray):
            raise TypeError(
                f"arrays[{key!r}] must be a numpy array in RAM, got {type(arrays[key]).__name__}"
            )
    n_frames = len(arrays["action"])
    for key in needed:
        if len(arrays[key]) != n_frames:
            raise ValueError(
                f"arrays[{key!r}] has {len(arrays[key])} frames, 'action' has {n_frames}"
            )
    return {key: arrays[key] for key in needed}


def _check_ends(episode_ends: np.ndarray, arrays: dict[str, np.ndarray]) -> np.ndarray:
    ends = np.asarray(episode_ends, dtype=np.int64)
    n_frames = len(arrays["action"])
    if ends.ndim != 1 or len(ends) == 0:
        raise ValueError(f"episode_ends must be a non-empty 1-D array, got {ends.shape}")
    starts, _ = episode_bounds(ends)
    if np.any(ends <= starts):
        raise ValueError("episode_ends must be strictly increasing (no empty episodes)")
    if ends[-1] != n_frames:
        raise ValueError(
            f"episode_ends[-1]={ends[-1]} does not match the {n_frames} frames of 'action'"
        )
    return ends


def _check_episodes(episodes: np.ndarray, n_episodes: int) -> np.ndarray:
    """Sorted episode indices: non-empty, distinct, in [0, n_episodes)."""
    episodes = np.asarray(episodes, dtype=np.int64)
    if episodes.ndim != 1 or len(episodes) == 0:
        raise ValueError("episodes must be a non-empty 1-D array of episode indices")
    if len(np.unique(episodes)) != len(episodes):
        raise ValueError("episodes contains duplicates")
    if episodes.min() < 0 or episodes.max() >= n_episodes:
        raise ValueError(f"episodes must lie in [0, {n_episodes}), got {episodes.tolist()}")
    return np.sort(episodes)
