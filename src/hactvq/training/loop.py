"""One training loop for both levels: GC-ACT (train_gcact) and the TO-Transformer (train_to).

```
for step in [start_step, steps):
    batch  = data.sample_batch(data.random_indices(B / world, seed, step, rank))
    loss, metrics = policy(batch)                      # the policy contract
    (forward under bf16 autocast where train_*.precision resolves to bf16)
    AdamW step on clip_grad_norm_(grads, grad_clip)
    every log_every:  log_fn({"train/loss", "train/grad_norm", "train/<metric>", ...}, step)
    every val_every:  log_fn({"val/loss", "val/<metric>"}, step)   # fixed validation samples
    every ckpt_every:  atomic resumable checkpoint at run.ckpt_path (training/checkpoint.py)
at the end: the finished model, written by run.save_model (the stages: safetensors + JSON; by
            default a `.pt` record at run.model_path), then the checkpoint is removed: a kill
            before the model is written leaves a run to resume
```

Batches are a pure function of (seed, rank, step) and the checkpoint carries the model, the
optimizer, every RNG state, the logged history and the open log window, so a run resumed from
its checkpoint writes the same model files, byte for byte, as an uninterrupted one.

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
from torch import nn

from hactvq.config import TrainConfig
from hactvq.models.base import to_plain
from hactvq.progress import eta, on_terminal, progress_bar
from hactvq.provenance import git_commit
from hactvq.training.checkpoint import (
    FORMAT_VERSION,
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
    spec_mismatch,
)
from hactvq.training.device import (
    autocast,
    resolve_device,
    resolve_precision,
    rng_state,
    seed_everything,
    set_rng_state,
)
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
    "format_version",
    "kind",
    "finished",
    "fingerprint",
    "model",
    "optimizer",
    "step",
    "spec",
    "train",
    "metrics",
    "history",
    "git_commit",
    "rng",
    "window",
    "best",
    "kept",
)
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
    kept: dict[str, Any] = field(default_factory=dict)  # which weights the model holds


def lr_scale(cfg: TrainConfig, step: int) -> float:
    """The factor on every group's lr at optimizer step `step` (0-based) of `cfg.steps`:
    1 (constant), or a half cosine from 1 at the first step to 0 after the last (cosine, as
    diffusion_policy and LeRobot's diffusion policy schedule their AdamW)."""
    if cfg.lr_schedule == "constant":
        return 1.0
    return 0.5 * (1.0 + math.cos(math.pi * step / cfg.steps))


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
        return _adamw([{"params": trainable, "name": "default"}], lr, weight_decay)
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
    return _adamw(groups, lr, weight_decay)


def _adamw(groups: list[dict[str, Any]], lr: float, weight_decay: float) -> torch.optim.AdamW:
    # fused: one kernel for all parameters. On a 2-core CPU it takes the small models' step
    # from 45 to 42 ms (ACT) and 55 to 51 ms (HACT-Vq), against the default for-each update.
    return torch.optim.AdamW(groups, lr=lr, weight_decay=weight_decay, fused=True)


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


class TrainingDiverged(ValueError, FloatingPointError):
    """The loss became NaN or infinite: too high a learning rate, or no gradient clipping. A
    ValueError, so a stage says it in one line (exit 2) instead of a traceback."""


@dataclass(frozen=True)
class TrainRun:
    """The settings of one training run and the files it writes: everything `train` needs
    besides the policy, its data and the metrics callback. One object, so that a caller (a
    stage, the screening, a test) says what differs from run to run and nothing else, and a
    bad setting is refused when the run is described, before a model is moved or a file read.

    Fields:
        cfg: the train section (`train_gcact` / `train_to`): steps, batch, optimizer, cadence.
        seed: batches, dropout and the validation samples are functions of it (>= 0).
        ckpt_path: the resumable checkpoint, written every `cfg.ckpt_every` steps and removed
            once the finished model is written.
        model_path: the finished model: a `.pt` record when `save_model` is None; otherwise
            what the result names (the stages pass their JSON config).
        fingerprint: hash of the params and data the run reads; a checkpoint with another is
            not resumed (one line says so and training starts afresh).
        extra_ckpt: stored in both files: the params the run reads under "settings", the data
            stats under "normalizer"; it must not set the loop's own keys.
        save_model: writes the finished model's record (experiment/common.py's safetensors +
            JSON writer in the stages); None: a `.pt` at `model_path`.
        device: "auto", "cpu", "cuda", ... (training/device.py's resolve_device).
        threads: torch's intra-op threads (None: torch's default).
        progress: None shows a bar on a terminal and plain lines every `cfg.val_every` steps
            otherwise; False shows neither.
        ddp_find_unused: DDP's find_unused_parameters, for a policy some of whose parameters
            get no gradient in a step.
    """

    cfg: TrainConfig
    seed: int
    ckpt_path: Path
    model_path: Path
    fingerprint: dict[str, str] = field(default_factory=dict)
    extra_ckpt: dict[str, Any] = field(default_factory=dict)
    save_model: Callable[[dict[str, Any]], Any] | None = None
    device: str | torch.device = "auto"
    threads: int | None = None
    progress: bool | None = None
    ddp_find_unused: bool = False

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"seed must be >= 0, got {self.seed}")
        clash = sorted(set(self.extra_ckpt or {}) & set(RESERVED_CKPT_KEYS))
        if clash:
            raise ValueError(f"extra_ckpt must not set the loop's own checkpoint keys {clash}")
        # Copies: a caller's later edit of its dicts cannot change what the files record.
        fixed = {
            "ckpt_path": Path(self.ckpt_path),
            "model_path": Path(self.model_path),
            "fingerprint": dict(self.fingerprint or {}),
            "extra_ckpt": dict(self.extra_ckpt or {}),
        }
        for name, value in fixed.items():
            object.__setattr__(self, name, value)


def train(
    policy: nn.Module,
    train_data: BatchSource,
    val_data: BatchSource | None,
    run: TrainRun,
    log_fn: LogFn | None = None,
) -> TrainResult:
    """Train `policy` (forward(batch) -> (loss, metrics)) as `run` says (see TrainRun), with
    every logged metric also passed to `log_fn(metrics, step)` (MLflow in the stages). A
    checkpoint is resumed only when its fingerprint and spec match this run's, so a run never
    continues a different model. A one-line summary ends the run.
    """
    if not callable(getattr(policy, "spec", None)):
        raise TypeError(f"{type(policy).__name__} has no spec() method; checkpoints need it")

    _set_threads(run.threads)
    dev = resolve_device(run.device)
    info = init_distributed(dev)
    try:
        return _Trainer(policy, train_data, val_data, run, info, dev, log_fn).fit()
    finally:
        shutdown(info)


@dataclass
class _State:
    """What changes as a run goes: the resumable part of a checkpoint besides the weights."""

    step: int = 0
    metrics: dict[str, float] = field(default_factory=dict)
    history: list[tuple[int, dict[str, float]]] = field(default_factory=list)
    window: _Window = field(default_factory=_Window)
    # keep=best_val: the weights of the validation pass with the least loss so far
    best: dict[str, Any] | None = None  # {"step", "val_loss", "model"}


class _Trainer:
    """One run, step by step: resume, wrap (DDP / compile), update, log, validate, save."""

    def __init__(
        self,
        policy: nn.Module,
        train_data: BatchSource,
        val_data: BatchSource | None,
        run: TrainRun,
        info: DistInfo,
        device: torch.device,
        log_fn: LogFn | None,
    ) -> None:
        cfg = run.cfg
        if cfg.batch_size % info.world_size:
            raise ValueError(
                f"batch_size={cfg.batch_size} must be divisible by the world size {info.world_size}"
            )
        self.policy, self.train_data, self.val_data = policy, train_data, val_data
        self.run, self.cfg, self.info, self.device, self.log_fn = run, cfg, info, device, log_fn
        self.local_batch = cfg.batch_size // info.world_size
        policy.to(device)
        self.precision = resolve_precision(cfg.precision, device, has_cnn(policy))
        self.spec = to_plain(policy.spec())  # type: ignore[operator]
        self.optimizer = build_optimizer(
            policy, lr=cfg.lr, weight_decay=cfg.weight_decay, backbone_lr=cfg.backbone_lr
        )
        self.base_lrs = [group["lr"] for group in self.optimizer.param_groups]
        self.state = _resume(run, policy, self.optimizer, self.spec, info)
        self.start_step = self.state.step
        self.model = self._wrap()
        self.params = [p for group in self.optimizer.param_groups for p in group["params"]]
        self.val_idx = _validation_batches(val_data, run, info)
        self.commit = git_commit() if info.is_main else None

    def _wrap(self) -> nn.Module:
        model: nn.Module = self.policy
        if self.info.enabled:
            model = nn.parallel.DistributedDataParallel(
                self.policy,
                device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=self.run.ddp_find_unused,
            )
        if self.cfg.compile:
            model = torch.compile(model)  # type: ignore[assignment]
        return model

    # -------------------------------------------------------------------- one step

    def update(self, step: int) -> None:
        """One optimisation step on this rank's batch of `step` (LeRobot's update_policy)."""
        idx = self.train_data.random_indices(self.local_batch, self.run.seed, step, self.info.rank)
        batch = to_device(self.train_data.sample_batch(idx), self.device)
        self.model.train()
        # Only the forward runs under autocast (its backward follows the forward's dtypes);
        # weights, gradients and AdamW's state stay fp32, and validation passes run in fp32, as
        # the model is used after training.
        with autocast(self.device, self.precision):
            loss, metrics = self.model(batch)
        loss_value = float(loss.detach().item())
        if not math.isfinite(loss_value):
            ckpt = self.run.ckpt_path
            last = f"the last checkpoint is {ckpt}" if ckpt.exists() else "no checkpoint yet"
            raise TrainingDiverged(
                f"loss is {loss_value} at step {step} (lr {self.cfg.lr}, "
                f"grad_clip {self.cfg.grad_clip}); {last}"
            )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        max_norm = self.cfg.grad_clip if self.cfg.grad_clip else math.inf
        grad_norm = torch.nn.utils.clip_grad_norm_(self.params, max_norm)
        scale = lr_scale(self.cfg, step)  # a function of the step alone: resumes need no state
        for group, base_lr in zip(self.optimizer.param_groups, self.base_lrs, strict=True):
            group["lr"] = base_lr * scale
        self.optimizer.step()
        self.state.window.add(
            {k: as_float(v) for k, v in metrics.items()}
            | {"loss": loss_value, "grad_norm": float(grad_norm.item())}
        )

    def emit(self, metrics: dict[str, float], step: int) -> None:
        """To MLflow as they are; to the history (what files hold) without timings."""
        if self.log_fn is not None:
            self.log_fn(metrics, step)
        kept = {k: v for k, v in metrics.items() if k not in TIMING_KEYS}
        self.state.history.append((step, kept))
        self.state.metrics.update(kept)

    def log(self, done: int) -> float:
        """The mean of the steps since the last log; returns their steps/s."""
        rate = self.state.window.rate()
        self.emit(self.state.window.mean() | {"train/steps_per_s": rate}, done)
        self.state.window = _Window()
        return rate

    def validate(self, done: int) -> None:
        assert self.val_data is not None
        val = evaluate_loss(
            self.policy,
            self.val_data,
            batch_size=self.cfg.batch_size,
            device=self.device,
            batches=self.val_idx,
        )
        self.emit({f"val/{k}": v for k, v in val.items()}, done)
        best = self.state.best
        if self.cfg.keep == "best_val" and (best is None or val["loss"] < best["val_loss"]):
            weights = {k: v.detach().clone() for k, v in self.policy.state_dict().items()}
            self.state.best = {"step": done, "val_loss": val["loss"], "model": weights}

    # -------------------------------------------------------------------- files

    def record(self, kind: str, step: int) -> dict[str, Any]:
        """The dict of a model file (`kind` "model") or of a resumable checkpoint."""
        extra = self.run.extra_ckpt
        return {
            "format_version": FORMAT_VERSION,
            "kind": kind,
            "finished": kind == "model",
            "fingerprint": self.run.fingerprint,
            "settings": extra.get("settings"),
            "model": self.kept_weights() if kind == "model" else self.policy.state_dict(),
            "kept": self.kept(),
            "spec": self.spec,
            "normalizer": extra.get("normalizer"),
            "train": self.settings(),
            "step": step,
            "metrics": dict(self.state.metrics),
            "history": [[s, m] for s, m in self.state.history],
            **{k: v for k, v in extra.items() if k not in ("settings", "normalizer")},
        }

    def kept(self) -> dict[str, Any]:
        """Which weights a finished model holds: {"rule", "step", "val_loss"}."""
        best = self.state.best
        if self.cfg.keep == "best_val" and best is not None:
            return {"rule": "best_val", "step": best["step"], "val_loss": best["val_loss"]}
        return {
            "rule": "last",
            "step": self.cfg.steps,
            "val_loss": self.state.metrics.get("val/loss"),
        }

    def kept_weights(self) -> dict[str, Any]:
        best = self.state.best
        return best["model"] if self.cfg.keep == "best_val" and best else self.policy.state_dict()

    def settings(self) -> dict[str, Any]:
        """The loop's own settings, as the model file records them."""
        cfg = self.cfg
        return {
            "steps": cfg.steps,
            "batch_size": cfg.batch_size,
            "lr": cfg.lr,
            "lr_schedule": cfg.lr_schedule,
            "backbone_lr": cfg.backbone_lr,
            "weight_decay": cfg.weight_decay,
            "grad_clip": cfg.grad_clip,
            "keep": cfg.keep,
            "seed": self.run.seed,
            "world_size": self.info.world_size,
            "precision": self.precision,
        }

    def checkpoint(self, step: int) -> None:
        rngs = all_gather_objects(rng_state(), self.info)  # collective: every rank calls it
        if self.info.enabled:
            _check_replicas(self.policy, self.info, step)
        if self.info.is_main:
            save_checkpoint(
                self.run.ckpt_path,
                {
                    **self.record("checkpoint", step),
                    "optimizer": self.optimizer.state_dict(),
                    "rng": rngs,
                    "window": self.state.window.state(),
                    "git_commit": self.commit,
                    "best": self.state.best,
                },
            )

    def finish(self) -> None:
        """The finished model, then no checkpoint: nothing is left to resume. Killed before the
        model is written, the checkpoint lets the rerun resume instead of training from step 0
        (DVC deletes the model files of a stage it reruns)."""
        if self.info.enabled:
            _check_replicas(self.policy, self.info, self.cfg.steps)
        if self.info.is_main:
            record = self.record("model", self.cfg.steps)
            if self.run.save_model is None:
                save_checkpoint(self.run.model_path, record)
            else:
                self.run.save_model(record)
            self.run.ckpt_path.unlink(missing_ok=True)
        barrier(self.info)  # the model exists before any rank returns

    # -------------------------------------------------------------------- the run

    def fit(self) -> TrainResult:
        cfg, main, progress = self.cfg, self.info.is_main, self.run.progress
        show = main and (progress is True or (progress is None and on_terminal()))
        plain_lines = main and progress is None and not show
        bar = progress_bar(
            "train", ["{task.fields[rate]} steps/s", "{task.fields[status]}"], show=show
        )
        t_start = time.perf_counter()
        with bar:
            task = bar.add_task(
                "train", total=cfg.steps, completed=self.start_step, rate="-", status=""
            )
            for step in range(self.start_step, cfg.steps):
                self.update(step)
                done = step + 1
                last = done == cfg.steps
                if main and (done % cfg.log_every == 0 or last):
                    bar.update(task, rate=f"{self.log(done):.2f}")
                if (
                    self.val_data is not None
                    and self.val_idx
                    and (done % cfg.val_every == 0 or last)
                ):
                    self.validate(done)
                bar.update(task, completed=done, status=_status(self.state.metrics))
                if plain_lines and (done % cfg.val_every == 0 or last):
                    print(
                        f"step {done}/{cfg.steps} {_status(self.state.metrics)} "
                        f"eta {eta(bar, task)}",
                        flush=True,
                    )
                if done % cfg.ckpt_every == 0 and not last:
                    self.checkpoint(done)
        wall = time.perf_counter() - t_start
        self.finish()
        return self.result(wall)

    def result(self, wall: float) -> TrainResult:
        n_done = self.cfg.steps - self.start_step
        result = TrainResult(
            step=self.cfg.steps,
            start_step=self.start_step,
            train_loss=self.state.metrics.get("train/loss"),
            val_loss=self.state.metrics.get("val/loss"),
            steps_per_s=n_done / wall if n_done and wall > 0 else 0.0,
            wall_s=wall,
            model_path=self.run.model_path,
            history=list(self.state.history),
            kept=self.kept(),
        )
        if self.info.is_main:
            print(_summary(result), flush=True)
        return result


def has_cnn(policy: nn.Module) -> bool:
    """Whether `policy` convolves images (what `precision: auto` turns bf16 on for)."""
    return any(isinstance(m, nn.Conv2d) for m in policy.modules())


def _resume(
    run: TrainRun,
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
        print(f"resuming {run.ckpt_path} from step {step}/{run.cfg.steps}", flush=True)
    if not info.is_main:  # only rank 0 logs and writes
        return _State(step)
    history = [(int(s), dict(m)) for s, m in ckpt.get("history") or []]
    return _State(
        step,
        dict(ckpt.get("metrics") or {}),
        history,
        _Window.from_state(ckpt.get("window")),
        ckpt.get("best"),
    )


def _own_checkpoint(run: TrainRun, spec: dict[str, Any], info: DistInfo) -> dict[str, Any] | None:
    """This run's checkpoint, or None (none, unreadable, or another run's: said in one line)."""
    if not run.ckpt_path.exists():
        return None
    try:
        ckpt = load_checkpoint(run.ckpt_path, kind="checkpoint")
    except CheckpointError as e:
        why = str(e)
    else:
        diff = spec_mismatch(ckpt["spec"], spec)
        same = ckpt["fingerprint"] == run.fingerprint and diff is None
        if same and ckpt["step"] <= run.cfg.steps:
            return ckpt
        why = f"{run.ckpt_path}: written by another run (other params, data or model)"
    if info.is_main:
        print(f"{why}; starting afresh", flush=True)
    return None


def _validation_batches(
    val_data: BatchSource | None, run: TrainRun, info: DistInfo
) -> list[np.ndarray]:
    """Fixed validation samples, so successive val losses are comparable (the authors resampled)."""
    if val_data is None or not info.is_main:
        return []
    batch = run.cfg.batch_size
    n_val = min(run.cfg.val_batches * batch, len(val_data))
    chosen = np.sort(np.random.default_rng((run.seed, 7)).choice(len(val_data), n_val, False))
    return [chosen[lo : lo + batch] for lo in range(0, n_val, batch)]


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


__all__ = [
    "TrainResult",
    "TrainRun",
    "TrainingDiverged",
    "build_optimizer",
    "evaluate_loss",
    "lr_scale",
    "train",
]
