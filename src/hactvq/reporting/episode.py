"""`EpisodeResult`: what one rollout did. Here in reporting, so that the metrics and the report read
rollouts without importing the simulator."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def success_run(run: int, reward: int, max_reward: int) -> int:
    """Consecutive steps the task's final condition (reward == ``max_reward``) has held, after
    a step with ``reward`` that followed ``run`` such steps."""
    return run + 1 if reward >= max_reward else 0


def strict_success(rewards: Sequence[int], max_reward: int, hold: int) -> bool:
    """Strict success (params ``evaluate.success_hold``): the reward stays at ``max_reward``
    for ``hold`` consecutive control steps somewhere in the episode; 1: the paper's success
    (reached once). ``rewards[t]`` is the reward after the t-th action.

    A touch of the goal for a few steps (a cube knocked off the table by a bump) is a success
    but not a strict one. The hold need not start at the first success: the scripted experts'
    first success is often a brush of a finger, or drops for one step of contact chatter,
    before a lasting one. A rollout (evaluation/rollout.py) therefore runs on after its first
    success until a hold is seen or ``max_steps``.
    """
    if int(hold) != hold or hold < 1:
        raise ValueError(f"strict_success: hold must be an int >= 1, got {hold!r}")
    run = 0
    for r in rewards:
        run = success_run(run, int(r), max_reward)
        if run >= hold:
            return True
    return False


@dataclass
class EpisodeResult:
    """One rollout. Step counts are control steps (50 Hz) executed since the reset."""

    seed: int
    success: bool
    strict_success: bool  # reward 4 held evaluate.success_hold consecutive steps (strict_success)
    time_cost: int | None  # steps until the reward first reached the task's max (None: failed)
    max_reward: int  # highest reward stage reached
    steps: int  # executed: success + post_success_steps (more until a strict hold), or max_steps
    stage_steps: dict[str, int | None]  # {"1": steps until reward >= 1, ...}; None: never
    latency_ms_mean: float  # select_action only: the batched call, shared by its episodes
    latency_ms_max: float
    wall_s: float  # from its batch's reset to its end, rendering included
    codes: dict[str, list[int]] | None = None  # per step, from policy.last_codes
    pair_prob_mean: float | None = None  # mean p(h|s) p(z|s,h) of the codes in use (TO)
    nonfinite_action: bool = False  # ended (failed) when the policy returned NaN or inf
    video: str | None = None  # mp4 path, when written by evaluate_policy (RolloutSpec.video_dir)
    frames: np.ndarray | None = field(default=None, repr=False)  # (T+1, H, W, 3) uint8

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe record of what the rollout did: no frames, per-step codes (summarize()
        aggregates those), timings or file paths, so that it is the same on every rerun."""
        return {
            "seed": self.seed,
            "success": self.success,
            "strict_success": self.strict_success,
            "time_cost": self.time_cost,
            "max_reward": self.max_reward,
            "steps": self.steps,
            "stage_steps": dict(self.stage_steps),
            "pair_prob_mean": self.pair_prob_mean,
        }
