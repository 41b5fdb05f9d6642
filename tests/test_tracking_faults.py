"""Tracking faults: at the start of a stage they fail it fast in one line; during it they warn once.

Each start fault is timed: mlflow alone retries a dead server for ~4 minutes.
"""

from __future__ import annotations

import os
import shutil
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from hactvq import tracking
from hactvq.config import dumps_params
from hactvq.tracking import HINT, TrackingError

from .conftest import REPO

START_BOUND_S = 15.0  # the promise is ~10 s; the slack is for a loaded 2-core machine
HTTP_ENV = ("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "MLFLOW_HTTP_REQUEST_TIMEOUT")


def clean_env(**extra: str) -> dict[str, str]:
    """This process's environment without tracking, DVC or hactvq settings, plus `extra`."""
    keep = {k: v for k, v in os.environ.items() if not k.startswith(("MLFLOW_", "HACTVQ_", "DVC_"))}
    return {**keep, "PYTHONPATH": str(REPO / "src"), **extra}


@pytest.fixture(scope="session")
def template_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An initialised mlflow.db with experiment `faults`, made by another process.

    Each test opens a copy under a new path, so this process opens it afresh as a stage
    process does (mlflow keeps one store per URI, with its connections open).
    """
    root = tmp_path_factory.mktemp("template")
    code = "from hactvq import tracking\nwith tracking.stage_run('s', 'faults', {}, True): pass"
    subprocess.run(
        [sys.executable, "-c", code],
        env=clean_env(DVC_ROOT=str(root)),
        check=True,
        capture_output=True,
    )
    return root / "mlflow.db"


@pytest.fixture
def store_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The default store (`DVC_ROOT/mlflow.db`) in `tmp_path`; no tracking settings."""
    monkeypatch.setenv("DVC_ROOT", str(tmp_path))
    for name in ("HACTVQ_TRACKING", "DVC_STAGE", "DVC_EXP_NAME", "MLFLOW_TRACKING_URI"):
        monkeypatch.delenv(name, raising=False)
    for name in HTTP_ENV:  # set then delete, so that the defaults stage_run sets are undone
        monkeypatch.setenv(name, "")
        monkeypatch.delenv(name)
    return tmp_path


@pytest.fixture
def db(store_env: Path, template_db: Path) -> Path:
    path = store_env / "mlflow.db"
    shutil.copy(template_db, path)
    return path


def start_fault(monkeypatch: pytest.MonkeyPatch, uri: str | None = None) -> tuple[str, float]:
    """The message and seconds of the `TrackingError` that opening a run raises."""
    if uri is not None:
        monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    t0 = time.perf_counter()
    with (
        pytest.raises(TrackingError) as err,
        tracking.stage_run("s", "faults", {"a": 1}, enabled=True),
    ):
        pytest.fail("the stage body ran although tracking could not start")
    return str(err.value), time.perf_counter() - t0


@contextmanager
def locked(path: Path) -> Iterator[None]:
    """Another connection holds `path` in `BEGIN EXCLUSIVE` (no reads, no writes)."""
    holder = sqlite3.connect(path, isolation_level=None)
    holder.execute("BEGIN EXCLUSIVE")
    try:
        yield
    finally:
        holder.close()


@pytest.fixture
def silent_server() -> Iterator[str]:
    """A TCP port that accepts connections and never answers (a hung or firewalled server)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen(8)
        yield f"http://127.0.0.1:{sock.getsockname()[1]}"


# --------------------------------------------------------------------------- at the start


def test_refusing_server_fails_fast_in_one_line(
    store_env: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    msg, seconds = start_fault(monkeypatch, "http://127.0.0.1:9")
    assert msg == (
        f"tracking server http://127.0.0.1:9 is unreachable: [Errno 111] Connection refused; {HINT}"
    )
    assert seconds < START_BOUND_S


def test_unknown_host_fails_fast_in_one_line(
    store_env: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    msg, seconds = start_fault(monkeypatch, "http://nohost.invalid:5000")
    # The resolver's words vary ("Name or service not known", "Temporary failure in ...").
    assert msg.startswith("tracking server http://nohost.invalid:5000 is unreachable: [Errno ")
    assert msg.endswith(f"; {HINT}") and "\n" not in msg
    assert seconds < START_BOUND_S


def test_silent_server_fails_within_the_probe_timeout(
    store_env: Path, monkeypatch: pytest.MonkeyPatch, silent_server: str
) -> None:
    msg, seconds = start_fault(monkeypatch, silent_server)
    assert msg == f"tracking server {silent_server} is unreachable: no answer within 5 s; {HINT}"
    assert seconds < START_BOUND_S


def test_http_bounds_keep_the_users_settings(
    store_env: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MLFLOW_HTTP_REQUEST_TIMEOUT", "60")
    start_fault(monkeypatch, "http://127.0.0.1:9")
    assert os.environ["MLFLOW_HTTP_REQUEST_TIMEOUT"] == "60"
    assert os.environ["MLFLOW_HTTP_REQUEST_MAX_RETRIES"] == "2"


def test_password_in_the_uri_is_masked(store_env: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    msg, _ = start_fault(monkeypatch, "http://me:secret@127.0.0.1:9")
    assert "secret" not in msg
    assert msg.startswith("tracking server http://me:***@127.0.0.1:9 is unreachable: ")


LOCKED = "database is locked (another process holds a lock on it)"
READ_ONLY = "attempt to write a readonly database (the file or its folder is read-only)"


def test_locked_database_fails_in_one_line(db: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with locked(db):
        msg, seconds = start_fault(monkeypatch)  # the default store, DVC_ROOT/mlflow.db
    assert msg == f"cannot open the MLflow run in tracking database {db}: {LOCKED}; {HINT}"
    assert seconds < 6  # the lock probe waits 3 s, where mlflow would wait 20 s a statement


@pytest.fixture
def read_only_db(db: Path) -> Iterator[Path]:
    """An mlflow.db that the OS refuses to write, even to root (immutable) when run as root."""
    if os.geteuid() != 0:
        db.chmod(0o444)
        yield db
        return
    res = subprocess.run(["chattr", "+i", str(db)], capture_output=True, text=True)
    if res.returncode != 0:  # root ignores permission bits: the immutable flag is the way
        pytest.skip(f"running as root and `chattr +i` fails here: {res.stderr.strip()}")
    try:
        yield db
    finally:
        subprocess.run(["chattr", "-i", str(db)], check=True)


def test_read_only_database_file_fails_in_one_line(
    read_only_db: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    msg, seconds = start_fault(monkeypatch)
    assert msg == (
        f"cannot open the MLflow run in tracking database {read_only_db}: {READ_ONLY}; {HINT}"
    )
    assert seconds < START_BOUND_S


def test_database_opened_read_only_fails_in_one_line(
    db: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    target = f"file:{db}?mode=ro&uri=true"
    # MLflow makes a folder of the URI's path relative to the working directory: keep it in tmp
    monkeypatch.chdir(db.parent)
    msg, seconds = start_fault(monkeypatch, f"sqlite:///{target}")
    assert msg == f"cannot open the MLflow run in tracking database {target}: {READ_ONLY}; {HINT}"
    assert seconds < START_BOUND_S


# --------------------------------------------------------------------------- during a stage


class Boom(RuntimeError):
    pass


def fails(calls: list[str], name: str, message: str) -> Callable[..., None]:
    """A stand-in for an mlflow function that records its call and raises `Boom(message)`."""

    def call(*args: object, **kwargs: object) -> None:
        calls.append(name)
        raise Boom(message)

    return call


def warning(action: str, db: Path, reason: str) -> str:
    return (
        f"warning: {action} to tracking database {db} failed: {reason}; tracking is off "
        "for the rest of this stage, which still writes its outputs"
    )


def test_a_failing_logging_call_warns_once_and_turns_tracking_off(
    db: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import mlflow

    calls: list[str] = []
    with tracking.stage_run("s", "faults", {"a": 1}, enabled=True) as t:
        for name in ("log_metrics", "log_dict", "log_artifact"):
            monkeypatch.setattr(mlflow, name, fails(calls, name, "server went away"))
        t.log_metrics({"loss": 1.0}, step=0)
        t.log_metrics({"loss": 0.5}, step=1)
        t.log_dict({"a": 1}, "a.json")
        t.log_artifact(db)
        assert not t.enabled and t.run_id is not None
    assert calls == ["log_metrics"]  # after the first failure nothing reaches mlflow
    assert capsys.readouterr().err.splitlines() == [warning("log_metrics", db, "server went away")]
    runs = tracking.find_runs("faults", filter_string=f"attributes.run_id = '{t.run_id}'")
    assert [r.info.status for r in runs] == ["FINISHED"]  # the run is still closed


def test_a_failing_end_run_warns_once(
    db: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import mlflow

    calls: list[str] = []
    real_end_run = mlflow.end_run

    def end_run_then_fail(status: str = "FINISHED") -> None:
        real_end_run(status)
        fails(calls, "end_run", "connection reset")()

    with tracking.stage_run("s", "faults", {"a": 1}, enabled=True) as t:
        monkeypatch.setattr(mlflow, "end_run", end_run_then_fail)
    assert capsys.readouterr().err.splitlines() == [warning("end_run", db, "connection reset")]
    assert t.fault is not None and mlflow.active_run() is None


def test_a_stage_error_still_closes_the_run_as_failed(db: Path) -> None:
    with (
        pytest.raises(KeyError),
        tracking.stage_run("s", "faults", {"a": 1}, enabled=True) as t,
    ):
        raise KeyError("the stage's own bug")
    runs = tracking.find_runs("faults", filter_string=f"attributes.run_id = '{t.run_id}'")
    assert [r.info.status for r in runs] == ["FAILED"]


# --------------------------------------------------------------------------- through run_stage

STAGE = """
import os, sqlite3, sys
from pathlib import Path
from hactvq.stage import run_stage

def body(ctx):
    holder = None
    if os.environ.get("LOCK_MID_STAGE"):  # another process takes the database mid-training
        holder = sqlite3.connect("mlflow.db", isolation_level=None)
        holder.execute("BEGIN EXCLUSIVE")
    ctx.tracker.log_metrics({"loss": 1.0}, step=0)
    if holder is not None:
        holder.close()
    ctx.tracker.log_metrics({"loss": 0.5}, step=1)
    Path("out.txt").write_text("written")
    return {"ok": 1}

sys.exit(run_stage("probe", body, argv=["--params", "params.yaml"]))
"""


@pytest.fixture
def stage_dir(tmp_path: Path, params_raw: dict, template_db: Path) -> Path:
    params_raw["tracking"]["enabled"] = True
    params_raw["experiment"]["name"] = "faults"
    (tmp_path / "params.yaml").write_text(dumps_params(params_raw))
    (tmp_path / "stage.py").write_text(STAGE)
    shutil.copy(template_db, tmp_path / "mlflow.db")
    return tmp_path


def run_probe_stage(cwd: Path, **env: str) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "stage.py"],
        cwd=cwd,
        capture_output=True,
        text=True,
        env=clean_env(DVC_ROOT=str(cwd), **env),
        timeout=120,
    )
    return res, time.perf_counter() - t0


def test_stage_with_an_unreachable_server_exits_2_in_one_line(stage_dir: Path) -> None:
    res, seconds = run_probe_stage(stage_dir, MLFLOW_TRACKING_URI="http://127.0.0.1:9")
    assert res.returncode == 2, res.stderr
    assert res.stderr.splitlines() == [
        "error probe: tracking server http://127.0.0.1:9 is unreachable: "
        f"[Errno 111] Connection refused; {HINT}"
    ]
    assert not (stage_dir / "out.txt").exists()  # the body never ran
    assert seconds < START_BOUND_S


def test_stage_with_a_locked_database_exits_2_in_one_line(stage_dir: Path) -> None:
    db = stage_dir / "mlflow.db"
    with locked(db):
        res, seconds = run_probe_stage(stage_dir)
    assert res.returncode == 2, res.stderr
    assert res.stderr.splitlines() == [
        f"error probe: cannot open the MLflow run in tracking database {db}: {LOCKED}; {HINT}"
    ]
    assert not (stage_dir / "out.txt").exists()
    assert seconds < START_BOUND_S


def test_stage_whose_database_locks_mid_stage_still_writes_its_outputs(stage_dir: Path) -> None:
    res, _ = run_probe_stage(stage_dir, LOCK_MID_STAGE="1")  # ~20 s: mlflow's busy timeout
    assert res.returncode == 0, res.stderr
    assert res.stderr.splitlines() == [warning("log_metrics", stage_dir / "mlflow.db", LOCKED)]
    assert (stage_dir / "out.txt").read_text() == "written"
    assert res.stdout.startswith("probe: done in ")
