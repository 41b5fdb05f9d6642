"""Paired per-rollout-seed comparisons (evaluation/paired.py) on synthetic eval JSON whose
answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from hactvq.evaluation.paired import (
    Bootstrap,
    compare_variants,
    paired_difference,
    seed_outcomes,
)

BOOT = Bootstrap(n_resamples=2000, seed=0, method="BCa")
HORIZON = 400  # steps


def _eval(outcomes: dict[int, int | None], train_seed: int = 0, horizon: int | None = HORIZON,
          strict: bool = False) -> dict:  # fmt: skip
    """An eval JSON: {rollout seed: time cost in steps (success) or None (failure)}."""
    per_episode = [{"seed": s, "success": t is not None, "time_cost": t,
                    "steps": 300 if t is None else t + 10}  # a failure ran 300, not 400
                   for s, t in outcomes.items()]  # fmt: skip
    if strict:
        for e in per_episode:
            e["strict_success"] = e["success"] and e["seed"] % 2 == 0
    ev = {"per_episode": per_episode, "train_seed": train_seed}
    return ev if horizon is None else {**ev, "horizon": horizon}


def _noisy(seeds: range, rate: float, rng: np.random.Generator) -> dict[int, int | None]:
    return {s: int(rng.integers(100, 300)) if rng.random() < rate else None for s in seeds}


def test_identical_variants_differ_by_zero() -> None:
    rng = np.random.default_rng(1)
    evals = [_eval(_noisy(range(40), 0.6, rng), train_seed=k) for k in range(3)]
    c = compare_variants(evals, evals, BOOT)
    assert c.seeds == tuple(range(40)) and c.train_seeds_a == (0, 1, 2)
    for name in ("success", "time_cost_horizon"):
        d = c.outcomes[name]
        assert d.n_seeds == 40 and d.mean == 0.0
        assert d.ci95 is not None and d.ci95[0] <= 0.0 <= d.ci95[1]


def test_always_against_never_is_plus_one() -> None:
    always = _eval({s: 150 for s in range(30)})
    never = _eval({s: None for s in range(30)})
    c = compare_variants([always], [never], BOOT)
    assert c.outcomes["success"].mean == 1.0 and c.outcomes["success"].ci95 == (1.0, 1.0)
    # time: 150 steps against the 400-step horizon (not the 300 steps the failures ran)
    assert c.outcomes["time_cost_horizon"].mean == -250.0
    back = compare_variants([never], [always], BOOT)
    assert back.outcomes["success"].mean == -1.0


def test_an_eval_json_without_horizon_counts_a_failure_at_its_steps() -> None:
    c = compare_variants([_eval({0: 150, 1: 150})], [_eval({0: None, 1: None}, horizon=None)],
                         BOOT)  # fmt: skip
    assert c.outcomes["time_cost_horizon"].mean == -150.0  # 150 - 300


def test_only_common_rollout_seeds_count() -> None:
    a = _eval({s: 100 for s in range(10)})  # succeeds on 0-9
    b = _eval({s: (100 if s < 10 else None) for s in range(5, 20)})  # fails on 10-19 only
    c = compare_variants([a], [b], BOOT)
    assert c.seeds == (5, 6, 7, 8, 9)
    assert c.outcomes["success"].n_seeds == 5 and c.outcomes["success"].mean == 0.0
    # within one variant, only the rollout seeds every training seed has
    two = seed_outcomes([_eval({0: 100, 1: None, 2: 100}), _eval({1: 100, 2: None, 3: 100})])
    assert two["success"] == {1: 0.5, 2: 0.5}
    assert two["time_cost_horizon"] == {1: 250.0, 2: 250.0}  # (400 + 100) / 2
    disjoint = compare_variants([_eval({0: 100})], [_eval({1: 100})], BOOT)
    assert disjoint.seeds == () and disjoint.outcomes == {}


def test_outcomes_are_averaged_over_training_seeds_before_the_difference() -> None:
    a = [_eval({s: 100 for s in range(20)}, 0), _eval({s: None for s in range(20)}, 1)]
    b = [_eval({s: (100 if s < 10 else None) for s in range(20)}, 0)]
    c = compare_variants(a, b, BOOT)
    assert c.train_seeds_a == (0, 1) and c.train_seeds_b == (0,)
    # a: 0.5 on every seed; b: 1 on 0-9, 0 on 10-19 -> -0.5 and +0.5, mean 0
    assert c.outcomes["success"].mean == pytest.approx(0.0)
    low, high = c.outcomes["success"].ci95
    assert -0.5 < low < 0.0 < high < 0.5


def test_the_interval_resamples_seeds_in_pairs() -> None:
    """Scenes vary a lot (time costs 100-300 steps) but A is 10 steps faster on each: only a
    paired resampling finds the interval narrow."""
    rng = np.random.default_rng(2)
    b = {s: float(rng.integers(100, 300)) for s in range(50)}
    a = {s: b[s] - 10 + float(rng.normal(0, 1)) for s in range(50)}
    d = paired_difference(a, b, BOOT)
    assert d.mean == pytest.approx(-10, abs=0.5)
    assert d.ci95 is not None and d.ci95[0] < d.mean < d.ci95[1]
    assert d.ci95[1] - d.ci95[0] < 2.0  # an unpaired interval would be ~60 steps wide


def test_the_result_is_deterministic_and_order_free() -> None:
    rng = np.random.default_rng(3)
    a = [_eval(_noisy(range(40), 0.8, rng), k) for k in range(2)]
    b = [_eval(_noisy(range(40), 0.4, rng), k) for k in range(2)]
    first = compare_variants(a, b, BOOT)
    compare_variants(b, a, BOOT)  # another comparison in between changes nothing
    assert compare_variants(a, b, BOOT) == first
    assert first.outcomes["success"].ci95 is not None
    other = compare_variants(a, b, Bootstrap(2000, 1, "BCa"))
    assert other.outcomes["success"].mean == first.outcomes["success"].mean
    assert other.outcomes["success"].ci95 != first.outcomes["success"].ci95  # the seed matters


def test_strict_success_is_compared_only_where_both_record_it() -> None:
    a = _eval({s: 100 for s in range(10)}, strict=True)  # strict on even seeds
    b = _eval({s: 100 for s in range(10)}, strict=False)
    assert "strict_success" not in compare_variants([a], [b], BOOT).outcomes
    never = _eval({s: None for s in range(10)}, strict=True)
    d = compare_variants([a], [never], BOOT).outcomes["strict_success"]
    assert d.mean == 0.5 and d.n_seeds == 10


def test_small_and_bad_inputs() -> None:
    one = paired_difference({0: 1.0}, {0: 0.0}, BOOT)
    assert one.n_seeds == 1 and one.mean == 1.0 and one.ci95 is None  # no interval from 1
    with pytest.raises(ValueError, match="no rollout seed in common"):
        paired_difference({0: 1.0}, {1: 0.0}, BOOT)
    with pytest.raises(ValueError, match="no eval JSON"):
        seed_outcomes([])
    dup = _eval({0: 100})
    dup["per_episode"].append(dict(dup["per_episode"][0]))
    with pytest.raises(ValueError, match="rollout seed 0 twice"):
        seed_outcomes([dup])
