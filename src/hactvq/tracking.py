"""Experiment tracking: the only module that imports mlflow.

One MLflow run per DVC stage, tagged with the DVC stage name, the DVC experiment name and the
git commit, in a SQLite database at the repository root (`mlflow.db`; MLflow 3 refuses the
file store). `MLFLOW_TRACKING_URI` switches to a shared server. The run id goes into the
stage's runtime record (`reports/runtime/`, committed beside the outputs), not into the outputs
themselves, which must be the same bytes on every rerun.

With tracking disabled (`tracking.enabled: false`, or `HACTVQ_TRACKING=0`) a `Tracker` keeps the
same interface and records nothing, so library code never branches on it.

Tracking faults are handled by when they happen:

- At the start of a stage (server unreachable, database locked or read-only) `stage_run` raises
  a one-line `TrackingError` naming the store and the problem, before the stage body runs: the
  stage fails with exit status 2 having written nothing, so nothing is lost and the user learns
  at once, not after an hour of training whose run was never recorded. Short probes find an
  unreachable server or a locked database within seconds, where mlflow alone would retry for
  minutes or wait 20 s a statement.
- During a stage (a logging call or closing the run fails, e.g. the server went down
  mid-training) the `Tracker` prints one warning line and stops logging for the rest of the
  stage, which goes on and writes its outputs: a finished training is never lost to a
  logging fault. The outputs are what DVC caches; the run is a record of them.
- After the stage (killed with SIGKILL, which no handler sees) its run stays RUNNING: the next
  run of the same stage closes it as KILLED when it opens its own (`close_stale_runs`), so a
  stage's runs show one RUNNING at most, the one alive.
"""

from __future__ import annotations

import functools
import logging
import os
import signal
import socket
import sqlite3
import sys
import threading
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any, Concatenate, ParamSpec
from urllib.parse import urlsplit, urlunsplit

from hactvq.config import flatten
from hactvq.io import file_digest, one_line, pid_alive
from hactvq.provenance import git_commit

# MLflow caps a param value at 6000 characters and a batch at 100 params.
_MAX_PARAM_CHARS = 6000
_PARAM_BATCH = 100

HINT = "HACTVQ_TRACKING=0 runs without tracking"

# mlflow's HTTP client retries 7 times with exponential backoff and waits 120 s per request:
# ~4 min before a dead server surfaces. These bound one failing request to ~5 s (refused) or
# ~50 s (silent), unless the user set them.
_HTTP_ENV_DEFAULTS = {"MLFLOW_HTTP_REQUEST_MAX_RETRIES": "2", "MLFLOW_HTTP_REQUEST_TIMEOUT": "15"}
_PROBE_TIMEOUT_S = 5.0
# mlflow waits 20 s per statement on a locked SQLite database (its busy_timeout), several times
# at the start of a run; asking for the write lock first fails in this long instead.
_LOCK_PROBE_TIMEOUT_S = 3.0
_MAX_REASON_CHARS = 300
# MLflow 3's UI opens an experiment without this tag on its GenAI (traces) page; this one on
# its training runs table.
_KIND_TAG, _KIND_TRAINING = "mlflow.experimentKind", "custom_model_development"

# What sqlite's terse messages mean for the user.
_SQLITE_GLOSS = {
    "database is locked": "another process holds a lock on it",
    "readonly database": "the file or its folder is read-only",
    "unable to open database file": "the file or its folder cannot be opened",
}


class TrackingError(ValueError):
    """The tracking store cannot be used at the start of a stage; the message is one line."""


def repo_root() -> Path:
    """The repository the pipeline runs in; DVC sets DVC_ROOT, even for queued experiments."""
    return Path(os.environ.get("DVC_ROOT", ".")).resolve()


def tracking_uri() -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{repo_root() / 'mlflow.db'}"


def describe_store(uri: str) -> str:
    """`tracking database <path>` or `tracking server <uri>`, with any password masked."""
    if uri.startswith("sqlite:"):
        return f"tracking database {uri.removeprefix('sqlite:///')}"
    parts = urlsplit(uri)
    if parts.password:
        host = parts.netloc.rsplit("@", 1)[1]
        uri = urlunsplit(parts._replace(netloc=f"{parts.username}:***@{host}"))
    return f"tracking server {uri}"


P = ParamSpec("P")


def _guarded(
    method: Callable[Concatenate[Tracker, P], None],
) -> Callable[Concatenate[Tracker, P], None]:
    """A logging call: a no-op once the tracker is off; a failure warns once and turns it off."""

    @functools.wraps(method)
    def call(self: Tracker, *args: P.args, **kwargs: P.kwargs) -> None:
        if not self.enabled:
            return
        try:
            method(self, *args, **kwargs)
        except Exception as e:  # store, network or file: none is worth a finished stage
            self._stop(method.__name__, e)

    return call


class Tracker:
    """What a stage logs through. A disabled tracker (`run_id is None`) drops everything.

    A logging call that fails mid-stage prints one warning line and turns the tracker off
    (`fault` says why); the stage goes on and `run_id` still names the partial run. The failing
    call costs what mlflow waits: up to 20 s on a locked database, ~5-50 s on a dead server.
    """

    def __init__(
        self, mlflow_module: Any | None = None, run_id: str | None = None, store: str = ""
    ) -> None:
        self._mlflow = mlflow_module
        self.run_id = run_id
        self.store = store
        self.fault: str | None = None

    @property
    def enabled(self) -> bool:
        return self._mlflow is not None and self.fault is None

    @_guarded
    def log_params(self, params: Mapping[str, Any]) -> None:
        _log_params(self._mlflow, params)

    @_guarded
    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        clean = {k: float(v) for k, v in metrics.items() if _is_number(v)}
        self._mlflow.log_metrics(clean, step=step)

    @_guarded
    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        self._mlflow.log_artifact(str(path), artifact_path=artifact_path)

    @_guarded
    def log_dict(self, obj: Any, artifact_file: str) -> None:
        self._mlflow.log_dict(obj, artifact_file)

    @_guarded
    def log_figure(self, figure: Any, artifact_file: str) -> None:
        self._mlflow.log_figure(figure, artifact_file)

    @_guarded
    def set_tags(self, tags: Mapping[str, str]) -> None:
        self._mlflow.set_tags(dict(tags))

    def end(self, status: str = "FINISHED") -> None:
        """Close the run. Tried even after a fault, quietly then: a passing fault (a lock held
        for a while) must not leave the run RUNNING forever, and mlflow drops its local active
        run before it contacts the store, so a failed close still leaves the process clean."""
        if self._mlflow is None:
            return
        try:
            self._mlflow.end_run(status)
        except Exception as e:
            if self.fault is None:
                self._stop("end_run", e)

    def _stop(self, action: str, error: BaseException) -> None:
        self.fault = f"{action} to {self.store} failed: {_reason(error)}"
        print(
            f"warning: {self.fault}; tracking is off for the rest of this stage, "
            "which still writes its outputs",
            file=sys.stderr,
            flush=True,
        )


def _log_params(mlflow: Any, params: Mapping[str, Any]) -> None:
    flat = {k: str(v)[:_MAX_PARAM_CHARS] for k, v in flatten(dict(params)).items()}
    items = list(flat.items())
    for i in range(0, len(items), _PARAM_BATCH):
        mlflow.log_params(dict(items[i : i + _PARAM_BATCH]))


def _is_number(v: Any) -> bool:
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return True


def tracking_disabled_by_env() -> bool:
    return os.environ.get("HACTVQ_TRACKING", "1").lower() in ("0", "false", "off", "no")


@contextmanager
def stage_run(
    stage: str,
    experiment: str,
    params: Mapping[str, Any],
    enabled: bool,
    tags: Mapping[str, str] | None = None,
) -> Iterator[Tracker]:
    """Open one MLflow run for one stage; yields a `Tracker` (a no-op one when disabled).

    Raises `TrackingError` before yielding when the store cannot be used; closes the run as
    FAILED when the stage raises.
    """
    if not enabled or tracking_disabled_by_env():
        yield Tracker()
        return
    tracker = _open_run(stage, experiment, params, tags or {})
    status = "FINISHED"
    try:
        with _sigterm_raises():
            yield tracker
    except (KeyboardInterrupt, SystemExit):  # Ctrl-C, or killed: DVC's and make's SIGTERM
        status = "KILLED"
        raise
    except BaseException:
        status = "FAILED"
        raise
    finally:
        tracker.end(status)


@contextmanager
def _sigterm_raises() -> Iterator[None]:
    """SIGTERM raises SystemExit(143) inside the block, so a killed stage closes its run as
    KILLED: by default the process dies at once and the run stays RUNNING in the UI forever."""
    if threading.current_thread() is not threading.main_thread():
        yield  # signal handlers can only be set from the main thread
        return

    def _raise(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, _raise)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _open_run(
    stage: str, experiment: str, params: Mapping[str, Any], tags: Mapping[str, str]
) -> Tracker:
    uri = tracking_uri()
    store = describe_store(uri)
    if urlsplit(uri).scheme in ("http", "https"):
        for name, value in _HTTP_ENV_DEFAULTS.items():
            os.environ.setdefault(name, value)
        _probe_server(uri, store)
    elif uri.startswith("sqlite:"):
        _probe_database(uri, store)

    import mlflow

    _quiet_reraised_db_errors()
    run = None
    try:
        mlflow.set_tracking_uri(uri)
        _ensure_experiment(mlflow, experiment)
        all_tags = _run_tags(stage, tags)
        close_stale_runs(experiment, all_tags["dvc.stage"])
        run = mlflow.start_run(run_name=run_title(all_tags), tags=all_tags)
        _log_params(mlflow, params)
    except Exception as e:
        if run is not None:
            with suppress(Exception):  # the error below already says what is wrong
                mlflow.end_run("FAILED")
        raise _start_error(store, e) from e
    return Tracker(mlflow, run.info.run_id, store)


def _start_error(store: str, error: BaseException) -> TrackingError:
    return TrackingError(f"cannot open the MLflow run in {store}: {_reason(error)}; {HINT}")


def _run_tags(stage: str, tags: Mapping[str, str]) -> dict[str, str]:
    return {
        "dvc.stage": os.environ.get("DVC_STAGE", stage),
        "dvc.exp": os.environ.get("DVC_EXP_NAME", ""),
        "dvc.baseline_rev": os.environ.get("DVC_EXP_BASELINE_REV", ""),
        "git.commit": git_commit(repo_root()) or "unknown",
        "hactvq.stage": stage,
        # the study whose worktree runs the stage (set by `hactvq study run`), else empty
        "hactvq.study": os.environ.get("HACTVQ_STUDY", ""),
        # who runs it: what tells a dead stage's RUNNING run from a live one (close_stale_runs)
        _HOST_TAG: socket.gethostname(),
        _PID_TAG: str(os.getpid()),
        **tags,
    }


_HOST_TAG, _PID_TAG = "hactvq.host", "hactvq.pid"


def close_stale_runs(experiment: str, dvc_stage: str) -> list[str]:
    """Mark KILLED the RUNNING runs of `dvc_stage` whose process is gone (SIGKILL leaves no
    chance to close them); returns their ids. A run is gone when it was started on this host by
    a pid no longer alive, or carries no pid (started before the tag existed); a run of another
    host may be alive there and is left alone."""
    from mlflow.tracking import MlflowClient

    where = f"tags.`dvc.stage` = '{dvc_stage}' and attributes.status = 'RUNNING'"
    host, closed = socket.gethostname(), []
    for r in find_runs(experiment, where):
        tags = r.data.tags
        pid = tags.get(_PID_TAG)
        if pid is not None and (tags.get(_HOST_TAG) != host or pid_alive(int(pid))):
            continue
        MlflowClient().set_terminated(r.info.run_id, "KILLED")
        closed.append(r.info.run_id)
    return closed


def run_title(tags: Mapping[str, str]) -> str:
    """The run's name in `mlflow ui`, what differs first: `hact_vq · transfer_cube · uniform ·
    s0 · evaluate` (the variant, task, dist, training seed, then the stage).

    The DVC stage name (`evaluate@transfer_cube-uniform-hact_vq-0`, tag `dvc.stage`) leads
    with the stage, so the UI's run column, cut after ~25 characters, showed only that. The
    stage is the DVC one without its `_more_seeds` / `_argmax` / `_paper_rule` group suffix
    (the variant says which codes; the seed says which)."""
    kind = tags.get("dvc.stage", "").split("@", 1)[0] or tags.get("hactvq.stage", "")
    kind = kind.removesuffix("_more_seeds").removesuffix("_argmax").removesuffix("_paper_rule")
    what = tags.get("hactvq.variant") or tags.get("hactvq.model")
    seed = tags.get("hactvq.train_seed")
    parts = [
        what,
        tags.get("hactvq.task"),
        tags.get("hactvq.dist"),
        None if seed is None else f"s{seed}",
        kind,
    ]
    return " · ".join(p for p in parts if p)


def _probe_server(uri: str, store: str) -> None:
    """Raise a `TrackingError` within ~10 s when nothing answers HTTP at `uri`.

    Any HTTP answer passes (an auth proxy's 401 too); mlflow judges the rest. The request runs
    in a daemon thread because no socket timeout covers a hanging DNS lookup.
    """
    import requests

    failure: list[requests.RequestException] = []

    def probe() -> None:
        try:
            requests.get(f"{uri.rstrip('/')}/health", timeout=_PROBE_TIMEOUT_S)
        except requests.exceptions.SSLError:
            pass  # TLS settings (MLFLOW_TRACKING_INSECURE_TLS, ...) are for mlflow to apply
        except (requests.ConnectionError, requests.Timeout) as e:
            failure.append(e)

    thread = threading.Thread(target=probe, name="hactvq-tracking-probe", daemon=True)
    thread.start()
    thread.join(2 * _PROBE_TIMEOUT_S)
    if thread.is_alive():
        reason = f"no answer within {2 * _PROBE_TIMEOUT_S:g} s"
    elif failure and isinstance(failure[0], requests.Timeout):
        reason = f"no answer within {_PROBE_TIMEOUT_S:g} s"
    elif failure:
        reason = _reason(failure[0])
    else:
        return
    raise TrackingError(f"{store} is unreachable: {reason}; {HINT}")


def _probe_database(uri: str, store: str) -> None:
    """Raise a `TrackingError` within seconds when another process holds the database locked."""
    from sqlalchemy.engine import make_url

    url = make_url(uri)
    database = url.database or ""
    as_uri = str(url.query.get("uri", "")).lower() in ("true", "1")
    if not as_uri and not Path(database).is_file():
        return  # a new database (mlflow creates it) or an in-memory one: nobody holds it
    try:
        conn = sqlite3.connect(
            database, timeout=_LOCK_PROBE_TIMEOUT_S, uri=as_uri, isolation_level=None
        )
        try:
            conn.execute("BEGIN IMMEDIATE")  # waits for, or fails on, another writer's lock
            conn.execute("ROLLBACK")
        finally:
            conn.close()
    except sqlite3.Error as e:
        raise _start_error(store, e) from e


def _reason(error: BaseException) -> str:
    """One line for the user: the deepest OS or sqlite error behind `error`, else `error`."""
    cause = error
    for e in _chain(error):
        if isinstance(e, (OSError, sqlite3.Error)):
            cause = e
    text = one_line(cause) or type(cause).__name__
    text = text if len(text) <= _MAX_REASON_CHARS else text[: _MAX_REASON_CHARS - 3] + "..."
    gloss = next((g for needle, g in _SQLITE_GLOSS.items() if needle in text), None)
    return f"{text} ({gloss})" if gloss else text


def _chain(error: BaseException) -> Iterator[BaseException]:
    """`error` and the exceptions behind it, outermost first."""
    seen: set[int] = set()
    e: BaseException | None = error
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        yield e
        e = e.__cause__ or (None if e.__suppress_context__ else e.__context__)


class _DropReraisedDbErrors(logging.Filter):
    """mlflow logs a traceback for each SQL error that it then raises, which we report."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("SQLAlchemy database error")


def _quiet_reraised_db_errors() -> None:
    log = logging.getLogger("mlflow.store.db.utils")
    if not any(isinstance(f, _DropReraisedDbErrors) for f in log.filters):
        log.addFilter(_DropReraisedDbErrors())


def artifact_location(uri: str) -> str | None:
    """Where a new experiment of the store `uri` keeps its artifacts: `mlartifacts/` beside a
    SQLite database, the server's own artifact root (None) for a tracking server.

    Beside the database, not under the repository that runs the stage: an implicitly created
    experiment puts artifacts under the cwd, which for `dvc exp run` is a temporary directory
    that DVC deletes, and a study's stages run in a worktree (`.studies/NAME/`) that writes to
    the main repository's database and is removed when the study is done."""
    if not uri.startswith("sqlite:"):
        return None
    return (Path(uri.removeprefix("sqlite:///")).resolve().parent / "mlartifacts").as_uri()


def _ensure_experiment(mlflow: Any, name: str) -> None:
    if mlflow.get_experiment_by_name(name) is None:
        try:
            mlflow.create_experiment(
                name,
                artifact_location=artifact_location(mlflow.get_tracking_uri()),
                tags={_KIND_TAG: _KIND_TRAINING},
            )
        except mlflow.exceptions.MlflowException:
            if mlflow.get_experiment_by_name(name) is None:  # not a lost creation race
                raise
    exp = mlflow.set_experiment(name)
    if _KIND_TAG not in exp.tags:  # an experiment made before the tag existed
        mlflow.set_experiment_tag(_KIND_TAG, _KIND_TRAINING)


# What a training run's model is known by (StageContext.finish_training sets them): the md5 of
# its JSON config (dvc.lock's hash of it), its sha256 (the model's identity, which names its
# weights' sha256: models/pretrained.py's model_sha256), and a high level's low model (its
# codes' source).
MD5_TAG, SHA256_TAG, LOW_TAG = "hactvq.model_md5", "hactvq.model_sha256", "hactvq.low_model_sha256"


def model_tags(config: str | Path, low_model_sha256: str | None = None) -> dict[str, str]:
    """The tags that tell which model a training run logged, by its JSON `config`
    (`download_model` selects by them)."""
    tags = {MD5_TAG: file_digest(config, "md5"), SHA256_TAG: file_digest(config)}
    return tags | ({LOW_TAG: low_model_sha256} if low_model_sha256 else {})


def download_model(
    experiment: str,
    run: Mapping[str, Any],
    dst: str | Path,
    uri: str | None = None,
    lock: str | Path | None = "dvc.lock",
) -> Path:
    """A trained policy from MLflow, no retraining: the `model/` artifacts (safetensors, JSON,
    policy.json) of one model's training runs, both levels, into `dst`, ready for
    `hactvq.load_policy(dst)`. `run`: {"task", "dist", "model", "train_seed"}.

    Which runs: the low level whose config has the md5 that `lock` (the pipeline's dvc.lock)
    records for `models/<run>/gcact.json`, else, with no lock or no entry, the newest
    finished one; the high level is the newest finished train_to run trained on that low
    level's codes (and, if `lock` records `high.json`, with its md5). So the folder holds the
    model the pipeline holds, its two levels trained on one another.

    Raises ValueError (one line) when the store has no such finished training."""
    import mlflow

    from hactvq.paths import Paths
    from hactvq.registry import MODELS

    paths = Paths(run["task"], run["dist"], run["model"], train_seed=int(run["train_seed"]))
    held = _locked_md5(Path(lock), [paths.gcact_config, paths.high_config]) if lock else {}
    cell = " and ".join(
        f"tags.`hactvq.{k}` = '{run[k]}'" for k in ("task", "dist", "model", "train_seed")
    )
    found = find_runs(experiment, f"{cell} and attributes.status = 'FINISHED'", uri)
    store = describe_store(uri or tracking_uri())
    where = f"of {dict(run)} in experiment {experiment!r} of {store}"
    chosen = [_pick(found, "train_gcact", {MD5_TAG: held.get(paths.gcact_config)}, where)]
    if MODELS[str(run["model"])].high is not None:
        low_sha = chosen[0].data.tags.get(SHA256_TAG)
        if low_sha is None:
            raise ValueError(
                f"the train_gcact run {chosen[0].info.run_id} {where} records no "
                f"model sha256 ({SHA256_TAG}): rerun train_gcact"
            )
        want = {LOW_TAG: low_sha, MD5_TAG: held.get(paths.high_config)}
        chosen.append(_pick(found, "train_to", want, where))
    dst = Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    for r in chosen:  # each into dst/model/, then moved up
        mlflow.artifacts.download_artifacts(
            run_id=r.info.run_id, artifact_path="model", dst_path=str(dst)
        )
    for f in sorted((dst / "model").iterdir()):
        f.replace(dst / f.name)
    (dst / "model").rmdir()
    return dst


def _pick(found: list[Any], stage: str, want: Mapping[str, str | None], where: str) -> Any:
    """The newest run of `stage` in `found` whose tags hold every value of `want` (None: any)."""
    for r in found:  # newest first
        name = r.data.tags.get("dvc.stage", "").split("@", 1)[0].removesuffix("_more_seeds")
        if name == stage and all(v is None or r.data.tags.get(k) == v for k, v in want.items()):
            return r
    wanted = ", ".join(f"{k} {v}" for k, v in want.items() if v is not None)
    raise ValueError(f"no finished {stage} run {where}" + (f" with {wanted}" if wanted else ""))


def _locked_md5(lock: Path, files: list[Path]) -> dict[Path, str]:
    """{file: md5} of the `files` that the DVC lock file `lock` records as outputs."""
    if not lock.is_file():
        return {}
    import yaml

    stages = (yaml.safe_load(lock.read_text()) or {}).get("stages", {})
    wanted = {f.as_posix(): f for f in files}
    return {
        wanted[o["path"]]: o["md5"]
        for s in stages.values()
        for o in s.get("outs", [])
        if o.get("path") in wanted and "md5" in o
    }


def find_runs(experiment: str, filter_string: str = "", uri: str | None = None) -> list[Any]:
    """Runs of an experiment, newest first (for reports and tests); `uri` overrides the store."""
    import mlflow

    mlflow.set_tracking_uri(uri or tracking_uri())
    exp = mlflow.get_experiment_by_name(experiment)
    if exp is None:
        return []
    return mlflow.search_runs(
        experiment_ids=[exp.experiment_id],
        filter_string=filter_string,
        order_by=["attributes.start_time DESC"],
        output_format="list",
    )
