"""One training loop for both levels: GC-ACT (train_gcact) and the TO-Transformer (train_to).

```
for step in [start_step, steps):
    batch  = data.sample_batch(data.random_indices(B / world, seed, step, rank))
    loss, metrics = policy(batch)                      # the policy contract
    AdamW step on clip_grad_norm_(grads, grad_clip)
    every log_every:  log_fn({"train/loss", "train/grad_norm", "train/<metric>", ...}, step)
    every val_every:  log_fn({"val/loss", "val/<metric>"}, step)   # fixed validation samples
    every ckpt_every:  atomic resumable checkpoint at ckpt_path (see training/checkpoint.py)
at the end: the finished model at model_path; the checkpoint is removed
```

Batches are a pure function of (seed, rank, step) and the checkpoint carries the model, the
optimizer, every RNG state, the logged history and the open log window, so a run resumed from
its checkpoint writes the same model file, byte for byte, as an uninterrupted one.

Under torchrun (WORLD_SIZE > 1) the policy is wrapped in DDP, each rank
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
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
    spec_mismatch,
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
# Keys the loop writes itself; extra_ckpt may add others (and sets "settings" / "normalizer").
RESERVED_CKPT_KEYS = (
    "format_version", "kind", "finished", "fingerprint", "model", "optimizer", "step", "spec",
    "train", "metrics", "history", "git_commit", "rng", "window",
)  # fmt: skip
# Logged to MLflow but kept out of every file: a timing would make outputs differ run to run.
TIMING_KEYS = ("train/steps_per_s",)


@dataclass
class TrainResult:
    step: int  # optimizer steps done in total (== steps)
    start_step: int  # 0, or the step the run resumed from
    train_loss: float | None  # mean over the last log window
    val_loss: float | None  # the last validation loss (None without val_data)
    steps_per_s: float  # training throughput of this invocation
    wall_s: float
    model_path: Path  # the finished model
    history: list[tuple[int, dict[str, float]]] = field(default_factory=list)  # minus timings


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
        return {f"train/{k}": v / max(self.n, 1) for k, v in self.sums.items()}

    def rate(self) -> float:
        return self.n / max(time.perf_counter() - self.t0, 1e-9)

    def state(self) -> dict[str, Any]:
        """What a checkpoint keeps, so a window cut by a resume averages the same steps."""
        return {"sums": dict(self.sums), "n": self.n}

    @classmethod
    def from_state(cls, state: dict[str, Any] | None) -> _Window:
        window = cls()
        if state:
            window.sums, window.n = dict(state["sums"]), int(state["n"])
        return window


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
    model_path: str | Path,
    fingerprint: dict[str, str] | None = None,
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

    Resumable checkpoints go to `ckpt_path` every `ckpt_every` steps; at the end the finished
    model is written to `model_path` (training/checkpoint.py) and the checkpoint is removed.
    A checkpoint is resumed only when its `fingerprint` (hash of the params and data the run
    reads) and spec match this run's; any other is reported in one line and training starts
    afresh, so a run never continues a different model. `extra_ckpt` is stored in both files:
    put the params the run reads under "settings" and the data stats under "normalizer".
    `progress`: None shows a rich bar on a terminal and plain lines every `val_every` steps
    otherwise; False shows neither. A plain one-line summary is printed at the end either way.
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
    run = _Run(
        steps=steps, batch_size=batch_size, seed=seed, ckpt_path=Path(ckpt_path),
        model_path=Path(model_path), fingerprint=dict(fingerprint or {}), log_every=log_every,
        val_every=val_every, val_batches=val_batches, ckpt_every=ckpt_every, extra=extra,
        settings={
            "steps": steps, "batch_size": batch_size, "lr": lr, "backbone_lr": backbone_lr,
            "weight_decay": weight_decay, "grad_clip": grad_clip, "seed": seed,
            "world_size": info.world_size,
        },
    )  # fmt: skip
    try:
        return _train(
            policy, train_data, val_data, run, info=info, device=dev, lr=lr,
            weight_decay=weight_decay, grad_clip=grad_clip, backbone_lr=backbone_lr,
            compile=compile, log_fn=log_fn, progress=progress, ddp_find_unused=ddp_find_unused,
        )  # fmt: skip
    finally:
        shutdown(info)


@dataclass
class _Run:
    """The settings of one training run, and what it writes."""

    steps: int
    batch_size: int
    seed: int
    ckpt_path: Path
    model_path: Path
    fingerprint: dict[str, str]
    log_every: int
    val_every: int
    val_batches: int
    ckpt_every: int
    extra: dict[str, Any]
    settings: dict[str, Any]


@dataclass
class _State:
    """What changes as a run goes: the resumable part of a checkpoint besides the weights."""

    step: int = 0
    metrics: dict[str, float] = field(default_factory=dict)
    history: list[tuple[int, dict[str, float]]] = field(default_factory=list)
    window: _Window = field(default_factory=_Window)


def _resume(
    run: _Run,
    policy: nn.Module,
    optimizer: torch.optim.Optimizer,
    spec: dict[str, Any],
    info: DistInfo,
) -> _State:
    """Load this run's checkpoint if there is one; otherwise seed and start at step 0."""
    ckpt = _own_checkpoint(run, spec, info)
    if ckpt is None:
        seed_everything(run.seed + 1000 * info.rank)
        return _State()
    policy.load_state_dict(ckpt["model"])
    lrs = [g["lr"] for g in optimizer.param_groups]
    optimizer.load_state_dict(ckpt["optimizer"])
    for group, group_lr in zip(optimizer.param_groups, lrs, strict=True):
        group["lr"] = group_lr  # the lr of this run, not the checkpoint's
    step = int(ckpt["step"])
    rngs = ckpt.get("rng") or []
    if len(rngs) == info.world_size:
        set_rng_state(rngs[info.rank])
    else:  # another world size: continue deterministically, though not bit-identically
        seed_everything(run.seed + 1000 * info.rank + step)
    if info.is_main:
        print(f"resuming {run.ckpt_path} from step {step}/{run.steps}", flush=True)
    if not info.is_main:  # only rank 0 logs and writes
        return _State(step)
    history = [(int(s), dict(m)) for s, m in ckpt.get("history") or []]
    return _State(step, dict(ckpt.get("metrics") or {}), history,
                  _Window.from_state(ckpt.get("window")))  # fmt: skip


def _own_checkpoint(run: _Run, spec: dict[str, Any], info: DistInfo) -> dict[str, Any] | None:
    """This run's checkpoint, or None (none, unreadable, or another run's: said in one line)."""
    if not run.ckpt_path.exists():
        return None
    try:
        ckpt = load_checkpoint(run.ckpt_path, kind="checkpoint")
    except CheckpointError as e:
        why = str(e)
    else:
        diff = spec_mismatch(ckpt["spec"], spec)
        if ckpt["fingerprint"] == run.fingerprint and diff is None and ckpt["step"] <= run.steps:
            return ckpt
        why = f"{run.ckpt_path}: written by another run (other params, data or model)"
    if info.is_main:
        print(f"{why}; starting afresh", flush=True)
    return None


def _train(
    policy: nn.Module,
    train_data: BatchSource,
    val_data: BatchSource | None,
    run: _Run,
    *,
    info: DistInfo,
    device: torch.device,
    lr: float,
    weight_decay: float,
    grad_clip: float | None,
    backbone_lr: float | None,
    compile: bool,
    log_fn: LogFn | None,
    progress: bool | None,
    ddp_find_unused: bool,
) -> TrainResult:
    if run.batch_size % info.world_size:
        raise ValueError(
            f"batch_size={run.batch_size} must be divisible by the world size {info.world_size}"
        )
    local_batch = run.batch_size // info.world_size
    steps = run.steps
    policy.to(device)
    spec = to_plain(policy.spec())  # type: ignore[operator]
    optimizer = build_optimizer(policy, lr=lr, weight_decay=weight_decay, backbone_lr=backbone_lr)
    state = _resume(run, policy, optimizer, spec, info)
    start_step = state.step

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
    val_idx = _validation_batches(val_data, run, info)
    commit = git_commit() if info.is_main else None

    def emit(metrics: dict[str, float], step: int) -> None:
        if log_fn is not None:
            log_fn(metrics, step)
        kept = {k: v for k, v in metrics.items() if k not in TIMING_KEYS}
        state.history.append((step, kept))
        state.metrics.update(kept)

    def record(kind: str, step: int) -> dict[str, Any]:
        return {
            "format_version": FORMAT_VERSION,
            "kind": kind,
            "finished": kind == "model",
            "fingerprint": run.fingerprint,
            "settings": run.extra.get("settings"),
            "model": policy.state_dict(),
            "spec": spec,
            "normalizer": run.extra.get("normalizer"),
            "train": run.settings,
            "step": step,
            "metrics": dict(state.metrics),
            "history": [[s, m] for s, m in state.history],
            **{k: v for k, v in run.extra.items() if k not in ("settings", "normalizer")},
        }

    def checkpoint(step: int) -> None:
        rngs = all_gather_objects(rng_state(), info)  # collective: every rank calls it
        if info.enabled:
            _check_replicas(policy, info, step)
        if info.is_main:
            save_checkpoint(run.ckpt_path, {
                **record("checkpoint", step), "optimizer": optimizer.state_dict(),
                "rng": rngs, "window": state.window.state(), "git_commit": commit,
            })  # fmt: skip

    bar, show_bar = _progress_bar(progress, info)
    plain_lines = info.is_main and progress is None and not show_bar
    t_start = time.perf_counter()
    with bar:
        task = bar.add_task("train", total=steps, completed=start_step, rate="-", status="")
        for step in range(start_step, steps):
            batch = to_device(
                train_data.sample_batch(
                    train_data.random_indices(local_batch, run.seed, step, info.rank)
                ),
                device,
            )
            model.train()
            loss, metrics = model(batch)
            loss_value = float(loss.detach().item())
            if not math.isfinite(loss_value):
                raise FloatingPointError(
                    f"loss is {loss_value} at step {step}; the last checkpoint is "
                    f"{run.ckpt_path}"
                )
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(params, max_norm)
            optimizer.step()
            done = step + 1
            state.window.add(
                {k: as_float(v) for k, v in metrics.items()}
                | {"loss": loss_value, "grad_norm": float(grad_norm.item())}
            )

            if info.is_main and (done % run.log_every == 0 or done == steps):
                rate = state.window.rate()
                emit(state.window.mean() | {"train/steps_per_s": rate}, done)
                bar.update(task, rate=f"{rate:.2f}", status=_status(state.metrics))
                state.window = _Window()
            if val_data is not None and val_idx and (done % run.val_every == 0 or done == steps):
                val = evaluate_loss(policy, val_data, batch_size=run.batch_size, device=device,
                                    batches=val_idx)  # fmt: skip
                emit({f"val/{k}": v for k, v in val.items()}, done)
                bar.update(task, status=_status(state.metrics))
            if plain_lines and (done % run.val_every == 0 or done == steps):
                print(f"step {done}/{steps} {_status(state.metrics)}", flush=True)
            if done % run.ckpt_every == 0 and done < steps:
                checkpoint(done)
            bar.update(task, completed=done)
    wall = time.perf_counter() - t_start
    if info.enabled:
        _check_replicas(policy, info, steps)
    if info.is_main:
        save_checkpoint(run.model_path, record("model", steps))
        run.ckpt_path.unlink(missing_ok=True)  # finished: nothing is left to resume
    barrier(info)  # the model exists before any rank returns

    n_done = steps - start_step
    result = TrainResult(
        step=steps,
        start_step=start_step,
        train_loss=state.metrics.get("train/loss"),
        val_loss=state.metrics.get("val/loss"),
        steps_per_s=n_done / wall if n_done and wall > 0 else 0.0,
        wall_s=wall,
        model_path=run.model_path,
        history=list(state.history),
    )
    if info.is_main:
        print(_summary(result), flush=True)
    return result


def _validation_batches(
    val_data: BatchSource | None, run: _Run, info: DistInfo
) -> list[np.ndarray]:
    """Fixed validation samples, so successive val losses are comparable (the authors resampled)."""
    if val_data is None or not info.is_main:
        return []
    n_val = min(run.val_batches * run.batch_size, len(val_data))
    chosen = np.sort(np.random.default_rng((run.seed, 7)).choice(len(val_data), n_val, False))
    return [chosen[lo : lo + run.batch_size] for lo in range(0, n_val, run.batch_size)]


def _progress_bar(progress: bool | None, info: DistInfo) -> tuple[Progress, bool]:
    console = Console(stderr=True)
    show = info.is_main and (progress is True or (progress is None and console.is_terminal))
    bar = Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]} steps/s"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
        console=console,
        disable=not show,
    )
    return bar, show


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
        f"loss {_fmt(r.train_loss)}, val {_fmt(r.val_loss)}, model {r.model_path}"
    )


__all__ = ["TrainResult", "build_optimizer", "evaluate_loss", "train"]
