"""Fault injection: every fault gives one clear line, nothing half-written at a final path, and
a rerun that completes. The stages run for real, as subprocesses, in a copy of the repository
on a tiny profile (tracking off, except in the tracking tests)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from hactvq.models.pretrained import LEVEL_FORMAT_VERSION
from hactvq.paths import Paths

from .pipeline_utils import CELL, cell_argv, copy_repo, env, write_profile

PATHS = Paths(**CELL)
EVAL = Paths(**CELL, variant=CELL["model"])
PROFILE = {
    "generate_demos.n_episodes.transfer_cube": 4,
    "tracking.enabled": False,
    "train_gcact.steps": 40,
    "train_gcact.ckpt_every": 10,
    "train_gcact.log_every": 5,
    "train_gcact.val_every": 20,
    "train_to.steps": 20,
    "train_to.ckpt_every": 10,
    "evaluate.episodes": 2,
    "evaluate.max_steps": 600,
}

pytestmark = pytest.mark.slow


# ---------------------------------------------------------------------------- running stages


def _cmd(name: str, *overrides: str) -> list[str]:
    keys = {"generate_demos": ("task", "dist"), "label_time": ("task", "dist")}.get(
        name, ("task", "dist", "model", "train_seed")
    )
    args = cell_argv(keys)
    if name == "evaluate":
        args += ["--variant", CELL["model"]]
    return [sys.executable, f"stages/{name}.py", *args, *overrides]


def stage(
    repo: Path, name: str, *overrides: str, extra_env: dict | None = None, timeout: float = 300
) -> subprocess.CompletedProcess:
    return subprocess.run(
        _cmd(name, *overrides),
        cwd=repo,
        capture_output=True,
        text=True,
        env={**env(), **(extra_env or {})},
        timeout=timeout,
    )


def ok(res: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert res.returncode == 0, f"{res.args} failed:\n{res.stdout}\n{res.stderr}"
    return res


def one_line_error(res: subprocess.CompletedProcess, *needles: str) -> str:
    """Exit 2 and exactly one non-empty stderr line holding every needle."""
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode == 2 and len(lines) == 1, (res.returncode, res.stderr)
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    print(f"one-line error: {lines[0]}")  # shown by `pytest -rP`: the fault table of issue 8
    return lines[0]


def kill_when(
    repo: Path, name: str, ready: Callable[[], bool], *overrides: str, timeout: float = 120
) -> None:
    """Start a stage and SIGKILL it as soon as `ready()` holds (polled every 20 ms)."""
    proc = subprocess.Popen(
        _cmd(name, *overrides),
        cwd=repo,
        env=env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + timeout
    try:
        while not ready():
            assert proc.poll() is None, f"{name} ended (rc {proc.returncode}) before the kill"
            assert time.monotonic() < deadline, f"{name}: kill condition not reached"
            time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()


def leftovers(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if ".tmp-" in p.name or ".old-" in p.name)


# ---------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """A repository copy where the whole chain of one hact_vq cell has run once."""
    repo = copy_repo(tmp_path_factory.mktemp("faults") / "repo")
    write_profile(repo, "smoke", PROFILE)
    for name in ("generate_demos", "label_time", "train_gcact", "encode_codes", "train_to"):
        ok(stage(repo, name))
    return repo


@pytest.fixture
def repo(base: Path, tmp_path: Path) -> Path:
    """A private copy of `base` for a test that damages or reruns things."""
    return Path(shutil.copytree(base, tmp_path / "repo", symlinks=True))


# ---------------------------------------------------------------------------- reproducibility


def _model_files(repo: Path) -> tuple[Path, Path]:
    """The low level's finished model: its weights and its JSON config."""
    return repo / PATHS.gcact_weights, repo / PATHS.gcact_config


def _model_bytes(repo: Path) -> list[bytes]:
    return [f.read_bytes() for f in _model_files(repo)]


def test_same_inputs_give_identical_model_code_store_and_eval_json(repo: Path) -> None:
    codes = repo / PATHS.codes
    first_model, first_codes = _model_bytes(repo), _tree_bytes(codes)
    ok(stage(repo, "train_gcact"))
    ok(stage(repo, "encode_codes"))
    assert _model_bytes(repo) == first_model
    assert _tree_bytes(codes) == first_codes
    ok(stage(repo, "evaluate"))
    first_eval = (repo / EVAL.eval_json).read_bytes()
    ok(stage(repo, "evaluate", "evaluate.batch_size=1"))  # one at a time, as batched
    assert (repo / EVAL.eval_json).read_bytes() == first_eval
    assert (repo / EVAL.runtime("evaluate")).is_file()


def _tree_bytes(root: Path) -> dict[str, bytes]:
    return {
        p.relative_to(root).as_posix(): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


# ---------------------------------------------------------------------------- kill -9


def test_kill_during_training_leaves_no_model_and_the_rerun_resumes(repo: Path) -> None:
    resume = repo / PATHS.gcact_resume
    finished = _model_bytes(repo)
    for f in _model_files(repo):
        f.unlink()  # as DVC does before it reruns a stage
    kill_when(repo, "train_gcact", resume.exists)
    assert resume.exists() and not any(f.exists() for f in _model_files(repo))  # no model
    assert leftovers(repo / PATHS.model_dir) == []  # nothing half-written where DVC looks

    # Downstream refuses to run without a finished model, and a `.pt` as one (the old format).
    one_line_error(stage(repo, "encode_codes"), str(PATHS.gcact_config), "no such file")
    old = repo / PATHS.model_dir / "gcact.pt"
    shutil.copyfile(resume, old)  # a checkpoint where the old finished model was
    one_line_error(
        stage(repo, "encode_codes"),
        f"{PATHS.model_dir}/gcact.pt: a model in the old "
        ".pt format; retrain it (dvc repro) to get gcact.safetensors + gcact.json",
    )
    old.unlink()

    res = ok(stage(repo, "train_gcact"))
    assert "resuming" in res.stdout and not resume.exists()
    assert _model_bytes(repo) == finished  # resumed == uninterrupted, byte for byte
    ok(stage(repo, "encode_codes"))


def test_rerun_with_other_params_starts_afresh_and_downstream_refuses(repo: Path) -> None:
    resume = repo / PATHS.gcact_resume
    for f in _model_files(repo):
        f.unlink()
    kill_when(repo, "train_gcact", resume.exists)
    res = ok(stage(repo, "train_gcact", "train_gcact.steps=20"))
    assert "written by another run" in res.stdout and "resuming" not in res.stdout
    msg = one_line_error(stage(repo, "encode_codes"), "trained with other params")
    assert "train_gcact.steps: 20 -> 40" in msg
    ok(stage(repo, "encode_codes", "train_gcact.steps=20"))


def test_kill_between_the_weights_and_their_config_resumes_and_closes_the_killed_run(
    repo: Path,
) -> None:
    """SIGKILL after the finished model's weights are written, before its config: the
    checkpoint is still there, so the rerun (DVC deletes the stage's outputs first) resumes
    instead of training from step 0; the killed stage's MLflow run, left RUNNING, is closed by
    the rerun's."""
    _tracking_on(repo)
    (weights, config), resume = _model_files(repo), repo / PATHS.gcact_resume
    finished = _model_bytes(repo)
    for f in (weights, config):
        f.unlink()
    script = (
        "import os, runpy, signal, sys; import hactvq.models.pretrained as m\n"
        "m.write_json = lambda *a, **k: os.kill(os.getpid(), signal.SIGKILL)\n"
        f"sys.argv = {_cmd('train_gcact')[1:]!r}\n"
        "runpy.run_path(sys.argv[0], run_name='__main__')\n"
    )
    killed = subprocess.run(
        [sys.executable, "-c", script],
        cwd=repo,
        env=env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert weights.is_file() and not config.exists() and resume.is_file()
    assert _run_states(repo) == ["RUNNING"]
    weights.unlink()  # as DVC does before it reruns the stage
    res = ok(stage(repo, "train_gcact"))
    assert "resuming" in res.stdout and not resume.exists()
    assert _model_bytes(repo) == finished
    assert _run_states(repo) == ["FINISHED", "KILLED"]  # newest first: none left RUNNING


def _run_states(repo: Path) -> list[str]:
    with sqlite3.connect(repo / "mlflow.db") as db:
        return [s for (s,) in db.execute("SELECT status FROM runs ORDER BY start_time DESC")]


def test_kill_during_a_checkpoint_write_leaves_an_ignored_leftover_removed_next_run(
    repo: Path,
) -> None:
    target = repo / PATHS.gcact_weights
    # A writer killed inside atomic_path, after it created its temporary file.
    script = (
        "import sys, time; from hactvq.io import atomic_path\n"
        f"with atomic_path({str(target)!r}) as tmp:\n"
        "    tmp.write_bytes(b''); print(tmp, flush=True); time.sleep(60)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env()
    )
    tmp = Path(proc.stdout.readline().strip())
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert tmp.exists() and tmp.stat().st_size == 0 and leftovers(target.parent) == [tmp.name]
    ignored = subprocess.run(
        [str(Path(sys.executable).parent / "dvc"), "check-ignore", str(tmp.relative_to(repo))],
        cwd=repo,
        env=env(),
        capture_output=True,
        text=True,
    )
    assert ignored.returncode == 0, ignored  # DVC never hashes it into dvc.lock
    ok(stage(repo, "train_gcact"))
    assert leftovers(target.parent) == []


def _after(seconds: float) -> Callable[[], bool]:
    started = time.monotonic()
    return lambda: time.monotonic() - started > seconds


def test_kill_during_generation_keeps_the_previous_store(repo: Path) -> None:
    demos = repo / PATHS.demos
    before = _tree_bytes(demos)
    kill_when(repo, "generate_demos", _after(6), "generate_demos.n_episodes.transfer_cube=200")
    assert _tree_bytes(demos) == before and leftovers(demos.parent) == []


def test_kill_during_a_store_write_leaves_a_leftover_that_the_rerun_removes(repo: Path) -> None:
    demos = repo / PATHS.demos
    shutil.rmtree(demos)
    # A writer killed after zarr wrote the arrays and before the manifest closed the store.
    script = (
        "import time; import numpy as np; import hactvq.data.store as s\n"
        "s.write_manifest = lambda root: (print(root, flush=True), time.sleep(60))\n"
        "ep = {k: np.zeros((5, 14), np.float32) for k in ('qpos', 'qvel', 'action')}\n"
        "ep['env_state'] = np.zeros((5, 7), np.float32)\n"
        "meta = {'speed': [1.0], 'seed': [0], 'success_step': [5]}\n"
        f"s.EpisodeStore.from_episodes([ep], meta, {{}}).write({str(demos)!r})\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env()
    )
    tmp = Path(proc.stdout.readline().strip())
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not demos.exists() and leftovers(demos.parent) == [tmp.name]
    assert (tmp / "data" / "action").is_dir()  # half a store, never at the final path
    ok(stage(repo, "generate_demos"))
    assert demos.is_dir() and leftovers(demos.parent) == []


def test_kill_during_evaluation_writes_no_eval_json(repo: Path) -> None:
    out = repo / EVAL.eval_json
    out.unlink(missing_ok=True)
    kill_when(repo, "evaluate", _after(8), "evaluate.episodes=40")  # inside the rollouts
    assert not out.exists()
    assert not out.parent.exists() or leftovers(out.parent) == []
    ok(stage(repo, "evaluate"))
    assert out.is_file()


# ---------------------------------------------------------------------------- damaged inputs


def test_removed_chunk_is_an_error_not_zeros(repo: Path) -> None:
    labeled = repo / PATHS.labeled
    before = _tree_bytes(labeled)
    chunk = next(
        p
        for p in sorted((repo / PATHS.demos / "data" / "action").rglob("*"))
        if p.is_file() and "/c/" in p.as_posix()
    )
    chunk.unlink()
    one_line_error(stage(repo, "label_time"), str(PATHS.demos), "(array data/action)", "missing")
    assert _tree_bytes(labeled) == before  # the previous output is untouched
    ok(stage(repo, "generate_demos"))
    ok(stage(repo, "label_time"))


def _older_format(f: Path) -> None:
    """A config as the code before the one model format wrote it (format_version 1)."""
    cfg = json.loads(f.read_text())
    f.write_text(json.dumps({**cfg, "format_version": LEVEL_FORMAT_VERSION - 1}))


def _old_pt_only(f: Path) -> None:
    """A model directory of the old format: `gcact.pt`, no safetensors + JSON."""
    f.with_suffix(".pt").write_bytes(f.with_suffix(".safetensors").read_bytes())
    for suffix in (".safetensors", ".json"):
        f.with_suffix(suffix).unlink()


_OLD_LINE = (
    "gcact.pt: a model in the old .pt format; retrain it (dvc repro) to get "
    "gcact.safetensors + gcact.json"
)


@pytest.mark.parametrize(
    ("file", "damage", "needle"),
    [
        ("weights", lambda f: f.write_bytes(b""), "sha256 differs"),
        (
            "weights",
            lambda f: f.write_bytes(f.read_bytes()[: f.stat().st_size // 2]),
            "sha256 differs",
        ),
        ("config", lambda f: f.write_bytes(b""), "not valid JSON"),
        ("config", lambda f: f.write_bytes(os.urandom(4096)), "not valid JSON"),
        ("config", lambda f: f.write_text('{"weight": [0.0]}'), "not a hactvq-level config"),
        (
            "config",
            _older_format,
            f"format_version {LEVEL_FORMAT_VERSION - 1}, this code reads {LEVEL_FORMAT_VERSION}",
        ),
        ("config", _old_pt_only, _OLD_LINE),
    ],
    ids=[
        "empty-weights",
        "truncated-weights",
        "empty-config",
        "random-config",
        "foreign-config",
        "older-format",
        "old-pt-model",
    ],
)
def test_corrupt_model_file_is_one_line(repo: Path, file: str, damage, needle) -> None:
    path = {"weights": PATHS.gcact_weights, "config": PATHS.gcact_config}[file]
    damage(repo / path)
    named = str(PATHS.model_dir / "gcact.pt") if needle == _OLD_LINE else str(path)
    codes = _tree_bytes(repo / PATHS.codes)
    line = one_line_error(stage(repo, "encode_codes"), named, needle)
    assert "Traceback" not in line
    assert _tree_bytes(repo / PATHS.codes) == codes
    one_line_error(stage(repo, "evaluate"), named, needle)


def test_high_level_of_another_low_level_is_refused(repo: Path) -> None:
    ok(stage(repo, "train_gcact", "train_gcact.steps=30"))  # a new low level, same params file
    res = stage(repo, "evaluate", "train_gcact.steps=30")
    one_line_error(res, str(PATHS.high_config), "codes of another")


# ---------------------------------------------------------------------------- tracking


def _tracking_on(repo: Path) -> None:
    write_profile(repo, "smoke", {**PROFILE, "tracking.enabled": True})


def test_unreachable_tracking_server_fails_fast_before_writing(repo: Path) -> None:
    _tracking_on(repo)
    out = repo / PATHS.label_metrics
    before = out.read_bytes()
    started = time.monotonic()
    res = stage(repo, "label_time", extra_env={"MLFLOW_TRACKING_URI": "http://127.0.0.1:9"})
    assert time.monotonic() - started < 20
    one_line_error(res, "127.0.0.1:9", "HACTVQ_TRACKING=0")
    assert out.read_bytes() == before
    ok(
        stage(
            repo,
            "label_time",
            extra_env={"MLFLOW_TRACKING_URI": "http://127.0.0.1:9", "HACTVQ_TRACKING": "0"},
        )
    )


def test_locked_tracking_database_is_one_line(repo: Path) -> None:
    _tracking_on(repo)
    ok(stage(repo, "label_time"))  # creates mlflow.db
    db = sqlite3.connect(repo / "mlflow.db", timeout=1)
    db.execute("BEGIN EXCLUSIVE")
    try:
        started = time.monotonic()
        res = stage(repo, "label_time")
        assert time.monotonic() - started < 60
    finally:
        db.rollback()
        db.close()
    one_line_error(res, "mlflow.db", "locked")
    ok(stage(repo, "label_time"))


# ---------------------------------------------------------------------------- bad params


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("generate_demos.n_episodes.transfer_cube=true", "generate_demos.n_episodes.transfer_cube"),
        ("generate_demos.n_episodes.transfer_cube='4'", "generate_demos.n_episodes.transfer_cube"),
        ("policy.subgoal_offset=100000", "policy.subgoal_offset"),
        ("train_gcact.lr=inf", "train_gcact.lr"),
        ("train_gcact.batch_size=1e9", "train_gcact.batch_size"),
        ("sim.cameras=[nocam]", "sim.cameras"),
        ("experiment.train_seeds=[-1]", "experiment.train_seeds.0"),
        ("policy.chunk_size=600", "policy.chunk_size"),
        ("evaluate.video_camera=nocam", "evaluate.video_camera"),
        # issue 27: caught late (after other stages, or a traceback), or never
        ("train_gcact.lr=1e6", "train_gcact.lr"),
        ("label_time.n_bins=1", "label_time.n_bins"),
        ("generate_demos.n_episodes.transfer_cube=1", "train_gcact.val_fraction"),
        ("evaluate.max_steps=200", "evaluate.max_steps=200 is shorter than the slowest"),
        ("train_gcact.backbone_weights=resnet18.pth", "train_gcact.backbone_weights"),
        ("train_gcact.batch_size=60000", "train_gcact.batch_size=60000 exceeds"),
        pytest.param(
            "experiment.device=cuda",
            "experiment.device: cuda",
            marks=pytest.mark.skipif(torch.cuda.is_available(), reason="a GPU here"),
        ),
    ],
)
def test_bad_param_stops_the_stage_before_writing(base: Path, override: str, key: str) -> None:
    out = base / PATHS.label_metrics
    before = out.read_bytes()
    one_line_error(stage(base, "label_time", override), key)
    assert out.read_bytes() == before


# ---------------------------------------------------------------------------- the CLI's outputs


def _cli(repo: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hactvq.cli", *args],
        cwd=repo,
        env=env(),
        capture_output=True,
        text=True,
        timeout=120,
    )


EVAL_CELL = ("eval", *cell_argv(), "--episodes", "1")


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        ((*EVAL_CELL, "-o", "afile/e.json"), "afile/e.json: cannot be written"),
        ((*EVAL_CELL, "--video", "afile/x.mp4"), "afile/x.mp4: cannot be written"),
        (
            ("export", "--format", "lerobot", "--store", str(PATHS.demos), "--out", "afile/ds"),
            "afile/ds: cannot be written",
        ),
        (("config", "compose", "smoke", "-o", "afile/p.yaml"), "afile/p.yaml: cannot be written"),
        (("config", "compose", "default", "-o", "params.yaml"), "params.yaml is tracked by git"),
    ],
    ids=["eval-json", "eval-video", "export", "compose", "compose-over-tracked"],
)
def test_an_output_the_cli_cannot_write_is_one_line_before_any_work(
    base: Path, args: tuple[str, ...], needle: str
) -> None:
    (base / "afile").write_text("a file where a folder is expected")
    params = (base / "params.yaml").read_bytes()
    started = time.monotonic()
    one_line_error(_cli(base, *args), needle)
    assert time.monotonic() - started < 30  # before the rollouts or the export, not after
    assert (base / "params.yaml").read_bytes() == params
