"""Tracking writes one run per stage, with params, metrics and tags, into SQLite."""

from __future__ import annotations

import pytest

from hactvq import tracking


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
    with tracking.stage_run("train_gcact", "unit-test", params, enabled=True,
                            tags={"hactvq.task": "transfer_cube"}) as t:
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


def test_disabled_tracking_writes_nothing(tmp_db) -> None:
    with tracking.stage_run("x", "unit-test", {"a": 1}, enabled=False) as t:
        t.log_metrics({"loss": 1.0})
        assert t.run_id is None
    assert not (tmp_db / "mlflow.db").exists()
