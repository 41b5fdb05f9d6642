"""Helpers to run the DVC pipeline in a throw-away copy of this repository."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from hactvq.config import compose_profile, dumps_params

from .conftest import REPO


def copy_repo(dst: Path) -> Path:
    """Copy the tracked and untracked-but-not-ignored files (what a fresh clone would hold)."""
    files = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    for rel in files:
        src = REPO / rel
        if src.is_file() and not rel.startswith(("data/", "models/", "reports/")):
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    for lock in ("dvc.lock",):
        (dst / lock).unlink(missing_ok=True)
    run(["git", "init", "-q"], dst)
    # CI has no global git identity; `dvc exp run` commits too, so give the copy its own.
    run(["git", "config", "user.name", "hactvq tests"], dst)
    run(["git", "config", "user.email", "tests@hactvq.invalid"], dst)
    run(["git", "add", "-A"], dst)
    run(["git", "commit", "-qm", "copy"], dst)
    return dst


def env() -> dict[str, str]:
    """The environment of a stage run in a copy: the venv first on PATH, and no
    MLFLOW_TRACKING_URI (mlflow.set_tracking_uri exports it in-process, so an earlier test's
    store would leak into the copy's stages, which must use the copy's own mlflow.db)."""
    bindir = str(Path(sys.executable).parent)
    inherited = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    return {
        **inherited,
        "PATH": f"{bindir}{os.pathsep}{os.environ['PATH']}",
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
    }


def run(cmd: list[str], cwd: Path, check: bool = True) -> subprocess.CompletedProcess:
    res = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=env())
    if check and res.returncode != 0:
        raise AssertionError(f"{cmd} failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
    return res


def dvc(args: list[str], cwd: Path, check: bool = True) -> subprocess.CompletedProcess:
    return run([str(Path(sys.executable).parent / "dvc"), *args], cwd, check)


def write_profile(dst: Path, profile: str, overrides: dict | None = None) -> dict:
    raw = compose_profile(profile, dst / "conf")
    for dotted, value in (overrides or {}).items():
        node = raw
        *parents, leaf = dotted.split(".")
        for p in parents:
            node = node[p]
        node[leaf] = value
    (dst / "params.yaml").write_text(dumps_params(raw))
    return yaml.safe_load((dst / "params.yaml").read_text())


# The sweep cell the stage-level tests run: one HACT-Vq training of the smoke profile.
CELL = {"task": "transfer_cube", "dist": "uniform", "model": "hact_vq", "train_seed": 0}


def cell_argv(keys: tuple[str, ...] = tuple(CELL)) -> list[str]:
    """`CELL`'s `keys` as the stages and `hactvq eval` take them: `--task transfer_cube ...`."""
    return [a for k in keys for a in (f"--{k.replace('_', '-')}", str(CELL[k]))]


# Every stage group of dvc.yaml: a whole-DAG run must have run each.
STAGE_GROUPS = (
    "generate_demos",
    "label_time",
    "train_gcact",
    "encode_codes",
    "train_to",
    "evaluate",
    "evaluate_argmax",
    "report",
)


def assert_every_group_ran(stages: list[str]) -> None:
    """`stages` (from `ran_stages`) hold at least one stage of every group of dvc.yaml."""
    for group in STAGE_GROUPS:
        assert any(s.split("@")[0] == group for s in stages), (group, stages)


def ran_stages(output: str) -> list[str]:
    """Stage names from `dvc repro` output lines "Running stage 'x':"."""
    return sorted(
        line.split("'")[1] for line in output.splitlines() if line.startswith("Running stage")
    )
