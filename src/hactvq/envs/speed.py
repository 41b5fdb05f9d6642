"""Per-episode speed-factor distributions for the scripted experts.

A distribution is a plain dict (or :class:`SpeedDist`) with a ``kind`` and its fields:

* ``{"kind": "const", "speed": 1.0}``
* ``{"kind": "uniform", "low": 0.5, "high": 2.0}``
* ``{"kind": "normal", "mean": 1.0, "std": 0.3, "low": 0.5, "high": 2.0}`` (truncated normal)
* ``{"kind": "bimodal", "fast": {"mean": 1.8, "std": 0.1}, "slow": {"mean": 0.7, "std": 0.1},
  "weights": [0.5, 0.5], "low": 0.5, "high": 2.0}`` (mixture of two truncated normals; weights
  are (fast, slow) and must sum to 1)

Speeds must be positive (v = 2 runs the plan twice as fast). Invalid specs raise ValueError naming
the offending field.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.special import ndtr, ndtri

KINDS = ("const", "uniform", "normal", "bimodal")
_FIELDS = {
    "const": {"speed"},
    "uniform": {"low", "high"},
    "normal": {"mean", "std", "low", "high"},
    "bimodal": {"fast", "slow", "weights", "low", "high"},
}


@dataclasses.dataclass(frozen=True)
class Mode:
    mean: float
    std: float


@dataclasses.dataclass(frozen=True)
class SpeedDist:
    """A validated speed distribution (build with :func:`parse_speed_dist`)."""

    kind: str
    speed: float | None = None
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    fast: Mode | None = None
    slow: Mode | None = None
    weights: tuple[float, float] | None = None

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": self.kind}
        for f in sorted(_FIELDS[self.kind]):
            v = getattr(self, f)
            d[f] = (
                dataclasses.asdict(v)
                if isinstance(v, Mode)
                else (list(v) if isinstance(v, tuple) else v)
            )
        return d


def _num(d: Mapping[str, Any], key: str, where: str = "") -> float:
    name = f"{where}{key}"
    if key not in d:
        raise ValueError(f"speed distribution: missing field {name!r}")
    try:
        value = float(d[key])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"speed distribution: field {name!r} must be a number") from exc
    if not np.isfinite(value):
        raise ValueError(f"speed distribution: field {name!r} must be finite, got {value}")
    return value


def _positive(value: float, name: str) -> None:
    if value <= 0:
        raise ValueError(f"speed distribution: {name!r} must be > 0 (speeds), got {value}")


def _range(d: Mapping[str, Any]) -> tuple[float, float]:
    low, high = _num(d, "low"), _num(d, "high")
    _positive(low, "low")
    _positive(high, "high")
    if low > high:
        raise ValueError(f"speed distribution: 'low' ({low}) > 'high' ({high})")
    return low, high


def _mode(d: Any, where: str) -> Mode:
    if isinstance(d, Mode):
        d = dataclasses.asdict(d)
    if not isinstance(d, Mapping):
        raise ValueError(f"speed distribution: field {where!r} must be a mapping with mean, std")
    extra = set(d) - {"mean", "std"}
    if extra:
        raise ValueError(f"speed distribution: unknown field(s) {sorted(extra)} in {where!r}")
    mean, std = _num(d, "mean", f"{where}."), _num(d, "std", f"{where}.")
    if std <= 0:
        raise ValueError(f"speed distribution: '{where}.std' must be > 0, got {std}")
    return Mode(mean, std)


def parse_speed_dist(spec: Mapping[str, Any] | SpeedDist) -> SpeedDist:
    """Validate a plain dict (or re-validate a :class:`SpeedDist`)."""
    if isinstance(spec, SpeedDist):
        spec = spec.as_dict()
    if not isinstance(spec, Mapping):
        raise ValueError(f"speed distribution must be a mapping, got {type(spec).__name__}")
    kind = spec.get("kind")
    if kind not in KINDS:
        raise ValueError(f"speed distribution: unknown 'kind' {kind!r}; valid: {', '.join(KINDS)}")
    extra = set(spec) - _FIELDS[kind] - {"kind"}
    if extra:
        raise ValueError(f"speed distribution {kind!r}: unknown field(s) {sorted(extra)}")
    if kind == "const":
        speed = _num(spec, "speed")
        _positive(speed, "speed")
        return SpeedDist(kind, speed=speed)
    low, high = _range(spec)
    if kind == "uniform":
        return SpeedDist(kind, low=low, high=high)
    if kind == "normal":
        mean, std = _num(spec, "mean"), _num(spec, "std")
        if std <= 0:
            raise ValueError(f"speed distribution: 'std' must be > 0, got {std}")
        _check_mass(mean, std, low, high, "")
        return SpeedDist(kind, low=low, high=high, mean=mean, std=std)
    fast, slow = _mode(spec.get("fast"), "fast"), _mode(spec.get("slow"), "slow")
    w = spec.get("weights")
    if not isinstance(w, Sequence) or isinstance(w, str) or len(w) != 2:
        raise ValueError("speed distribution: 'weights' must be two numbers (fast, slow)")
    weights = (float(w[0]), float(w[1]))
    if min(weights) < 0 or abs(sum(weights) - 1.0) > 1e-6:
        raise ValueError(f"speed distribution: 'weights' must be >= 0 and sum to 1, got {list(w)}")
    for name, m, wt in (("fast", fast, weights[0]), ("slow", slow, weights[1])):
        if wt > 0:
            _check_mass(m.mean, m.std, low, high, f"{name}.")
    return SpeedDist(kind, low=low, high=high, fast=fast, slow=slow, weights=weights)


def _check_mass(mean: float, std: float, low: float, high: float, where: str) -> None:
    a, b = ndtr((low - mean) / std), ndtr((high - mean) / std)
    if high > low and not b - a > 1e-12:
        raise ValueError(
            f"speed distribution: '{where}mean' {mean} is too far outside [low, high] = "
            f"[{low}, {high}] for 'std' {std}"
        )


def _truncnorm(rng: np.random.Generator, n: int, mean, std, low, high) -> np.ndarray:
    if high == low:
        return np.full(n, low)
    a, b = ndtr((low - mean) / std), ndtr((high - mean) / std)
    u = rng.uniform(a, b, size=n)
    return np.clip(mean + std * ndtri(u), low, high)


def sample_speeds(dist_spec: Mapping[str, Any] | SpeedDist, n: int, rng: np.random.Generator):
    """``n`` speed factors (float64 array) drawn from ``dist_spec`` with ``rng``."""
    d = parse_speed_dist(dist_spec)
    n = int(n)
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if d.kind == "const":
        return np.full(n, d.speed)
    if d.kind == "uniform":
        return rng.uniform(d.low, d.high, size=n)
    if d.kind == "normal":
        return _truncnorm(rng, n, d.mean, d.std, d.low, d.high)
    is_fast = rng.uniform(size=n) < d.weights[0]
    out = np.empty(n)
    for mask, m in ((is_fast, d.fast), (~is_fast, d.slow)):
        out[mask] = _truncnorm(rng, int(mask.sum()), m.mean, m.std, d.low, d.high)
    return out
