"""Task lookup: name -> lazily imported :class:`~hactvq.envs.tasks.base.Task` subclass.

A task module is imported only when its task is first asked for, so a task whose module is
missing or broken fails with a ValueError naming it instead of breaking the whole package. The
registry itself, :data:`hactvq.task_registry.TASK_REGISTRY`, lives outside this package so that
the params checks can read its static facts without importing the simulation.
"""

from __future__ import annotations

import importlib
from functools import cache
from typing import TYPE_CHECKING

from hactvq.task_registry import TASK_REGISTRY, TaskEntry

if TYPE_CHECKING:  # the base module imports MuJoCo; keep this package's import cheap
    from hactvq.envs.tasks.base import Task


def task_names() -> list[str]:
    """All registered task names (whether or not their module imports)."""
    return list(TASK_REGISTRY)


@cache
def get_task_class(name: str) -> type[Task]:
    """The Task subclass registered under ``name`` (imported on first use)."""
    from hactvq.envs.tasks.base import Task

    if name not in TASK_REGISTRY:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASK_REGISTRY)}")
    entry = TASK_REGISTRY[name]
    try:
        module = importlib.import_module(entry.module)
    except ImportError as exc:
        raise ValueError(
            f"task {name!r} is registered but its module {entry.module} cannot be imported: {exc}"
        ) from exc
    cls = getattr(module, entry.cls, None)
    if cls is None or not (isinstance(cls, type) and issubclass(cls, Task)):
        raise ValueError(f"task {name!r}: {entry.module} defines no Task subclass {entry.cls}")
    return cls


def make_task(name: str) -> Task:
    """A fresh instance of the task registered under ``name`` (ValueError if unknown)."""
    return get_task_class(name)()


__all__ = ["TASK_REGISTRY", "TaskEntry", "get_task_class", "make_task", "task_names"]
