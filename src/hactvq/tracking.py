"""Experiment tracking: the only module that imports mlflow.

One MLflow run per DVC stage, tagged with the DVC stage name, the DVC experiment name and the
git commit, in a SQLite database at the repository root (`mlflow.db`; MLflow 3 refuses the
file store). `MLFLOW_TRACKING_URI` switches to a shared server. The run id goes into the
stage's metrics JSON, so an output restored from DVC's cache still points at its run.

With tracking disabled (`tracking.enabled: false`, or `HACTVQ_TRACKING=0`) a `Tracker` keeps the
same interface and records nothing, so library code never branches on it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from hactvq.config import flatten
from hactvq.provenance import git_commit

# MLflow caps a param value at 6000 characters and a batch at 100 params.
_MAX_PARAM_CHARS = 6000
_PARAM_BATCH = 100


def repo_root() -> Path:
    """The repository the pipeline runs in; DVC sets DVC_ROOT, even for queued experiments."""
    return Path(os.environ.get("DVC_ROOT", ".")).resolve()


def tracking_uri() -> str:
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{repo_root() / 'mlflow.db'}"


class Tracker:
    """What a stage logs through. A disabled tracker (`run_id is None`) drops everything."""

    def __init__(self, mlflow_module: Any | None = None, run_id: str | None = None) -> None:
        self._mlflow = mlflow_module
        self.run_id = run_id

    @property
    def enabled(self) -> bool:
        return self._mlflow is not None

    def log_params(self, params: Mapping[str, Any]) -> None:
        if not self.enabled:
            return
        flat = {k: str(v)[:_MAX_PARAM_CHARS] for k, v in flatten(dict(params)).items()}
        items = list(flat.items())
        for i in range(0, len(items), _PARAM_BATCH):
            self._mlflow.log_params(dict(items[i : i + _PARAM_BATCH]))

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        if self.enabled:
            clean = {k: float(v) for k, v in metrics.items() if _is_number(v)}
            self._mlflow.log_metrics(clean, step=step)

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        if self.enabled:
            self._mlflow.log_artifact(str(path), artifact_path=artifact_path)

    def log_dict(self, obj: Any, artifact_file: str) -> None:
        if self.enabled:
            self._mlflow.log_dict(obj, artifact_file)

    def log_figure(self, figure: Any, artifact_file: str) -> None:
        if self.enabled:
            self._mlflow.log_figure(figure, artifact_file)

    def set_tags(self, tags: Mapping[str, str]) -> None:
        if self.enabled:
            self._mlflow.set_tags(dict(tags))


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
    """Open one MLflow run for one stage; yields a `Tracker` (a no-op one when disabled)."""
    if not enabled or tracking_disabled_by_env():
        yield Tracker()
        return

    import mlflow

    mlflow.set_tracking_uri(tracking_uri())
    _ensure_experiment(mlflow, experiment)
    all_tags = {
        "dvc.stage": os.environ.get("DVC_STAGE", stage),
        "dvc.exp": os.environ.get("DVC_EXP_NAME", ""),
        "dvc.baseline_rev": os.environ.get("DVC_EXP_BASELINE_REV", ""),
        "git.commit": git_commit(repo_root()) or "unknown",
        "hactvq.stage": stage,
        **(tags or {}),
    }
    with mlflow.start_run(run_name=all_tags["dvc.stage"], tags=all_tags) as run:
        tracker = Tracker(mlflow, run.info.run_id)
        tracker.log_params(params)
        yield tracker


def _ensure_experiment(mlflow: Any, name: str) -> None:
    # An implicitly created experiment puts artifacts under the cwd, which for `dvc exp run`
    # is a temporary directory that DVC deletes: always give an absolute artifact location.
    if mlflow.get_experiment_by_name(name) is None:
        location = (repo_root() / "mlartifacts").as_uri()
        try:
            mlflow.create_experiment(name, artifact_location=location)
        except mlflow.exceptions.MlflowException:
            if mlflow.get_experiment_by_name(name) is None:  # not a lost creation race
                raise
    mlflow.set_experiment(name)


def find_runs(
    experiment: str, filter_string: str = "", uri: str | None = None
) -> list[Any]:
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
