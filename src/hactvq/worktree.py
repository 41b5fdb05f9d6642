"""A study's git worktree or clone and the environment its stages run in, shared by
`hactvq.study` (a worktree on this machine) and `hactvq.executors` (a clone on a job's
machine). Below both, so neither imports the other's internals."""

from __future__ import annotations

import os
import platform
import re
import shutil
import subprocess
import sys
from pathlib import Path


def git(args: list[str], cwd: Path) -> str:
    res = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True)
    if res.returncode != 0:
        raise ValueError(f"git {' '.join(args)}: {res.stderr.strip().splitlines()[-1:]}")
    return res.stdout


def stage_env(root: Path, ws: Path | None = None) -> dict[str, str]:
    """The stages' environment: this venv's tools first on PATH (dvc.yaml calls `python`), the
    worktree's own package first on PYTHONPATH (an editable install would import the main
    checkout's code, not the commit the study runs and its dvc.lock hashes), and the main
    repository's MLflow store, so a study's runs sit beside every other run, tagged with it."""
    bindir = str(Path(sys.executable).parent)
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ.get('PATH', '')}"}
    if ws is not None:
        inherited = os.environ.get("PYTHONPATH")
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ws / "src"), inherited]))
        env["HACTVQ_STUDY"] = ws.name  # MLflow tag `hactvq.study`: the UI filters one study
    env.setdefault("MLFLOW_TRACKING_URI", f"sqlite:///{root / 'mlflow.db'}")
    env.setdefault("MUJOCO_GL", "egl")
    return env


def checkout(ws: Path, commit: str, root: Path, clone_from: str | None = None) -> None:
    """The worktree at `commit`, holding only the study's own outputs under KEPT: a git
    worktree of `root`, or with `clone_from` (a URL or path) a clone of it, an executor's job
    on another machine (`hactvq.executors`).

    git tracks the main profile's reports/ and dvc.lock: in the worktree they would pass for
    the study's (a cell not rerun yet would show the main profile's numbers). So git's copies
    are deleted, and the study's own are set aside while git updates the code. Outputs git
    ignores (data/, models/) stay where they are."""
    aside = {name: ws / f".{name}.study" for name in ("reports", "dvc.lock")}
    if (ws / ".git").exists():
        for name, tmp in aside.items():
            if (ws / name).exists():
                shutil.rmtree(tmp, ignore_errors=True)
                (ws / name).rename(tmp)
        if (
            clone_from
            and subprocess.run(["git", "cat-file", "-e", f"{commit}^{{commit}}"], cwd=ws).returncode
        ):
            git(["fetch", "--quiet", "origin"], ws)  # a newer commit than the clone's
        git(["checkout", "--quiet", "--force", "--detach", commit], ws)
    elif clone_from:
        ws.parent.mkdir(parents=True, exist_ok=True)
        git(["clone", "--quiet", "--no-checkout", clone_from, str(ws)], ws.parent)
        git(["checkout", "--quiet", "--force", "--detach", commit], ws)
    else:
        ws.parent.mkdir(parents=True, exist_ok=True)
        git(["worktree", "add", "--quiet", "--force", "--detach", str(ws), commit], root)
    # written by DVC before the top-level .gitignore covered models and stores
    for stray in [*ws.glob("models/*/.gitignore"), *ws.glob("data/*/.gitignore")]:
        stray.unlink()
    for name, tmp in aside.items():
        path = ws / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
        if tmp.exists():
            tmp.rename(path)


def machine(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """This machine's CPU model (with its family and model numbers where the OS gives them: a
    virtual machine names only "AMD EPYC" for CPU generations that differ in speed and in the
    last bits of floating point) and core count, and the OS."""
    text = cpuinfo.read_text() if cpuinfo.is_file() else ""
    models = re.findall(r"model name\s*:\s*(.+)", text)
    cpu = models[0].strip() if models else (platform.processor() or platform.machine())
    family = re.search(r"cpu family\s*:\s*(\d+)", text)
    model = re.search(r"^model\s*:\s*(\d+)", text, re.MULTILINE)
    if family and model:
        cpu += f" (family {family[1]}, model {model[1]})"
    return f"{cpu}, {os.cpu_count()} cores, {platform.system()} {platform.machine()}"
