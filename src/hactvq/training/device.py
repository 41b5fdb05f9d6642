"""Device choice, CPU threads and seeding."""

from __future__ import annotations

import os
import random
from typing import Any, cast

import numpy as np
import torch


def resolve_device(name: str | torch.device = "auto") -> torch.device:
    """Pick the device: "auto" is cuda when available else cpu; "cuda" without a GPU is an error.

    Under torchrun (LOCAL_RANK set) a CUDA device is the process's own GPU, cuda:LOCAL_RANK.
    """
    if isinstance(name, torch.device):
        return name
    if name not in ("auto", "cpu", "cuda") and not name.startswith("cuda:"):
        raise ValueError(f"device must be 'auto', 'cpu' or 'cuda', got {name!r}")
    if name == "cpu" or (name == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise RuntimeError(
            f"device={name!r} was requested but torch sees no CUDA GPU "
            f"(torch {torch.__version__}, CUDA build {torch.version.cuda}); use 'auto' or 'cpu'"
        )
    if name.startswith("cuda:"):
        return torch.device(name)
    return torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))


def set_threads(n_threads: int | None) -> None:
    """Set torch's intra-op CPU threads; None leaves torch's default."""
    if n_threads is not None:
        if n_threads < 1:
            raise ValueError(f"threads must be >= 1, got {n_threads}")
        torch.set_num_threads(n_threads)


def seed_everything(seed: int) -> None:
    """Seed python, numpy's global generator and torch (all devices)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_state() -> dict:
    """The global RNG states, as plain types and tensors (loadable with weights_only=True)."""
    np_state = cast(tuple[Any, ...], np.random.get_state(legacy=True))
    state = {
        "python": random.getstate(),
        "numpy": [np_state[0], np_state[1].tolist(), *[float(x) for x in np_state[2:]]],
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    """Restore what `rng_state` returned."""
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, np.asarray(keys, dtype=np.uint32), int(pos), int(has_gauss), cached))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
