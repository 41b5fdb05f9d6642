"""A study spread over machines (issue 31): each dataset of a study, its `dvc repro --glob`
group, becomes one job of submitit (Slurm, or submitit's local executor), in a clone of its
own at the study's commit, resuming from a shared DVC remote and tracking into one MLflow
server. `hactvq study run NAME --executor submitit` drives it (`hactvq.study.run_study`).

A job (`DatasetJob`):

1. clones the study's commit into `executor.workdir/NAME/DATASET` (or updates the clone a
   retry on the same filesystem finds) and writes the study's params.yaml, byte for byte the
   driver's;
2. `dvc repro --pull --glob <the dataset's targets>`: DVC pulls the run cache from the remote,
   so every stage that finished anywhere before (an earlier attempt, another study, another
   machine) is checked out instead of run, and only what is missing runs;
3. `dvc push --run-cache`: what it made, and the run-cache entries that let a later attempt
   skip it; pushed after a failure too, so a retry resumes from the last finished stage;
4. returns its record: the dataset's dvc.lock entries, the machine, the commit, the wall time.

The driver (`SubmititEngine.run`) submits the datasets (a Slurm job array), waits for them as
they complete and gathers each one into the study's worktree (`gather`): the job's lock entries
are merged into `.studies/NAME/dvc.lock` and `dvc pull` brings their outputs, so the worktree
is what a local run leaves and `collect` copies it into `studies/NAME/` as today, with each
dataset's machine from its record (`.studies/NAME/.jobs/DATASET.json`).

What the engine does is left to it: queueing, job arrays and their parallelism, logs
(`executor.folder`), requeueing at the time limit or on preemption (`DatasetJob.checkpoint`,
`executor.max_requeues`). submitit has no retry of a job that failed; the driver resubmits it,
`executor.max_retries` times, and DVC's run cache makes the resubmission resume.

Why submitit rather than Ray: see docs/DESIGN.md ("Studies on a cluster").
"""

from __future__ import annotations

import hashlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_args

import submitit
import yaml
from pydantic import ValidationError

from hactvq import carryover
from hactvq.config import ConfigError, ExecutorConfig, format_validation_error
from hactvq.io import write_json
from hactvq.worktree import checkout, machine, stage_env

REMOTE = "hactvq"  # the DVC remote's name in each clone's and the worktree's config.local
STOP_WAIT_S = 60  # how long a preempted job lets `dvc repro` stop before killing it
POLL_S = 1.0  # how often a job looks at its `dvc` process (signals are handled in between)


class JobFailed(RuntimeError):
    """A dataset's job that failed: `dvc repro` or `dvc push` exited non-zero."""


# ---------------------------------------------------------------------------- settings


def check_kind(kind: str) -> str:
    """`--executor KIND`, refused up front (before a worktree is made) unless it is one of
    `executor.kind`'s values."""
    known = get_args(ExecutorConfig.model_fields["kind"].annotation)
    if kind not in known:
        raise ConfigError(
            f"executor.kind: {kind!r} is not an executor (known: {', '.join(known)}; Ray is not "
            "supported, see docs/DESIGN.md)"
        )
    return kind


def settings(raw: dict[str, Any], kind: str | None, source: str) -> ExecutorConfig:
    """The `executor` section of a params dict with `--executor` in place of its kind, and,
    for a kind other than local, the settings that every job needs."""
    section = {**raw.get("executor", {}), **({"kind": kind} if kind else {})}
    try:
        cfg = ExecutorConfig.model_validate(section)
    except ValidationError as e:
        raise ConfigError(f"{source}: executor.{format_validation_error(e)}") from e
    if cfg.kind != "local":
        for key, why in (
            ("dvc_remote", "a DVC remote every job reaches (a shared folder, s3://...)"),
            ("tracking_uri", "an `mlflow server` every job reaches (http://host:5000)"),
        ):
            if getattr(cfg, key) is None:
                raise ConfigError(f"{source}: executor.{key}: --executor {cfg.kind} needs {why}")
    return cfg


def absolute(value: str, root: Path) -> str:
    """A path relative to the repository made absolute; URLs, absolute paths and paths that
    start with a variable or ~ (expanded on the job's machine) as they are."""
    if "://" in value or value.startswith(("/", "$", "~")):
        return value
    return str(root / value)


# ---------------------------------------------------------------------------- one job


@dataclass(frozen=True)
class JobSpec:
    """All a dataset's job needs, pickled by submitit: nothing is read from the driver's
    disk at run time but the git repository it clones."""

    study: str
    dataset: str
    commit: str
    repo: str  # git URL or path
    params: str  # the study's params.yaml, as the driver composed it
    targets: tuple[str, ...]  # `dvc repro --glob` patterns
    workdir: str  # expanded on the job's machine
    dvc_remote: str
    tracking_uri: str | None
    keep_going: bool  # `dvc repro --keep-going`: what does not depend on a failure still runs

    @property
    def name(self) -> str:
        return f"{self.study}-{self.dataset}"

    def workspace(self) -> Path:
        base = Path(os.path.expanduser(os.path.expandvars(self.workdir)))
        return base / self.study / self.dataset


def params_digest(text: str) -> str:
    return hashlib.md5(text.encode()).hexdigest()


def _dvc() -> str:
    return str(Path(sys.executable).parent / "dvc")


def job_env(ws: Path, study: str, tracking_uri: str | None) -> dict[str, str]:
    """The stages' environment in a clone: `worktree.stage_env`'s, tagged with the study's name and
    tracking into the shared server."""
    env = stage_env(ws, ws)
    env["HACTVQ_STUDY"] = study
    if tracking_uri:
        env["MLFLOW_TRACKING_URI"] = tracking_uri
    return env


def set_remote(ws: Path, url: str, env: dict[str, str]) -> None:
    """`url` as the default DVC remote of `ws`, in its config.local (never committed)."""
    cmd = [_dvc(), "remote", "add", "--local", "--force", "--default", REMOTE, url]
    subprocess.run(cmd, cwd=ws, env=env, check=True, capture_output=True)


class DatasetJob(submitit.helpers.Checkpointable):
    """One dataset of a study, run in a clone; checkpointable: at the time limit or on
    preemption submitit calls `checkpoint`, which stops DVC, pushes what finished and has the
    same job requeued, to resume from the remote."""

    def __init__(self, spec: JobSpec) -> None:
        self.spec = spec
        self._proc: subprocess.Popen[bytes] | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {"spec": self.spec}  # a running process is not part of the pickled job

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.spec, self._proc = state["spec"], None

    def __call__(self) -> dict[str, Any]:
        spec, start = self.spec, time.time()
        ws = spec.workspace()
        ws.parent.mkdir(parents=True, exist_ok=True)
        checkout(ws, spec.commit, Path(spec.repo), clone_from=spec.repo)
        if not (ws / "params.yaml").is_file() or (ws / "params.yaml").read_text() != spec.params:
            (ws / "params.yaml").write_text(spec.params)
        env = job_env(ws, spec.study, spec.tracking_uri)
        set_remote(ws, spec.dvc_remote, env)
        print(f"{spec.name}: commit {spec.commit[:12]} in {ws} on {socket.gethostname()}")
        keep = ["--keep-going"] if spec.keep_going else []
        repro = self._run([_dvc(), "repro", "--pull", *keep, "--glob", *spec.targets], ws, env)
        push = self._run([_dvc(), "push", "--run-cache"], ws, env)
        if repro != 0:
            raise JobFailed(f"{spec.name}: dvc repro exited {repro} (pushed what finished)")
        if push != 0:
            raise JobFailed(f"{spec.name}: dvc push exited {push}")
        return self._record(ws, time.time() - start)

    def _run(self, cmd: list[str], ws: Path, env: dict[str, str]) -> int:
        """Run `cmd` in a session of its own, polling it: the signal submitit sends at the
        time limit is then handled between two polls (`checkpoint`), not inside a wait that
        holds the process's lock."""
        self._proc = subprocess.Popen(
            cmd, cwd=ws, env=env, stdin=subprocess.DEVNULL, start_new_session=True
        )
        try:
            while (rc := self._proc.poll()) is None:
                time.sleep(POLL_S)
            return rc
        finally:
            self._proc = None

    def _record(self, ws: Path, wall_s: float) -> dict[str, Any]:
        spec = self.spec
        env = submitit.JobEnvironment() if _in_job() else None
        return {
            "study": spec.study,
            "dataset": spec.dataset,
            "commit": spec.commit,
            "params_md5": params_digest(spec.params),
            "machine": machine(),
            "host": socket.gethostname(),
            "job_id": env.job_id if env else None,
            "started": round(time.time() - wall_s, 1),  # epoch seconds: overlaps show
            "wall_s": round(wall_s, 1),
            "stages": carryover.dataset_stages(carryover.read_lock(ws / "dvc.lock"), spec.dataset),
        }

    def checkpoint(self) -> submitit.helpers.DelayedSubmission:
        """Preempted or at the time limit: stop `dvc repro` (SIGINT: it stops the running
        stage and releases its lock), push what finished, and requeue this job."""
        proc = self._proc
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(STOP_WAIT_S)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        ws = self.spec.workspace()
        if (ws / ".dvc").is_dir():
            env = job_env(ws, self.spec.study, self.spec.tracking_uri)
            subprocess.run([_dvc(), "push", "--run-cache"], cwd=ws, env=env, check=False)
        print(f"{self.spec.name}: requeued; pushed what finished", flush=True)
        return super().checkpoint()


def _in_job() -> bool:
    try:
        return submitit.JobEnvironment().activated()
    except RuntimeError:
        return False


# ---------------------------------------------------------------------------- the driver


class SubmititEngine:
    """Submits `DatasetJob`s through submitit's AutoExecutor and waits for them."""

    def __init__(self, cfg: ExecutorConfig, root: Path) -> None:
        self.cfg = cfg
        self.executor = submitit.AutoExecutor(
            folder=absolute(cfg.folder, root),
            cluster=cfg.cluster,
            slurm_max_num_timeout=cfg.max_requeues,
            local_max_num_timeout=cfg.max_requeues,
        )
        self.executor.update_parameters(**self.parameters(cfg))

    @staticmethod
    def parameters(cfg: ExecutorConfig) -> dict[str, Any]:
        """AutoExecutor's parameters: the generic ones, read by every cluster, then Slurm's."""
        out: dict[str, Any] = {
            "name": "hactvq",
            "timeout_min": cfg.timeout_min,
            "cpus_per_task": cfg.cpus,
            "gpus_per_node": cfg.gpus,
            "mem_gb": cfg.mem_gb,
            "nodes": 1,
            "tasks_per_node": 1,
            "slurm_array_parallelism": cfg.parallel,
        }
        if cfg.partition:
            out["slurm_partition"] = cfg.partition
        if cfg.slurm_extra:
            out["slurm_additional_parameters"] = dict(cfg.slurm_extra)
        return out

    def submit(self, specs: list[JobSpec]) -> list[submitit.Job[Any]]:
        """One job per spec, as one Slurm array (its parallelism: `executor.parallel`)."""
        with self.executor.batch():
            jobs = [self.executor.submit(DatasetJob(s)) for s in specs]
        for spec, job in zip(specs, jobs, strict=True):
            print(f"{spec.name}: job {job.job_id}, logs in {job.paths.folder}", file=sys.stderr)
        return jobs

    def run(
        self, specs: list[JobSpec], on_done: Callable[[dict[str, Any]], None]
    ) -> dict[str, str]:
        """Run every spec to completion: `on_done(record)` as each job finishes, a failed one
        resubmitted up to `executor.max_retries` times. Returns {dataset: why} of the jobs
        that failed every try."""
        pending = dict(zip(self.submit(specs), ((s, 0) for s in specs), strict=True))
        failed: dict[str, str] = {}
        while pending:
            for job in self._completed(list(pending)):
                spec, tries = pending.pop(job)
                try:
                    record = job.result()
                except Exception as e:  # submitit's FailedJobError, UncompletedJobError
                    why = " ".join(str(e).split())[-300:]
                    if tries < self.cfg.max_retries:
                        print(f"{spec.name}: failed, resubmitted: {why}", file=sys.stderr)
                        (again,) = self.submit([spec])
                        pending[again] = (spec, tries + 1)
                    else:
                        failed[spec.dataset] = why
                    continue
                on_done(record)
        return failed

    def _completed(self, jobs: list[submitit.Job[Any]]) -> Iterator[submitit.Job[Any]]:
        """The jobs as they finish; in order on the debug cluster, whose jobs run in this
        process when their result is asked for."""
        if self.executor.cluster == "debug":
            return iter(jobs)
        return submitit.helpers.as_completed(jobs, poll_frequency=5)


def spec_for(
    study: Any,
    dataset: str,
    commit: str,
    cfg: ExecutorConfig,
    targets: list[str],
    keep_going: bool = False,
) -> JobSpec:
    """The job of `dataset` of `study` (a `hactvq.study.Study`) at `commit`."""
    root = study.root
    assert cfg.dvc_remote is not None  # `settings` refuses submitit without one
    return JobSpec(
        study=study.name,
        dataset=dataset,
        commit=commit,
        repo=cfg.repo or str(root),
        params=(study.workspace / "params.yaml").read_text(),
        targets=tuple(targets),
        workdir=absolute(cfg.workdir, root),
        dvc_remote=absolute(cfg.dvc_remote, root),
        tracking_uri=cfg.tracking_uri,
        keep_going=keep_going,
    )


def gather(ws: Path, record: dict[str, Any], env: dict[str, str]) -> None:
    """A finished job's dataset into the worktree `ws`: its lock entries in place of the
    dataset's, `dvc pull` of their outputs (by stage name: `dvc pull --glob` globs files), and
    its record (`record_path`), which `collect` reads the machine from."""
    lock = ws / "dvc.lock"
    doc = yaml.safe_load(lock.read_text()) if lock.is_file() else None
    doc = doc or {"schema": "2.0"}
    stages = doc.get("stages") or {}
    ours = {n: e for n, e in stages.items() if carryover.stage_dataset(n) != record["dataset"]}
    doc["stages"] = {**ours, **record["stages"]}
    lock.write_text(yaml.safe_dump(doc, sort_keys=False))
    cmd = [_dvc(), "pull", *sorted(record["stages"])]
    res = subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True)
    if res.returncode != 0:
        tail = " ".join((res.stderr or res.stdout).split())[-300:]
        raise JobFailed(f"{record['dataset']}: dvc pull of the job's outputs failed: {tail}")
    write_json(record_path(ws, record["dataset"]), record)


def record_path(ws: Path, dataset: str) -> Path:
    return ws / ".jobs" / f"{dataset}.json"
