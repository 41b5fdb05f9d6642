"""What every pipeline stage shares: argv parsing, params validation, timing, tracking, errors.

A stage script is `run_stage("train_gcact", body, keys=("task", "dist", "model"))`. The body
gets a `StageContext` and returns a summary dict. Bad input (a `ValueError`, which includes
`ConfigError`) prints one line naming the problem and exits with status 2 before anything is
written; set `HACTVQ_DEBUG=1` for the traceback.

What a stage writes is a function of code, params and data alone, so that DVC's hashes of
it are stable. What differs from run to run (wall time, throughput, latency, the MLflow run
id) goes to the stage's runtime record, `reports/runtime/<stage>/<cell>.json`, written at the
end from `StageContext.runtime`.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console

from hactvq.config import Params, load_raw, preflight, validate
from hactvq.io import one_line, write_json
from hactvq.paths import REPORT_RUNTIME, Paths
from hactvq.tracking import Tracker, model_tags, stage_run

console = Console(stderr=True)


@dataclass
class StageContext:
    stage: str  # e.g. "generate_demos"
    params: Params
    keys: dict[str, Any]  # matrix coordinates: task, dist, model, train_seed, variant
    tracker: Tracker = field(default_factory=Tracker)
    started: float = field(default_factory=time.perf_counter)
    runtime: dict[str, Any] = field(default_factory=dict)  # timings for the runtime record

    @property
    def run_name(self) -> str:
        """The DVC stage name, e.g. `train_gcact@transfer_cube-uniform-hact_vq-0` (seed 0).

        Under DVC it is DVC's own; run by hand it is composed from the matrix keys.
        """
        if os.environ.get("DVC_STAGE"):
            return os.environ["DVC_STAGE"]
        suffix = "-".join(dict.fromkeys(map(str, self.keys.values())))  # variant == model: once
        return f"{self.stage}@{suffix}" if suffix else self.stage

    def elapsed(self) -> float:
        return time.perf_counter() - self.started

    def write_output(self, path: str | Path, obj: Any) -> None:
        """Write a JSON output atomically (on rank 0 only under torchrun)."""
        if is_main_process():
            write_json(path, obj)

    def write_metrics(self, path: str | Path, metrics: dict[str, Any]) -> None:
        """Write a stage's DVC metrics JSON, named by its stage and matrix keys."""
        if is_main_process():
            write_json(path, {"stage": self.run_name, **self.keys, **metrics})

    @property
    def runtime_path(self) -> Path:
        return Paths(**self.keys).runtime(self.stage) if self.keys else REPORT_RUNTIME

    def write_runtime(self) -> None:
        """The run-to-run figures: wall time, the MLflow run, and what the body put in runtime."""
        if is_main_process():
            write_json(
                self.runtime_path,
                {
                    "stage": self.run_name,
                    **self.keys,
                    "wall_s": round(self.elapsed(), 2),
                    "mlflow_run_id": self.tracker.run_id,
                    **self.runtime,
                },
            )

    def finish_training(
        self,
        summary: dict[str, Any],
        model_files: tuple[Path, Path],
        extras: Mapping[str, Any] | None = None,
        low_model_sha256: str | None = None,
    ) -> dict[str, Any]:
        """What both training stages write after `train_*_level` (which wrote the model's
        `model_files`: its weights and its JSON config): the curves (DVC plots) and metrics,
        and to MLflow the model as `model/` with `extras` (JSON files beside it: policy.json),
        tagged by its config (`tracking.model_tags`: what `download_model` selects by).
        Returns the stage's summary line."""
        paths = Paths(**self.keys)
        self.runtime |= summary.pop("runtime")
        curves = summary.pop("curves")  # reports/curves/<stage>/{train,val}/
        self.write_output(paths.train_curve(self.stage), curves["train"])
        self.write_output(paths.val_curve(self.stage), curves["val"])
        self.tracker.log_dict(summary.pop("codebook_usage"), "codebook_usage.json")
        self.write_metrics(paths.train_metrics(self.stage), summary)
        if is_main_process():
            for path in model_files:
                self.tracker.log_artifact(path, "model")  # a model to download, no retraining
            for name, obj in (extras or {}).items():
                self.tracker.log_dict(obj, f"model/{name}")
            # the config names the weights' sha256: its hashes are the whole model's
            self.tracker.set_tags(model_tags(model_files[1], low_model_sha256))
            if self.tracker.enabled:
                self.runtime["model_artifacts"] = f"runs:/{self.tracker.run_id}/model"
        return {k: summary[k] for k in ("steps", "train_loss", "val_loss")} | self.runtime


def is_main_process() -> bool:
    """False on the other ranks of a `torchrun` launch: only rank 0 logs and writes."""
    return int(os.environ.get("RANK", "0")) == 0


def parse_args(stage: str, keys: Sequence[str], argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog=f"stages/{stage}.py",
        description=f"hactvq pipeline stage `{stage}`; trailing a.b=c pairs override params.",
    )
    p.add_argument("--params", default="params.yaml", help="params file (default params.yaml)")
    for k in keys:  # train_seed is --train-seed, an int; the rest are names
        p.add_argument(
            f"--{k.replace('_', '-')}",
            dest=k,
            required=True,
            type=int if k == "train_seed" else str,
        )
    p.add_argument("overrides", nargs="*", help="Hydra-style overrides, e.g. train_gcact.steps=10")
    return p.parse_args(argv)


def run_stage(
    stage: str,
    body: Callable[[StageContext], dict[str, Any]],
    keys: Sequence[str] = (),
    argv: Sequence[str] | None = None,
) -> int:
    args = parse_args(stage, keys, argv)
    try:
        raw = load_raw(args.params, args.overrides)
        params = validate(raw, source=args.params)
        preflight(params, args.params)
        ctx = StageContext(stage, params, {k: getattr(args, k) for k in keys})
        _check_keys(ctx)
        with stage_run(
            ctx.run_name,
            experiment=params.experiment.name,
            params=raw,
            enabled=params.tracking.enabled and is_main_process(),
            tags={f"hactvq.{k}": str(v) for k, v in ctx.keys.items()},
        ) as tracker:
            ctx.tracker = tracker
            summary = body(ctx)
            tracker.log_metrics({"wall_s": ctx.elapsed()})
            ctx.write_runtime()
    except ValueError as e:
        if os.environ.get("HACTVQ_DEBUG"):
            raise
        msg = one_line(e)
        console.print(f"[bold red]error[/] {stage}: {msg}", highlight=False, soft_wrap=True)
        return 2
    if not is_main_process():
        return 0
    shown = ", ".join(f"{k}={_fmt(v)}" for k, v in summary.items())
    # A plain summary line, readable in DVC's logs and `dvc queue logs`.
    print(f"{ctx.run_name}: done in {ctx.elapsed():.1f} s; {shown}", flush=True)
    return 0


def _check_keys(ctx: StageContext) -> None:
    exp = ctx.params.experiment
    allowed = {
        "task": ("tasks", exp.tasks),
        "dist": ("dists", exp.dists),
        "model": ("models", exp.models),
        "train_seed": ("train_seeds", [*exp.train_seeds, *exp.more_seeds.train_seeds]),
    }
    for k, v in ctx.keys.items():
        if k in allowed and v not in allowed[k][1]:
            name, values = allowed[k]
            raise ValueError(f"--{k} {v!r} is not in experiment.{name} {list(values)}")
    seed, dist, model = (ctx.keys.get(k) for k in ("train_seed", "dist", "model"))
    if seed is not None and dist is not None and model is not None:
        seeds = exp.seeds_of(dist, model)  # experiment.more_seeds included
        if seed not in seeds:
            raise ValueError(
                f"--train_seed {seed} is not a training seed of {dist}/{model}: {seeds} "
                "(experiment.train_seeds and experiment.more_seeds)"
            )


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def main(stage: str, body: Callable[[StageContext], dict[str, Any]], keys: Sequence[str]) -> None:
    sys.exit(run_stage(stage, body, keys))
