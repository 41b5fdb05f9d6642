"""A committed budget screen read back (studies/NAME_budget/, written by
`hactvq budget run`, src/hactvq/budget_screen.py): each screened (task, budget) as a Point,
the budget each task gets, and the study report's section on the budgets it ran.

Apart from budget_screen.py so that the study's report (hactvq/study.py) can read a screen
without importing the machinery that runs one (which drives a study's worktree)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hactvq.reporting.markdown import table
from hactvq.task_labels import paper_success

DIST, MODEL, SEED = "const", "act", 0  # the screen's cell: the baseline at constant speed


@dataclass(frozen=True)
class Point:
    """ACT/const of one task at one budget, on the tuning seeds."""

    task: str
    steps: int
    ev: dict[str, Any]
    train: dict[str, Any]

    @property
    def paper(self) -> int | None:
        return paper_success(self.task, DIST, MODEL)

    @property
    def learns(self) -> bool:
        """The Wilson interval of its rollouts reaches the paper's ACT (one training seed)."""
        return self.paper is not None and self.ev["success_ci95"][1] * 100 >= self.paper

    def row(self, chosen: bool, trainings: int) -> list[str]:
        lo, hi = self.ev["success_ci95"]
        failed = [r for r in self.ev["per_episode"] if not r["success"]]
        stages = [int(r["max_reward"]) for r in failed]
        where = ", ".join(f"{s}: {stages.count(s)}" for s in sorted(set(stages))) or "-"
        return [
            self.task,
            f"{self.steps}" + (" **(chosen)**" if chosen else ""),
            f"{self.ev['success_rate'] * 100:.0f} [{lo * 100:.0f}, {hi * 100:.0f}]",
            f"{self.ev['strict_success_rate'] * 100:.0f}",
            f"{self.paper}" if self.paper is not None else "-",
            "yes" if self.learns else "no",
            where,
            f"{self.train['wall_s'] / 60:.1f}",
            f"{self.train['steps_per_s']:.2f}",
            f"{trainings * self.steps / self.train['steps_per_s'] / 3600:.1f}",
        ]


def points(folder: Path, task: str | None = None) -> list[Point]:
    """Every screened (task, budget) in `folder`, by task then budget."""
    out = []
    for rec in sorted(folder.glob("*-train.json")):
        train = json.loads(rec.read_text())
        ev_path = rec.with_name(rec.name.removesuffix("-train.json") + ".json")
        if not ev_path.is_file() or (task and train["task"] != task):
            continue
        out.append(
            Point(train["task"], int(train["steps"]), json.loads(ev_path.read_text()), train)
        )
    return sorted(out, key=lambda pt: (pt.task, pt.steps))


def chosen(folder: Path) -> dict[str, int]:
    """{task: budget}: the least screened budget at which ACT learns the task, else the one
    where ACT did best (a larger budget that does not help is not worth its CPU hours)."""
    by_task: dict[str, list[Point]] = {}
    for pt in points(folder):
        by_task.setdefault(pt.task, []).append(pt)
    return {task: _pick(pts).steps for task, pts in by_task.items()}


def steps_line(picks: dict[str, int]) -> str:
    """`{task: steps, ...}`, a `train_gcact.task_steps` value as a preset writes it."""
    return "{" + ", ".join(f"{t}: {s}" for t, s in sorted(picks.items())) + "}"


def _pick(pts: list[Point]) -> Point:
    """`pts` by budget: the least that learns, else the best ACT (the smaller on a tie)."""
    learned = [pt for pt in pts if pt.learns]
    if learned:
        return learned[0]
    return max(pts, key=lambda pt: (pt.ev["successes"], -pt.steps))


def report_section(folder: Path, link: str, steps: dict[str, int]) -> list[str]:
    """The study report's account of its budgets: each task's GC-ACT steps (`steps`, as the
    study ran them), what ACT/const reached at that budget in the screen (`folder`) on the
    tuning seeds, and whether that reaches the paper's ACT; [] where nothing was screened."""
    found = {(pt.task, pt.steps): pt for pt in points(folder)}
    if not found:
        return []
    rows = []
    for task, n in steps.items():
        pt = found.get((task, n))
        if pt is None:
            rows.append([task, str(n), "not screened", "-", "-"])
            continue
        lo, hi = pt.ev["success_ci95"]
        rate = f"{pt.ev['success_rate'] * 100:.0f}% [{lo * 100:.0f}, {hi * 100:.0f}]"
        rows.append([task, str(n), rate, f"{pt.paper}%", "yes" if pt.learns else "**no**"])
    header = ["task", "GC-ACT steps", "ACT/const, screen (tuning seeds)", "paper ACT", "reaches"]
    return [
        "## Training budget per task",
        "",
        "Every model of a task trains its GC-ACT for the task's steps (`train_gcact.task_steps`, "
        f"else `train_gcact.steps`), chosen before the study by the [budget screen]({link}): "
        "ACT at constant speed, rolled out on the tuning seeds (Wilson 95%). A task whose row "
        "says **no** runs every cell at a budget where the baseline does not reach the paper's "
        "ACT at constant speed; the screen's page gives what each budget costs the study, and "
        "the study's preset says why no larger one was taken.",
        "",
        *table(header, rows),
        "",
    ]
