"""A study's datasets as submitit jobs (hactvq.executors), on a pipeline of two shell stages.

The real submitit, git and DVC run here, on a tiny repository whose stages log each start, so
a test sees what ran: in process (submitit's debug cluster) for retries and a second machine,
and as processes (its local executor) for a job preempted halfway and two jobs at once
sharing the remote. The smoke study through the executors is tests/test_executors_e2e.py.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import submitit

from hactvq.cli import main
from hactvq.config import ConfigError, ExecutorConfig, load_raw
from hactvq.executors import DatasetJob, JobSpec, SubmititEngine, check_kind, gather, settings

from .conftest import REPO

STEP = """set -e
echo "$1-$2" >> "$HACTVQ_TEST_LOG"
mkdir -p out
if [ "$1" = first ]; then echo "$2" > "out/$2-first.txt"; exit 0; fi
if [ -n "$HACTVQ_TEST_FAIL_ONCE" ] && [ ! -f "$HACTVQ_TEST_FAIL_ONCE" ]; then
  touch "$HACTVQ_TEST_FAIL_ONCE"; exit 1
fi
while [ -n "$HACTVQ_TEST_GATE" ] && [ -f "$HACTVQ_TEST_GATE" ]; do sleep 0.2; done
cat "out/$2-first.txt" > "out/$2-second.txt"
"""
DVC_YAML = """stages:
  first:
    foreach: [t-a, t-b]
    do:
      cmd: sh step.sh first ${item}
      deps:
        - step.sh
      outs:
        - out/${item}-first.txt
  second:
    foreach: [t-a, t-b]
    do:
      cmd: sh step.sh second ${item}
      deps:
        - step.sh
        - out/${item}-first.txt
      outs:
        - out/${item}-second.txt
"""


def _git(args: list[str], cwd: Path) -> str:
    return subprocess.run(
        ["git", *args], cwd=cwd, check=True, capture_output=True, text=True
    ).stdout


@pytest.fixture
def mini(tmp_path, monkeypatch) -> dict[str, Path]:
    """A git + DVC repository of two datasets (t-a, t-b: named `<task>-<dist>`) of two stages
    each, its commit, a DVC remote folder and the log every stage start appends to."""
    repo = tmp_path / "repo"
    repo.mkdir()
    (repo / "step.sh").write_text(STEP)
    (repo / "dvc.yaml").write_text(DVC_YAML)
    _git(["init", "-q"], repo)
    _git(["config", "user.name", "t"], repo)
    _git(["config", "user.email", "t@t.invalid"], repo)
    dvc = str(Path(sys.executable).parent / "dvc")
    subprocess.run([dvc, "init", "-q"], cwd=repo, check=True)
    subprocess.run([dvc, "config", "core.analytics", "false"], cwd=repo, check=True)
    _git(["add", "-A"], repo)
    _git(["commit", "-qm", "mini"], repo)
    log = tmp_path / "log.txt"
    log.touch()
    monkeypatch.setenv("HACTVQ_TEST_LOG", str(log))
    monkeypatch.delenv("HACTVQ_TEST_GATE", raising=False)
    monkeypatch.delenv("HACTVQ_TEST_FAIL_ONCE", raising=False)
    # the debug cluster opens pdb on a job's exception (its purpose, by hand); not here
    monkeypatch.setattr("pdb.post_mortem", lambda *args: None)
    # submitit's local jobs unpickle this module's classes: make `tests` importable there
    path = os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))
    monkeypatch.setenv("PYTHONPATH", path)
    return {
        "repo": repo,
        "commit": Path(_git(["rev-parse", "HEAD"], repo).strip()),
        "remote": tmp_path / "remote",
        "log": log,
        "tmp": tmp_path,
    }


def _spec(mini, dataset: str, workdir: str = "jobs") -> JobSpec:
    return JobSpec(
        study="mini",
        dataset=dataset,
        commit=str(mini["commit"]),
        repo=str(mini["repo"]),
        params="x: 1\n",
        targets=(f"*@{dataset}",),
        workdir=str(mini["tmp"] / workdir),
        dvc_remote=str(mini["remote"]),
        tracking_uri=None,
        keep_going=False,
    )


def _cfg(mini, cluster: str, **changes) -> ExecutorConfig:
    raw = load_raw(REPO / "params.yaml")["executor"]
    raw |= {
        "kind": "submitit",
        "cluster": cluster,
        "folder": str(mini["tmp"] / "submitit"),
        "dvc_remote": str(mini["remote"]),
        "tracking_uri": "http://127.0.0.1:1",
        "timeout_min": 10,
    }
    return ExecutorConfig.model_validate(raw | changes)


def _log(mini) -> list[str]:
    return mini["log"].read_text().split()


def _run(mini, cfg, specs) -> tuple[list[dict], dict[str, str]]:
    done: list[dict] = []
    failed = SubmititEngine(cfg, mini["repo"]).run(specs, done.append)
    return done, failed


def test_a_job_runs_its_dataset_and_another_machine_restores_it_from_the_remote(mini) -> None:
    cfg = _cfg(mini, "debug")
    (record,), failed = _run(mini, cfg, [_spec(mini, "t-a")])
    assert not failed and _log(mini) == ["first-t-a", "second-t-a"]
    assert sorted(record["stages"]) == ["first@t-a", "second@t-a"]
    assert record["commit"] == str(mini["commit"]) and record["machine"]
    ws = mini["tmp"] / "jobs" / "mini" / "t-a"
    assert (ws / "params.yaml").read_text() == "x: 1\n"
    assert (mini["remote"] / "runs").is_dir()  # the run cache went to the remote

    # A clone elsewhere (another node's scratch) checks both stages out of the remote.
    (again,), _ = _run(mini, cfg, [_spec(mini, "t-a", workdir="elsewhere")])
    assert _log(mini) == ["first-t-a", "second-t-a"]  # nothing ran again
    assert again["stages"] == record["stages"]
    assert (mini["tmp"] / "elsewhere/mini/t-a/out/t-a-second.txt").read_text() == "t-a\n"

    # The driver's side: the job's lock entries and outputs into a worktree of its own.
    driver = mini["tmp"] / "driver"
    _git(["clone", "-q", str(mini["repo"]), str(driver)], mini["tmp"])
    from hactvq.executors import job_env, set_remote

    env = job_env(driver, "mini", None)
    set_remote(driver, str(mini["remote"]), env)
    gather(driver, record, env)
    assert (driver / "out" / "t-a-second.txt").read_text() == "t-a\n"
    assert json.loads((driver / ".jobs" / "t-a.json").read_text())["stages"] == record["stages"]
    assert "second@t-a" in (driver / "dvc.lock").read_text()


def test_a_failed_job_is_resubmitted_and_resumes_after_its_last_finished_stage(
    mini, monkeypatch
) -> None:
    monkeypatch.setenv("HACTVQ_TEST_FAIL_ONCE", str(mini["tmp"] / "failed-once"))
    (record,), failed = _run(mini, _cfg(mini, "debug", max_retries=1), [_spec(mini, "t-a")])
    assert not failed
    assert _log(mini) == ["first-t-a", "second-t-a", "second-t-a"]  # `first` ran once
    assert sorted(record["stages"]) == ["first@t-a", "second@t-a"]


def test_a_job_that_fails_every_try_is_reported(mini, monkeypatch) -> None:
    monkeypatch.setenv("HACTVQ_TEST_FAIL_ONCE", str(mini["tmp"] / "failed-once"))
    done, failed = _run(mini, _cfg(mini, "debug", max_retries=0), [_spec(mini, "t-a")])
    assert done == [] and list(failed) == ["t-a"] and "dvc repro exited" in failed["t-a"]


def _wait_for(predicate, what: str, timeout: float = 240) -> None:
    end = time.time() + timeout
    while not predicate():
        if time.time() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.5)


def test_a_preempted_job_resumes_while_another_shares_the_remote(mini, monkeypatch) -> None:
    """Two datasets at once on submitit's local executor; one of them gets the signal of
    Slurm's time limit halfway (USR2, as the controller sends it), is requeued by submitit
    and resumes after its finished stage; the remote's objects are whole."""
    gate = mini["tmp"] / "gate"
    gate.touch()
    monkeypatch.setenv("HACTVQ_TEST_GATE", str(gate))
    engine = SubmititEngine(_cfg(mini, "local"), mini["repo"])
    job_a, job_b = engine.submit([_spec(mini, "t-a"), _spec(mini, "t-b")])
    _wait_for(lambda: {"second-t-a", "second-t-b"} <= set(_log(mini)), "both second stages")
    (task,) = psutil.Process(int(job_a.job_id)).children()  # the controller's task
    task.send_signal(signal.SIGUSR2)
    _wait_for(lambda: _log(mini).count("second-t-a") == 2, "the requeued job's second stage")
    gate.unlink()
    record_a, record_b = job_a.result(), job_b.result()
    log = _log(mini)
    assert sorted(log) == ["first-t-a", "first-t-b", "second-t-a", "second-t-a", "second-t-b"], log
    assert sorted(record_a["stages"]) == ["first@t-a", "second@t-a"]
    assert sorted(record_b["stages"]) == ["first@t-b", "second@t-b"]
    assert "requeued" in Path(job_a.paths.stdout).read_text()
    objects = [p for p in (mini["remote"] / "files" / "md5").rglob("*") if p.is_file()]
    assert len(objects) >= 2
    for obj in objects:
        name = obj.parent.name + obj.name
        assert hashlib.md5(obj.read_bytes()).hexdigest() == name, obj


def test_the_resources_reach_sbatch(monkeypatch, tmp_path) -> None:
    """The sbatch script submitit writes from `executor.*` (no Slurm here: its detection is
    patched; nothing is submitted)."""
    from submitit.slurm.slurm import SlurmExecutor

    monkeypatch.setattr(SlurmExecutor, "affinity", classmethod(lambda cls: 2))
    raw = load_raw(REPO / "params.yaml")["executor"]
    cfg = ExecutorConfig.model_validate(
        raw
        | {"cpus": 4, "gpus": 1, "mem_gb": 16.0, "timeout_min": 90, "partition": "gpu"}
        | {"slurm_extra": {"qos": "high"}, "parallel": 3}
    )
    ex = submitit.AutoExecutor(folder=tmp_path, cluster="slurm")
    ex.update_parameters(**SubmititEngine.parameters(cfg))
    text = ex._executor._make_submission_file_text("cmd", "uid")  # type: ignore[attr-defined]
    for line in (
        "--cpus-per-task=4",
        "--gpus-per-node=1",
        "--mem=16GB",
        "--time=90",
        "--partition=gpu",
        "--qos=high",
    ):
        assert f"#SBATCH {line}" in text, (line, text)
    assert ex._executor.parameters["array_parallelism"] == 3  # type: ignore[attr-defined]


def test_bad_executor_settings_name_the_field(capsys) -> None:
    raw = load_raw(REPO / "params.yaml")
    assert settings(raw, None, "p").kind == "local"
    with pytest.raises(ConfigError, match=r"executor\.dvc_remote: --executor submitit needs"):
        settings(raw, "submitit", "p")
    bad = {**raw, "executor": {**raw["executor"], "cpus": 0}}
    with pytest.raises(ConfigError, match=r"^p: executor\.cpus: "):
        settings(bad, None, "p")
    with pytest.raises(ConfigError, match=r"executor\.kind: 'ray'"):
        check_kind("ray")
    assert main(["study", "run", "smoke", "--executor", "ray"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "executor.kind" in err[0], err


def test_a_job_pickles_without_its_process(mini) -> None:
    import pickle

    job = DatasetJob(_spec(mini, "t-a"))
    job._proc = subprocess.Popen(["true"])
    job._proc.wait()
    back = pickle.loads(pickle.dumps(job))
    assert back.spec == job.spec and back._proc is None


def test_the_driver_submits_each_unfinished_dataset_with_the_jobs_environment(
    tmp_path, monkeypatch
) -> None:
    """`hactvq study run NAME --executor submitit` past its preparation: one spec per dataset
    of the study's matrix, the remote set in the worktree with the jobs' environment (the
    shared tracking server, the study's tag), a landed job gathered, then the report alone."""
    from hactvq import executors, study
    from hactvq.config import load_params

    st = study.Study("smoke", tmp_path)
    st.workspace.mkdir(parents=True)
    (st.workspace / "params.yaml").write_text((REPO / "params.yaml").read_text())
    datasets = study.datasets(load_params(st.workspace / "params.yaml"))
    cfg = ExecutorConfig.model_validate(
        load_raw(REPO / "params.yaml")["executor"]
        | {"kind": "submitit", "dvc_remote": "remote", "tracking_uri": "http://mlflow:5000"}
    )
    seen: dict[str, object] = {}

    class Engine:
        def __init__(self, cfg, root) -> None:
            seen["root"] = root

        def run(self, specs, on_done):
            seen["specs"] = specs
            on_done({"dataset": specs[0].dataset, "host": "node1"})
            return {}

    monkeypatch.setattr(executors, "SubmititEngine", Engine)
    monkeypatch.setattr(
        executors, "set_remote", lambda ws, url, env: seen.update(remote=(url, env))
    )
    monkeypatch.setattr(executors, "gather", lambda ws, record, env: seen.update(gathered=record))
    monkeypatch.setattr(study, "_uncollected", lambda s, d: False)
    monkeypatch.setattr(
        study, "reproduce", lambda s, targets, **kw: seen.update(repro=targets) or 0
    )
    monkeypatch.setattr(study, "_collected", lambda s, rc: rc)
    assert study._run_jobs(st, "c" * 40, cfg, {}, keep_going=False) == 0
    assert [s.dataset for s in seen["specs"]] == datasets
    assert all(
        s.commit == "c" * 40 and s.dvc_remote == str(tmp_path / "remote") for s in seen["specs"]
    )
    url, env = seen["remote"]
    assert url == str(tmp_path / "remote")
    assert env["MLFLOW_TRACKING_URI"] == "http://mlflow:5000" and env["HACTVQ_STUDY"] == "smoke"
    assert seen["gathered"]["dataset"] == datasets[0] and seen["repro"] == ["report"]
