"""Checkpoints: plain dicts of tensors and JSON-like values, written atomically.

```
{
  "format_version": 1,
  "model": state_dict,           # unwrapped from DDP / torch.compile: no "module." / "_orig_mod."
  "optimizer": state_dict,
  "step": int,                   # optimizer steps done
  "spec": dict,                  # policy.spec(): what the weights are for (model, obs layout)
  "params": dict | None,         # validated params dump, from the caller (extra_ckpt)
  "normalizer": dict | None,     # data/stats.py stats, from the caller (extra_ckpt)
  "train": dict,                 # the loop's own settings (steps, batch_size, lr, ...)
  "metrics": dict[str, float],   # last logged train/val values
  "git_commit": str | None,      # HEAD sha, "-dirty" when tracked files differ
  "rng": [per-rank rng_state()], # python, numpy, torch (and cuda) generator states
  ...                            # any other keys the caller put in extra_ckpt
}
```

Nothing is pickled beyond plain containers, so `torch.load(weights_only=True)` reads it.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from hactvq.io import atomic_path

FORMAT_VERSION = 1


def save_checkpoint(path: str | os.PathLike, ckpt: dict[str, Any]) -> None:
    """torch.save to a temp file in the same directory, then rename: never a partial file."""
    with atomic_path(Path(path)) as tmp:
        torch.save(ckpt, tmp)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint written by `save_checkpoint` (weights_only: no arbitrary unpickling)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    ckpt = torch.load(path, map_location=map_location, weights_only=True)
    if not isinstance(ckpt, dict) or "model" not in ckpt or "spec" not in ckpt:
        raise ValueError(f"{path} is not a hactvq checkpoint (no 'model'/'spec' keys)")
    return ckpt


def to_plain(x: Any) -> Any:
    """Tuples -> lists, numpy scalars -> python, recursively: specs compare by value."""
    if isinstance(x, dict):
        return {str(k): to_plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [to_plain(v) for v in x]
    if hasattr(x, "item") and callable(x.item) and getattr(x, "ndim", 1) == 0:
        return x.item()
    return x


def _flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def spec_mismatch(found: dict, expected: dict) -> str | None:
    """One line naming every differing spec entry, or None when they agree."""
    a, b = _flatten(to_plain(found)), _flatten(to_plain(expected))
    missing = object()
    diffs = [
        f"{key}: {a.get(key, '<missing>')!r} in checkpoint, {b.get(key, '<missing>')!r} expected"
        for key in sorted(set(a) | set(b))
        if a.get(key, missing) != b.get(key, missing)
    ]
    return "; ".join(diffs) if diffs else None


def check_spec(ckpt: dict, expected_spec: dict, path: str | os.PathLike) -> None:
    """ValueError (one line) when the checkpoint was written for another model / obs layout."""
    diff = spec_mismatch(ckpt.get("spec") or {}, expected_spec)
    if diff is not None:
        raise ValueError(f"checkpoint {path} does not match this policy: {diff}")


def load_policy_checkpoint(
    path: str | os.PathLike,
    expected_spec: dict | None = None,
    policy: nn.Module | None = None,
    map_location: str | torch.device = "cpu",
) -> dict:
    """Load a checkpoint, check its spec, and (given `policy`) load the weights strictly.

    Returns the checkpoint dict, so callers can rebuild a policy from ckpt["params"] and
    ckpt["normalizer"] first and load ckpt["model"] into it.
    """
    ckpt = load_checkpoint(path, map_location)
    spec_fn = getattr(policy, "spec", None)
    if expected_spec is None and callable(spec_fn):
        expected_spec = spec_fn()
    if expected_spec is not None:
        check_spec(ckpt, expected_spec, path)
    if policy is not None:
        policy.load_state_dict(ckpt["model"])
    return ckpt
