"""Per-dimension normalisation statistics over the training episodes.

The result is plain Python (lists of floats) so it is JSON-able and can be stored in the
checkpoint next to the weights; the model's Normalizer turns it back into buffers.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hactvq.data.dataset import episode_frames

STATS_KEYS = ("qpos", "env_state", "action")


def compute_stats(
    arrays: dict[str, np.ndarray],
    episode_ends: np.ndarray,
    episodes: np.ndarray,
    keys: Sequence[str] = STATS_KEYS,
    min_std: float = 1e-2,
) -> dict[str, dict[str, list[float]]]:
    """{key: {"mean": [...], "std": [...]}} over every frame of `episodes` (the train split).

    `std` is the population std clipped below at `min_std`: a constant dimension (a gripper that
    never moves, a fixed object coordinate) would otherwise divide by ~0. The authors clip to
    [1e-2, 10] (https://github.com/SamsungLabs/hierarchical-act); the upper clip is not needed here.
    """
    frames = episode_frames(episode_ends, episodes)
    if len(frames) == 0:
        raise ValueError("compute_stats needs at least one frame (episodes is empty)")
    stats: dict[str, dict[str, list[float]]] = {}
    for key in keys:
        if key not in arrays:
            raise ValueError(f"missing array key {key!r} for stats; present: {sorted(arrays)}")
        x = np.asarray(arrays[key][frames], dtype=np.float64)  # (M, D)
        x = x.reshape(len(x), -1)
        mean = x.mean(axis=0)
        std = np.maximum(x.std(axis=0), min_std)
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std))):
            raise ValueError(f"non-finite values in arrays[{key!r}] of the training episodes")
        stats[key] = {"mean": mean.tolist(), "std": std.tolist()}
    return stats


def stats_to_numpy(
    stats: dict[str, dict[str, list[float]]],
) -> dict[str, dict[str, np.ndarray]]:
    """The same stats as float32 arrays."""
    return {
        key: {name: np.asarray(v, dtype=np.float32) for name, v in entry.items()}
        for key, entry in stats.items()
    }
