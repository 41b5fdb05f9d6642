"""Task registry: what each task is called, where its code lives and its static facts.

The facts a params file is checked against (scene cameras, expert episode length) live here,
in plain Python, so `hactvq.config` can check them without importing MuJoCo, gymnasium or
`hactvq.envs` (whose `__init__` registers the gym ids). `tests/test_envs.py` checks this table
against the loaded scenes and the task classes.
"""

from __future__ import annotations

import dataclasses
import math

ALOHA_CAMERAS = (
    "left_pillar",
    "right_pillar",
    "top",
    "angle",
    "front_close",
    "left_wrist",
    "right_wrist",
)
"""The cameras of gym-aloha's `scene.xml` and wrist mounts, which every task's scene includes."""


@dataclasses.dataclass(frozen=True)
class TaskEntry:
    module: str  # the task's module, imported on first use (`hactvq.envs.tasks.get_task_class`)
    cls: str  # its Task subclass
    gym_id: str
    base_episode_len: int  # the Task class's `base_episode_len`: expert steps at speed 1
    cameras: tuple[str, ...]  # the scene's cameras, in MuJoCo's order


TASK_REGISTRY: dict[str, TaskEntry] = {
    "transfer_cube": TaskEntry(
        "hactvq.envs.tasks.transfer_cube",
        "TransferCubeTask",
        "hactvq/TransferCube-v0",
        base_episode_len=400,
        cameras=ALOHA_CAMERAS,
    ),
    "insertion": TaskEntry(
        "hactvq.envs.tasks.insertion",
        "InsertionTask",
        "hactvq/Insertion-v0",
        base_episode_len=400,
        cameras=ALOHA_CAMERAS,
    ),
    "cube_stack": TaskEntry(
        "hactvq.envs.tasks.cube_stack",
        "CubeStackTask",
        "hactvq/CubeStack-v0",
        base_episode_len=450,
        cameras=ALOHA_CAMERAS,
    ),
    "cube_drop": TaskEntry(
        "hactvq.envs.tasks.cube_drop",
        "CubeDropTask",
        "hactvq/CubeDrop-v0",
        base_episode_len=400,
        cameras=ALOHA_CAMERAS,
    ),
}


def episode_length(base_len: int, speed: float, hold_steps: int) -> int:
    """``ceil(base_len / speed) + hold_steps`` control steps."""
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed!r}")
    if hold_steps < 0:
        raise ValueError(f"hold_steps must be >= 0, got {hold_steps!r}")
    return math.ceil(base_len / speed - 1e-9) + int(hold_steps)
