"""Time labels (Sec. IV-C): the remaining steps T_i of every frame and its time-cost bin."""

from __future__ import annotations

import numpy as np

from hactvq.data.store import EpisodeStore


def time_remaining(episode_ends: np.ndarray) -> np.ndarray:
    """T_i = steps from frame i to the end of its episode (1 on the last frame). (N,) int32."""
    ends = np.asarray(episode_ends, dtype=np.int64)
    lengths = np.diff(np.concatenate([[0], ends]))
    frame_end = np.repeat(ends, lengths)  # (N,) end of the episode each frame belongs to
    return (frame_end - np.arange(ends[-1])).astype(np.int32)


def time_bin(t_remaining: np.ndarray, bin_size: int, n_bins: int) -> np.ndarray:
    """Bin b holds T in [b * bin_size, (b + 1) * bin_size); the last bin also takes the overflow."""
    if bin_size <= 0 or n_bins <= 0:
        raise ValueError(f"label_time.bin_size={bin_size} and n_bins={n_bins} must be positive")
    return np.minimum(t_remaining // bin_size, n_bins - 1).astype(np.int32)


def label_store(demos: EpisodeStore, bin_size: int, n_bins: int) -> EpisodeStore:
    """A new store: the demos plus `time_remaining` and `time_bin` (the demos are not edited)."""
    t = time_remaining(demos.episode_ends)
    return demos.with_data(
        {"time_remaining": t, "time_bin": time_bin(t, bin_size, n_bins)},
        time_label={"bin_size": bin_size, "n_bins": n_bins},
    )


def fastest_fraction_mean(values: np.ndarray, fraction: float = 0.1) -> float:
    """Mean of the smallest `fraction` of the values (at least one): "the fastest 10%"."""
    v = np.sort(np.asarray(values, dtype=np.float64).reshape(-1))
    if not len(v):
        raise ValueError("no values to take the fastest fraction of")
    # The epsilon keeps 0.1 * 50 from rounding up to 6 through float error.
    return float(v[: max(1, int(np.ceil(fraction * len(v) - 1e-9)))].mean())


def duration_summary(
    lengths: np.ndarray, success_steps: np.ndarray, speeds: np.ndarray
) -> dict[str, float]:
    """Per-dataset figures: what Fig. 3 shows and what Fig. 5 compares against.

    `success_steps` (steps until the reward first reached its maximum) is the demonstrations'
    time cost, the same measure as a policy's time cost in evaluation.
    """
    lengths = np.asarray(lengths, dtype=np.float64)
    return {
        "episodes": len(lengths),
        "duration_mean": float(lengths.mean()),
        "duration_min": float(lengths.min()),
        "duration_max": float(lengths.max()),
        "duration_fastest10": fastest_fraction_mean(lengths),
        "success_step_mean": float(np.mean(success_steps)),
        "success_step_fastest10": fastest_fraction_mean(success_steps),
        "speed_mean": float(np.mean(speeds)),
        "speed_min": float(np.min(speeds)),
        "speed_max": float(np.max(speeds)),
        "slowest_over_fastest": float(lengths.max() / lengths.min()),
    }
