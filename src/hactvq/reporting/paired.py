"""Paired comparisons of two evaluated variants over their common rollout seeds.

Every variant of a (task, dist) cell is rolled out on the same seeds (``evaluate.seed`` on,
``per_episode[i]["seed"]``): a rollout seed fixes the initial scene, so the difference of two
variants' outcomes on one seed removes the scene-to-scene variance that two unpaired success
rates keep. Each variant's outcome on a seed is first averaged over its training seeds (one
eval JSON each), then the mean difference over rollout seeds gets a bootstrap 95% interval
that resamples rollout seeds, each seed's pair of outcomes together (``scipy.stats.bootstrap``
with ``paired=True``, https://docs.scipy.org/doc/scipy/reference/generated/scipy.stats.bootstrap.html).

That interval holds the rollout seeds' noise only. Two trainings of the same params differ
by tens of points, so each difference also gets one that holds the training seeds' noise
(`clustered_difference`): rollouts are matched by (training seed, rollout seed), and a
two-stage bootstrap draws training seeds with replacement, then each drawn seed's rollouts
(Davison & Hinkley 1997, Sec. 3.8, "Hierarchical data"; a percentile interval). A
difference is "resolved" only when that interval excludes 0. Time cost is compared on the
matched rollouts that both variants succeed in (`time_cost_matched`): "faster" then means
faster at the same task on the same scene, not "fails less often", which the mean with a
failure counted at the horizon mixes in. Success differences also get the exact McNemar
test (a two-sided binomial test of the discordant pairs, `mcnemar`).

This is the report's "Paired comparisons" section (reporting/comparisons.py): HACT-Vq with TO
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

from hactvq.reporting.metrics import horizon_time_cost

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
class ClusteredDifference:
    """Mean of A - B over rollouts matched by (training seed, rollout seed), with the 95%
    interval of a two-stage bootstrap (training seeds, then their rollouts): the interval
    that holds the training noise. ``ci95`` None: fewer than two matched rollouts."""

    n_train_seeds: int
    n_pairs: int  # matched rollouts that entered the mean
    mean: float
    ci95: tuple[float, float] | None

    @property
    def excludes_zero(self) -> bool:
        return self.ci95 is not None and (self.ci95[0] > 0 or self.ci95[1] < 0)

    @property
    def resolved(self) -> bool:
        """A difference the training seeds and the rollouts both resolve (one training seed
        cannot: its training noise is unmeasured)."""
        return self.n_train_seeds >= 2 and self.excludes_zero


@dataclass(frozen=True)
class McNemar:
    """Exact McNemar test of a success difference on the matched rollouts: ``a_only``
    rollouts only A succeeded in, ``b_only`` only B; ``p`` the two-sided binomial p of
    a_only among the a_only + b_only discordant ones at 1/2 (1.0 with none)."""

    a_only: int
    b_only: int
    p: float


@dataclass(frozen=True)
class PairedComparison:
    """A against B on their common rollout seeds; ``outcomes`` maps an outcome to its
    difference (``strict_success`` only when every record of both variants has it; empty
    when no seed is common). ``clustered``: the same outcomes and ``time_cost_matched`` on
    rollouts matched by (training seed, rollout seed), with training-seed-aware intervals;
    ``mcnemar``: the exact test of each success outcome there."""

    seeds: tuple[int, ...]  # the common rollout seeds, sorted
    train_seeds_a: tuple[int | None, ...]
    train_seeds_b: tuple[int | None, ...]
    outcomes: dict[str, PairedDifference]
    clustered: dict[str, ClusteredDifference]
    mcnemar: dict[str, McNemar]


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
    names = [
        n
        for n in OUTCOMES
        if n != "strict_success" or all("strict_success" in e for t in tables for e in t.values())
    ]
    out: dict[str, dict[int, float]] = {}
    for name in names:
        f = OUTCOMES[name]
        out[name] = {
            s: float(
                np.mean([f(t[s], ev.get("horizon")) for ev, t in zip(evals, tables, strict=True)])
            )
            for s in common
        }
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
            (x, y),
            _mean_difference,
            n_resamples=bootstrap.n_resamples,
            paired=True,
            vectorized=True,
            confidence_level=0.95,
            method=bootstrap.method,
            rng=np.random.default_rng(bootstrap.seed),
        )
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
    outcomes = {
        name: paired_difference(oa[name], ob[name], bootstrap)
        for name in OUTCOMES
        if seeds and name in oa and name in ob
    }
    matched = matched_rollouts(evals_a, evals_b)
    clustered = (
        {
            name: clustered_difference(matched, name, bootstrap)
            for name in (*outcomes, "time_cost_matched")
        }
        if matched
        else {}
    )
    tests = {
        name: mcnemar(matched, name)
        for name in ("success", "strict_success")
        if name in outcomes and matched
    }
    return PairedComparison(
        seeds=seeds,
        train_seeds_a=tuple(ev.get("train_seed") for ev in evals_a),
        train_seeds_b=tuple(ev.get("train_seed") for ev in evals_b),
        outcomes=outcomes,
        clustered={k: v for k, v in clustered.items() if v is not None},
        mcnemar=tests,
    )


# ---------------------------------------------------------------- training-seed-aware

# One matched rollout: (A's record, its horizon, B's record, its horizon).
Match = tuple[Mapping[str, Any], int | None, Mapping[str, Any], int | None]


def matched_rollouts(
    evals_a: Sequence[Mapping[str, Any]], evals_b: Sequence[Mapping[str, Any]]
) -> dict[Any, list[Match]]:
    """{training seed: its matched rollouts}: A's and B's records of the same rollout seed
    under the same training seed, for the training seeds both have (rollout seeds sorted)."""
    b_by_seed = {ev.get("train_seed"): ev for ev in evals_b}
    out: dict[Any, list[Match]] = {}
    for ea in sorted(evals_a, key=lambda ev: ev.get("train_seed") or 0):
        eb = b_by_seed.get(ea.get("train_seed"))
        if eb is None:
            continue
        ra, rb = _records_by_seed(ea), _records_by_seed(eb)
        out[ea.get("train_seed")] = [
            (ra[s], ea.get("horizon"), rb[s], eb.get("horizon")) for s in sorted(set(ra) & set(rb))
        ]
    return {k: v for k, v in out.items() if v}


def _differences(matches: Sequence[Match], name: str) -> np.ndarray:
    """(n,) A - B of outcome `name` over the matches that define it: every match, or for
    ``time_cost_matched`` those both succeeded in (steps)."""
    if name == "time_cost_matched":
        both = [(a, b) for a, _, b, _ in matches if a["success"] and b["success"]]
        return np.asarray([a["time_cost"] - b["time_cost"] for a, b in both], dtype=np.float64)
    f = OUTCOMES[name]
    return np.asarray([f(a, ha) - f(b, hb) for a, ha, b, hb in matches], dtype=np.float64)


def clustered_difference(
    matched: Mapping[Any, Sequence[Match]], name: str, bootstrap: Bootstrap
) -> ClusteredDifference | None:
    """Outcome `name`'s A - B over the matched rollouts, with `nested_bootstrap_ci`'s
    interval; None when no match defines it (time: no rollout both succeeded in)."""
    groups = [d for d in (_differences(m, name) for m in matched.values()) if len(d)]
    if not groups:
        return None
    pooled = np.concatenate(groups)
    ci = nested_bootstrap_ci(groups, bootstrap) if len(pooled) >= 2 else None
    return ClusteredDifference(len(groups), len(pooled), float(pooled.mean()), ci)


def nested_bootstrap_ci(groups: Sequence[np.ndarray], bootstrap: Bootstrap) -> tuple[float, float]:
    """Percentile 95% interval of the pooled mean of `groups` (one array per training seed)
    under a two-stage bootstrap: draw as many training seeds as there are, with replacement,
    then for each draw as many of that seed's values, with replacement. With one training
    seed it is the ordinary bootstrap of its values. Seeded by ``bootstrap.seed``."""
    rng = np.random.default_rng(bootstrap.seed)
    n, k = bootstrap.n_resamples, len(groups)
    drawn = rng.integers(0, k, size=(n, k))  # (n, k): the training seed of each slot
    sums, counts = np.zeros(n), np.zeros(n)
    for slot in range(k):  # each slot draws its seed's values afresh
        for g, values in enumerate(groups):
            rows = np.flatnonzero(drawn[:, slot] == g)  # (r,)
            picks = rng.integers(0, len(values), size=(len(rows), len(values)))  # (r, m)
            sums[rows] += values[picks].sum(axis=1)
            counts[rows] += len(values)
    low, high = np.percentile(sums / counts, [2.5, 97.5])
    return float(low), float(high)


def mcnemar(matched: Mapping[Any, Sequence[Match]], name: str) -> McNemar:
    """The exact McNemar test of success outcome `name` over every matched rollout."""
    from scipy.stats import binomtest

    d = np.concatenate([_differences(m, name) for m in matched.values()])
    a_only, b_only = int((d > 0).sum()), int((d < 0).sum())
    n = a_only + b_only
    return McNemar(a_only, b_only, float(binomtest(a_only, n, 0.5).pvalue) if n else 1.0)
