"""Gymnasium wrapper of :class:`~hactvq.envs.sim.AlohaSim` (ids ``hactvq/<Task>-v0``).

The evaluate stage's rollouts (evaluation/rollout.py) go through this environment, made by
``gymnasium.make`` like any user's, so the pipeline and a notebook step the same code.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from hactvq.envs.render import RenderSettings
from hactvq.envs.sim import DEFAULT_SETTLE_STEPS, AlohaSim


class AlohaGymEnv(gym.Env):
    """Joint-position control of the bimanual ViperX on one registered task.

    ``reset(seed=s)`` places the objects exactly like ``run_expert_episode(task, seed=s, ...)``
    with the same ``settle_steps``: settled, at rest before the first observation (envs/sim.py).
    The horizon is gymnasium's ``TimeLimit``: ``gymnasium.make(id, max_episode_steps=N)``; the
    pipeline passes ``evaluate.max_steps`` (the ids register none: no horizon fits every speed
    distribution, and a hidden one once cut rollouts short of the slowest demonstration).
    Episodes terminate on success only if ``terminate_on_success``. ``info`` holds
    ``is_success`` (reward == 4 at this step), ``seed`` and ``max_reward`` so far.

    A NaN or infinite action is not simulated: MuJoCo would zero it (warning once per process)
    or clamp it to the control range, silently, and a policy that emits NaN would look like
    one that stands still. The step leaves the scene as it was and terminates the episode,
    with ``info["nonfinite_action"] = True``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        task: str,
        cameras: Sequence[str] = (),
        image_hw: tuple[int, int] | None = None,
        render_settings: RenderSettings | dict | None = None,
        terminate_on_success: bool = False,
        render_mode: str | None = None,
        settle_steps: int = DEFAULT_SETTLE_STEPS,
    ):
        self.sim = AlohaSim(
            task,
            cameras=cameras,
            image_hw=image_hw,
            render=render_settings,
            settle_steps=settle_steps,
        )
        self.task = self.sim.task
        self.terminate_on_success = bool(terminate_on_success)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"unsupported render_mode {render_mode!r}; valid: rgb_array")
        self.render_mode = render_mode
        inf = np.inf
        obs = {
            "qpos": spaces.Box(-inf, inf, (14,), np.float64),
            "qvel": spaces.Box(-inf, inf, (14,), np.float64),
            "env_state": spaces.Box(-inf, inf, (self.task.env_state_dim,), np.float64),
        }
        if self.sim.camera_names:
            h, w = self.sim.image_hw
            obs["images"] = spaces.Dict(
                {c: spaces.Box(0, 255, (h, w, 3), np.uint8) for c in self.sim.camera_names}
            )
        self.observation_space = spaces.Dict(obs)
        m = self.sim.physics.model
        rng = m.actuator_ctrlrange[self.sim.ctrl_idx]
        low = np.concatenate([rng[0:6, 0], [0.0], rng[8:14, 0], [0.0]])
        high = np.concatenate([rng[0:6, 1], [1.0], rng[8:14, 1], [1.0]])
        self.action_space = spaces.Box(low, high, dtype=np.float64)
        self._max_reward = 0
        self._seed: int | None = None
        self._render_cam = None

    def _obs(self) -> dict[str, Any]:
        o = self.sim.observe(images=bool(self.sim.camera_names))
        if not self.sim.camera_names:
            o.pop("images")
        return o

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._seed = int(seed) if seed is not None else int(self.np_random.integers(2**31))
        self.sim.reset(seed=self._seed)
        self._max_reward = 0
        return self._obs(), {"seed": self._seed, "is_success": False}

    def step(self, action):
        a = np.asarray(action, dtype=np.float64)
        if not np.isfinite(a).all():
            info = {
                "is_success": False,
                "seed": self._seed,
                "max_reward": self._max_reward,
                "nonfinite_action": True,
            }
            return self._obs(), float(self.sim.reward()), True, False, info
        self.sim.set_action(a)
        self.sim.step_physics()
        reward = self.sim.reward()
        self._max_reward = max(self._max_reward, reward)
        success = self.task.is_success(reward)
        terminated = bool(success and self.terminate_on_success)
        info = {"is_success": success, "seed": self._seed, "max_reward": self._max_reward}
        return self._obs(), float(reward), terminated, False, info  # truncation: TimeLimit

    def render(self):
        if self.sim.camera_names:
            return self.sim.render_images()[self.sim.camera_names[0]]
        if self._render_cam is None:
            from dm_control.mujoco import Camera

            h, w = self.sim.image_hw
            self._render_cam = Camera(self.sim.physics, height=h, width=w, camera_id="top")
        return self._render_cam.render().copy()

    def close(self):
        self._render_cam = None
        self.sim.close()
