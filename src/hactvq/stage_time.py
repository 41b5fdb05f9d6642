"""What is left of a study, in stage wall time, from the stage times it measured so far.

A study of the image table runs for tens of hours, a dataset at a time, across sessions that
end abruptly; `hactvq study status NAME` says how many stages are left and about how long
they take. Each stage still to run (in the worktree's `dvc.yaml`, not in its `dvc.lock`) is
given the mean wall time of the finished stages of its kind, from their runtime records
(`reports/runtime/<stage>/<cell>.json`, `hactvq.stage`). A kind is the stage's group
(`train_gcact`, `evaluate_argmax`, ...; a `_more_seeds` copy is its group's kind) and its
model, so that an HACT-Vq training is not priced as an ACT one. A kind with no finished stage
yet is counted, not priced: the estimate says how many.

A study's datasets may have run on machines that differ in speed by 2x or more (study.json
records each training's); a kind that this machine measured is priced at this machine's times
only, else at every machine's. A task's stages are priced alike whichever task measured them;
it is a planning figure, not a benchmark.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from statistics import mean

from hactvq.carryover import stage_dataset, stage_training
from hactvq.paths import RUNTIME_DIR

MORE_SEEDS = "_more_seeds"


@dataclass(frozen=True)
class TimeLeft:
    """The stages a study has still to run and their estimated wall time."""

    stages: int  # still to run
    total: int  # in the study's DAG, the report stage left out
    priced_s: float  # the estimate's sum over the priced ones
    unpriced: int  # of a kind no finished stage measured

    def brief(self) -> str:
        hours = self.priced_s / 3600
        text = f"{self.stages} of {self.total} stages to run, about {hours:.1f} h"
        return text + (f" ({self.unpriced} of a kind not measured yet)" if self.unpriced else "")

    def line(self) -> str:
        return self.brief().replace(" h", " h of stage time at the wall times measured so far", 1)


def kind(stage: str) -> tuple[str, str | None]:
    """(group, model) of a stage name: `train_gcact_more_seeds@transfer_cube-uniform-act-1` is
    ("train_gcact", "act"); a dataset's stage (`generate_demos@insertion-const`) has no model."""
    group, _, item = stage.partition("@")
    parts = item.split("-")  # task-dist[-model-seed]: task and model names hold no "-"
    return group.removesuffix(MORE_SEEDS), parts[2] if len(parts) == 4 else None


def measured(runtime_dir: Path) -> dict[str, float]:
    """Stage name -> wall seconds of every runtime record under `runtime_dir`."""
    out = {}
    for path in sorted(runtime_dir.glob("*/*.json")):
        rec = json.loads(path.read_text())
        if "stage" in rec and "wall_s" in rec:
            out[rec["stage"]] = float(rec["wall_s"])
    return out


def time_left(
    stages: list[str], done: set[str], walls: dict[str, float], here: Collection[str] = ()
) -> TimeLeft:
    """Price each of `stages` not in `done` at the mean of `walls` over its kind: over the
    stages measured on this machine (`here`) where they hold the kind."""
    by_kind: dict[tuple[str, str | None], list[float]] = {}
    mine: dict[tuple[str, str | None], list[float]] = {}
    for name, wall in walls.items():
        by_kind.setdefault(kind(name), []).append(wall)
        if name in here:
            mine.setdefault(kind(name), []).append(wall)
    by_kind |= mine
    todo = [s for s in stages if s not in done and s != "report"]
    prices = [mean(by_kind[kind(s)]) for s in todo if kind(s) in by_kind]
    total = len([s for s in stages if s != "report"])
    return TimeLeft(len(todo), total, sum(prices), len(todo) - len(prices))


def dag_stages(workspace: Path) -> list[str]:
    """The stage names of `workspace`'s dvc.yaml, its `foreach` expanded (`dvc stage list`,
    which reads the file only and runs beside a `dvc repro`)."""
    dvc = str(Path(sys.executable).parent / "dvc")
    out = subprocess.run(
        [dvc, "stage", "list", "--name-only"], cwd=workspace, capture_output=True, text=True
    )
    if out.returncode:
        raise ValueError(f"{workspace / 'dvc.yaml'}: `dvc stage list` failed: {out.stderr}")
    return out.stdout.split()


def study_time_left(
    workspace: Path, committed: Path, done: set[str], elsewhere: Collection[str] = ()
) -> tuple[TimeLeft, dict[str, TimeLeft]]:
    """The time left of the study whose worktree is `workspace`, in all and per dataset (in
    the order the study runs them), with the stages `done` (`study.done_stages`: run here or
    carried over) not left. Its measured stage times are the worktree's records and those
    committed under `committed` (a dataset carried over); those of the trainings and datasets
    named in `elsewhere` (`study.run_elsewhere`) were measured on another machine."""
    walls = {**measured(committed / RUNTIME_DIR), **measured(workspace / RUNTIME_DIR)}
    here = {n for n in walls if (stage_training(n) or stage_dataset(n)) not in elsewhere}
    stages = dag_stages(workspace)
    by_dataset: dict[str, list[str]] = {}
    for name in stages:
        dataset = stage_dataset(name)
        if dataset is not None:
            by_dataset.setdefault(dataset, []).append(name)
    per = {d: time_left(names, done, walls, here) for d, names in by_dataset.items()}
    return time_left(stages, done, walls, here), per
