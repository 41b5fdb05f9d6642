"""A report's cells beside another study's and the paper's Table I: the `image_table` study
(camera images) beside the `table` study (object poses), cell by cell.

The two studies train and roll out the same variants on the same tasks and speed
distributions, and differ in what the policy observes (and in whatever else their presets
set, which the counterpart's `differs` names); their success rates side by side show what the
observation changes. They are not paired rollout by rollout: different trainings, and their
rollout seeds are named where they differ. Pure: seed means in, markdown lines out.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hactvq.reporting.markdown import (
    DISTS,
    TASKS,
    VARIANTS,
    ordered,
    paper_cell,
    paper_column,
    pct,
    table,
)


@dataclass(frozen=True)
class Counterpart:
    """Another study whose cells a report shows beside its own."""

    name: str  # the study (studies/<name>/)
    eval_dir: Path  # its committed eval JSON
    differs: str  # what it differs in, in a few words ("object poses, not images")
    link: str  # its report, relative to the report that shows it


def short_cell(r: Mapping[str, Any] | None) -> str:
    """ "74% ⟨60, 85⟩ ×3": the mean success, the interval holding the training noise (or
    Wilson's [] with one seed) and the number of training seeds; "not run" where absent."""
    if r is None:
        return "not run"
    aware = r.get("success_ci95_seeds")
    low, high = aware or r["success_ci95"]
    brackets = "⟨⟩" if aware else "[]"
    span = f"{brackets[0]}{100 * low:.0f}, {100 * high:.0f}{brackets[1]}"
    return f"{pct(r['success_rate'])} {span} ×{len(r.get('seed_rates') or [0])}"


def _seed_range(evals: list[dict[str, Any]]) -> str:
    seeds = sorted({int(e["seed"]) for r in evals for e in r["per_episode"]})
    return f"{seeds[0]}-{seeds[-1]}" if seeds else "none"


def beside_section(
    means: list[dict[str, Any]],
    evals: list[dict[str, Any]],
    other_means: list[dict[str, Any]],
    other_evals: list[dict[str, Any]],
    other: Counterpart,
) -> list[str]:
    """Per task: each variant's success here, in `other`, and in the paper, dist by dist."""
    ours = {(r["task"], r["dist"], r["model"]): r for r in means}
    theirs = {(r["task"], r["dist"], r["model"]): r for r in other_means}
    here, there = _seed_range(evals), _seed_range(other_evals)
    seeds = (
        f"Both roll out seeds {here}."
        if here == there
        else f"Rollout seeds: {here} here, {there} in `{other.name}`."
    )
    lines = [
        f"## Beside the `{other.name}` study and the paper",
        "",
        f"Each cell of Table I here, beside the same cell of the [`{other.name}` study]"
        f"({other.link}) ({other.differs}) and the paper's Table I. A cell: the mean success "
        "over training seeds, the 95% interval that holds the training noise ⟨⟩ (two or more "
        "seeds) or Wilson's [] (one seed), and ×the number of training seeds. "
        f"{seeds} The two are different trainings, so a difference between them is read "
        "from the intervals only, not paired.",
        "",
    ]
    tasks = ordered({k[0] for k in ours}, TASKS)
    dists = ordered({k[1] for k in ours}, DISTS)
    variants = ordered({k[2] for k in ours}, VARIANTS)
    for task in tasks:
        header = ["model"]
        for d in dists:
            header += [f"{DISTS.get(d, d)} here", other.name] + ["paper"] * paper_column(task, d)
        rows = []
        for v in variants:
            row = [VARIANTS.get(v, v)]
            for d in dists:
                cells = (ours.get((task, d, v)), theirs.get((task, d, v)))
                row += [*map(short_cell, cells), *paper_cell(task, d, v)]
            rows.append(row)
        lines += [f"### {TASKS.get(task, task)} (`{task}`)", "", *table(header, rows), ""]
    return lines
