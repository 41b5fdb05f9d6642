"""One training loop for both levels: GC-ACT (train_gcact) and the TO-Transformer (train_to).

```
for step in [start_step, steps):
    batch  = data.sample_batch(data.random_indices(B / world, seed, step, rank))
    loss, metrics = policy(batch)                      # the policy contract
    AdamW step on clip_grad_norm_(grads, grad_clip)
    every log_every:  log_fn({"train/loss", "train/grad_norm", "train/<metric>", ...}, step)
    every val_every:  log_fn({"val/loss", "val/<metric>"}, step)   # fixed validation samples
    every ckpt_every and at the end: atomic checkpoint (see training/checkpoint.py)
```

Batches are a pure function of (seed, rank, step) and the checkpoint carries the model, the
optimizer and every RNG state, so a run resumed from its checkpoint ends at the same weights as
an uninterrupted one. Under torchrun (WORLD_SIZE > 1) the policy is wrapped in DDP, each rank
draws its own batch of `batch_size / world_size` samples (so `batch_size` is the global batch
whatever the launcher), and only rank 0 logs, validates, shows progress and writes checkpoints.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from torch import nn

from hactvq.provenance import git_commit
from hactvq.training.checkpoint import (
    FORMAT_VERSION,
    load_policy_checkpoint,
    save_checkpoint,
    to_plain,
)
from hactvq.training.device import resolve_device, rng_state, seed_everything, set_rng_state
from hactvq.training.device import set_threads as _set_threads
from hactvq.training.distributed import (
    DistInfo,
    all_gather_objects,
    barrier,
    init_distributed,
    shutdown,
)
from hactvq.training.passes import BatchSource, as_float, evaluate_loss, to_device

LogFn = Callable[[dict[str, float], int], None]
# Keys the loop writes itself; extra_ckpt may add others (and sets "params" / "normalizer").
RESERVED_CKPT_KEYS = (
    "format_version", "model", "optimizer", "step", "spec", "train", "metrics", "git_commit", "rng",
)  # fmt: skip


@dataclass
class TrainResult:
    step: int  # optimizer steps done in total (== steps)
    start_step: int  # 0, or the step the run resumed from
    train_loss: float | None  # mean over the last log window
    val_loss: float | None  # the last validation loss (None without val_data)
    steps_per_s: float  # training throughput of this invocation
    wall_s: float
    ckpt_path: Path
    history: list[tuple[int, dict[str, float]]] = field(default_factory=list)  # log_fn's calls


def build_optimizer(
    policy: nn.Module, *, lr: float, weight_decay: float, backbone_lr: float | None = None
) -> torch.optim.AdamW:
    """AdamW over the trainable parameters, one group per entry of `policy.param_groups`.

    `param_groups` (attribute or method) may be {name: params} or torch-style
    [{"name": ..., "params": ..., "lr"?: ...}]. The group named "backbone" gets `backbone_lr`
    (ACT trains its ResNet at 1e-5); parameters in no group go to a "default" group at `lr`.
    """
    trainable = [p for p in policy.parameters() if p.requires_grad]
    declared = getattr(policy, "param_groups", None)
    if declared is None:
        return torch.optim.AdamW(
            [{"params": trainable, "name": "default"}], lr=lr, weight_decay=weight_decay
        )
    declared = declared() if callable(declared) else declared
    if isinstance(declared, dict):
        declared = [{"name": name, "params": params} for name, params in declared.items()]
    groups: list[dict[str, Any]] = []
    seen: set[int] = set()
    for n, group in enumerate(declared):
        name = str(group.get("name", f"group{n}"))
        params = [p for p in group["params"] if p.requires_grad]
        if any(id(p) in seen for p in params):
            raise ValueError(f"policy.param_groups puts a parameter in two groups (at {name!r})")
        seen.update(id(p) for p in params)
        group_lr = group.get("lr", backbone_lr if name == "backbone" and backbone_lr else lr)
        if params:
            groups.append({"params": params, "lr": group_lr, "name": name})
    rest = [p for p in trainable if id(p) not in seen]
    if rest:
        groups.append({"params": rest, "lr": lr, "name": "default"})
    return torch.optim.AdamW(groups, lr=lr, weight_decay=weight_decay)


class _Window:
    """Running sums of the per-step values between two logs."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.n = 0
        self.t0 = time.perf_counter()

    def add(self, values: dict[str, float]) -> None:
        for key, value in values.items():
            self.sums[key] = self.sums.get(key, 0.0) + value
        self.n += 1

    def mean(self) -> dict[str, float]:
        out = {f"train/{k}": v / max(self.n, 1) for k, v in self.sums.items()}
        out["train/steps_per_s"] = self.n / max(time.perf_counter() - self.t0, 1e-9)
        return out


def train(
    policy: nn.Module,
    train_data: BatchSource,
    val_data: BatchSource | None,
    *,
    steps: int,
    batch_size: int,
    lr: float,
    weight_decay: float,
    seed: int,
    ckpt_path: str | Path,
    grad_clip: float | None = None,
    backbone_lr: float | None = None,
    log_every: int = 50,
    val_every: int = 500,
    val_batches: int = 8,
    ckpt_every: int = 1000,
    device: str | torch.device = "auto",
    threads: int | None = None,
    compile: bool = False,
    log_fn: LogFn | None = None,
    extra_ckpt: dict[str, Any] | None = None,
    progress: bool | None = None,
    ddp_find_unused: bool = False,
) -> TrainResult:
    """Train `policy` (forward(batch) -> (loss, metrics)) for `steps` optimizer steps.

    Resumes from `ckpt_path` when it exists and its spec matches `policy.spec()` (a mismatch is
    a one-line ValueError). `extra_ckpt` is stored in the checkpoint; put the validated params
    under "params" and the data stats under "normalizer". `progress`: None shows a rich bar on a
    terminal and plain lines every `val_every` steps otherwise; False shows neither. A plain
    one-line summary is printed at the end either way.
    """
    for name, value in (
        ("steps", steps), ("batch_size", batch_size), ("log_every", log_every),
        ("val_every", val_every), ("val_batches", val_batches), ("ckpt_every", ckpt_every),
    ):  # fmt: skip
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    extra = dict(extra_ckpt or {})
    clash = sorted(set(extra) & set(RESERVED_CKPT_KEYS))
    if clash:
        raise ValueError(f"extra_ckpt must not set the loop's own checkpoint keys {clash}")
    spec_fn = getattr(policy, "spec", None)
    if not callable(spec_fn):
        raise TypeError(f"{type(policy).__name__} has no spec() method; checkpoints need it")

    _set_threads(threads)
    dev = resolve_device(device)
    info = init_distributed(dev)
    try:
        return _train(
            policy, train_data, val_data, info=info, device=dev, steps=steps,
            batch_size=batch_size, lr=lr, weight_decay=weight_decay, seed=seed,
            ckpt_path=Path(ckpt_path), grad_clip=grad_clip, backbone_lr=backbone_lr,
            log_every=log_every, val_every=val_every, val_batches=val_batches,
            ckpt_every=ckpt_every, compile=compile, log_fn=log_fn, extra=extra,
            progress=progress, ddp_find_unused=ddp_find_unused,
        )  # fmt: skip
    finally:
        shutdown(info)


def _train(
    policy: nn.Module,
    train_data: BatchSource,
    val_data: BatchSource | None,
    *,
    info: DistInfo,
    device: torch.device,
    steps: int,
    batch_size: int,
    lr: float,
    weight_decay: float,
    seed: int,
    ckpt_path: Path,
    grad_clip: float | None,
    backbone_lr: float | None,
    log_every: int,
    val_every: int,
    val_batches: int,
    ckpt_every: int,
    compile: bool,
    log_fn: LogFn | None,
    extra: dict[str, Any],
    progress: bool | None,
    ddp_find_unused: bool,
) -> TrainResult:
    if batch_size % info.world_size:
        raise ValueError(
            f"batch_size={batch_size} must be divisible by the world size {info.world_size}"
        )
    local_batch = batch_size // info.world_size
    policy.to(device)
    spec = to_plain(policy.spec())  # type: ignore[operator]
    optimizer = build_optimizer(policy, lr=lr, weight_decay=weight_decay, backbone_lr=backbone_lr)
    settings = {
        "steps": steps, "batch_size": batch_size, "lr": lr, "backbone_lr": backbone_lr,
        "weight_decay": weight_decay, "grad_clip": grad_clip, "seed": seed,
        "world_size": info.world_size,
    }  # fmt: skip

    start_step, last_metrics = 0, {}
    if ckpt_path.exists():
        ckpt = load_policy_checkpoint(ckpt_path, spec)
        start_step = int(ckpt["step"])
        if start_step > steps:
            raise ValueError(
                f"checkpoint {ckpt_path} is at step {start_step}, past steps={steps}; "
                "remove it or raise steps"
            )
        policy.load_state_dict(ckpt["model"])
        lrs = [g["lr"] for g in optimizer.param_groups]
        optimizer.load_state_dict(ckpt["optimizer"])
        for group, group_lr in zip(optimizer.param_groups, lrs, strict=True):
            group["lr"] = group_lr  # the lr of this run, not the checkpoint's
        rngs = ckpt.get("rng") or []
        if len(rngs) == info.world_size:
            set_rng_state(rngs[info.rank])
        else:  # another world size: continue deterministically, though not bit-identically
            seed_everything(seed + 1000 * info.rank + start_step)
        last_metrics = dict(ckpt.get("metrics") or {})
        if info.is_main:
            if to_plain(extra.get("params")) != to_plain(ckpt.get("params")):
                print(f"warning: {ckpt_path} was trained with other params", flush=True)
            print(f"resuming {ckpt_path} from step {start_step}/{steps}", flush=True)
    else:
        seed_everything(seed + 1000 * info.rank)

    model: nn.Module = policy
    if info.enabled:
        model = nn.parallel.DistributedDataParallel(
            policy,
            device_ids=[device.index] if device.type == "cuda" else None,
            find_unused_parameters=ddp_find_unused,
        )
    if compile:
        model = torch.compile(model)  # type: ignore[assignment]
    params = [p for group in optimizer.param_groups for p in group["params"]]
    max_norm = grad_clip if grad_clip else math.inf

    # Fixed validation samples, so successive val losses are comparable (the authors resampled).
    val_idx: list[np.ndarray] = []
    if val_data is not None and info.is_main:
        n_val = min(val_batches * batch_size, len(val_data))
        chosen = np.sort(np.random.default_rng((seed, 7)).choice(len(val_data), n_val, False))
        val_idx = [chosen[lo : lo + batch_size] for lo in range(0, n_val, batch_size)]

    commit = git_commit() if info.is_main else None
    history: list[tuple[int, dict[str, float]]] = []

    def emit(metrics: dict[str, float], step: int) -> None:
        history.append((step, metrics))
        if log_fn is not None:
            log_fn(metrics, step)

    def checkpoint(step: int) -> None:
        rngs = all_gather_objects(rng_state(), info)  # collective: every rank calls it
        if info.enabled:
            _check_replicas(policy, info, step)
        if info.is_main:
            save_checkpoint(
                ckpt_path,
                {
                    "format_version": FORMAT_VERSION,
                    "model": policy.state_dict(),
                    "optimizer": optimizer.state_dict(),
                    "step": step,
                    "spec": spec,
                    "params": extra.get("params"),
                    "normalizer": extra.get("normalizer"),
                    "train": settings,
                    "metrics": last_metrics,
                    "git_commit": commit,
                    "rng": rngs,
                    **{k: v for k, v in extra.items() if k not in ("params", "normalizer")},
                },
            )

    console = Console(stderr=True)
    show_bar = info.is_main and (progress is True or (progress is None and console.is_terminal))
    plain_lines = info.is_main and progress is None and not show_bar
    bar = Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]} steps/s"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
        console=console,
        disable=not show_bar,
    )

    window = _Window()
    t_start = time.perf_counter()
    with bar:
        task = bar.add_task("train", total=steps, completed=start_step, rate="-", status="")
        for step in range(start_step, steps):
            batch = to_device(
                train_data.sample_batch(
                    train_data.random_indices(local_batch, seed, step, info.rank)
                ),
                device,
            )
            model.train()
            loss, metrics = model(batch)
            loss_value = float(loss.detach().item())
            if not math.isfinite(loss_value):
                raise FloatingPointError(
                    f"loss is {loss_value} at step {step}; the last checkpoint is {ckpt_path}"
                )
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(params, max_norm)
            optimizer.step()
            done = step + 1
            window.add(
                {k: as_float(v) for k, v in metrics.items()}
                | {"loss": loss_value, "grad_norm": float(grad_norm.item())}
            )

            if info.is_main and (done % log_every == 0 or done == steps):
                logged = window.mean()
                last_metrics.update(logged)
                emit(logged, done)
                bar.update(
                    task,
                    rate=f"{logged['train/steps_per_s']:.2f}",
                    status=_status(last_metrics),
                )
                window = _Window()
            if val_data is not None and val_idx and (done % val_every == 0 or done == steps):
                val = evaluate_loss(policy, val_data, batch_size=batch_size, device=device,
                                    batches=val_idx)  # fmt: skip
                val = {f"val/{k}": v for k, v in val.items()}
                last_metrics.update(val)
                emit(val, done)
                bar.update(task, status=_status(last_metrics))
            if plain_lines and (done % val_every == 0 or done == steps):
                print(f"step {done}/{steps} {_status(last_metrics)}", flush=True)
            if done % ckpt_every == 0 or done == steps:
                checkpoint(done)
            bar.update(task, completed=done)
    wall = time.perf_counter() - t_start
    barrier(info)  # the final checkpoint exists before any rank returns

    n_done = steps - start_step
    result = TrainResult(
        step=steps,
        start_step=start_step,
        train_loss=last_metrics.get("train/loss"),
        val_loss=last_metrics.get("val/loss"),
        steps_per_s=n_done / wall if n_done and wall > 0 else 0.0,
        wall_s=wall,
        ckpt_path=ckpt_path,
        history=history,
    )
    if info.is_main:
        print(_summary(result), flush=True)
    return result


def _check_replicas(policy: nn.Module, info: DistInfo, step: int) -> None:
    """Warn when DDP replicas drifted apart: DDP syncs gradients, not in-place edits.

    A module that rewrites its own parameters from local data (a VQ codebook initialised or
    revived from the rank's batch) must broadcast them itself, or ranks train different models.
    """
    named = list(policy.named_parameters())
    sums = [float(p.detach().double().sum()) for _, p in named]
    gathered = cast(list[list[float]], all_gather_objects(sums, info))
    if info.is_main:
        differ = [n for i, (n, _) in enumerate(named) if any(g[i] != sums[i] for g in gathered)]
        if differ:
            print(
                f"warning: step {step}: DDP replicas differ in {len(differ)} parameters "
                f"({', '.join(differ[:3])}{', ...' if len(differ) > 3 else ''}); "
                "only rank 0's are saved",
                flush=True,
            )


def _status(m: dict[str, float]) -> str:
    parts = [f"loss {m['train/loss']:.4g}"] if "train/loss" in m else []
    if "val/loss" in m:
        parts.append(f"val {m['val/loss']:.4g}")
    return " ".join(parts)


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def _summary(r: TrainResult) -> str:
    resumed = f" (resumed at {r.start_step})" if r.start_step else ""
    return (
        f"train: {r.step} steps{resumed} in {r.wall_s:.1f} s, {r.steps_per_s:.2f} steps/s, "
        f"loss {_fmt(r.train_loss)}, val {_fmt(r.val_loss)}, checkpoint {r.ckpt_path}"
    )


__all__ = ["TrainResult", "build_optimizer", "evaluate_loss", "train"]
