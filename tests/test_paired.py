"""Paired per-rollout-seed comparisons (reporting/paired.py) on synthetic eval JSON whose
answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from hactvq.reporting.paired import (
    Bootstrap,
    McNemar,
    compare_variants,
    nested_bootstrap_ci,
    paired_difference,
    seed_outcomes,
)

BOOT = Bootstrap(n_resamples=2000, seed=0, method="BCa")
HORIZON = 400  # steps


def _eval(
    outcomes: dict[int, int | None],
    train_seed: int = 0,
    horizon: int | None = HORIZON,
    strict: bool = False,
) -> dict:
    """An eval JSON: {rollout seed: time cost in steps (success) or None (failure)}."""
    per_episode = [
        {
            "seed": s,
            "success": t is not None,
            "time_cost": t,
            "steps": 300 if t is None else t + 10,
        }  # a failure ran 300, not 400
        for s, t in outcomes.items()
    ]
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
    c = compare_variants([_eval({0: 150, 1: 150})], [_eval({0: None, 1: None}, horizon=None)], BOOT)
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


# ---------------------------------------------------------------- training-seed-aware


def test_matched_time_compares_only_rollouts_both_succeed_in() -> None:
    """A succeeds everywhere in 190 steps; B in 200 steps on the even seeds and fails on the
    odd ones: with failures at the horizon A looks 110 steps faster, on the matched rollouts
    it is 10 steps faster, on the 10 of 20 that both succeed in."""
    a = _eval({s: 190 for s in range(20)})
    b = _eval({s: (200 if s % 2 == 0 else None) for s in range(20)})
    c = compare_variants([a], [b], BOOT)
    assert c.outcomes["time_cost_horizon"].mean == pytest.approx(-110.0)
    m = c.clustered["time_cost_matched"]
    assert (m.n_pairs, m.n_train_seeds, m.mean, m.ci95) == (10, 1, -10.0, (-10.0, -10.0))
    never = compare_variants([a], [_eval({s: None for s in range(20)})], BOOT)
    assert "time_cost_matched" not in never.clustered  # no rollout both succeeded in


def test_the_clustered_interval_holds_the_training_noise() -> None:
    """Three trainings of A: one far ahead of B, one far behind, one level. Over rollout
    seeds alone (each seed's outcome averaged over trainings: +-1/3) the interval is narrow;
    the two-stage bootstrap spreads over the trainings' disagreement."""
    n = 40
    a = [
        _eval({s: 100 for s in range(n)}, 0),
        _eval({s: None for s in range(n)}, 1),
        _eval({s: (100 if s % 2 else None) for s in range(n)}, 2),
    ]
    b = [_eval({s: (100 if s % 2 else None) for s in range(n)}, k) for k in range(3)]
    c = compare_variants(a, b, BOOT)
    d = c.clustered["success"]
    assert (d.n_train_seeds, d.n_pairs) == (3, 3 * n) and d.mean == pytest.approx(0.0)
    low, high = d.ci95
    assert low < -0.25 and high > 0.25 and not d.resolved  # trainings at +0.5, -0.5, 0
    r_low, r_high = c.outcomes["success"].ci95  # rollout seeds only
    assert high - low > 2.5 * (r_high - r_low)
    # every training agrees: the interval resolves it, and only several trainings can
    same = compare_variants(
        [_eval({s: 100 for s in range(n)}, k) for k in range(3)],
        [_eval({s: (100 if s < 30 else None) for s in range(n)}, k) for k in range(3)],
        BOOT,
    ).clustered["success"]
    assert same.mean == pytest.approx(0.25) and same.ci95[0] > 0 and same.resolved
    one = compare_variants(
        [_eval({s: 100 for s in range(n)})],
        [_eval({s: (100 if s < 30 else None) for s in range(n)})],
        BOOT,
    ).clustered["success"]
    assert one.excludes_zero and not one.resolved  # one training: its noise is unmeasured


def test_nested_bootstrap_of_one_group_is_the_plain_bootstrap() -> None:
    values = np.random.default_rng(4).normal(5.0, 1.0, 200)
    low, high = nested_bootstrap_ci([values], Bootstrap(4000, 0, "percentile"))
    half = 1.96 * values.std() / np.sqrt(len(values))  # the normal approximation's
    assert low == pytest.approx(values.mean() - half, abs=0.05)
    assert high == pytest.approx(values.mean() + half, abs=0.05)


def test_mcnemar_counts_the_discordant_rollouts() -> None:
    """Three rollouts that only A succeeded in, none that only B did: the default profile's
    "+2.0 points" of issue 26, p = 2 * 0.5^3 = 0.25."""
    a = [_eval({s: 100 for s in range(50)}, k) for k in range(3)]
    b = [
        _eval({s: (None if (k, s) in {(0, 3), (1, 7), (2, 9)} else 100) for s in range(50)}, k)
        for k in range(3)
    ]
    c = compare_variants(a, b, BOOT)
    assert c.mcnemar["success"] == McNemar(a_only=3, b_only=0, p=pytest.approx(0.25))
    assert c.clustered["success"].mean == pytest.approx(0.02)
    assert compare_variants(a, a, BOOT).mcnemar["success"] == McNemar(0, 0, 1.0)
