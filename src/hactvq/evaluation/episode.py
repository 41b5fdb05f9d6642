"""`EpisodeResult`: what one rollout did. Its own module, so that the metrics and the report read
rollouts without importing the simulator."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class EpisodeResult:
    """One rollout. Step counts are control steps (50 Hz) executed since the reset."""

    seed: int
    success: bool
    time_cost: int | None  # steps until the reward first reached the task's max (None: failed)
    max_reward: int  # highest reward stage reached
    steps: int  # steps executed (success + post_success_steps, or max_steps)
    stage_steps: dict[str, int | None]  # {"1": steps until reward >= 1, ...}; None: never
    latency_ms_mean: float  # select_action only (obs -> action on the CPU)
    latency_ms_max: float
    wall_s: float  # the whole episode, rendering included
    codes: dict[str, list[int]] | None = None  # per step, from policy.last_codes
    pair_prob_mean: float | None = None  # mean p(h|s) p(z|s,h) of the codes in use (TO)
    video: str | None = None  # mp4 path, when written by evaluate_policy(video_dir=...)
    frames: np.ndarray | None = field(default=None, repr=False)  # (T+1, H, W, 3) uint8

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe record of what the rollout did: no frames, per-step codes (summarize()
        aggregates those), timings or file paths, so that it is the same on every rerun."""
        return {
            "seed": self.seed,
            "success": self.success,
            "time_cost": self.time_cost,
            "max_reward": self.max_reward,
            "steps": self.steps,
            "stage_steps": dict(self.stage_steps),
            "pair_prob_mean": self.pair_prob_mean,
        }
