"""End to end (issue 31): the smoke study of two datasets through `hactvq study run` with each
executor, in throw-away copies of the repository: the local executor, and submitit's local
executor with a local-folder DVC remote and a local `mlflow server` (sqlite backend).

Minutes of training and rollouts on 2 cores, so skipped unless HACTVQ_EXECUTOR_E2E=1 (and
marked slow): `HACTVQ_EXECUTOR_E2E=1 pytest -m slow tests/test_executors_e2e.py`. Light tests
of the same machinery on a two-stage pipeline: tests/test_executors.py.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import sqlite3
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import psutil
import pytest

from hactvq.tracking import find_runs

from .pipeline_utils import copy_repo, dvc, env, ran_stages, run

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        os.environ.get("HACTVQ_EXECUTOR_E2E") != "1",
        reason="HACTVQ_EXECUTOR_E2E=1 runs the smoke study through each executor (minutes)",
    ),
]

NAME = "study_exec"
DATASETS = ["transfer_cube-normal", "transfer_cube-uniform"]


def _preset(remote: Path | None = None, tracking: str | None = None) -> str:
    executor = (
        f"executor:\n  cluster: local\n  dvc_remote: {remote}\n  tracking_uri: {tracking}\n"
        "  cpus: 1\n  timeout_min: 120\n  max_retries: 1\n"
        if remote
        else ""
    )
    return f"defaults:\n  - smoke\n  - _self_\nexperiment:\n  dists: [uniform, normal]\n{executor}"


def _repo(dst: Path, preset: str) -> Path:
    repo = copy_repo(dst)
    (repo / "conf" / f"{NAME}.yaml").write_text(preset)
    run(["git", "add", "-A"], repo)
    run(["git", "commit", "-qm", "an executor study"], repo)
    return repo


def _hactvq() -> str:
    return str(Path(sys.executable).parent / "hactvq")


def _evals(repo: Path) -> dict[str, bytes]:
    out = repo / "studies" / NAME / "reports" / "eval"
    return {p.name: p.read_bytes() for p in sorted(out.glob("*.json"))}


@pytest.fixture(scope="module")
def mlflow_server(tmp_path_factory):
    """`mlflow server` with a sqlite backend and an artifact root, on a free port."""
    base = tmp_path_factory.mktemp("mlflow")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    db = base / "mlflow.db"
    cmd = [
        str(Path(sys.executable).parent / "mlflow"),
        "server",
        "--backend-store-uri",
        f"sqlite:///{db}",
        "--default-artifact-root",
        str(base / "artifacts"),
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--workers",
        "1",
    ]
    proc = subprocess.Popen(cmd, env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    uri = f"http://127.0.0.1:{port}"
    for _ in range(120):
        try:
            urllib.request.urlopen(f"{uri}/health", timeout=2)
            break
        except OSError:
            time.sleep(1)
    else:
        proc.kill()
        raise AssertionError("mlflow server did not start")
    yield uri, db
    proc.terminate()
    proc.wait(30)


@pytest.fixture(scope="module")
def local_study(tmp_path_factory) -> Path:
    """The study run by the local executor (today's `hactvq study run`)."""
    repo = _repo(tmp_path_factory.mktemp("local") / "repo", _preset())
    run([_hactvq(), "study", "run", NAME], repo)
    return repo


def _remote_objects_whole(remote: Path) -> int:
    objects = [p for p in (remote / "files" / "md5").rglob("*") if p.is_file()]
    for obj in objects:
        if obj.suffix == ".dir":
            continue  # a directory's listing, named by the md5 of its JSON
        name = obj.parent.name + obj.name
        assert hashlib.md5(obj.read_bytes()).hexdigest() == name, obj
    return len(objects)


def test_submitit_gives_the_local_executors_eval_json_byte_for_byte(
    local_study, mlflow_server, tmp_path
) -> None:
    uri, db = mlflow_server
    remote = tmp_path / "dvc-remote"
    repo = _repo(tmp_path / "repo", _preset(remote, uri))
    res = run([_hactvq(), "study", "run", NAME, "--executor", "submitit"], repo)
    assert _evals(repo) == _evals(local_study) and len(_evals(repo)) == 6

    record = json.loads((repo / "studies" / NAME / "study.json").read_text())
    assert record["complete"] and sorted(record["datasets"]) == DATASETS
    jobs = [
        json.loads((repo / ".studies" / NAME / ".jobs" / f"{d}.json").read_text()) for d in DATASETS
    ]
    for job in jobs:
        assert record["datasets"][job["dataset"]]["machine"] == job["machine"]
    # The two datasets ran at once, on the one remote and the one tracking database.
    (s1, e1), (s2, e2) = [(j["started"], j["started"] + j["wall_s"]) for j in jobs]
    assert max(s1, s2) < min(e1, e2), jobs
    assert _remote_objects_whole(remote) > 10
    ws = repo / ".studies" / NAME
    cloud = dvc(["status", "--cloud"], ws).stdout.lower()  # DVC 3: "cache and remote ... in sync"
    assert "in sync" in cloud or "up to date" in cloud, cloud
    with sqlite3.connect(db) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    runs = find_runs("hactvq", f"tags.`hactvq.study` = '{NAME}'", uri=uri)
    local = find_runs("hactvq", "", uri=f"sqlite:///{local_study / 'mlflow.db'}")
    assert sorted(r.data.tags["dvc.stage"] for r in runs) == sorted(
        r.data.tags["dvc.stage"] for r in local
    )
    assert {r.info.status for r in runs} == {"FINISHED"}

    # A rerun submits nothing: both datasets are finished at this commit.
    again = run([_hactvq(), "study", "run", NAME, "--executor", "submitit"], repo)
    assert again.stderr.count("finished at this commit, skipped") == 2, again.stderr
    assert "job " not in again.stderr and ran_stages(again.stdout) == []
    assert _evals(repo) == _evals(local_study)
    assert res.returncode == 0


def _job_trees() -> list[psutil.Process]:
    """submitit's local controllers (`submitit.local._local`) of this test's jobs."""
    return [
        p
        for p in psutil.process_iter(["cmdline"])
        if "submitit.local._local" in " ".join(p.info["cmdline"] or [])
    ]


def test_a_job_killed_halfway_is_resubmitted_and_resumes(
    local_study, mlflow_server, tmp_path
) -> None:
    """Every process of a job killed (a node lost) once its first training finished: the
    driver resubmits it, the stages that finished are not run again, and the study's eval
    JSON are the local executor's."""
    uri, _ = mlflow_server
    repo = _repo(tmp_path / "repo", _preset(tmp_path / "dvc-remote", uri))
    driver = subprocess.Popen(
        [_hactvq(), "study", "run", NAME, "--executor", "submitit"],
        cwd=repo,
        env=env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    clone = repo / ".studies" / "_jobs" / NAME / DATASETS[1]
    end = time.time() + 1800
    while "train_gcact@" not in _text(clone / "dvc.lock"):
        assert time.time() < end and driver.poll() is None, "no training finished"
        time.sleep(2)
    trees = [[c, *c.children(recursive=True)] for c in _job_trees()]
    victims = next(t for t in trees if any(_cwd(q) == clone for q in t))
    assert victims, "found no process of the job"
    for p in victims:
        p.kill()
    _, err = driver.communicate(timeout=3600)
    assert driver.returncode == 0, err
    assert f"{NAME}-{DATASETS[1]}: failed, resubmitted" in err
    logs = "".join(p.read_text() for p in (repo / ".studies" / "_submitit").glob("*_log.out"))
    assert logs.count(f"Running stage 'generate_demos@{DATASETS[1]}'") == 1, logs[-3000:]
    assert _evals(repo) == _evals(local_study)


def _cwd(p: psutil.Process) -> Path | None:
    try:
        return Path(p.cwd())
    except psutil.Error:
        return None


def _text(path: Path) -> str:
    return path.read_text() if path.is_file() else ""
