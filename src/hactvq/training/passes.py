"""Gradient-free passes over a dataset: mean loss (validation), per-sample outputs (encoding)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor, nn


class BatchSource(Protocol):
    """What the loop needs from a dataset (`hactvq.data.dataset.ChunkDataset` is one)."""

    def __len__(self) -> int: ...

    def sample_batch(self, idx: np.ndarray) -> dict[str, Tensor]: ...

    def random_indices(
        self, batch_size: int, seed: int, step: int, rank: int = 0
    ) -> np.ndarray: ...

    def iter_sequential(self, batch_size: int) -> Iterator[dict[str, Tensor]]: ...


def to_device(batch: dict[str, Tensor], device: torch.device) -> dict[str, Tensor]:
    non_blocking = device.type == "cuda"
    return {k: v.to(device, non_blocking=non_blocking) for k, v in batch.items()}


def as_float(v: Any) -> float:
    """A metric value (float, int or 0-d tensor) as a float."""
    return float(v.detach().item()) if isinstance(v, Tensor) else float(v)


class _Mode:
    """Put a module in eval mode for a pass and restore its previous mode afterwards."""

    def __init__(self, module: nn.Module | None) -> None:
        self.module, self.was_training = module, bool(module is not None and module.training)

    def __enter__(self) -> None:
        if self.module is not None:
            self.module.eval()

    def __exit__(self, *exc: object) -> None:
        if self.module is not None:
            self.module.train(self.was_training)


@torch.no_grad()
def evaluate_loss(
    policy: nn.Module,
    data: BatchSource,
    *,
    batch_size: int,
    device: torch.device | str = "cpu",
    batches: Iterable[np.ndarray] | None = None,
) -> dict[str, float]:
    """Sample-weighted mean of the policy's loss and metrics, in eval mode.

    `batches` are index arrays into `data`; without them, one sequential pass over all of it.
    Returns {"loss": ..., <metric>: ...}.
    """
    device = torch.device(device)
    if batches is None:
        batches = (
            np.arange(lo, min(lo + batch_size, len(data))) for lo in range(0, len(data), batch_size)
        )
    sums: dict[str, float] = {}
    n = 0
    with _Mode(policy):
        for idx in batches:
            loss, metrics = policy(to_device(data.sample_batch(idx), device))
            b = len(idx)
            for key, value in {"loss": loss, **metrics}.items():
                sums[key] = sums.get(key, 0.0) + as_float(value) * b
            n += b
    if n == 0:
        raise ValueError("evaluate_loss got no samples")
    return {key: total / n for key, total in sums.items()}


@torch.no_grad()
def full_pass(
    fn: Callable[[dict[str, Tensor]], dict[str, Tensor]],
    data: BatchSource,
    *,
    batch_size: int,
    device: torch.device | str = "cpu",
) -> dict[str, np.ndarray]:
    """Run `fn` (e.g. `gcact.encode`) over every sample in order; outputs concatenated as numpy.

    Row p of each output belongs to sample position p, i.e. global frame `data.frame_index[p]`.
    When `fn` is a bound method of an nn.Module, the module is in eval mode for the pass.
    """
    device = torch.device(device)
    owner = getattr(fn, "__self__", None)
    parts: dict[str, list[np.ndarray]] = {}
    with _Mode(owner if isinstance(owner, nn.Module) else None):
        for batch in data.iter_sequential(batch_size):
            out = fn(to_device(batch, device))
            for key, value in out.items():
                parts.setdefault(key, []).append(value.detach().cpu().numpy())
    return {key: np.concatenate(chunks) for key, chunks in parts.items()}
