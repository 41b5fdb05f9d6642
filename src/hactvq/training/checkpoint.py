"""Resumable checkpoints and the training loop's model record: plain dicts of tensors.

A *checkpoint* is what a training run writes while it runs, under its own path
(`Paths.gcact_resume`, outside every DVC output), so that a killed run resumes. A *model* is
the finished result, the record that the loop hands, once, to its `save_model`: the stages
write it as safetensors + JSON (experiment/common.py's `save_model`, models/pretrained.py's
format, the only finished model they write or read); without one the loop writes it here as
a `.pt` (its own tests, throwaway trainings). Both carry the run's `fingerprint`: a hash of
the params the training reads and of its input data, so a checkpoint is resumed only by the
run it belongs to, and a model is used only with the params it was trained with (the JSON
config keeps it).

```
{
  "format_version": 3,
  "kind": "model" | "checkpoint",
  "finished": bool,              # True exactly for kind "model"
  "fingerprint": {"params": sha256, "data": sha256, ...},
  "settings": dict,              # the params the training read (what "params" hashes)
  "model": state_dict,           # unwrapped from DDP / torch.compile
  "spec": dict,                  # network.spec(): model, level, obs layout, config sections
  "normalizer": dict | None,     # data/stats.py stats
  "train": dict,                 # the loop's own settings (steps, batch_size, lr, ...)
  "step": int,                   # optimizer steps done
  "metrics": dict[str, float],   # last logged train/val values (no timings: files are stable)
  "history": [[step, {...}]],    # every logged value so far, for the learning curve
  checkpoint only: "optimizer", "rng" (per-rank generator states), "git_commit"
}
```

A model holds no timing, path or commit, so the same code, params and data give a
byte-identical file (DVC's promise). Files are serialized in memory first: `torch.save` on a
path names the zip archive after the file, and a temporary name would leak into the bytes.
Reading uses `torch.load(weights_only=True)`; any unreadable file is one `CheckpointError`
line naming the file and what is wrong with it.
"""

from __future__ import annotations

import io
import os
import pickle
import re
import zipfile
from pathlib import Path
from typing import Any

import torch
from torch import nn

from hactvq.io import atomic_path, one_line
from hactvq.models.base import to_plain

FORMAT_VERSION = 3
KINDS = ("model", "checkpoint")


class CheckpointError(ValueError):
    """An unreadable, foreign, unfinished or mismatched model file; one line naming it."""


def save_checkpoint(path: str | os.PathLike, ckpt: dict[str, Any]) -> None:
    """Serialize in memory, then write to a temp file and rename: never a partial file."""
    buffer = io.BytesIO()
    torch.save(ckpt, buffer)
    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as f:
        f.write(buffer.getbuffer())
        f.flush()
        os.fsync(f.fileno())


def load_checkpoint(
    path: str | os.PathLike, map_location: str | torch.device = "cpu", kind: str | None = None
) -> dict[str, Any]:
    """Read a model or checkpoint file; `kind` ("model" / "checkpoint") insists on one.

    Raises CheckpointError (one line) for a missing, empty, truncated, corrupt, foreign or
    outdated file, and for a checkpoint where a finished model is required.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such file (has its training stage run?)")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path}: empty file (a write was interrupted?)")
    ckpt = _torch_load(path, map_location)
    if not isinstance(ckpt, dict) or "format_version" not in ckpt:
        raise CheckpointError(f"{path}: not a hactvq model or checkpoint (no format_version)")
    if ckpt["format_version"] != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: format_version {ckpt['format_version']!r}, this code reads "
            f"{FORMAT_VERSION}: retrain it"
        )
    missing = [k for k in ("kind", "model", "spec", "fingerprint") if k not in ckpt]
    if missing or ckpt["kind"] not in KINDS:
        raise CheckpointError(f"{path}: not a hactvq model or checkpoint (keys {missing} missing)")
    if kind == "model" and not (ckpt["kind"] == "model" and ckpt.get("finished") is True):
        raise CheckpointError(
            f"{path}: an unfinished training checkpoint (step {ckpt.get('step')}), not a "
            "finished model: rerun its training stage"
        )
    if kind is not None and kind != "model" and ckpt["kind"] != kind:
        raise CheckpointError(f"{path}: a {ckpt['kind']} file, expected a {kind}")
    return ckpt


def _torch_load(path: Path, map_location: str | torch.device) -> Any:
    # torch.load's own messages run to dozens of lines (and advise weights_only=False, which
    # would execute arbitrary pickled code): translate each failure into one plain line.
    if not zipfile.is_zipfile(path):  # every torch.save since 1.6 writes a zip archive
        raise CheckpointError(f"{path}: not a PyTorch zip archive, truncated or corrupt")
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        found = re.search(r"Unsupported global: GLOBAL (\S+)", str(e))
        what = f" ({found[1]})" if found else ""
        raise CheckpointError(
            f"{path}: holds objects other than tensors and plain containers{what}, refused "
            "unread: not a hactvq file"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as e:
        first = one_line(e)[:160]
        raise CheckpointError(
            f"{path}: not a readable PyTorch file, truncated or corrupt ({first})"
        ) from None


def check_fingerprint(
    ckpt: dict[str, Any],
    expected: dict[str, str],
    path: str | Path,
    settings: dict[str, Any] | None = None,
) -> None:
    """CheckpointError naming which of the `expected` inputs differ ("params", "data"); with
    `settings`, the differing params keys are named too."""
    found = ckpt.get("fingerprint") or {}
    differ = [k for k in sorted(expected) if found.get(k) != expected[k]]
    if not differ:
        return
    hint = ""
    if "params" in differ and settings is not None and isinstance(ckpt.get("settings"), dict):
        hint = settings_diff(ckpt["settings"], settings)
    raise CheckpointError(
        f"{path}: trained with other {' and '.join(differ)}"
        f"{f' ({hint})' if hint else ''}: rerun its training stage"
    )


def settings_diff(found: dict[str, Any], expected: dict[str, Any], limit: int = 3) -> str:
    """`train_gcact.steps: 10 -> 20, ...` for the first differing flattened keys."""
    diffs = _differences(found, expected, "<none>")
    shown = [f"{k}: {a} -> {b}" for k, a, b in diffs[:limit]]
    return ", ".join(shown) + (", ..." if len(diffs) > limit else "")


def _differences(found: dict, expected: dict, absent: str) -> list[tuple[str, Any, Any]]:
    """(flattened key, found value, expected value) wherever they differ, sorted by key;
    a key on one side only shows `absent` on the other."""
    a, b = _flatten(to_plain(found)), _flatten(to_plain(expected))
    missing = object()
    return [
        (k, a.get(k, absent), b.get(k, absent))
        for k in sorted(set(a) | set(b))
        if a.get(k, missing) != b.get(k, missing)
    ]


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
    diffs = [
        f"{k}: {a!r} in checkpoint, {b!r} expected"
        for k, a, b in _differences(found, expected, "<missing>")
    ]
    return "; ".join(diffs) if diffs else None


def check_spec(ckpt: dict, expected_spec: dict, path: str | os.PathLike) -> None:
    """CheckpointError (one line) when the file was written for another model / obs layout."""
    diff = spec_mismatch(ckpt.get("spec") or {}, expected_spec)
    if diff is not None:
        raise CheckpointError(f"checkpoint {path} does not match this policy: {diff}")


def load_model(
    path: str | os.PathLike,
    fingerprint: dict[str, str] | None = None,
    settings: dict[str, Any] | None = None,
    expected_spec: dict | None = None,
    policy: nn.Module | None = None,
    map_location: str | torch.device = "cpu",
) -> dict[str, Any]:
    """Load a *finished* model, check its fingerprint and spec, and (given `policy`) its weights.

    Returns the file's dict, so callers can rebuild a policy from its spec first.
    """
    ckpt = load_checkpoint(path, map_location, kind="model")
    if fingerprint is not None:
        check_fingerprint(ckpt, fingerprint, path, settings)
    spec_fn = getattr(policy, "spec", None)
    if expected_spec is None and callable(spec_fn):
        expected_spec = spec_fn()
    if expected_spec is not None:
        check_spec(ckpt, expected_spec, path)
    if policy is not None:
        policy.load_state_dict(ckpt["model"])
    return ckpt
