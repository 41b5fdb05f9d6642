"""One progress bar for every long loop: demo generation, training and rollouts.

    label ━━━━━━━━━━━━━━━━━━  37/100  <fields...>  0:01:02  eta 0:01:45

Bars go to stderr (stdout keeps the plain summary lines DVC logs show) and draw only on a
terminal unless asked. Where they cannot draw (under `dvc repro`, in a pipe or a test) the same
bar prints a plain line instead, at most every `PLAIN_EVERY_S` seconds:

    label 37/100 <fields...> elapsed 0:01:02 eta 0:01:45

so a loop shorter than that (every loop of the test suite) prints nothing.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from datetime import timedelta
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

PLAIN_EVERY_S = 30.0
# rich's default (30 s) leaves no sample to estimate from when one item takes longer (an image
# rollout); the ETA averages over the last ten minutes instead.
SPEED_PERIOD_S = 600.0


def on_terminal() -> bool:
    """Whether stderr, where the bars draw, is a terminal (not under `dvc repro` or a pipe)."""
    return Console(stderr=True).is_terminal


def clock(seconds: float | None) -> str:
    """`0:01:45` (rich's format), or `-` when unknown."""
    return "-" if seconds is None else str(timedelta(seconds=max(int(seconds), 0)))


def eta(bar: Progress, task: TaskID) -> str:
    """The estimated time left of `task`, drawn or not (rich keeps its samples either way)."""
    return clock(bar._tasks[task].time_remaining)


class _Bar(Progress):
    """rich's Progress, with plain lines where it does not draw (`plain`)."""

    def __init__(
        self, label: str, fields: Sequence[str], plain: bool, *columns: Any, **kwargs: Any
    ) -> None:
        super().__init__(*columns, **kwargs)
        self.label, self.fields, self.plain = label, tuple(fields), plain
        self._printed: dict[TaskID, float] = {}  # task -> when its last plain line was printed
        self._done: set[TaskID] = set()

    def update(self, task_id: TaskID, **kwargs: Any) -> None:  # type: ignore[override]
        super().update(task_id, **kwargs)
        self._plain_line(task_id)

    def advance(self, task_id: TaskID, advance: float = 1) -> None:
        super().advance(task_id, advance)
        self._plain_line(task_id)

    def _plain_line(self, task_id: TaskID) -> None:
        if not self.plain or task_id in self._done:
            return
        task, now = self._tasks[task_id], self.get_time()
        last = self._printed.get(task_id)
        start = task.start_time if task.start_time is not None else now
        since = last if last is not None else start
        due = now - since >= PLAIN_EVERY_S
        if not (due or (task.finished and last is not None)):  # a short loop stays quiet
            return
        fields = "".join(f" {f.format(task=task)}" for f in self.fields)
        total = "?" if task.total is None else f"{task.total:g}"
        print(
            f"{self.label} {task.completed:g}/{total}{fields} elapsed {clock(task.elapsed)} "
            f"eta {clock(task.time_remaining)}",
            file=sys.stderr,
            flush=True,
        )
        self._printed[task_id] = now
        if task.finished:
            self._done.add(task_id)


def progress_bar(label: str, fields: Sequence[str] = (), *, show: bool | None = None) -> Progress:
    """A bar for `label`; `fields` are format strings of the task's fields shown after the count,
    e.g. `"success {task.fields[ok]}"`. `show`: None draws on a terminal and prints plain lines
    elsewhere; True draws; False shows nothing (the caller prints its own lines, see `eta`)."""
    console = Console(stderr=True)
    draw = console.is_terminal if show is None else show
    return _Bar(
        label,
        fields,
        show is None and not draw,
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        *(TextColumn(f) for f in fields),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        console=console,
        disable=not draw,
        speed_estimate_period=SPEED_PERIOD_S,
    )
