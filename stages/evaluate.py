"""evaluate@{task}-{dist}-{model}-{seed}: seeded rollouts of one trained policy.

`--variant` names what is evaluated: the model itself, `hact_vq_argmax` (HACT-Vq w/o TO,
the same trained model with argmax codes instead of the time-optimal sample), or
`hact_vq_paper` (the same trained model under the paper's selection rule, the least expected
time among all samples, in place of `evaluate.selection`'s).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from hactvq.experiment.evaluate import evaluate
from hactvq.paths import Paths
from hactvq.reporting.metrics import tracking_scalars
from hactvq.stage import StageContext, main


def evaluate_stage(ctx: StageContext) -> dict[str, float]:
    paths = Paths(**ctx.keys)
    with tempfile.TemporaryDirectory() as video_dir:  # videos go to MLflow, not to DVC
        summary, runtime, videos = evaluate(ctx.params, paths, Path(video_dir))
        for video in videos:
            ctx.tracker.log_artifact(video, "videos")
    # Where each video is kept: an artifact of this stage's MLflow run, never the temporary
    # folder (gone now). None is kept without tracking.
    kept = (
        [f"runs:/{ctx.tracker.run_id}/videos/{v.name}" for v in videos]
        if ctx.tracker.enabled
        else []
    )
    ctx.runtime |= runtime | {"videos": kept}
    ctx.write_metrics(paths.eval_json, summary)
    ctx.tracker.log_metrics(tracking_scalars(summary) | runtime)
    ctx.tracker.log_dict(summary | {"videos": kept}, "eval.json")
    return {
        k: summary[k] for k in ("success_rate", "time_cost_mean") if summary.get(k) is not None
    } | {"latency_ms_mean": runtime["latency_ms_mean"]}


if __name__ == "__main__":
    main("evaluate", evaluate_stage, keys=("task", "dist", "model", "train_seed", "variant"))
