"""`hactvq budget run|table|chosen`: a study's training budget per task, screened on ACT with
constant speeds (issue 30) before the study trains anything with it.

A study's preset `conf/NAME_budget.yaml` (e.g. image_table_budget: the `image_table` study
narrowed to ACT on the const datasets) runs in its own worktree (`.studies/NAME_budget`,
`hactvq study`'s machinery). `run` trains ACT there at each candidate budget
(`train_gcact.steps`, ascending; the cosine schedule stretches with it), one task after the
other, and rolls each model out on the **tuning seeds** (`hactvq eval`'s default: a budget is
a setting, chosen where no study reports). A task that learned at a budget is not trained at
the larger ones. Each (task, budget) leaves two files in `studies/NAME_budget/`:
`<task>-<steps>.json` (the eval JSON) and `<task>-<steps>-train.json` (the training's runtime
record: wall time, steps/s, machine); a pair that exists is not rerun, so `run` resumes.

"Learns its task" is the paper's bar for the baseline, not a number of ours: the 95% Wilson
interval of ACT's 50 rollouts at constant speed reaches Table I's Const. number. It is one
training seed's interval (rollout noise only), a screen for a setting, not a resolved result.
The chosen budget of a task is the least screened budget that learns it, else the one where ACT
did best, the smaller on a tie (the caller screens only budgets the study's CPU hours fit);
`chosen` prints them as the study's `train_gcact.task_steps`, and `table` writes
`studies/NAME_budget/README.md`.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import yaml

from hactvq.config import compose_profile, dump_params, load_params
from hactvq.io import write_json
from hactvq.reporting.budget import DIST, MODEL, SEED, chosen, points, steps_line
from hactvq.reporting.markdown import table
from hactvq.study import Study, budget_study, prepare, repo_root, reproduce
from hactvq.worktree import git, machine, stage_env


@dataclass(frozen=True)
class Screen:
    """The budget screen of the study `preset`: its worktree and its committed folder."""

    root: Path
    preset: str = "image_table"

    @property
    def study(self) -> Study:
        return budget_study(Study(self.preset, self.root))

    @property
    def out(self) -> Path:
        return self.study.results

    def files(self, task: str, steps: int) -> tuple[Path, Path]:
        """(eval JSON, training record) of `task` trained for `steps`."""
        return self.out / f"{task}-{steps}.json", self.out / f"{task}-{steps}-train.json"


def _params(screen: Screen, steps: int) -> Path:
    """The worktree's params.yaml with the candidate budget for every task."""
    ws = screen.study.workspace
    raw = yaml.safe_load((ws / "params.yaml").read_text())
    raw["train_gcact"].update(steps=steps, task_steps={})
    header = f"# conf/{screen.study.name}.yaml at train_gcact.steps={steps} (`hactvq budget run`)\n"
    dump_params(raw, ws / "params.yaml", header)
    return ws / "params.yaml"


def _train_and_eval(screen: Screen, task: str, steps: int) -> int:
    """Train ACT/const of `task` for `steps` in the worktree, roll it out on the tuning seeds;
    the two files are written only when both ran (a failure leaves nothing half-done)."""
    study, ws = screen.study, screen.study.workspace
    params = _params(screen, steps)
    rc = reproduce(study, [f"train_gcact@{task}-{DIST}-{MODEL}-{SEED}"])
    if rc != 0:
        return rc
    ev, rec = screen.files(task, steps)
    tmp = ev.with_suffix(".tmp")
    cmd = [
        *(sys.executable, "-m", "hactvq.cli", "eval", "--params", str(params)),
        *("--task", task, "--dist", DIST, "--model", MODEL, "--train-seed", str(SEED)),
        *("--variant", MODEL, "-o", str(tmp)),
    ]
    # the worktree's code, the commit the training record names (not the editable install's)
    env = stage_env(study.root, ws) | {"OMP_NUM_THREADS": "1"}
    done = subprocess.run(cmd, cwd=ws, env=env)
    if done.returncode != 0:
        return done.returncode
    name = f"{task}-{DIST}-{MODEL}-s{SEED}.json"
    runtime = json.loads((ws / "reports" / "runtime" / "train_gcact" / name).read_text())
    commit = git(["rev-parse", "HEAD"], ws).strip()
    write_json(rec, {**runtime, "steps": steps, "commit": commit, "machine": machine()})
    shutil.move(tmp, ev)
    return 0


def run_screen(
    budgets: Sequence[int],
    tasks: Sequence[str] | None = None,
    root: Path | None = None,
    preset: str = "image_table",
) -> int:
    """Screen `budgets` (ascending) on each task of the preset; the first failing rc, else 0."""
    screen = Screen(root or repo_root(), preset)
    print(f"budget: commit {prepare(screen.study)[:12]} in {screen.study.workspace}", flush=True)
    p = load_params(screen.study.workspace / "params.yaml")
    wanted = list(tasks or p.experiment.tasks)
    stray = [t for t in wanted if t not in p.experiment.tasks]
    if stray:
        raise ValueError(f"--tasks {stray}: not in conf/{screen.study.name}.yaml's tasks")
    screen.out.mkdir(parents=True, exist_ok=True)
    for steps in sorted(budgets):
        for task in wanted:
            if all(f.is_file() for f in screen.files(task, steps)):
                continue
            if any(pt.learns for pt in points(screen.out, task) if pt.steps < steps):
                print(f"budget: {task} learned below {steps} steps, not trained", flush=True)
                continue
            rc = _train_and_eval(screen, task, steps)
            if rc != 0:
                return rc
    return 0


HEADER = [
    "task",
    "train_gcact.steps",
    "ACT success % [95%]",
    "strict %",
    "paper ACT Const. %",
    "learns",
    "failures by the last reward stage reached",
    "train min",
    "steps/s",
    "the study's trainings of the task, h at this rate",
]


def trainings_per_task(root: Path, preset: str) -> int:
    """The low-level trainings of one task in the study's matrix (more seeds included)."""
    e = compose_profile(preset, root / "conf")["experiment"]
    more = e["more_seeds"]
    main = len(e["dists"]) * len(e["models"]) * len(e["train_seeds"])
    return main + len(more["dists"]) * len(more["models"]) * len(more["train_seeds"])


def screen_table(root: Path | None = None, preset: str = "image_table") -> Path:
    """studies/NAME_budget/README.md from the screen's files alone."""
    screen = Screen(root or repo_root(), preset)
    found, picks = points(screen.out), chosen(screen.out)
    if not found:
        raise ValueError(f"{screen.out}: no screened budget yet (hactvq budget run)")
    seeds = sorted({(pt.ev["seeds"][0], pt.ev["seeds"][-1]) for pt in found})
    n = trainings_per_task(screen.root, preset)
    rows = [pt.row(picks[pt.task] == pt.steps, n) for pt in found]
    machines = sorted({pt.train["machine"] for pt in found})
    commits = sorted({pt.train["commit"][:12] for pt in found})
    lines = [
        f"# Training budget screen of `{preset}`",
        "",
        f"ACT on each task's constant-speed demonstrations (training seed {SEED}), trained for "
        "each budget and rolled out on the tuning seeds "
        + ", ".join(f"{a}-{b}" for a, b in seeds)
        + " (50 rollouts each). Produced by `hactvq budget run` "
        f"(conf/{screen.study.name}.yaml; src/hactvq/budget_screen.py says the rule), at "
        f"commit {', '.join(commits)} on {'; '.join(machines)}; this page by "
        "`hactvq budget table`.",
        "",
        "A task's budget is the least one at which ACT reaches the paper's ACT at constant "
        "speed within rollout noise (the 95% Wilson interval of its 50 rollouts, one training "
        "seed, reaches Table I's number), else the one "
        "where ACT did best (the smaller on a tie). The study trains every model of a task "
        "for it:",
        "",
        "```yaml",
        "train_gcact:",
        f"  task_steps: {steps_line(picks)}",
        "```",
        "",
        f"(conf/{preset}.yaml may leave out a task whose pick equals its `train_gcact.steps`: "
        "a task absent from `task_steps` trains for `steps`, so `{}` there means every task at "
        "`steps`.)",
        "",
        *table(HEADER, rows),
        "",
        f"The last column is what the budget costs the study: its {n} low-level trainings of "
        "a task (every model and seed, conf/"
        f"{preset}.yaml) at ACT's measured rate, a lower bound (GC-ACT trains slower than "
        "ACT; encoding, TO training and rollouts come on top).",
        "",
    ]
    path = screen.out / "README.md"
    path.write_text("\n".join(lines))
    return path
