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
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import gymnasium as gym
import numpy as np

from hactvq.reporting.episode import success_run

if TYPE_CHECKING:
    from hactvq.config import EvaluateConfig, ObsSpec

DEFAULT_POST_SUCCESS_STEPS = 10  # 0.2 s at 50 Hz: the video shows the success settle
DEFAULT_SUCCESS_HOLD = 10  # 0.2 s at 50 Hz; every scripted expert's episode holds longer
VectorMode = Literal["async", "sync"]


@dataclass(frozen=True)
class RolloutSpec:
    """How an evaluation's episodes are rolled out: everything but the seeds and which of them
    are recorded (picklable: every environment process gets it). Checked when made, one line
    naming the bad setting; ``video_camera`` defaults to the first of ``cameras``.

    Fields:
        task: the registered task.
        max_steps: control steps before an episode counts as failed.
        obs_type, cameras, image_hw, render: the demos' settings (their store's attrs).
            ``cameras`` are rendered into the observation in image mode only.
        settle_steps: control steps each scene settles before the first observation: the
            demos' (their store's attrs), so that rollouts start as the demos did.
        video_camera: camera of the videos, rendered at ``image_hw`` in either mode.
        post_success_steps: steps still run after the first success (more until a hold).
        success_hold: consecutive steps at the task's max reward of a strict success
            (``strict_success``); the rollout runs on until it is seen or ``max_steps``.
        video_dir: if given, each recorded episode is written to ``<video_dir>/seed<s>.mp4``
            (``EpisodeResult.video``) instead of being returned in ``EpisodeResult.frames``.
        fps: of the videos.
        batch_size: episodes stepped together, with one policy forward per control step.
        vector_env: ``async``: every environment in a subprocess of its own (gymnasium's
            ``AsyncVectorEnv``); ``sync``: all in this process (``SyncVectorEnv``).
        torch_threads: torch's intra-op threads for the policy's forward passes.
    """

    task: str
    max_steps: int
    obs_type: Literal["state", "image"]
    cameras: tuple[str, ...]
    image_hw: tuple[int, int] | None
    render: dict[str, Any]
    settle_steps: int
    video_camera: str | None = None
    post_success_steps: int = DEFAULT_POST_SUCCESS_STEPS
    success_hold: int = DEFAULT_SUCCESS_HOLD
    video_dir: str | None = None
    fps: float = 50.0
    batch_size: int = 1
    vector_env: VectorMode = "sync"
    torch_threads: int = 1

    def __post_init__(self) -> None:
        _check(self)
        hw = self.image_hw
        fixed = {
            "max_steps": int(self.max_steps),
            "cameras": tuple(self.cameras),
            "image_hw": (int(hw[0]), int(hw[1])) if hw is not None else None,
            "render": dict(self.render or {}),
            "video_camera": self.video_camera or (self.cameras[0] if self.cameras else None),
            "post_success_steps": int(self.post_success_steps),
            "success_hold": int(self.success_hold),
            "settle_steps": int(self.settle_steps),
            "video_dir": str(self.video_dir) if self.video_dir is not None else None,
            "fps": float(self.fps),
            "batch_size": int(self.batch_size),
            "torch_threads": int(self.torch_threads),
        }
        for name, value in fixed.items():
            object.__setattr__(self, name, value)

    @classmethod
    def from_params(
        cls,
        task: str,
        ev: EvaluateConfig,
        obs: ObsSpec,
        scene: Mapping[str, Any],
        video_dir: str | Path | None = None,
    ) -> RolloutSpec:
        """The rollouts of `task` under the `evaluate.*` settings `ev`, observing what `obs`
        says, in `scene`: `render`, `settle_steps`, `fps` (a demo store's attrs, or params'
        `sim` section for a task without demos)."""
        return cls(
            task=task,
            max_steps=ev.max_steps,
            obs_type=obs.obs_type,
            cameras=tuple(obs.cameras),
            image_hw=tuple(obs.image_hw) if obs.image_hw else None,  # type: ignore[arg-type]
            render=scene["render"],
            settle_steps=int(scene["settle_steps"]),
            video_camera=ev.video_camera,
            post_success_steps=ev.post_success_steps,
            success_hold=ev.success_hold,
            video_dir=video_dir,
            fps=float(scene["fps"]),
            batch_size=ev.batch_size,
            vector_env=ev.vector_env,
            torch_threads=ev.torch_threads,
        )


def _check(s: RolloutSpec) -> None:
    """One ValueError line naming a bad setting of `s`."""
    if s.max_steps <= 0:
        raise ValueError(f"RolloutSpec: max_steps must be > 0, got {s.max_steps}")
    if s.obs_type not in ("state", "image"):
        raise ValueError(f"RolloutSpec: obs_type must be 'state' or 'image', got {s.obs_type!r}")
    if s.obs_type == "image" and not s.cameras:
        raise ValueError("RolloutSpec: obs_type='image' needs at least one camera")
    if s.batch_size < 1 or s.post_success_steps < 0:
        raise ValueError(
            f"RolloutSpec: need batch_size >= 1, post_success_steps >= 0; got "
            f"{s.batch_size}, {s.post_success_steps}"
        )
    if s.vector_env not in ("async", "sync"):
        raise ValueError(f"RolloutSpec: vector_env must be 'async' or 'sync', got {s.vector_env!r}")
    if s.settle_steps < 0:
        raise ValueError(f"RolloutSpec: need settle_steps >= 0, got {s.settle_steps}")
    if s.success_hold < 1:
        raise ValueError(f"RolloutSpec: need success_hold >= 1, got {s.success_hold}")
    if s.torch_threads < 1:
        raise ValueError(f"RolloutSpec: need torch_threads >= 1, got {s.torch_threads}")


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
        return (
            self.held
            and self.time_cost is not None
            and self.steps >= self.time_cost + self.post_success_steps
        )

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
        self.tracker = EpisodeTracker(
            max_reward, self.rollout.success_hold, self.rollout.post_success_steps
        )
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
        GYM_IDS[spec.task],
        max_episode_steps=spec.max_steps,
        cameras=list(spec.cameras) if spec.obs_type == "image" else [],
        image_hw=spec.image_hw,
        render_settings=spec.render,
        settle_steps=spec.settle_steps,
    )


def make_rollout_env(spec: RolloutSpec, record: bool = False) -> RolloutEpisode:
    """One evaluation episode's env (an ``env_fn`` of gymnasium's vector envs)."""
    if spec.vector_env == "async":
        # One rendering thread per environment process: several only contend for the cores.
        os.environ["LP_NUM_THREADS"] = "1"
    return RolloutEpisode(make_env(spec), spec, spec.video_camera if record else None)
