"""Per-dimension mean/std normalization that lives inside the model.

The statistics are buffers, so they travel in ``state_dict`` (and therefore in every
checkpoint) and a loaded model needs no side file. Two failure modes are errors, never a
silent pass-through (LeRobot #4446 normalized nothing when a key was missing):

* asking for a key the normalizer was not built for -> ``KeyError`` naming the key;
* using the normalizer before statistics were set -> ``RuntimeError`` naming the key;
* a stats dict that lacks a key, or has the wrong shape -> ``KeyError``/``ValueError``.

Standard deviations are clamped at ``std_floor`` so near-constant dimensions (a resting
gripper, an object that never moves in z) do not blow up.
"""

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn


class _Stat(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))


class Normalizer(nn.Module):
    """``dims`` names each normalized key and its width, e.g. ``{"qpos": 14, "action": 14}``."""

    def __init__(self, dims: Mapping[str, int], std_floor: float) -> None:
        super().__init__()
        if std_floor <= 0:
            raise ValueError(f"std_floor must be > 0, got {std_floor}")
        self.std_floor = std_floor
        self.dims = dict(dims)
        self.stats_by_key = nn.ModuleDict({k: _Stat(d) for k, d in self.dims.items()})
        # A buffer (not a Python bool) so that load_state_dict marks a loaded model as ready.
        self.register_buffer("is_set", torch.tensor(False))

    @classmethod
    def from_stats(
        cls, stats: Mapping[str, Mapping[str, Any]], keys: Mapping[str, int], std_floor: float
    ) -> "Normalizer":
        norm = cls(keys, std_floor)
        norm.set_stats(stats)
        return norm

    def set_stats(self, stats: Mapping[str, Mapping[str, Any]]) -> None:
        """Copy ``{key: {"mean": array, "std": array}}`` into the buffers (extra keys ignored)."""
        for key, dim in self.dims.items():
            if key not in stats:
                raise KeyError(f"normalizer stats are missing key {key!r} (have {sorted(stats)})")
            for field in ("mean", "std"):
                if field not in stats[key]:
                    raise KeyError(f"normalizer stats for {key!r} are missing {field!r}")
                value = torch.as_tensor(np.asarray(stats[key][field], dtype=np.float32))
                if value.shape != (dim,):
                    raise ValueError(
                        f"normalizer stats {key!r}.{field} has shape {tuple(value.shape)}, "
                        f"expected ({dim},)"
                    )
                if not torch.isfinite(value).all():
                    raise ValueError(f"normalizer stats {key!r}.{field} has non-finite values")
                if field == "std":
                    value = value.clamp_min(self.std_floor)
                getattr(self.stats_by_key[key], field).copy_(value)
        self.is_set.fill_(True)

    def stats(self) -> dict[str, dict[str, list[float]]]:
        """Plain-Python copy of the statistics (for the checkpoint's ``normalizer`` field)."""
        return {
            k: {"mean": m.mean.tolist(), "std": m.std.tolist()}
            for k, m in self.stats_by_key.items()
        }

    def _get(self, key: str) -> _Stat:
        if key not in self.stats_by_key:
            raise KeyError(f"normalizer has no stats for {key!r} (has {sorted(self.dims)})")
        if not bool(self.is_set):
            raise RuntimeError(
                f"normalizer stats for {key!r} were never set: call set_normalizer_stats(stats) "
                "or load a state_dict first"
            )
        return self.stats_by_key[key]

    def normalize(self, key: str, x: Tensor) -> Tensor:
        s = self._get(key)
        return (x - s.mean) / s.std

    def unnormalize(self, key: str, x: Tensor) -> Tensor:
        s = self._get(key)
        return x * s.std + s.mean
