"""The simulator side of a rollout: the task's gymnasium env wrapped as one evaluation episode.

A batched evaluation (evaluation/rollout.py) steps one such env per episode through gymnasium's
vector API, each in a subprocess of its own (``AsyncVectorEnv``) or all in the calling process
(``SyncVectorEnv``). The episode's bookkeeping lives here, beside the simulator, so that it is
the same for every way of stepping it:

* :class:`EpisodeTracker` (no simulator): reward stages reached, the time cost (first step at
  the task's max reward), the strict hold and when the episode is over;
* :class:`RolloutEpisode`: the wrapper that feeds it, reports the end of the episode as
  ``terminated`` and then stands still: a finished env in a vector env is stepped with the
  others but neither simulates nor renders again; it also records the video frames.

This module imports neither torch nor the simulator at import time: an environment subprocess
starts without them (the simulator is imported when the first env is made).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from hactvq.evaluation.episode import success_run

DEFAULT_POST_SUCCESS_STEPS = 10  # 0.2 s at 50 Hz: the video shows the success settle
DEFAULT_SUCCESS_HOLD = 10  # 0.2 s at 50 Hz; every scripted expert's episode holds longer
VectorMode = Literal["async", "sync"]


@dataclass(frozen=True)
class RolloutSpec:
    """Everything an environment process needs (picklable)."""

    task: str
    max_steps: int
    obs_type: Literal["state", "image"]
    cameras: tuple[str, ...]
    image_hw: tuple[int, int] | None
    render: dict[str, Any]
    video_camera: str | None
    settle_steps: int
    post_success_steps: int = DEFAULT_POST_SUCCESS_STEPS
    success_hold: int = DEFAULT_SUCCESS_HOLD
    video_dir: str | None = None
    fps: float = 50.0
    batch_size: int = 1
    vector_env: VectorMode = "sync"


@dataclass
class EpisodeTracker:
    """What one episode has done so far, from its rewards alone.

    ``update(reward)`` after every control step returns whether the episode is over: a success
    (reward reached ``max_reward``), held ``success_hold`` steps in a row somewhere, and at
    least ``post_success_steps`` steps after the first success. A fleeting success runs on,
    so that the strict measure is decided on every episode; the horizon is the env's.
    """

    max_reward: int
    success_hold: int
    post_success_steps: int
    steps: int = 0
    best: int = 0  # highest reward stage reached
    time_cost: int | None = None  # steps until the reward first reached max_reward
    held: bool = False  # a strict hold seen
    run: int = 0  # steps at max_reward in a row
    stage_steps: dict[str, int | None] = field(default_factory=dict)
    nonfinite_action: bool = False  # ended by a NaN or infinite action (a failure)

    def __post_init__(self) -> None:
        self.stage_steps = {str(s): None for s in range(1, self.max_reward + 1)}

    def update(self, reward: int) -> bool:
        self.steps += 1
        self.run = success_run(self.run, reward, self.max_reward)
        self.held = self.held or self.run >= self.success_hold
        for s in range(self.best + 1, min(reward, self.max_reward) + 1):
            self.stage_steps[str(s)] = self.steps
        self.best = max(self.best, reward)
        if self.time_cost is None and reward >= self.max_reward:
            self.time_cost = self.steps
        return (self.held and self.time_cost is not None
                and self.steps >= self.time_cost + self.post_success_steps)  # fmt: skip

    def record(self) -> dict[str, Any]:
        """The episode's outcome, as ``EpisodeResult``'s fields."""
        return {
            "success": self.time_cost is not None,
            "strict_success": self.held,
            "time_cost": self.time_cost,
            "max_reward": min(self.best, self.max_reward),
            "steps": self.steps,
            "stage_steps": dict(self.stage_steps),
            "nonfinite_action": self.nonfinite_action,
        }


class RolloutEpisode(gym.Wrapper):
    """One evaluation episode on the task's env: ``terminated`` once it is over (the
    :class:`EpisodeTracker`'s rule), ``truncated`` at the env's horizon; after either, further
    steps return the last transition without simulating (a vector env steps every env).

    ``video_camera``: record a frame of this camera after the reset and after every step,
    rendered at the observation's size (the obs camera's own image when it is one of them).
    """

    def __init__(self, env: gym.Env, spec: RolloutSpec, video_camera: str | None = None):
        super().__init__(env)
        self.rollout = spec
        self.video_camera = video_camera
        self._camera: Any = None  # a camera of its own, when the obs has none of that name
        if video_camera is not None and video_camera not in env.unwrapped.sim.camera_names:  # type: ignore[attr-defined]
            self._camera = _video_camera(env.unwrapped.sim, video_camera)  # type: ignore[attr-defined]
        self._frames: list[np.ndarray] = []
        self._last: tuple[Any, ...] | None = None
        self.tracker: EpisodeTracker | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        max_reward = int(self.env.unwrapped.task.max_reward)  # type: ignore[attr-defined]
        self.tracker = EpisodeTracker(max_reward, self.rollout.success_hold,
                                      self.rollout.post_success_steps)  # fmt: skip
        self._last = None
        self._frames = [self._frame(obs)] if self.video_camera else []
        return obs, info

    def step(self, action):
        if self._last is not None:  # over: stand still
            return self._last
        assert self.tracker is not None, "step() before reset()"
        obs, reward, terminated, truncated, info = self.env.step(action)
        if info.get("nonfinite_action"):  # not simulated: the episode ends, failed
            self.tracker.nonfinite_action = True
            self._last = (obs, reward, True, bool(truncated), info)
            return self._last
        over = self.tracker.update(int(reward))
        if self.video_camera:
            self._frames.append(self._frame(obs))
        out = (obs, reward, bool(terminated or over), bool(truncated), info)
        if out[2] or out[3]:
            self._last = out
        return out

    def record(self) -> dict[str, Any]:
        """The episode's outcome so far (:meth:`EpisodeTracker.record`)."""
        assert self.tracker is not None, "record() before reset()"
        return self.tracker.record()

    def frames(self) -> np.ndarray | None:
        """The recorded frames ``(T+1, H, W, 3) uint8``, or None without a video camera."""
        return np.stack(self._frames) if self._frames else None

    def _frame(self, obs: dict[str, Any]) -> np.ndarray:
        cam = self.video_camera
        if self._camera is None:
            return np.array(obs["images"][cam])  # already rendered for the policy
        return self._camera.render().copy()

    def close(self):
        self._camera = None
        super().close()


def _video_camera(sim: Any, name: str | None) -> Any:
    # A camera of our own on the sim's physics (same model, same render settings) renders
    # only when a video is recorded; asking AlohaSim for it would render it every step.
    from dm_control import mujoco as dm_mujoco

    from hactvq.envs.sim import camera_names

    valid = camera_names(sim.physics)
    if name not in valid:
        raise ValueError(f"unknown video camera {name!r}; valid cameras: {', '.join(valid)}")
    h, w = (int(v) for v in sim.image_hw)
    vis = sim.physics.model.vis.global_
    vis.offwidth, vis.offheight = max(int(vis.offwidth), w), max(int(vis.offheight), h)
    return dm_mujoco.Camera(sim.physics, height=h, width=w, camera_id=name)


def make_env(spec: RolloutSpec) -> gym.Env:
    """The task's registered gymnasium env with the rollout's horizon, cameras and settling."""
    from hactvq.envs import GYM_IDS  # importing it registers the ids

    return gym.make(
        GYM_IDS[spec.task], max_episode_steps=spec.max_steps,
        cameras=list(spec.cameras) if spec.obs_type == "image" else [],
        image_hw=spec.image_hw, render_settings=spec.render, settle_steps=spec.settle_steps,
    )  # fmt: skip


def make_rollout_env(spec: RolloutSpec, record: bool = False) -> RolloutEpisode:
    """One evaluation episode's env (an ``env_fn`` of gymnasium's vector envs)."""
    if spec.vector_env == "async":
        # One rendering thread per environment process: several only contend for the cores.
        os.environ["LP_NUM_THREADS"] = "1"
    return RolloutEpisode(make_env(spec), spec, spec.video_camera if record else None)
