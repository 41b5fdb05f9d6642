"""Evaluation metrics: success rate with a Wilson interval, time cost, stages, latency, codes.

Two success rates: the paper's (the reward reaches 4 once) and the strict one (that first
success holds ``evaluate.success_hold`` steps, `hactvq.reporting.episode.strict_success`),
each with its Wilson interval; a gap between them is successes that did not last.

``summarize`` turns rollouts into the eval JSON of ``evaluate@{task}-{dist}-{variant}``
(``reports/eval/{task}-{dist}-{variant}.json``); ``validate_eval_metrics`` checks one on read.
Times are in control steps (``fps`` per second); the report converts them to seconds.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hactvq.data.labels import fastest_fraction_mean
from hactvq.reporting.episode import EpisodeResult

Z95 = 1.959963984540054  # two-sided 95% standard-normal quantile
MAX_REWARD = 4


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% by default), from scipy.

    Unlike the normal approximation it stays inside [0, 1] and is not empty at 0/n or n/n,
    which matters at the 10-50 rollouts per cell this project can afford. Computed by
    ``scipy.stats.binomtest(k, n).proportion_ci(method="wilson")``
    (https://docs.scipy.org/doc/scipy/reference/generated/scipy.stats.binomtest.html);
    ``z`` is the two-sided standard-normal quantile of the confidence level.
    """
    from scipy.stats import binomtest, norm

    if n <= 0:
        raise ValueError(f"wilson_interval needs n > 0 trials, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: successes must be in [0, {n}], got {successes}")
    if not (math.isfinite(z) and z > 0):
        raise ValueError(f"wilson_interval: z must be a positive quantile, got {z}")
    level = float(2 * norm.cdf(z) - 1)  # z = Z95 -> 0.95
    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=level, method="wilson")
    return float(ci.low), float(ci.high)


def horizon_time_cost(episode: Mapping[str, Any], horizon: int | None) -> float:
    """One rollout's time cost in steps with a failure counted at the horizon.

    ``episode`` is a ``per_episode`` record (`EpisodeResult.to_dict`). ``horizon`` is the
    evaluation's ``evaluate.max_steps``, the same for every rollout and variant; the eval JSON
    records it as ``horizon``. None (eval JSON written before that key): the failure's own
    ``steps``, which rollout.py's loop makes equal to ``max_steps`` for every failure.
    """
    if episode["success"]:
        return float(episode["time_cost"])
    return float(episode["steps"] if horizon is None else horizon)


def time_cost_horizon_mean(per_episode: Sequence[Mapping[str, Any]], horizon: int | None) -> float:
    """Mean time cost in steps over every rollout, a failure counted at the horizon
    (:func:`horizon_time_cost`); unlike ``time_cost_mean`` it is defined when none succeeded."""
    if not per_episode:
        raise ValueError("time_cost_horizon_mean: no episodes")
    return float(np.mean([horizon_time_cost(e, horizon) for e in per_episode]))


def code_perplexity(counts: Mapping[str, int]) -> float:
    """exp(entropy) of a code histogram: the effective number of codes used."""
    c = np.asarray([v for v in counts.values() if v > 0], dtype=np.float64)
    if not len(c):
        return 0.0
    p = c / c.sum()
    return float(np.exp(-(p * np.log(p)).sum()))


def summarize(
    results: Sequence[EpisodeResult],
    task: str,
    dist: str | None,
    variant: str,
    demo_lengths: np.ndarray | None,
    horizon: int,
    fps: float = 50.0,
    max_reward: int = MAX_REWARD,
) -> dict[str, Any]:
    """The eval JSON of one (task, dist, variant) cell. See :class:`EvalMetrics` for the keys.

    ``horizon``: ``evaluate.max_steps``, the time cost a failed rollout counts in
    ``time_cost_horizon_mean`` (steps). ``demo_lengths``: the demonstrations' time costs, None
    for a task evaluated without its demos (`hactvq eval --policy`): ``demo_*`` are then None,
    as is ``dist`` when it is not known.
    """
    if not results:
        raise ValueError("summarize: no episode results")
    n = len(results)
    k = sum(bool(r.success) for r in results)
    low, high = wilson_interval(k, n)
    k_strict = sum(bool(r.strict_success) for r in results)
    costs = np.asarray([r.time_cost for r in results if r.success], dtype=np.float64)
    if horizon <= 0 or (k and costs.max() > horizon):
        raise ValueError(f"summarize: horizon {horizon} must cover every time cost (steps)")
    per_episode = [r.to_dict() for r in results]
    demos = None if demo_lengths is None else np.asarray(demo_lengths)
    usage: dict[str, dict[str, int]] | None = None
    for r in results:
        for key, seq in (r.codes or {}).items():
            usage = usage if usage is not None else {}
            hist = Counter(usage.get(key, {}))
            hist.update(str(c) for c in seq)
            usage[key] = dict(sorted(hist.items(), key=lambda kv: int(kv[0])))
    return {
        "task": task,
        "dist": dist,
        "model": variant,
        "episodes": n,
        "successes": k,
        "success_rate": k / n,
        "success_ci95": [low, high],
        "strict_successes": k_strict,
        "strict_success_rate": k_strict / n,
        "strict_success_ci95": list(wilson_interval(k_strict, n)),
        "time_cost_mean": float(costs.mean()) if k else None,
        "time_cost_median": float(np.median(costs)) if k else None,
        "time_cost_std": float(costs.std()) if k else None,
        # every rollout, a failure at the horizon: defined even when nothing succeeded
        "time_cost_horizon_mean": time_cost_horizon_mean(per_episode, horizon),
        "horizon": int(horizon),
        "stage_reached": {
            str(s): sum(r.max_reward >= s for r in results) / n for s in range(1, max_reward + 1)
        },
        "demo_episodes": 0 if demos is None else len(demos),
        "demo_duration_mean": None if demos is None else float(demos.mean()),
        "demo_duration_fastest10": None if demos is None else fastest_fraction_mean(demos, 0.1),
        "code_usage": usage,
        "code_switch_rate": code_switch_rate(results),
        "pair_prob_mean": _mean_or_none([r.pair_prob_mean for r in results]),
        # where failures stop: failed episodes by the highest reward stage they reached
        "failure_max_reward": {
            str(s): sum(not r.success and r.max_reward == s for r in results)
            for s in range(max_reward)
        },
        # failures ended by a NaN or infinite action (not simulated: envs/gym_env.py)
        "n_nonfinite_actions": sum(r.nonfinite_action for r in results),
        "nonfinite_action_seeds": [int(r.seed) for r in results if r.nonfinite_action],
        "fps": float(fps),
        "time_unit": "steps",
        "seeds": [int(r.seed) for r in results],
        "per_episode": per_episode,
    }


# Logged to MLflow on every evaluation, NaN when undefined (no success: no time cost; a flat
# baseline: no codes), so that every run has the column and a chart or a sort over runs shows
# the gap instead of dropping the run.
_MAYBE_UNDEFINED = (
    "time_cost_mean",
    "time_cost_median",
    "time_cost_std",
    "code_switch_rate",
    "pair_prob_mean",
)


def tracking_scalars(summary: Mapping[str, Any]) -> dict[str, float]:
    """The eval JSON's figures as MLflow metrics: the numbers as they are, each interval as
    `<name>_ci95_low` / `_high`, an undefined value as NaN, and `time_cost_defined` (1: some
    rollout succeeded, so the time cost over successes exists; 0: it is NaN)."""
    out = {
        k: float(v)
        for k, v in summary.items()
        if isinstance(v, int | float) and not isinstance(v, bool)
    }
    out |= {k: math.nan if summary.get(k) is None else float(summary[k]) for k in _MAYBE_UNDEFINED}
    out["time_cost_defined"] = float(summary.get("time_cost_mean") is not None)
    for name in ("success", "strict_success"):
        low, high = summary[f"{name}_ci95"]
        out[f"{name}_ci95_low"], out[f"{name}_ci95_high"] = float(low), float(high)
    return out


def code_switch_rate(results: Sequence[EpisodeResult]) -> float | None:
    """Fraction of consecutive control steps whose (h, z) differ, over every rollout's steps;
    None when no rollout recorded codes (the flat baselines)."""
    changes = transitions = 0
    for r in results:
        if not r.codes or "h" not in r.codes:
            continue
        pairs = list(zip(r.codes["h"], r.codes.get("z", r.codes["h"]), strict=False))
        changes += sum(a != b for a, b in itertools.pairwise(pairs))
        transitions += max(len(pairs) - 1, 0)
    return changes / transitions if transitions else None


def _mean_or_none(values: Sequence[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return round(float(np.mean(known)), 6) if known else None


def runtime_summary(results: Sequence[EpisodeResult]) -> dict[str, Any]:
    """The run-to-run figures of an evaluation: control latency and rollout wall time."""
    means = np.asarray([r.latency_ms_mean for r in results], dtype=np.float64)
    return {
        "latency_ms_mean": round(float(means.mean()), 4),
        "latency_ms_max": round(float(max(r.latency_ms_max for r in results)), 4),
        "rollout_wall_s": round(float(sum(r.wall_s for r in results)), 3),
    }


class EvalMetrics(BaseModel):
    """The keys every eval JSON has (the evaluate stage adds `stage` and the matrix keys).

    Latency and wall time are not among them: they differ from run to run, so they go to the
    stage's runtime record (`runtime_summary`), and the eval JSON stays byte-stable."""

    model_config = ConfigDict(extra="allow")

    task: str
    dist: str
    model: str  # the evaluated variant (registry.VARIANTS): act, ..., hact_vq_argmax, hact_vq_paper
    episodes: int = Field(ge=1)
    success_rate: float = Field(ge=0, le=1)
    success_ci95: tuple[float, float]
    strict_success_rate: float = Field(ge=0, le=1)
    strict_success_ci95: tuple[float, float]
    time_cost_mean: float | None
    time_cost_median: float | None
    # absent from eval JSON written before it existed (the report then derives it)
    time_cost_horizon_mean: float | None = None
    horizon: int | None = Field(default=None, gt=0)
    stage_reached: dict[str, float]
    demo_duration_mean: float = Field(gt=0)
    demo_duration_fastest10: float = Field(gt=0)
    code_usage: dict[str, dict[str, int]] | None

    @model_validator(mode="after")
    def _consistent(self) -> EvalMetrics:
        _check_bracket("success", self.success_rate, self.success_ci95)
        _check_bracket("strict_success", self.strict_success_rate, self.strict_success_ci95)
        if self.strict_success_rate > self.success_rate + 1e-9:
            raise ValueError(
                f"strict_success_rate {self.strict_success_rate} exceeds success_rate "
                f"{self.success_rate}: a strict success is a success"
            )
        if (self.time_cost_mean is None) != (self.success_rate == 0):
            raise ValueError(
                f"time_cost_mean must be None exactly when nothing succeeded "
                f"(success_rate {self.success_rate}, time_cost_mean {self.time_cost_mean})"
            )
        if (
            self.time_cost_horizon_mean is not None
            and self.time_cost_mean is not None
            and self.time_cost_horizon_mean < self.time_cost_mean - 1e-9
        ):
            raise ValueError(
                f"time_cost_horizon_mean {self.time_cost_horizon_mean} must be at least "
                f"time_cost_mean {self.time_cost_mean} (a failure counts the whole horizon)"
            )
        bad = [s for s, f in self.stage_reached.items() if not (s.isdigit() and 0 <= f <= 1)]
        if bad or not self.stage_reached:
            raise ValueError(f"stage_reached must map stages '1'.. to fractions, got {bad}")
        return self


def _check_bracket(name: str, rate: float, ci: tuple[float, float]) -> None:
    """`<name>_ci95` is an interval in [0, 1] around `<name>_rate`."""
    low, high = ci
    if not (0 <= low <= high <= 1 and low - 1e-9 <= rate <= high + 1e-9):
        raise ValueError(f"{name}_ci95 {[low, high]} must bracket {name}_rate {rate}")


def validate_eval_metrics(d: Mapping[str, Any], where: str = "eval metrics") -> EvalMetrics:
    """Check an eval JSON; raise ``ValueError`` naming the first missing or bad key."""
    if not isinstance(d, Mapping):
        raise ValueError(f"{where}: expected a JSON object, got {type(d).__name__}")
    try:
        return EvalMetrics.model_validate(dict(d))
    except ValidationError as e:
        err = e.errors()[0]
        key = ".".join(str(x) for x in err["loc"]) or "(consistency)"
        raise ValueError(f"{where}: key {key!r}: {err['msg']}") from None
