"""train_to@{task}-{dist}-{model}-{seed}: the high level on frozen codes (TO or regressor)."""

from __future__ import annotations

from hactvq.experiment.train import train_high_level
from hactvq.paths import Paths
from hactvq.stage import StageContext, main


def train_to(ctx: StageContext) -> dict[str, float]:
    paths = Paths(**ctx.keys)
    summary = train_high_level(ctx.params, paths, ctx.tracker.log_metrics)
    ctx.runtime |= summary.pop("runtime")
    ctx.write_output(paths.train_curve("train_to"), summary.pop("curve"))  # DVC plots
    ctx.tracker.log_dict(summary.pop("codebook_usage"), "codebook_usage.json")
    ctx.write_metrics(paths.train_metrics("train_to"), summary)
    return {k: summary[k] for k in ("steps", "train_loss", "val_loss")} | ctx.runtime


if __name__ == "__main__":
    main("train_to", train_to, keys=("task", "dist", "model", "train_seed"))
