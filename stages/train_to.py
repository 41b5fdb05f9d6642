"""train_to@{task}-{dist}-{model}-{seed}: the high level on frozen codes (TO or regressor)."""

from __future__ import annotations

from hactvq.experiment.train import train_high_level
from hactvq.models.pretrained import read_config
from hactvq.paths import Paths
from hactvq.stage import StageContext, main


def train_to(ctx: StageContext) -> dict[str, float]:
    paths = Paths(**ctx.keys)
    summary = train_high_level(ctx.params, paths, ctx.tracker.log_metrics)
    summary.pop("scene")  # the low level's run carries the policy's scene
    link = read_config(paths.high_config, "hactvq-level").get("low_model_sha256")
    files = (paths.high_weights, paths.high_config)
    return ctx.finish_training(summary, files, low_model_sha256=link)


if __name__ == "__main__":
    main("train_to", train_to, keys=("task", "dist", "model", "train_seed"))
