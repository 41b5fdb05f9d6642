"""Device choice, CPU threads, training precision and seeding."""

from __future__ import annotations

import contextlib
import os
import random
from typing import Any, Literal, cast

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


Precision = Literal["fp32", "bf16", "auto"]


def native_bf16(device: torch.device) -> bool:
    """Whether `device` computes bf16 natively: a CPU with AVX512-BF16 or AMX (torch.cpu's
    probes of the CPUID flags, private in torch 2.13, hence the getattr). CUDA answers False:
    `auto` was measured on CPUs only, and `bf16` can still be asked for there."""
    if device.type != "cpu":
        return False
    probes = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in probes)


def resolve_precision(precision: Precision, device: torch.device, has_cnn: bool) -> str:
    """ "fp32" or "bf16" for a training run. auto: bf16 for a network with a CNN on a device
    with native bf16 (on 2 CPU cores the image models' steps gained there, the state models'
    too little to pay for the rounding: `hactvq bench --levers`), else fp32."""
    if precision == "auto":
        return "bf16" if has_cnn and native_bf16(device) else "fp32"
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"precision must be 'fp32', 'bf16' or 'auto', got {precision!r}")
    return precision


def autocast(device: torch.device, precision: str) -> contextlib.AbstractContextManager[Any]:
    """The context of a training forward: bf16 autocast, or nothing (fp32: the very same ops
    as without it, so fp32 runs stay bit for bit what they were)."""
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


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
