"""Tracking writes one run per stage, with params, metrics and tags, into SQLite."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from hactvq import tracking

from .pipeline_utils import cell_argv


@pytest.fixture
def tmp_db(tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    monkeypatch.setenv("DVC_ROOT", str(tmp_path))
    monkeypatch.setenv("DVC_STAGE", "train_gcact@transfer_cube-uniform-hact_vq")
    monkeypatch.setenv("DVC_EXP_NAME", "fast-exp")
    monkeypatch.delenv("HACTVQ_TRACKING", raising=False)
    return tmp_path


def test_stage_run_records_params_metrics_tags(tmp_db) -> None:
    params = {"train_gcact": {"steps": 10, "lr": 0.0001}, "sim": {"cameras": ["top"]}}
    with tracking.stage_run(
        "train_gcact", "unit-test", params, enabled=True, tags={"hactvq.task": "transfer_cube"}
    ) as t:
        t.log_metrics({"loss": 1.5, "note": "not a number"}, step=0)
        t.log_metrics({"loss": 0.5}, step=1)
        run_id = t.run_id
    assert (tmp_db / "mlflow.db").is_file()
    runs = tracking.find_runs("unit-test")
    assert [r.info.run_id for r in runs] == [run_id]
    run = runs[0]
    assert run.data.params["train_gcact.steps"] == "10"
    assert run.data.params["sim.cameras"] == "['top']"
    assert run.data.metrics["loss"] == 0.5
    assert run.data.tags["dvc.stage"] == "train_gcact@transfer_cube-uniform-hact_vq"
    assert run.data.tags["dvc.exp"] == "fast-exp"
    assert run.data.tags["hactvq.task"] == "transfer_cube"
    commit = run.data.tags["git.commit"]
    assert commit == "unknown" or len(commit.removesuffix("-dirty")) == 40
    import mlflow

    exp = mlflow.get_experiment_by_name("unit-test")
    assert exp.artifact_location == (tmp_db / "mlartifacts").as_uri()


def test_artifacts_sit_beside_the_database_not_in_the_stage_worktree(tmp_db, monkeypatch):
    # a study's stages run in .studies/NAME/ (DVC_ROOT) and write to the main repository's
    # database: the experiment they create must not keep its artifacts in that worktree
    worktree = tmp_db / ".studies" / "table"
    worktree.mkdir(parents=True)
    monkeypatch.setenv("DVC_ROOT", str(worktree))
    monkeypatch.setenv("HACTVQ_STUDY", "table")
    with tracking.stage_run("evaluate", "unit-test", {}, enabled=True) as t:
        t.log_dict({"a": 1}, "a.json")
    import mlflow

    exp = mlflow.get_experiment_by_name("unit-test")
    assert exp.artifact_location == (tmp_db / "mlartifacts").as_uri()
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"  # UI: runs table
    (run,) = tracking.find_runs("unit-test")
    assert run.data.tags["hactvq.study"] == "table"
    assert (tmp_db / "mlartifacts").is_dir() and not (worktree / "mlartifacts").exists()
    assert tracking.artifact_location("http://tracking:5000") is None  # the server decides


def test_a_killed_stage_closes_its_run_as_killed(tmp_db) -> None:
    import os
    import signal

    with (
        pytest.raises(SystemExit) as exit_,
        tracking.stage_run("train_gcact", "unit-test", {}, enabled=True),
    ):
        os.kill(os.getpid(), signal.SIGTERM)  # what DVC and make send their children
    assert exit_.value.code == 128 + signal.SIGTERM
    (run,) = tracking.find_runs("unit-test")
    assert run.info.status == "KILLED"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handler is put back


def test_a_stage_closes_the_runs_that_a_sigkill_left_running(tmp_db) -> None:
    """SIGKILL leaves a run RUNNING (no handler runs); the next run of the same stage marks it
    KILLED when its process is gone, and leaves a live one, or another stage's, alone."""
    import socket
    import subprocess
    import sys

    from mlflow.tracking import MlflowClient

    with tracking.stage_run("train_gcact", "unit-test", {}, enabled=True):
        pass  # creates the experiment
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    client, exp = MlflowClient(), tracking.find_runs("unit-test")[0].info.experiment_id
    stage = "train_gcact@transfer_cube-uniform-hact_vq"
    host = {"hactvq.host": socket.gethostname()}

    def running(**tags: str) -> str:
        return client.create_run(exp, tags=tags).info.run_id  # RUNNING until terminated

    killed = running(**{"dvc.stage": stage, "hactvq.pid": str(dead.pid), **host})
    old = running(**{"dvc.stage": stage})  # started before the pid tag existed
    alive = running(**{"dvc.stage": stage, "hactvq.pid": str(os.getppid()), **host})
    other = running(**{"dvc.stage": "evaluate@x", "hactvq.pid": str(dead.pid), **host})
    with tracking.stage_run("train_gcact", "unit-test", {}, enabled=True) as t:
        status = {r: client.get_run(r).info.status for r in (killed, old, alive, other)}
        assert client.get_run(t.run_id).data.tags["hactvq.pid"] == str(os.getpid())
    assert status == {killed: "KILLED", old: "KILLED", alive: "RUNNING", other: "RUNNING"}


def test_disabled_tracking_writes_nothing(tmp_db) -> None:
    with tracking.stage_run("x", "unit-test", {"a": 1}, enabled=False) as t:
        t.log_metrics({"loss": 1.0})
        assert t.run_id is None
    assert not (tmp_db / "mlflow.db").exists()


# ------------------------------------------------------- run names, eval metrics, artifacts


@pytest.mark.parametrize(
    ("tags", "title"),
    [
        (
            {
                "dvc.stage": "evaluate@transfer_cube-uniform-hact_vq-0",
                "hactvq.task": "transfer_cube",
                "hactvq.dist": "uniform",
                "hactvq.model": "hact_vq",
                "hactvq.train_seed": "0",
                "hactvq.variant": "hact_vq",
            },
            "hact_vq · transfer_cube · uniform · s0 · evaluate",
        ),
        (
            {
                "dvc.stage": "evaluate_argmax_more_seeds@insertion-normal-hact_vq-2",
                "hactvq.task": "insertion",
                "hactvq.dist": "normal",
                "hactvq.model": "hact_vq",
                "hactvq.train_seed": "2",
                "hactvq.variant": "hact_vq_argmax",
            },
            "hact_vq_argmax · insertion · normal · s2 · evaluate",
        ),
        (
            {
                "dvc.stage": "evaluate_paper_rule_more_seeds@insertion-normal-hact_vq-2",
                "hactvq.task": "insertion",
                "hactvq.dist": "normal",
                "hactvq.model": "hact_vq",
                "hactvq.train_seed": "2",
                "hactvq.variant": "hact_vq_paper",
            },
            "hact_vq_paper · insertion · normal · s2 · evaluate",
        ),
        (
            {
                "dvc.stage": "train_to@transfer_cube-uniform-hact-1",
                "hactvq.task": "transfer_cube",
                "hactvq.dist": "uniform",
                "hactvq.model": "hact",
                "hactvq.train_seed": "1",
            },
            "hact · transfer_cube · uniform · s1 · train_to",
        ),
        (
            {
                "dvc.stage": "generate_demos@cube_drop-bimodal",
                "hactvq.task": "cube_drop",
                "hactvq.dist": "bimodal",
            },
            "cube_drop · bimodal · generate_demos",
        ),
        ({"dvc.stage": "report"}, "report"),
    ],
)
def test_run_names_lead_with_what_differs(tags: dict, title: str) -> None:
    assert tracking.run_title(tags) == title


def _results(n_success: int, n: int) -> list:
    from hactvq.reporting.episode import EpisodeResult

    return [
        EpisodeResult(
            seed=100000 + i,
            success=i < n_success,
            strict_success=i < n_success,
            time_cost=120 if i < n_success else None,
            max_reward=4 if i < n_success else 1,
            steps=130 if i < n_success else 600,
            stage_steps={"1": 5, "2": None, "3": None, "4": None},
            latency_ms_mean=1.0,
            latency_ms_max=2.0,
            wall_s=0.1,
        )
        for i in range(n)
    ]


def _summary(n_success: int, n: int) -> dict:
    import numpy as np

    from hactvq.reporting.metrics import summarize

    return summarize(
        _results(n_success, n), "transfer_cube", "uniform", "act", np.array([150, 200]), horizon=600
    )


def test_interval_and_time_cost_are_always_logged() -> None:
    import math

    from hactvq.reporting.metrics import tracking_scalars

    none = tracking_scalars(_summary(0, 4))
    assert math.isnan(none["time_cost_mean"]) and none["time_cost_defined"] == 0.0
    assert none["time_cost_horizon_mean"] == 600.0 and none["success_ci95_low"] == 0.0
    assert none["success_ci95_high"] == pytest.approx(0.4899, abs=1e-4)  # Wilson, 0/4
    assert math.isnan(none["code_switch_rate"])  # a flat baseline: no codes
    some = tracking_scalars(_summary(3, 4))
    assert some["time_cost_mean"] == 120.0 and some["time_cost_defined"] == 1.0
    assert some["strict_success_ci95_low"] < 0.75 < some["strict_success_ci95_high"]
    assert set(none) == set(some)  # every evaluation has every column


def _stage(name: str):
    import importlib.util

    from tests.conftest import REPO

    spec = importlib.util.spec_from_file_location(f"stage_{name}", REPO / "stages" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


CELL = ["--task", "transfer_cube", "--dist", "uniform", "--model", "act", "--train-seed", "0"]


def _argv() -> list[str]:
    from tests.conftest import REPO

    return ["--params", str(REPO / "params.yaml"), *CELL]


def test_evaluate_logs_its_figures_and_keeps_its_videos_in_mlflow(tmp_db, monkeypatch) -> None:
    """Run name, NaN time cost with its flag, the interval, and the video an artifact of the
    run that the runtime record points at (not the temporary folder, gone by then)."""
    import json
    import math

    import mlflow

    from hactvq.stage import run_stage

    monkeypatch.chdir(tmp_db)
    monkeypatch.setenv("DVC_STAGE", "evaluate@transfer_cube-uniform-act-0")
    stage = _stage("evaluate")
    made: list = []

    def fake_evaluate(p, paths, video_dir):
        video = video_dir / "seed100000.mp4"
        video.write_bytes(b"an mp4")
        made.append(video)
        return _summary(0, 2), {"latency_ms_mean": 1.0}, [video]

    monkeypatch.setattr(stage, "evaluate", fake_evaluate)
    keys = ("task", "dist", "model", "train_seed", "variant")
    assert run_stage("evaluate", stage.evaluate_stage, keys, [*_argv(), "--variant", "act"]) == 0
    [run] = tracking.find_runs("hactvq")
    assert run.info.run_name == "act · transfer_cube · uniform · s0 · evaluate"
    m = run.data.metrics
    assert math.isnan(m["time_cost_mean"]) and m["time_cost_defined"] == 0.0
    assert m["success_ci95_low"] == 0.0 and m["success_ci95_high"] == pytest.approx(0.658, 1e-3)
    runtime = json.loads(
        (tmp_db / "reports/runtime/evaluate/transfer_cube-uniform-act-s0.json").read_text()
    )
    uri = f"runs:/{run.info.run_id}/videos/seed100000.mp4"
    assert runtime["videos"] == [uri] and not made[0].exists()
    assert (
        Path(mlflow.artifacts.download_artifacts(uri, dst_path=str(tmp_db / "dl"))).read_bytes()
        == b"an mp4"
    )
    eval_json = (tmp_db / "reports/eval/transfer_cube-uniform-act-s0.json").read_text()
    assert str(made[0].parent) not in eval_json and "video" not in eval_json


def test_a_trained_model_is_an_artifact_that_loads_without_retraining(tmp_db, monkeypatch):
    """train_gcact logs its model (safetensors + JSON) as `model/`; download_model brings
    it back into a folder that hactvq.load_policy reads."""
    import json

    import torch

    import hactvq
    from hactvq.stage import run_stage
    from tests.model_utils import save_trained
    from tests.test_models import eval_config, make

    monkeypatch.chdir(tmp_db)
    monkeypatch.setenv("DVC_STAGE", "train_gcact@transfer_cube-uniform-act-0")
    stage, net = _stage("train_gcact"), make("act")

    def fake_train(p, paths, log_fn):
        save_trained(paths.model_dir, net)  # the model files, which the stage logs
        return _trained()

    monkeypatch.setattr(stage, "train_low_level", fake_train)
    keys = ("task", "dist", "model", "train_seed")
    assert run_stage("train_gcact", stage.train_gcact, keys, _argv()) == 0
    [run] = tracking.find_runs("hactvq")
    assert run.info.run_name == "act · transfer_cube · uniform · s0 · train_gcact"
    runtime = json.loads(
        (tmp_db / "reports/runtime/train_gcact/transfer_cube-uniform-act-s0.json").read_text()
    )
    assert runtime["model_artifacts"] == f"runs:/{run.info.run_id}/model"
    cell = {"task": "transfer_cube", "dist": "uniform", "model": "act", "train_seed": 0}
    got = tracking.download_model("hactvq", cell, tmp_db / "downloaded")
    assert sorted(p.name for p in got.iterdir()) == [
        "gcact.json",
        "gcact.safetensors",
        "policy.json",
    ]
    policy = hactvq.load_policy(got, evaluate=eval_config())
    for k, v in net.state_dict().items():
        assert torch.equal(policy.networks()["low"].state_dict()[k], v), k
    with pytest.raises(ValueError, match="no finished train_gcact run"):
        tracking.download_model("hactvq", {**cell, "train_seed": 5}, tmp_db / "none")


def _trained() -> dict:
    """What `train_*_level` returns, for a stage whose training is faked."""
    return {
        "steps": 1,
        "train_loss": 1.0,
        "val_loss": None,
        "runtime": {},
        "curves": {"train": [], "val": []},
        "codebook_usage": {},
        "scene": {"render": {}, "settle_steps": 20, "fps": 50.0},
    }


def _train_hact_vq(monkeypatch, seed: int) -> dict[str, str]:
    """train_gcact then train_to of one hact_vq cell, each a tiny network drawn with `seed`
    (the trainings faked, the stages and their tracking real); {level: md5 of its JSON}."""
    import torch

    from hactvq.io import file_digest
    from hactvq.paths import Paths
    from hactvq.stage import run_stage
    from tests.model_utils import save_trained
    from tests.test_models import make

    torch.manual_seed(seed)
    nets = {"train_gcact": make("hact_vq"), "train_to": make("to")}
    paths = Paths("transfer_cube", "uniform", "hact_vq", train_seed=0)
    argv = ["--params", str(REPO_PARAMS), *cell_argv()]
    for name, fn in (("train_gcact", "train_low_level"), ("train_to", "train_high_level")):
        stage = _stage(name)
        monkeypatch.setenv("DVC_STAGE", f"{name}@transfer_cube-uniform-hact_vq-0")
        monkeypatch.setattr(
            stage,
            fn,
            lambda p, paths, log, net=nets[name]: (save_trained(paths.model_dir, net), _trained())[
                1
            ],
        )
        assert (
            run_stage(name, getattr(stage, name), ("task", "dist", "model", "train_seed"), argv)
            == 0
        )
    return {
        "gcact": file_digest(paths.gcact_config, "md5"),
        "high": file_digest(paths.high_config, "md5"),
    }


REPO_PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def test_download_model_returns_the_model_the_pipeline_holds(tmp_db, monkeypatch) -> None:
    """Two trainings of one cell: the folder holds the one dvc.lock records (not the newest),
    both levels of that one training, with a policy.json that runs without params.yaml."""
    import json

    import yaml

    import hactvq
    from hactvq.models.pretrained import model_sha256

    monkeypatch.chdir(tmp_db)  # no params.yaml here
    held = _train_hact_vq(monkeypatch, seed=1)
    _train_hact_vq(monkeypatch, seed=2)  # newer runs of another training
    run = "models/transfer_cube-uniform-hact_vq-s0"
    (tmp_db / "dvc.lock").write_text(
        yaml.safe_dump(
            {
                "schema": "2.0",
                "stages": {
                    "train_gcact@transfer_cube-uniform-hact_vq-0": {
                        "outs": [{"path": f"{run}/gcact.json", "md5": held["gcact"], "size": 1}]
                    },
                    "train_to@transfer_cube-uniform-hact_vq-0": {
                        "outs": [{"path": f"{run}/high.json", "md5": held["high"], "size": 1}]
                    },
                },
            }
        )
    )
    cell = {"task": "transfer_cube", "dist": "uniform", "model": "hact_vq", "train_seed": 0}
    got = tracking.download_model("hactvq", cell, tmp_db / "held")
    low_sha = model_sha256(got, "low")
    assert json.loads((got / "high.json").read_text())["low_model_sha256"] == low_sha  # one pair
    runs = {r.info.run_id: r for r in tracking.find_runs("hactvq")}
    by_md5 = {r.data.tags[tracking.MD5_TAG]: r for r in runs.values()}
    assert by_md5[held["gcact"]].data.tags[tracking.SHA256_TAG] == low_sha
    policy = hactvq.load_policy(got)  # policy.json: no params.yaml needed
    assert policy.config.scene == {"render": {}, "settle_steps": 20, "fps": 50.0}
    newest = tracking.download_model("hactvq", cell, tmp_db / "newest", lock=None)
    assert model_sha256(newest, "low") != low_sha
    hactvq.load_policy(newest)  # its own pair, never one level of each
    (tmp_db / "dvc.lock").write_text(
        (tmp_db / "dvc.lock").read_text().replace(held["gcact"], "0" * 32)
    )
    with pytest.raises(ValueError, match=r"no finished train_gcact run .* with hactvq\.model_md5"):
        tracking.download_model("hactvq", cell, tmp_db / "none")
