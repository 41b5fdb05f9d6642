"""Bimanual ViperX (ALOHA) simulation: tasks, simulator, IK experts, speeds, gym ids.

Importing this package registers the gymnasium ids ``hactvq/TransferCube-v0``,
``hactvq/Insertion-v0``, ``hactvq/CubeStack-v0`` and ``hactvq/CubeDrop-v0`` (cheap: the task
modules, MuJoCo and dm_control load only when an environment is made). Gymnasium 1.0 removed
the ``gymnasium.envs`` entry-point plugins that once registered a package's ids when gymnasium
was imported; its way to make an id of a package not yet imported is the module prefix, which
imports this package first::

    env = gymnasium.make("hactvq.envs:hactvq/TransferCube-v0", max_episode_steps=600)

No horizon is registered: pass the one you evaluate with (the pipeline's ``evaluate.max_steps``).
Public API::

    from hactvq.envs import (AlohaSim, RenderSettings, run_expert_episode, run_experts_table,
                             main_experts, sample_speeds, make_task, task_names, TASK_REGISTRY)
"""

from __future__ import annotations

import importlib
from typing import Any

from hactvq.envs.render import DEFAULT_IMAGE_HW, RenderSettings
from hactvq.envs.speed import SpeedDist, parse_speed_dist, sample_speeds
from hactvq.envs.tasks import TASK_REGISTRY, get_task_class, make_task, task_names

_LAZY = {
    "AlohaSim": "hactvq.envs.sim",
    "ScriptedExpert": "hactvq.envs.experts",
    "episode_length": "hactvq.envs.experts",
    "run_expert_episode": "hactvq.envs.experts",
    "run_experts_table": "hactvq.envs.experts",
    "main_experts": "hactvq.envs.experts",
    "AlohaGymEnv": "hactvq.envs.gym_env",
    "run_benchmark": "hactvq.envs.bench",
    "main_bench": "hactvq.envs.bench",
}

GYM_IDS = {name: entry.gym_id for name, entry in TASK_REGISTRY.items()}
"""task name -> gymnasium id."""


def register_gym_envs() -> None:
    """Register the gymnasium ids (idempotent). The task is resolved when the env is made."""
    import gymnasium as gym

    for task, env_id in GYM_IDS.items():
        if env_id not in gym.envs.registry:
            gym.register(
                id=env_id,
                entry_point="hactvq.envs.gym_env:AlohaGymEnv",
                kwargs={"task": task},
                disable_env_checker=True,
            )


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'hactvq.envs' has no attribute {name!r}")


register_gym_envs()

__all__ = [
    "DEFAULT_IMAGE_HW",
    "GYM_IDS",
    "TASK_REGISTRY",
    "RenderSettings",
    "SpeedDist",
    "get_task_class",
    "make_task",
    "parse_speed_dist",
    "register_gym_envs",
    "sample_speeds",
    "task_names",
    *_LAZY,
]
