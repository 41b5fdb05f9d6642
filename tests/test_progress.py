"""Long loops tell their ETA where no bar can draw (under `dvc repro`), and short ones are quiet."""

from __future__ import annotations

import re

from rich.progress import TextColumn

from hactvq import progress
from hactvq.progress import _Bar, eta, progress_bar


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _seconds(clock_text: str) -> int:
    h, m, s = (int(x) for x in clock_text.split(":"))
    return 3600 * h + 60 * m + s


def test_plain_lines_carry_the_eta_every_interval(capsys) -> None:
    clock = FakeClock()
    bar = _Bar(
        "rollouts transfer_cube",
        ["success {task.fields[ok]}"],
        True,
        TextColumn("x"),
        get_time=clock,
        disable=True,
        speed_estimate_period=600,
    )
    with bar:
        task = bar.add_task("rollouts", total=10, ok=0)
        for i in range(10):
            clock.t += 10.0  # 10 s per item
            bar.update(task, advance=1, ok=i // 2)
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 4  # at 30, 60 and 90 s, and the last item
    first = re.fullmatch(r"rollouts transfer_cube 3/10 success 1 elapsed (\S+) eta (\S+)", lines[0])
    assert first, lines[0]
    assert _seconds(first[1]) == 30 and 60 <= _seconds(first[2]) <= 80  # 7 items of 10 s left
    assert lines[-1].startswith("rollouts transfer_cube 10/10 success 4 elapsed 0:01:40 eta")


def test_a_short_loop_prints_nothing(capsys) -> None:
    bar = progress_bar("demos", ["rejected {task.fields[rejected]}"])  # not a terminal here
    with bar:
        task = bar.add_task("episodes", total=5, rejected=0)
        for _ in range(5):
            bar.advance(task)
    assert capsys.readouterr().err == ""


def test_eta_of_a_bar_that_does_not_draw(monkeypatch) -> None:
    clock = FakeClock()
    monkeypatch.setattr(progress, "PLAIN_EVERY_S", 0.0)  # would print at once, were it plain
    bar = _Bar("train", [], False, get_time=clock, disable=True, speed_estimate_period=600)
    task = bar.add_task("train", total=100)
    assert eta(bar, task) == "-"  # nothing to estimate from yet
    for _ in range(20):
        clock.t += 0.5
        bar.update(task, advance=1)
    assert 35 <= _seconds(eta(bar, task)) <= 45  # 80 steps of 0.5 s
