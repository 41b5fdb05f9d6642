"""train_gcact@{task}-{dist}-{model}-{seed}: the low level (GC-ACT) or a flat baseline."""

from __future__ import annotations

from hactvq.experiment.train import train_low_level
from hactvq.models.pretrained import POLICY_FILE, policy_record
from hactvq.paths import Paths
from hactvq.stage import StageContext, main


def train_gcact(ctx: StageContext) -> dict[str, float]:
    paths = Paths(**ctx.keys)
    summary = train_low_level(ctx.params, paths, ctx.tracker.log_metrics)
    # A downloaded model runs without params.yaml: the inference settings of this params file
    # and the scene of its demos go beside the model in MLflow (not into models/: a change
    # of evaluate.* must not retrain).
    policy = policy_record(str(paths.model), ctx.params.evaluate, summary.pop("scene"))
    files = (paths.gcact_weights, paths.gcact_config)
    return ctx.finish_training(summary, files, {POLICY_FILE: policy})


if __name__ == "__main__":
    main("train_gcact", train_gcact, keys=("task", "dist", "model", "train_seed"))
