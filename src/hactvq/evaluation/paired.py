"""Paired comparisons of two evaluated variants over their common rollout seeds.

Every variant of a (task, dist) cell is rolled out on the same seeds (``evaluate.seed`` on,
``per_episode[i]["seed"]``): a rollout seed fixes the initial scene, so the difference of two
variants' outcomes on one seed removes the scene-to-scene variance that two unpaired success
rates keep. Each variant's outcome on a seed is first averaged over its training seeds (one
eval JSON each), then the mean difference over rollout seeds gets a bootstrap 95% interval
that resamples rollout seeds, each seed's pair of outcomes together (``scipy.stats.bootstrap``
with ``paired=True``, https://docs.scipy.org/doc/scipy/reference/generated/scipy.stats.bootstrap.html).

This is the report's "Paired comparisons" section (evaluation/report.py): HACT-Vq with TO
against HACT-Vq w/o TO (the paper's ablation of time optimization, its Table I rows and
Fig. 5) and against ACT (its baseline).
Pure: eval JSON dicts in, numbers out; no file is read here.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from hactvq.evaluation.metrics import horizon_time_cost

# outcome name -> its value for one per_episode record, given the eval JSON's horizon (steps)
Outcome = Callable[[Mapping[str, Any], int | None], float]
OUTCOMES: dict[str, Outcome] = {
    "success": lambda e, _h: float(bool(e["success"])),  # 0 or 1
    "strict_success": lambda e, _h: float(bool(e["strict_success"])),  # where recorded
    "time_cost_horizon": horizon_time_cost,  # steps, a failure at the horizon
}


@dataclass(frozen=True)
class Bootstrap:
    """The bootstrap's settings: `report.bootstrap_*` in params.yaml (config.ReportConfig)."""

    n_resamples: int
    seed: int
    method: str  # scipy.stats.bootstrap's: "percentile", "basic" or "BCa"


@dataclass(frozen=True)
class PairedDifference:
    """Mean over rollout seeds of (outcome of A) - (outcome of B), with its 95% interval.

    Units are the outcome's: a fraction for success, control steps for time cost.
    ``ci95`` is None with fewer than two seeds or where the bootstrap is undefined.
    """

    n_seeds: int
    mean: float
    ci95: tuple[float, float] | None


@dataclass(frozen=True)
class PairedComparison:
    """A against B on their common rollout seeds; ``outcomes`` maps an outcome to its
    difference (``strict_success`` only when every record of both variants has it; empty
    when no seed is common)."""

    seeds: tuple[int, ...]  # the common rollout seeds, sorted
    train_seeds_a: tuple[int | None, ...]
    train_seeds_b: tuple[int | None, ...]
    outcomes: dict[str, PairedDifference]


def _records_by_seed(ev: Mapping[str, Any]) -> dict[int, Mapping[str, Any]]:
    out: dict[int, Mapping[str, Any]] = {}
    for e in ev["per_episode"]:
        seed = int(e["seed"])
        if seed in out:
            raise ValueError(f"{ev.get('_path', 'eval JSON')}: rollout seed {seed} twice")
        out[seed] = e
    return out


def seed_outcomes(evals: Sequence[Mapping[str, Any]]) -> dict[str, dict[int, float]]:
    """One variant's outcomes per rollout seed, each the mean over its training seeds.

    ``evals``: the variant's eval JSON, one per training seed. Only the rollout seeds every
    one of them has are kept, so each value is the mean over the same training seeds.
    Returns ``{outcome: {rollout seed: value}}``; ``strict_success`` only where recorded.
    """
    if not evals:
        raise ValueError("seed_outcomes: no eval JSON")
    tables = [_records_by_seed(ev) for ev in evals]
    common = sorted(set.intersection(*(set(t) for t in tables)))
    names = [n for n in OUTCOMES if n != "strict_success" or
             all("strict_success" in e for t in tables for e in t.values())]  # fmt: skip
    out: dict[str, dict[int, float]] = {}
    for name in names:
        f = OUTCOMES[name]
        out[name] = {s: float(np.mean([f(t[s], ev.get("horizon")) for ev, t in
                                       zip(evals, tables, strict=True)]))
                     for s in common}  # fmt: skip
    return out


def _mean_difference(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x - y, axis=axis)


def paired_difference(
    a: Mapping[int, float], b: Mapping[int, float], bootstrap: Bootstrap
) -> PairedDifference:
    """Mean of a[s] - b[s] over the seeds s in both, with a paired bootstrap 95% interval.

    The generator is made from ``bootstrap.seed`` here, so the interval depends on the inputs alone
    (not on which comparison ran before). All differences equal: the interval is that value.
    """
    seeds = sorted(set(a) & set(b))
    if not seeds:
        raise ValueError("paired_difference: no rollout seed in common")
    x = np.asarray([a[s] for s in seeds], dtype=np.float64)  # (n,)
    y = np.asarray([b[s] for s in seeds], dtype=np.float64)  # (n,)
    d = x - y
    mean = float(d.mean())
    if len(seeds) < 2:
        return PairedDifference(len(seeds), mean, None)
    if np.ptp(d) == 0:  # no spread: every resample has the same mean (scipy's BCa gives nan)
        return PairedDifference(len(seeds), mean, (mean, mean))
    from scipy.stats import bootstrap as scipy_bootstrap

    with warnings.catch_warnings():  # a degenerate BCa gives nan: reported as no interval
        warnings.simplefilter("ignore")
        res = scipy_bootstrap(
            (x, y), _mean_difference, n_resamples=bootstrap.n_resamples, paired=True,
            vectorized=True, confidence_level=0.95, method=bootstrap.method,
            rng=np.random.default_rng(bootstrap.seed),
        )  # fmt: skip
    low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
    ci = (low, high) if np.isfinite(low) and np.isfinite(high) else None
    return PairedDifference(len(seeds), mean, ci)


def compare_variants(
    evals_a: Sequence[Mapping[str, Any]],
    evals_b: Sequence[Mapping[str, Any]],
    bootstrap: Bootstrap,
) -> PairedComparison:
    """Variant A against variant B (each a list of eval JSON, one per training seed), on the
    rollout seeds both have (none: no outcome is compared)."""
    oa, ob = seed_outcomes(evals_a), seed_outcomes(evals_b)
    seeds = tuple(sorted(set(oa["success"]) & set(ob["success"])))
    outcomes = {name: paired_difference(oa[name], ob[name], bootstrap)
                for name in OUTCOMES if seeds and name in oa and name in ob}  # fmt: skip
    return PairedComparison(
        seeds=seeds,
        train_seeds_a=tuple(ev.get("train_seed") for ev in evals_a),
        train_seeds_b=tuple(ev.get("train_seed") for ev in evals_b),
        outcomes=outcomes,
    )
