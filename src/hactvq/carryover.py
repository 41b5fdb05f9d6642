"""Carrying a study's committed cells over to a machine that lacks their DVC cache.

A study's worktree and DVC's cache make it resumable on the machine that ran it. A study that
outlives its machine (the `table` study takes longer on 2 cores than a session lasts) would
start over on the next one: its models are in the old machine's cache, not in git. What git
does hold is `studies/NAME/`: each finished dataset's eval JSON, metrics and figures, and the
`dvc.lock` entries of the stages that made them.

The unit carried is one training: a model the dataset trains (`<dataset>-<model>-<seed>`, the
matrix item of its stages) with every evaluation of it. A session of a few hours does not
always finish a dataset (one with three training seeds trains eight models), so a study commits
and carries what it finished training by training; a whole dataset is all of its trainings. A
training is carried over, instead of rerun, when all of these hold:

* `studies/NAME/` holds every evaluation of it that the matrix asks for, and its `dvc.lock`
  holds the stages that wrote them (so DVC, not a hand edit, produced them);
* this worktree's own `dvc.lock` does not hold them (it did not run them here);
* nothing those stages, and the dataset's own stages upstream of them, read has changed since
  the commit that ran them: the params values their lock entries recorded equal today's, the
  library files they declare as deps are the same in git at that commit and now, and
  `dvc.yaml`'s stage definitions are the same (but for how DVC keeps an output: cached or not,
  a metric or plot).

Training is seeded and deterministic on one machine (the e2e test checks that a forced rerun
gives byte-identical models and eval JSON), so a carried cell is the number a rerun there would
give; on another CPU the last bits of floating point differ and a rerun is another draw of the
same cell (docs/DESIGN.md, "Studies"). The
carried files are copied into the worktree's `reports/`, so that `collect` and the report see
the whole matrix; `study.json` names, for each training and each finished dataset, the commit
and machine that produced it. The demonstrations of a dataset come back byte for byte on
another machine, so the trainings of a dataset that ran there use the same data.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path
from typing import Any

import yaml

# What the stages write: the deps under these roots are outputs of upstream stages, whose own
# lock entries are checked in turn; every other dep is a file of the repository's code.
OUTPUT_ROOTS = ("data/", "models/", "reports/")
REPORT_STAGE = "report"  # reads the whole matrix: rerun by whoever finishes the study


def stage_dataset(stage: str) -> str | None:
    """The dataset (`<task>-<dist>`) of a stage's matrix item: `train_gcact@transfer_cube-
    uniform-act-0` -> `transfer_cube-uniform`; None for a stage without one (`report`)."""
    _, _, item = stage.partition("@")
    parts = item.split("-")
    return "-".join(parts[:2]) if len(parts) >= 2 else None


def stage_training(stage: str) -> str | None:
    """The training (`<dataset>-<model>-<seed>`) of a stage's matrix item: `evaluate_argmax@
    transfer_cube-uniform-hact_vq-0` -> `transfer_cube-uniform-hact_vq-0`; None for a stage of
    the dataset itself (generate_demos, label_time) or of none (report)."""
    _, _, item = stage.partition("@")
    return item if len(item.split("-")) == 4 else None


def training_stages(
    lock: dict[str, dict[str, Any]], dataset: str, training: str
) -> dict[str, dict[str, Any]]:
    """The lock entries that a training's cells come from: its own stages and its dataset's
    (the demonstrations and their time labels)."""
    return {
        name: entry
        for name, entry in dataset_stages(lock, dataset).items()
        if stage_training(name) in (None, training)
    }


def owns(name: str, dataset: str) -> bool:
    """Whether a file under reports/ is one of `dataset`'s: `<dataset>.json`,
    `<dataset>-<run>.json`, `speeds-<dataset>.png`, `tsne-<dataset>.png`."""
    stem = _stem(name)
    return stem == dataset or stem.startswith(f"{dataset}-")


def read_lock(path: Path) -> dict[str, dict[str, Any]]:
    """The `stages` of a dvc.lock; {} when there is none."""
    if not path.is_file():
        return {}
    return (yaml.safe_load(path.read_text()) or {}).get("stages") or {}


def dataset_stages(lock: dict[str, dict[str, Any]], dataset: str) -> dict[str, dict[str, Any]]:
    return {name: entry for name, entry in lock.items() if stage_dataset(name) == dataset}


def _lookup(params: dict[str, Any], dotted: str) -> Any:
    node: Any = params
    for key in dotted.split("."):
        if not isinstance(node, dict) or key not in node:
            return KeyError  # a sentinel no recorded value equals
        node = node[key]
    return node


def _git(args: list[str], root: Path) -> subprocess.CompletedProcess:
    return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True)


def _stage_definitions(root: Path, rev: str) -> dict[str, Any] | None:
    res = _git(["show", f"{rev}:dvc.yaml"], root)
    if res.returncode != 0:
        return None
    stages = dict((yaml.safe_load(res.stdout) or {}).get("stages") or {})
    stages.pop(REPORT_STAGE, None)
    return {name: _without_cache_flags(stage) for name, stage in stages.items()}


OUTPUT_KINDS = ("outs", "metrics", "plots")  # what a dvc.yaml stage writes, by how DVC keeps it


def declared_outs(stage: dict[str, Any]) -> list[str]:
    """The paths a dvc.yaml stage definition declares as outputs, of every kind, in order (an
    entry is a path, or {path: flags})."""
    return [
        next(iter(entry)) if isinstance(entry, dict) else entry
        for kind in OUTPUT_KINDS
        for entry in stage.get(kind, [])
    ]


def _without_cache_flags(stage: dict[str, Any]) -> dict[str, Any]:
    """A stage definition with its outputs as bare paths: whether DVC caches an output (or
    declares it a metric or plot) changes where the file is kept, not what the stage writes."""
    rest = {key: value for key, value in stage.items() if key not in OUTPUT_KINDS}
    return rest | {"outs": sorted(declared_outs(stage))}


def stale(
    root: Path, commit: str, stages: dict[str, dict[str, Any]], params: dict[str, Any]
) -> str | None:
    """Why the lock entries `stages`, recorded at `commit`, would not come out the same from
    the code at HEAD and `params` (a params.yaml as a dict); None when they would."""
    if _git(["cat-file", "-e", f"{commit}^{{commit}}"], root).returncode != 0:
        return f"commit {commit[:12]} is not in this repository"
    for name, entry in stages.items():
        for values in (entry.get("params") or {}).values():
            for key, value in values.items():
                if _lookup(params, key) != value:
                    return f"{name}: param {key} is no longer {value!r}"
    code = sorted(
        {
            dep["path"]
            for entry in stages.values()
            for dep in entry.get("deps", [])
            if not dep["path"].startswith(OUTPUT_ROOTS)
        }
    )
    changed = _git(["diff", "--name-only", commit, "HEAD", "--", *code], root)
    if changed.returncode != 0 or changed.stdout.strip():
        files = changed.stdout.split() or [changed.stderr.strip()]
        return f"code changed since {commit[:12]}: {', '.join(files[:3])}"
    if _stage_definitions(root, commit) != _stage_definitions(root, "HEAD"):
        return f"dvc.yaml's stages changed since {commit[:12]}"
    return None


def _stem(name: str) -> str:
    return re.sub(r"^(speeds|tsne)-", "", name.rsplit(".", 1)[0])


def carry(src_reports: Path, dst_reports: Path, dataset: str, stems: set[str] | None = None) -> int:
    """Copy `dataset`'s files from one reports/ folder to another, or with `stems` only those
    of its own (`<dataset>.json`, `speeds-<dataset>.png`) and of these stems (a training's run
    and eval cells); how many."""
    keep = None if stems is None else stems | {dataset}
    n = 0
    for path in sorted(p for p in src_reports.rglob("*") if p.is_file()):
        if owns(path.name, dataset) if keep is None else _stem(path.name) in keep:
            out = dst_reports / path.relative_to(src_reports)
            out.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, out)
            n += 1
    return n
