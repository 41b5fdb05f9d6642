"""train_gcact@{task}-{dist}-{model}-{seed}: the low level (GC-ACT) or a flat baseline."""

from __future__ import annotations

from hactvq.experiment.common import export_model
from hactvq.experiment.train import train_low_level
from hactvq.paths import Paths
from hactvq.stage import StageContext, is_main_process, main


def train_gcact(ctx: StageContext) -> dict[str, float]:
    paths = Paths(**ctx.keys)
    summary = train_low_level(ctx.params, paths, ctx.tracker.log_metrics)
    ctx.runtime |= summary.pop("runtime")
    curves = summary.pop("curves")  # DVC plots: reports/curves/train_gcact/{train,val}/
    ctx.write_output(paths.train_curve("train_gcact"), curves["train"])
    ctx.write_output(paths.val_curve("train_gcact"), curves["val"])
    ctx.tracker.log_dict(summary.pop("codebook_usage"), "codebook_usage.json")
    ctx.write_metrics(paths.train_metrics("train_gcact"), summary)
    if is_main_process():  # safetensors + JSON beside the model file: what load_policy reads
        for path in export_model(paths.gcact_ckpt):
            ctx.tracker.log_artifact(path, "model")  # a model to download without retraining
        if ctx.tracker.enabled:
            ctx.runtime["model_artifacts"] = f"runs:/{ctx.tracker.run_id}/model"
    return {k: summary[k] for k in ("steps", "train_loss", "val_loss")} | ctx.runtime


if __name__ == "__main__":
    main("train_gcact", train_gcact, keys=("task", "dist", "model", "train_seed"))
