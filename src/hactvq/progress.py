"""One progress bar for every long loop: demo generation, training and rollouts.

    label ━━━━━━━━━━━━━━━━━━  37/100  <fields...>  0:01:02  eta 0:01:45

Bars go to stderr (stdout keeps the plain summary lines DVC logs show) and draw only on a
terminal unless asked; under `dvc repro` a stage prints plain lines instead.
"""

from __future__ import annotations

from collections.abc import Sequence

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


def on_terminal() -> bool:
    """Whether stderr, where the bars draw, is a terminal (not under `dvc repro` or a pipe)."""
    return Console(stderr=True).is_terminal


def progress_bar(label: str, fields: Sequence[str] = (), *, show: bool | None = None) -> Progress:
    """A bar for `label`; `fields` are format strings of the task's fields shown after the count,
    e.g. `"success {task.fields[ok]}"`. `show`: None draws on a terminal only."""
    console = Console(stderr=True)
    return Progress(
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        *(TextColumn(f) for f in fields),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        console=console,
        disable=not (console.is_terminal if show is None else show),
    )
