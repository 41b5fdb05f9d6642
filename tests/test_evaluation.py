"""Evaluation: Wilson intervals, summaries, eval-JSON validation, seeded rollouts, the report."""

from __future__ import annotations

import dataclasses
import functools
import json
import shutil
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
import torch
import yaml

import hactvq
from hactvq.envs.sim import DEFAULT_SETTLE_STEPS, AlohaSim
from hactvq.evaluation.rollout import EpisodeResult, RolloutSpec, evaluate_policy, expert_policy
from hactvq.registry import VARIANTS
from hactvq.reporting.episode import strict_success
from hactvq.reporting.metrics import (
    code_perplexity,
    fastest_fraction_mean,
    horizon_time_cost,
    runtime_summary,
    summarize,
    time_cost_horizon_mean,
    validate_eval_metrics,
    wilson_interval,
)
from hactvq.reporting.paired import Bootstrap

TASK = "transfer_cube"
SPEED = 2.0  # the expert finishes in ~150 steps: short episodes
HORIZON = 600  # evaluate.max_steps of the hand-built results (their failures ran 310 steps)
BOOT = Bootstrap(n_resamples=2000, seed=0, method="BCa")


# ---------------------------------------------------------------------------- metrics


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [
        (0, 10, 0.0, 0.27753),
        (10, 10, 0.72247, 1.0),
        (5, 10, 0.23659, 0.76341),
        (8, 10, 0.49016, 0.94331),
        (1, 1, 0.20654, 1.0),
        (46, 50, 0.81162, 0.96845),
        (0, 50, 0.0, 0.07135),
        (140, 150, 0.88164, 0.96339),
    ],
)
def test_wilson_interval_known_values(k, n, low, high) -> None:
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=1e-5) and hi == pytest.approx(high, abs=1e-5)
    assert isinstance(lo, float) and isinstance(hi, float)  # JSON-safe, not numpy scalars


def test_wilson_interval_is_the_score_interval() -> None:
    """scipy's interval equals the closed form (Wilson 1927), with exact 0 and 1 ends."""
    z = 1.959963984540054
    for k, n in ((0, 7), (3, 7), (7, 7), (46, 50), (1, 150)):
        p = k / n
        center = (p + z * z / (2 * n)) / (1 + z * z / n)
        half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        lo, hi = wilson_interval(k, n)
        assert lo == pytest.approx(center - half, abs=1e-12)
        assert hi == pytest.approx(center + half, abs=1e-12)
    assert wilson_interval(0, 7)[0] == 0.0 and wilson_interval(7, 7)[1] == 1.0
    # a wider z is a higher confidence level: the 99% interval contains the 95% one
    lo99, hi99 = wilson_interval(46, 50, z=2.5758293035489)
    lo95, hi95 = wilson_interval(46, 50)
    assert lo99 < lo95 and hi95 < hi99


def test_wilson_interval_rejects_bad_counts() -> None:
    with pytest.raises(ValueError, match="n > 0"):
        wilson_interval(0, 0)
    with pytest.raises(ValueError, match="n > 0"):
        wilson_interval(0, -3)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(11, 10)
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(-1, 10)
    with pytest.raises(ValueError, match="z must be"):
        wilson_interval(1, 10, z=0.0)


def _result(
    seed, success, time_cost=None, max_reward=4, lat=2.0, codes=None, strict=None
) -> EpisodeResult:
    stages = {str(s): (10 * s if s <= max_reward else None) for s in range(1, 5)}
    strict = success if strict is None else strict
    return EpisodeResult(
        seed=seed,
        success=success,
        strict_success=strict,
        time_cost=time_cost,
        max_reward=max_reward,
        steps=(time_cost or 300) + 10,
        stage_steps=stages,
        latency_ms_mean=lat,
        latency_ms_max=2 * lat,
        wall_s=1.0,
        codes=codes,
    )


def _results() -> list[EpisodeResult]:
    return [
        _result(0, True, 100, codes={"h": [1, 1, 2], "z": [0, 0, 0]}),
        _result(1, True, 140, codes={"h": [2], "z": [3]}, strict=False),
        _result(2, False, None, max_reward=2, lat=4.0, codes={"h": [1], "z": [0]}),
        _result(3, False, None, max_reward=0, lat=4.0, codes={"h": [0], "z": [0]}),
    ]


def test_summarize_hand_built_results() -> None:
    demo_lengths = np.array([200, 210, 300, 400, 250, 260, 270, 280, 290, 310, 320])
    m = summarize(_results(), TASK, "uniform", "hact_vq", demo_lengths, HORIZON)
    assert (m["task"], m["dist"], m["model"], m["episodes"]) == (TASK, "uniform", "hact_vq", 4)
    assert m["success_rate"] == 0.5
    assert m["success_ci95"] == pytest.approx(list(wilson_interval(2, 4)))
    assert (m["strict_successes"], m["strict_success_rate"]) == (1, 0.25)  # seed 1 did not hold
    assert m["strict_success_ci95"] == pytest.approx(list(wilson_interval(1, 4)))
    assert [e["strict_success"] for e in m["per_episode"]] == [True, False, False, False]
    assert m["time_cost_mean"] == 120.0 and m["time_cost_median"] == 120.0
    # every rollout, the two failures at the horizon (not at the 310 steps they ran)
    assert m["time_cost_horizon_mean"] == (100 + 140 + 600 + 600) / 4
    assert m["horizon"] == HORIZON
    assert m["stage_reached"] == {"1": 0.75, "2": 0.75, "3": 0.5, "4": 0.5}
    assert "latency_ms_mean" not in m and "wall_s" not in m["per_episode"][0]  # run-to-run
    rt = runtime_summary(_results())
    assert rt["latency_ms_mean"] == pytest.approx(3.0) and rt["rollout_wall_s"] == 4.0
    assert m["demo_duration_mean"] == pytest.approx(demo_lengths.mean())
    # 11 demos: the fastest 10% is ceil(1.1) = 2 episodes
    assert m["demo_duration_fastest10"] == pytest.approx(205.0)
    assert m["code_usage"] == {"h": {"0": 1, "1": 3, "2": 2}, "z": {"0": 5, "3": 1}}
    assert [e["seed"] for e in m["per_episode"]] == [0, 1, 2, 3]
    # (1,0) (1,0) (2,0): one change in two transitions; the one-step rollouts have none
    assert m["code_switch_rate"] == 0.5
    assert m["failure_max_reward"] == {"0": 1, "1": 0, "2": 1, "3": 0}  # where failures stop
    assert m["pair_prob_mean"] is None  # no TO-Transformer recorded a probability
    validate_eval_metrics(json.loads(json.dumps(m)))  # JSON round trip stays valid


def test_summarize_no_success_and_no_codes() -> None:
    res = [_result(0, False, max_reward=1, codes=None), _result(1, False, max_reward=0)]
    m = summarize(res, TASK, "const", "act", np.array([100, 120]), HORIZON)
    assert m["success_rate"] == 0 and m["time_cost_mean"] is None and m["code_usage"] is None
    assert m["time_cost_horizon_mean"] == HORIZON  # defined although nothing succeeded
    assert m["success_ci95"][0] == 0.0 and m["stage_reached"]["1"] == 0.5
    validate_eval_metrics(m)


def test_time_cost_with_failures_at_the_horizon() -> None:
    eps = [r.to_dict() for r in _results()]  # successes at 100 and 140; failures ran 310
    assert [horizon_time_cost(e, 500) for e in eps] == [100, 140, 500, 500]
    assert time_cost_horizon_mean(eps, 500) == 310.0
    # an eval JSON without `horizon`: a failure's own steps (max_steps in rollout.py)
    assert time_cost_horizon_mean(eps, None) == (100 + 140 + 310 + 310) / 4
    with pytest.raises(ValueError, match="no episodes"):
        time_cost_horizon_mean([], 500)
    with pytest.raises(ValueError, match="horizon 120 must cover"):
        summarize(_results(), TASK, "uniform", "hact_vq", np.array([200]), horizon=120)


def test_small_helpers() -> None:
    assert fastest_fraction_mean(np.arange(1, 21)) == pytest.approx(1.5)  # 2 of 20
    assert code_perplexity({"0": 5, "1": 5}) == pytest.approx(2.0)
    assert code_perplexity({"0": 7, "1": 0}) == pytest.approx(1.0)


def test_validate_eval_metrics_names_the_bad_key() -> None:
    m = summarize(_results(), TASK, "uniform", "hact_vq", np.array([200, 300]), HORIZON)
    bad = dict(m)
    del bad["success_ci95"]
    with pytest.raises(ValueError, match="success_ci95"):
        validate_eval_metrics(bad, where="x.json")
    with pytest.raises(ValueError, match=r"x\.json: key 'success_rate'"):
        validate_eval_metrics({**m, "success_rate": 1.5}, where="x.json")
    with pytest.raises(ValueError, match="time_cost_mean"):
        validate_eval_metrics({**m, "time_cost_mean": None})
    with pytest.raises(ValueError, match="stage_reached"):
        validate_eval_metrics({**m, "stage_reached": {"one": 0.5}})
    with pytest.raises(ValueError, match="time_cost_horizon_mean"):  # below the successes'
        validate_eval_metrics({**m, "time_cost_horizon_mean": 100.0})
    old = {k: v for k, v in m.items() if k not in ("time_cost_horizon_mean", "horizon")}
    validate_eval_metrics(old)  # eval JSON written before the keys existed still reads
    no_strict = {k: v for k, v in m.items() if k != "strict_success_ci95"}
    with pytest.raises(ValueError, match=r"key 'strict_success_ci95'"):
        validate_eval_metrics(no_strict)
    with pytest.raises(ValueError, match=r"strict_success_rate .* exceeds success_rate"):
        validate_eval_metrics({**m, "strict_success_rate": 0.75, "strict_success_ci95": [0.3, 1]})
    with pytest.raises(ValueError, match=r"strict_success_ci95 .* must bracket"):
        validate_eval_metrics({**m, "strict_success_ci95": [0.5, 0.6]})


# ---------------------------------------------------------------------------- strict success


def test_strict_success_needs_the_hold() -> None:
    assert strict_success([0, 0, 4, 0, 0], 4, hold=1)  # hold 1: the paper's, reached once
    assert not strict_success([0, 0, 4, 0, 0], 4, hold=2)  # touched for one step
    assert strict_success([0, 4, 4, 4], 4, hold=3) and not strict_success([0, 4, 4, 3], 4, hold=3)
    assert not strict_success([4, 4, 0, 4, 4], 4, hold=3)  # a drop restarts the count
    assert strict_success([4, 3, 4, 4, 4, 0], 4, hold=3)  # a later, lasting success counts
    assert not strict_success([0, 0, 4, 4], 4, hold=3)  # cut short by the episode's end
    assert not strict_success([], 4, hold=1) and not strict_success([3] * 20, 4, hold=1)
    with pytest.raises(ValueError, match="hold"):
        strict_success([4], 4, hold=0)


# seed -> the reward after each step (then 0): what a fake task reports
REWARDS = {
    0: [0, 0, 4] + [0] * 40,  # touches 4 for one step
    1: [0, 0, 4, 0] + [4] * 40,  # a blip, then a lasting success
    2: [0, 0] + [4] * 40,  # holds from its first success
    3: [4] * 40,  # holds before post_success_steps have passed
}


def test_rollout_tells_a_fleeting_success_from_a_strict_one(monkeypatch) -> None:
    """A rollout whose reward touches 4 once is a success, not a strict one; one that holds
    is both. A fleeting success runs on until a hold or max_steps, a held one stops as before."""
    real_reset = AlohaSim.reset

    def reset(self, seed=None, env_state=None):
        self._fake_rewards = iter(REWARDS[seed])
        return real_reset(self, seed=seed, env_state=env_state)

    monkeypatch.setattr(AlohaSim, "reset", reset)
    monkeypatch.setattr(AlohaSim, "reward", lambda self: next(self._fake_rewards, 0))
    spec = RolloutSpec(
        TASK,
        max_steps=30,
        obs_type="state",
        cameras=(),
        image_hw=None,
        render={},
        settle_steps=0,
        post_success_steps=2,
        success_hold=5,
    )
    results = evaluate_policy(_HoldPolicy, spec, list(REWARDS))
    got = [(r.success, r.strict_success, r.time_cost, r.steps) for r in results]
    assert got == [
        (True, False, 3, 30),  # no hold: it ran to max_steps looking for one
        (True, True, 3, 9),  # held at steps 5..9
        (True, True, 3, 7),  # held at steps 3..7, past time_cost + post_success_steps = 5
        (True, True, 1, 5),  # held at steps 1..5
    ]
    m = summarize(results, TASK, "const", "act", np.array([100]), HORIZON)
    assert (m["successes"], m["strict_successes"], m["strict_success_rate"]) == (4, 3, 0.75)
    assert m["strict_success_ci95"] == pytest.approx(list(wilson_interval(3, 4)))
    validate_eval_metrics(m)


# ---------------------------------------------------------------------------- rollouts


def _deterministic(r: EpisodeResult) -> dict:
    return r.to_dict()  # timings and paths are not in it


def test_expert_rollout_matches_the_expert_and_the_batch(tmp_path) -> None:
    from hactvq.envs.experts import run_expert_episode

    seeds = [3, 1]
    expert_cost = {s: run_expert_episode(TASK, s, SPEED)["first_success_step"] + 1 for s in seeds}
    assert all(c > 0 for c in expert_cost.values())
    factory = functools.partial(expert_policy, TASK, SPEED)
    spec = RolloutSpec(
        TASK,
        max_steps=300,
        obs_type="state",
        cameras=("top",),
        image_hw=(48, 64),
        render={},
        video_camera="top",
        settle_steps=DEFAULT_SETTLE_STEPS,
        post_success_steps=3,
        success_hold=4,
    )
    one = evaluate_policy(factory, spec, seeds, n_videos=1)  # one at a time, in this process
    batched = dataclasses.replace(spec, batch_size=2, vector_env="async", video_dir=tmp_path)
    two = evaluate_policy(factory, batched, seeds, n_videos=1)

    assert [r.seed for r in one] == [1, 3]  # sorted by seed
    for r in one:
        assert r.success and r.strict_success and r.max_reward == 4
        assert r.steps == r.time_cost + 3
        assert abs(r.time_cost - expert_cost[r.seed]) <= 2, (r.time_cost, expert_cost[r.seed])
        assert r.codes is None and r.latency_ms_max >= r.latency_ms_mean > 0
    assert [_deterministic(r) for r in one] == [_deterministic(r) for r in two]

    # seed 1 (the first in sorted order) is recorded: frames in memory, or an mp4 on disk
    assert one[0].frames is not None and one[0].frames.shape == (one[0].steps + 1, 48, 64, 3)
    assert one[0].frames.std() > 0 and one[1].frames is None
    from hactvq.evaluation.video import read_video

    assert two[0].video == str(tmp_path / "seed1.mp4") and two[1].video is None
    video = read_video(two[0].video)
    assert video.shape == one[0].frames.shape
    assert np.abs(video.astype(float) - one[0].frames).mean() < 12  # lossy H.264

    # the progress bar's last count of a batch carries its successes (its last plain line)
    from hactvq.evaluation.rollout import run_batch

    calls: list[tuple[int, int]] = []
    quiet = dataclasses.replace(
        spec, cameras=(), image_hw=None, video_camera=None, batch_size=2, vector_env="sync"
    )
    run_batch(quiet, factory(), seeds, [False, False], lambda *c: calls.append(c))
    assert sum(e for e, _ in calls) == 2 and calls[-1] == (calls[-1][0], 2) and calls[-1][0] > 0


class _HoldPolicy:
    """Holds the start pose and reports fake codes: never succeeds."""

    def __init__(self) -> None:
        from hactvq.envs.sim import START_QPOS14

        self.action = torch.as_tensor(START_QPOS14, dtype=torch.float32).unsqueeze(0)
        self.last_codes: dict = {}  # as HierarchicalPolicy before its first query
        self.t = 0

    def reset(self) -> None:
        self.t = 0

    def select_action(self, obs):
        assert obs["qpos"].shape == (1, 14) and obs["qpos"].dtype == torch.float32
        assert obs["env_state"].shape == (1, 7) and "images" not in obs
        self.last_codes = {
            "h_index": torch.tensor([self.t // 5]),
            "z_index": np.array([7]),
            "expected_time": torch.tensor([3.0]),
            "h_embed": torch.zeros(1, 4),
        }
        self.t += 1
        return self.action


class _ImagePolicy(_HoldPolicy):
    def select_action(self, obs):
        img = obs["images"]
        assert img.shape == (1, 1, 3, 24, 32) and img.dtype == torch.float32
        assert float(img.min()) >= 0 and float(img.max()) <= 1 and float(img.std()) > 0
        return self.action


def test_failed_rollout_records_codes_and_stages() -> None:
    spec = RolloutSpec(
        TASK, max_steps=12, obs_type="state", cameras=(), image_hw=None, render={}, settle_steps=0
    )
    (r,) = evaluate_policy(_HoldPolicy, spec, [0])
    assert not r.success and not r.strict_success and r.time_cost is None
    assert r.steps == 12 and r.max_reward == 0
    assert r.stage_steps == {"1": None, "2": None, "3": None, "4": None}
    assert r.codes == {"h": [0] * 5 + [1] * 5 + [2] * 2, "z": [7] * 12}
    m = summarize([r], TASK, "const", "hact_vq", np.array([100]), horizon=12)
    assert m["code_usage"] == {"h": {"0": 5, "1": 5, "2": 2}, "z": {"7": 12}}


def test_image_observations_follow_the_contract() -> None:
    spec = RolloutSpec(
        TASK,
        max_steps=3,
        obs_type="image",
        cameras=("top",),
        image_hw=(24, 32),
        render={},
        settle_steps=0,
    )
    (r,) = evaluate_policy(_ImagePolicy, spec, [0])
    assert r.steps == 3


def test_evaluate_policy_rejects_bad_arguments() -> None:
    common = dict(
        task=TASK,
        max_steps=5,
        obs_type="state",
        cameras=(),
        image_hw=None,
        render={},
        settle_steps=0,
    )
    spec = RolloutSpec(**common)
    with pytest.raises(ValueError, match="duplicate seeds"):
        evaluate_policy(_HoldPolicy, spec, [1, 1])
    with pytest.raises(ValueError, match="video_camera"):
        evaluate_policy(_HoldPolicy, spec, [1], n_videos=1)
    with pytest.raises(ValueError, match="unknown video camera 'nope'"):
        evaluate_policy(_HoldPolicy, RolloutSpec(**common, video_camera="nope"), [1], n_videos=1)
    with pytest.raises(ValueError, match="settle_steps >= 0, got -1"):
        RolloutSpec(**{**common, "settle_steps": -1})
    with pytest.raises(ValueError, match="success_hold >= 1, got 0"):
        RolloutSpec(**common, success_hold=0)
    with pytest.raises(ValueError, match="torch_threads >= 1, got 0"):
        RolloutSpec(**common, torch_threads=0)


class _FirstObsPolicy(_HoldPolicy):
    """Keeps the first observation of each episode (in-process rollouts only)."""

    seen: ClassVar[list[np.ndarray]] = []

    def select_action(self, obs):
        if self.t == 0:
            type(self).seen.append(obs["env_state"].numpy()[0])
        self.t += 1
        return self.action


def test_rollouts_start_from_the_demos_settled_scene() -> None:
    """settle_steps reaches the rollout's simulator: the first observation is the scene at
    rest (as AlohaSim.reset gives it to the demos), or, with 0, the objects as drawn."""
    common = dict(task=TASK, max_steps=2, obs_type="state", cameras=(), image_hw=None, render={})
    _FirstObsPolicy.seen = []
    for k in (DEFAULT_SETTLE_STEPS, 0):
        evaluate_policy(_FirstObsPolicy, RolloutSpec(**common, settle_steps=k), [5])
    settled, drawn = _FirstObsPolicy.seen
    want = AlohaSim(TASK, settle_steps=DEFAULT_SETTLE_STEPS).reset(seed=5)["env_state"]
    np.testing.assert_array_equal(settled, want.astype(np.float32))
    assert drawn[2] == np.float32(0.05) and settled[2] < 0.021  # the cube fell onto the table


@pytest.mark.parametrize("task", ["transfer_cube", "insertion", "cube_stack", "cube_drop"])
def test_expert_rollouts_are_strict_successes(task) -> None:
    """The scripted expert's successes last (the default hold, from the settled start)."""
    spec = RolloutSpec(
        task,
        max_steps=300,
        obs_type="state",
        cameras=(),
        image_hw=None,
        render={},
        settle_steps=DEFAULT_SETTLE_STEPS,
    )
    (r,) = evaluate_policy(functools.partial(expert_policy, task, SPEED), spec, [0])
    assert r.success and r.strict_success, (task, r.max_reward, r.time_cost, r.steps)


def _demo_store(path, **attrs) -> None:
    from hactvq.data.store import EpisodeStore

    ep = {k: np.zeros((5, 14), np.float32) for k in ("qpos", "qvel", "action")}
    ep["env_state"] = np.zeros((5, 7), np.float32)
    meta = {"speed": [1.0], "seed": [0], "success_step": [5]}
    base = {"fps": 50, "task": TASK, "dist": "uniform", "render": {}}
    EpisodeStore.from_episodes([ep], meta, {**base, **attrs}).write(path)


def test_evaluate_stage_rolls_out_from_the_demos_settle_steps(tmp_path, monkeypatch) -> None:
    """experiment/evaluate.py: the demos' settle_steps and evaluate.success_hold reach the
    rollouts; a store made before settling existed is refused in one line."""
    import hactvq.experiment.evaluate as stage
    from hactvq.config import load_params
    from hactvq.paths import Paths
    from tests.conftest import REPO

    p = load_params(REPO / "params.yaml")
    paths = Paths(TASK, "uniform", "act", "act", 0, root=tmp_path)
    _demo_store(paths.demos)
    with pytest.raises(ValueError, match=r"predates sim\.settle_steps.*rerun generate_demos"):
        stage.evaluate(p, paths, tmp_path / "videos")
    _demo_store(paths.demos, settle_steps=7)
    seen: dict = {}

    def fake_rollouts(factory, spec, seeds, n_videos=0):
        seen.update(vars(spec), factory=factory)
        return [_result(s, True, 50) for s in seeds]

    obs = {
        "obs_type": "state",
        "state_dim": 14,
        "env_state_dim": 7,
        "action_dim": 14,
        "cameras": [],
        "image_hw": None,
    }
    monkeypatch.setattr(stage, "check_eval_models", lambda *a: {"spec": {"obs": obs}})
    monkeypatch.setattr(stage, "evaluate_policy", fake_rollouts)
    summary, _, _ = stage.evaluate(p, paths, tmp_path / "videos")
    assert seen["settle_steps"] == 7 and seen["success_hold"] == p.evaluate.success_hold
    assert summary["strict_success_rate"] == 1.0
    # the policy of every worker is the user's: hactvq.load_policy(models/<run>), one path
    factory = seen["factory"]
    assert factory.func is hactvq.load_policy
    assert factory.args == (str(paths.model_dir), "act", p.evaluate)


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_evaluate_stage_rolls_out_the_report_seeds(tmp_path, monkeypatch, variant) -> None:
    """Every variant of the pipeline rolls out range(evaluate.seed, + episodes), the report
    seeds; `hactvq eval` defaults to the tuning seeds and names the range it is on."""
    import argparse

    import hactvq.experiment.evaluate as stage
    from hactvq.cli import _first_seed, _seed_range
    from hactvq.config import load_params
    from hactvq.paths import Paths
    from tests.conftest import REPO

    p = load_params(REPO / "params.yaml", ["evaluate.episodes=7", "tracking.enabled=false"])
    paths = Paths(TASK, "uniform", VARIANTS[variant].model, variant, 0, root=tmp_path)
    _demo_store(paths.demos, settle_steps=7)
    seen: list[list[int]] = []

    def fake_rollouts(factory, spec, seeds, n_videos=0):
        seen.append(list(seeds))
        return [_result(s, s % 2 == 0, 50 if s % 2 == 0 else None) for s in seeds]

    obs = {
        "obs_type": "state",
        "state_dim": 14,
        "env_state_dim": 7,
        "action_dim": 14,
        "cameras": [],
        "image_hw": None,
    }
    monkeypatch.setattr(stage, "check_eval_models", lambda *a: {"spec": {"obs": obs}})
    monkeypatch.setattr(stage, "evaluate_policy", fake_rollouts)
    summary, _, _ = stage.evaluate(p, paths, tmp_path / "videos")
    assert seen == [list(range(1_000_000, 1_000_007))] == [list(p.seed_ranges()["report"])]
    assert summary["seeds"] == seen[0]
    # the settings it ran under: the params', a paper-rule variant's with the paper's rule
    paper = {"selection": "floor", "min_pair_prob": 0.0} if VARIANTS[variant].paper_rule else {}
    assert summary["evaluate"] == stage.recorded_settings(p.evaluate) | paper
    assert "batch_size" not in summary["evaluate"]  # how the rollouts run, not what they give
    assert p.evaluate.min_pair_prob > 0  # the default departs from the paper: a change to see
    tool = argparse.Namespace(seed=None)
    ranges, n = p.seed_ranges(), p.evaluate.episodes
    assert _first_seed(tool, p.evaluate) == p.evaluate.tuning_seed == 100_000
    assert _seed_range(ranges, _first_seed(tool, p.evaluate), n) == {"seed_range": "tuning"}
    assert _seed_range(ranges, 999_995, n) == {"seed_range": "report"}  # 999995-1000001
    assert _seed_range(ranges, 200_000, n) == {"seed_range": "unnamed"}


def test_failure_replays_never_overwrite_a_first_rollouts_video(
    tmp_path, monkeypatch, capsys
) -> None:
    """The first rollout's video is `seed<s>.mp4`; a failure replayed for its video is
    `seed<s>_failure.mp4`, and one already recorded is not rendered again. A line says the
    replays started (a minute or more of rendering with no rollout ending)."""
    import hactvq.experiment.evaluate as stage
    from hactvq.config import load_params
    from hactvq.paths import Paths
    from tests.conftest import REPO

    p = load_params(
        REPO / "params.yaml",
        [
            "evaluate.episodes=4",
            "tracking.enabled=true",
            "tracking.n_videos=1",
            "tracking.n_failure_videos=2",
        ],
    )
    paths = Paths(TASK, "uniform", "act", "act", 0, root=tmp_path)
    _demo_store(paths.demos, settle_steps=20)
    rendered: list[int] = []

    def fake_rollouts(factory, spec, seeds, n_videos=0):
        out = []
        for i, s in enumerate(seeds):  # every rollout fails
            r = _result(s, False)
            if i < n_videos:
                r.video = str(Path(spec.video_dir) / f"seed{s}.mp4")
                Path(r.video).write_bytes(f"seed {s}".encode())
                rendered.append(s)
            out.append(r)
        return out

    obs = {
        "obs_type": "state",
        "state_dim": 14,
        "env_state_dim": 7,
        "action_dim": 14,
        "cameras": [],
        "image_hw": None,
    }
    monkeypatch.setattr(stage, "check_eval_models", lambda *a: {"spec": {"obs": obs}})
    monkeypatch.setattr(stage, "evaluate_policy", fake_rollouts)
    (tmp_path / "videos").mkdir()
    _, _, videos = stage.evaluate(p, paths, tmp_path / "videos")
    first = p.evaluate.seed
    assert [v.name for v in videos] == [
        f"seed{first}.mp4",
        f"seed{first + 1}_failure.mp4",
        f"seed{first + 2}_failure.mp4",
    ]
    assert rendered == [first, first + 1, first + 2]  # the recorded failure is not replayed
    assert [v.read_text() for v in videos] == [f"seed {s}" for s in rendered]
    assert (
        f"replaying 2 failed rollouts for their videos (seeds {first + 1}, {first + 2})"
        in capsys.readouterr().err
    )


# ---------------------------------------------------------------------------- report


def _write_eval(root, task, dist, variant, n_success, n, time_cost=120, codes=None, seed=0) -> None:
    res = [
        _result(
            s,
            s < n_success,
            time_cost if s < n_success else None,
            4 if s < n_success else 1,
            codes=codes,
        )
        for s in range(n)
    ]
    m = summarize(res, task, dist, variant, np.array([150, 200, 250, 300]), HORIZON)
    m |= {"stage": f"evaluate@{task}-{dist}-{variant}-{seed}", "train_seed": seed}
    (root / f"{task}-{dist}-{variant}-s{seed}.json").write_text(json.dumps(m))


def _write_code_store(path, d: int, speeds: list[float], shift: float) -> None:
    from hactvq.data.store import EpisodeStore

    rng = np.random.default_rng(0)
    eps = [
        {
            "z_embed": (rng.normal(size=(20, d)) + shift * v).astype(np.float32),
            "z_index": np.zeros(20, np.int64),
        }
        for v in speeds
    ]
    EpisodeStore.from_episodes(eps, {"speed": speeds}, {"task": TASK}).write(path)


def test_report_from_artifacts(tmp_path, monkeypatch) -> None:
    from hactvq.reporting.report import ReportSpec, build_report

    reports = tmp_path / "reports"
    eval_dir, metrics_dir, figs = reports / "eval", reports / "metrics", reports / "figures"
    codes = tmp_path / "data" / "codes"
    for p in (eval_dir, metrics_dir / "train_gcact", figs, codes):
        p.mkdir(parents=True)
    _write_eval(eval_dir, TASK, "uniform", "act", 3, 10)
    _write_eval(eval_dir, TASK, "uniform", "hact_vq", 8, 10, 90, codes={"h": [1, 2], "z": [4]})
    _write_eval(eval_dir, TASK, "uniform", "hact_vq", 6, 10, 110, seed=1)  # a second seed
    _write_eval(eval_dir, TASK, "uniform", "hact_vq_argmax", 5, 10, 130)
    _write_eval(eval_dir, TASK, "bimodal", "hact_vq", 10, 10, 80)
    runtime = reports / "runtime"
    (runtime / "train_gcact").mkdir(parents=True)
    (runtime / "train_gcact" / f"{TASK}-uniform-hact_vq.json").write_text(
        json.dumps({"stage": f"train_gcact@{TASK}-uniform-hact_vq", "wall_s": 3600.0})
    )
    (metrics_dir / "train_gcact" / f"{TASK}-uniform-hact_vq.json").write_text(
        json.dumps(
            {
                "stage": f"train_gcact@{TASK}-uniform-hact_vq",
                "final": {
                    "subgoal/perplexity": 12.5,
                    "subgoal/dead_frac": 0.25,
                    "style/perplexity": 5.0,
                },
            }
        )
    )
    (metrics_dir / "train_gcact" / "broken.json").write_text("{not json")
    (figs / f"speeds-{TASK}-uniform.png").write_bytes(b"\x89PNG")
    _write_code_store(codes / f"{TASK}-uniform-act-s0.zarr", 8, [0.8, 1.2, 1.6, 2.0], 0.0)
    _write_code_store(codes / f"{TASK}-uniform-hact_vq-s0.zarr", 8, [0.8, 1.2, 1.6, 2.0], 3.0)

    out = reports / "README.md"
    build_report(
        ReportSpec(eval_dir, metrics_dir, figs, codes, out, figs, 200, runtime, bootstrap=BOOT)
    )
    md = out.read_text()

    assert "not run" in md and "HACT-Vq (w/o TO)" in md
    cube_transfer = md.split("### Cube Transfer")[1].split("###")[0]
    hact_vq = next(ln for ln in cube_transfer.splitlines() if ln.startswith("| HACT-Vq |"))
    cells = [c.strip() for c in hact_vq.strip("|").split("|")]
    # model | Const. | paper | Unif. | paper | Norm. | paper | Bimodal
    assert cells[0] == "HACT-Vq"
    assert cells[1] == "not run" and cells[2] == "100%"
    # two training seeds: their mean, the pooled interval and count, each seed's rate
    assert cells[3].startswith("70% [") and cells[3].endswith("(14/20), strict 70%, seeds 80/60")
    assert "] ⟨" in cells[3]  # two seeds: the interval that holds the training noise too
    assert cells[4] == "80%"
    assert cells[5] == "not run" and cells[6] == "90%"
    assert cells[7].startswith("100% [") and len(cells) == 8  # Bimodal: ours only
    act = next(ln for ln in cube_transfer.splitlines() if ln.startswith("| ACT |"))
    assert "| 70% |" in act and "30% [" in act  # paper Const. ACT 70%, ours Unif. 3/10
    assert "(3/10), strict 30%, **1 seed** |" in act and "⟨" not in act
    insertion = md.split("### Bimanual Insertion")[1].split("###")[0]
    assert "| HACT | not run | 0% |" in insertion

    for name in (f"tsne-{TASK}-uniform.png", "time-cost.png", "success-rate.png"):
        assert (figs / name).stat().st_size > 1000, name
        assert f"(figures/{name})" in md
    assert f"(figures/speeds-{TASK}-uniform.png)" in md
    assert "| 12.50 | 25.0% | 5.00 | - |" in md  # codebook stats, absent ones as "-"
    assert f"| train_gcact@{TASK}-uniform-hact_vq | 3600.0 |" in md  # wall times
    # Fig. 5 data: with TO, the mean of the seeds' mean times (90 and 110 steps); failures at
    # the 600-step horizon: w/o TO (5 * 130 + 5 * 600) / 10 = 365 steps, with TO the mean of
    # (8 * 90 + 2 * 600) / 10 and (6 * 110 + 4 * 600) / 10, 249 steps
    # matched: training seed 0 of both, rollouts 0-4 both succeed in, 90 - 130 steps each
    assert (
        f"| {TASK}-uniform | 2.60 (5/10) | 2.00 (14/20) | -0.80 ⟨-0.80, -0.80⟩ (5) | 7.30 "
        "| 4.98 | 3.00 | 4.50 |" in md
    )
    assert (
        md.index("## Table I")
        < md.index("(figures/success-rate.png)")
        < md.index("## Paired comparisons")
        < md.index("## Fig. 3")
    )
    assert f"| {TASK}-uniform-hact_vq-s1 | 10 |" in md  # per-seed details

    # a rebuild over unchanged code stores keeps the t-SNE figure; a changed store redraws it
    from hactvq.reporting import figures as fig_module
    from hactvq.reporting.report_figures import fig4, figure_key

    tsne = figs / f"tsne-{TASK}-uniform.png"
    key = figure_key(tsne)
    spec = ReportSpec(eval_dir, metrics_dir, figs, codes, out, figs, 200, runtime, bootstrap=BOOT)
    assert key is not None
    drawn = fig_module.tsne_projection

    def _refuse(*a, **k):
        raise AssertionError("t-SNE rerun over unchanged embeddings")

    monkeypatch.setattr(fig_module, "tsne_projection", _refuse)
    build_report(spec)
    assert figure_key(tsne) == key and "(figures/tsne-" in out.read_text()
    monkeypatch.setattr(fig_module, "tsne_projection", drawn)
    store = codes / f"{TASK}-uniform-hact_vq-s0.zarr"
    shutil.rmtree(store)
    _write_code_store(store, 8, [0.8, 1.2, 1.6, 2.0], 5.0)
    build_report(spec)
    assert figure_key(tsne) not in (None, key)
    # without the stores (a committed study, carried-over cells) the drawn figure stays linked
    kept = "\n".join(fig4(tmp_path / "no-codes", figs, out.parent, 200, {f"{TASK}-uniform"}))
    assert f"**{TASK}-uniform**. Drawn by the study run" in kept
    assert f"(figures/tsne-{TASK}-uniform.png)" in kept
    bare = fig4(tmp_path / "no-codes", figs, out.parent, 200, {f"{TASK}-normal"})
    assert "No code stores yet" in "\n".join(bare)  # neither a store nor a figure

    (eval_dir / "bad.json").write_text(json.dumps({"task": TASK}))
    with pytest.raises(ValueError, match=r"bad\.json: key 'dist'"):
        build_report(ReportSpec(eval_dir, metrics_dir, figs, codes, out, figs, 200, bootstrap=BOOT))


def test_report_reads_only_its_sweep(tmp_path, params_raw) -> None:
    """A file of another sweep (a stale seed, another dist) never enters the tables."""
    raw = params_raw
    from hactvq.config import validate
    from hactvq.reporting.loading import sweep_cells
    from hactvq.reporting.report import ReportSpec, build_report

    eval_dir, figs = tmp_path / "eval", tmp_path / "figures"
    for p in (eval_dir, figs):
        p.mkdir()
    _write_eval(eval_dir, TASK, "uniform", "act", 5, 10)
    _write_eval(eval_dir, TASK, "uniform", "act", 0, 10, seed=9)  # not a seed of this sweep
    _write_eval(eval_dir, TASK, "normal", "act", 0, 10)  # not a dist of this sweep
    (figs / f"speeds-{TASK}-normal.png").write_bytes(b"\x89PNG")
    raw["experiment"].update(
        tasks=[TASK],
        dists=["uniform"],
        models=["act"],
        high_models=[],
        argmax_models=[],
        train_seeds=[0],
    )
    raw["experiment"]["more_seeds"].update(
        train_seeds=[], dists=[], models=[], high_models=[], argmax_models=[]
    )
    cells = sweep_cells(validate(raw).experiment)
    assert cells == {f"{TASK}-uniform", f"{TASK}-uniform-act-s0"}
    out = tmp_path / "README.md"
    build_report(
        ReportSpec(
            eval_dir,
            tmp_path / "m",
            figs,
            tmp_path / "c",
            out,
            figs,
            200,
            cells=cells,
            bootstrap=BOOT,
        )
    )
    md = out.read_text()
    assert "(5/10), strict 50%, **1 seed**" in md and "s9" not in md and "normal" not in md
    # all files
    build_report(
        ReportSpec(eval_dir, tmp_path / "m", figs, tmp_path / "c", out, figs, 200, bootstrap=BOOT)
    )
    assert "(5/20), strict 25%, seeds 50/0" in out.read_text()


def _add_strict(path, held: int) -> None:
    """What the strict-success change adds to an eval JSON: the first `held` rollouts hold."""
    m = json.loads(path.read_text())
    for i, e in enumerate(m["per_episode"]):
        e["strict_success"] = i < held
    m |= {
        "strict_successes": held,
        "strict_success_rate": held / m["episodes"],
        "strict_success_ci95": list(wilson_interval(held, m["episodes"])),
    }
    path.write_text(json.dumps(m))


def test_report_shows_the_paper_rule_row_and_pair_only_where_they_were_run(tmp_path) -> None:
    """HACT-Vq (paper's rule): no row, pair or note in a report without its eval JSON; with
    them, its Table I row (beside the paper's HACT-Vq, which ran that rule) and the paired
    comparison HACT-Vq − HACT-Vq (paper's rule) on the datasets that have both."""
    from hactvq.reporting.report import ReportSpec, build_report

    eval_dir, figs = tmp_path / "eval", tmp_path / "figures"
    for p in (eval_dir, figs):
        p.mkdir()
    _write_eval(eval_dir, TASK, "uniform", "act", 3, 10)
    _write_eval(eval_dir, TASK, "uniform", "hact_vq", 8, 10, 90)
    _write_eval(eval_dir, TASK, "bimodal", "hact_vq", 10, 10, 80)
    out = tmp_path / "README.md"

    def build() -> str:
        spec = ReportSpec(
            eval_dir, tmp_path / "m", figs, tmp_path / "c", out, figs, 200, bootstrap=BOOT
        )
        build_report(spec)
        return out.read_text()

    assert "paper's rule" not in build()
    _write_eval(eval_dir, TASK, "uniform", "hact_vq_paper", 6, 10, 80)
    md = build()
    cube_transfer = md.split("### Cube Transfer")[1].split("###")[0]
    rows = [ln for ln in cube_transfer.splitlines() if ln.startswith("| HACT-Vq")]
    names = ["| HACT-Vq (w/o TO)", "| HACT-Vq", "| HACT-Vq (paper's rule)"]
    assert [r.split(" |")[0] for r in rows] == names  # the paper's rule beside the default's
    cells = [c.strip() for c in rows[2].strip("|").split("|")]
    assert cells[3].startswith("60% [") and cells[4] == "80%"  # Unif.: ours, the paper's HACT-Vq
    assert "HACT-Vq (paper's rule) (`hact_vq_paper`): the same trained models" in md
    paired = md.split("## Paired comparisons")[1].split("\n## ")[0]
    # training seed 0: hact_vq succeeds on rollouts 0-7, the paper's rule on 0-5: +20 points,
    # 2 discordant rollouts (McNemar p 2 / 2^2); both succeed on 0-5, 90 - 80 steps each
    [row] = [ln for ln in paired.splitlines() if "HACT-Vq − HACT-Vq (paper's rule)" in ln]
    assert row.startswith(f"| {TASK}-uniform | HACT-Vq − HACT-Vq (paper's rule) | 1 × 10 | +20.0 ⟨")
    assert "| 0.5 (2/0) |" in row and "| +0.20 ⟨+0.20, +0.20⟩ (6) |" in row
    assert f"{TASK}-bimodal: HACT-Vq (paper's rule) not run" in paired  # run elsewhere here
    assert f"| {TASK}-uniform-hact_vq_paper-s0 | 10 |" in md  # the evaluation's details


def test_report_paired_section_is_stable_and_shows_strict_success(tmp_path) -> None:
    from hactvq.reporting.report import ReportSpec, build_report

    eval_dir, figs = tmp_path / "eval", tmp_path / "figures"
    for p in (eval_dir, figs):
        p.mkdir()
    _write_eval(eval_dir, TASK, "uniform", "act", 3, 10)
    _write_eval(eval_dir, TASK, "uniform", "hact_vq", 8, 10, 90)
    _write_eval(eval_dir, TASK, "uniform", "hact_vq", 6, 10, 110, seed=1)
    _write_eval(eval_dir, TASK, "uniform", "hact_vq_argmax", 5, 10, 130)
    _write_eval(eval_dir, TASK, "bimodal", "hact_vq", 10, 10, 80)
    out = tmp_path / "README.md"

    def build() -> tuple[str, bytes]:
        build_report(
            ReportSpec(
                eval_dir, tmp_path / "m", figs, tmp_path / "c", out, figs, 200, bootstrap=BOOT
            )
        )
        return out.read_text(), (figs / "success-rate.png").read_bytes()

    md, png = build()
    paired = md.split("## Paired comparisons")[1].split("\n## ")[0]
    rows = [ln for ln in paired.splitlines() if ln.startswith(f"| {TASK}-uniform |")]
    # matched on training seed 0, the one both have: hact_vq succeeds on rollouts 0-7, w/o TO
    # on 0-4, ACT on 0-2: +30 and +50 points, 3 and 5 discordant rollouts (McNemar p
    # 2 / 2^3, 2 / 2^5); rollout seeds alone, hact_vq averaged over its 2 training seeds
    # (1, 1, 1, 1, 1, 1, .5, .5, 0, 0): +20 and +40 points; time cost with failures at 600
    # steps, training seed 0: 192 - 365 and 192 - 456 steps, -3.46 s and -5.28 s
    assert rows[0].startswith(
        f"| {TASK}-uniform | HACT-Vq − HACT-Vq (w/o TO) | 1 × 10 (A 2, "
        "B 1) | +30.0 ⟨+0.0, +60.0⟩ | 0.25 (3/0) | +20.0 ["
    )
    assert rows[1].startswith(f"| {TASK}-uniform | HACT-Vq − ACT | 1 × 10 (A 2, B 1) | +50.0 ⟨")
    assert "| 0.062 (5/0) | +40.0 [" in rows[1]
    assert "| -3.46 ⟨" in rows[0] and "| -5.28 ⟨" in rows[1]
    # both succeed: 90 - 130 and 90 - 120 steps on each, -0.80 s and -0.60 s
    assert "| -0.80 ⟨-0.80, -0.80⟩ (5) |" in rows[0] and "| -0.60 ⟨-0.60, -0.60⟩ (3) |" in rows[1]
    assert rows[1].endswith(
        "| ahead over rollouts (1 training seed); faster over rollouts (1 training seed) |"
    )
    assert "Δ strict success" in paired.split("|---")[0]  # every eval JSON records it
    assert f"{TASK}-bimodal: HACT-Vq (w/o TO) not run" in paired
    assert len(png) > 1000 and png.startswith(b"\x89PNG")
    assert build() == (md, png)  # byte-stable: fixed bootstrap seed, no PNG timestamp

    for name in (
        f"{TASK}-uniform-hact_vq-s0",
        f"{TASK}-uniform-hact_vq-s1",
        f"{TASK}-uniform-act-s0",
    ):
        _add_strict(eval_dir / f"{name}.json", held=2)
    md, _ = build()
    table = md.split("### Cube Transfer")[1].split("###")[0]
    hact_vq = next(ln for ln in table.splitlines() if ln.startswith("| HACT-Vq |"))
    assert "(14/20), strict 20%, seeds 80/60" in hact_vq
    paired = md.split("## Paired comparisons")[1].split("\n## ")[0]
    assert "Δ strict success [pp]" in paired  # HACT-Vq vs ACT: both record it, 0 difference
    row = next(ln for ln in paired.splitlines() if "HACT-Vq − ACT" in ln)
    assert "| +0.0 ⟨+0.0, +0.0⟩ |" in row


def test_study_compare_puts_runs_side_by_side(tmp_path) -> None:
    from hactvq.study import compare

    a, b = tmp_path / "episode", tmp_path / "frame"
    for d in (a, b):
        d.mkdir()
    _write_eval(a, TASK, "uniform", "act", 9, 10, 100)
    _write_eval(a, TASK, "uniform", "act", 7, 10, 100, seed=1)
    _write_eval(a, TASK, "normal", "act", 1, 10, 100)
    _write_eval(b, TASK, "uniform", "act", 5, 10, 140)
    table = compare([a, b], dists=["uniform"])
    rows = table.splitlines()[2:]
    assert len(rows) == 2 and "normal" not in table
    assert rows[0].startswith(f"| {a} | {TASK} | uniform | act | 80.0% [")
    assert "| 90/70 |" in rows[0]
    # time with failures at the horizon: (5 x 140 + 5 x HORIZON) / 10 steps
    assert rows[1].endswith(f"| 140 | {(5 * 140 + 5 * HORIZON) / 10:.0f} |")
    with pytest.raises(ValueError, match="no such folder"):
        compare([tmp_path / "nope"])


class _Recorded:
    """A policy that keeps every action it returns, by episode seed (through reset(seeds) and
    keep_rows, as the batched rollout calls them)."""

    def __init__(self, policy) -> None:
        self.policy, self.actions, self.seeds = policy, {}, []

    @property
    def last_codes(self):
        return self.policy.last_codes

    def reset(self, seeds) -> None:
        self.policy.reset(seeds=seeds)
        self.seeds = list(seeds)

    def keep_rows(self, rows) -> None:
        self.policy.keep_rows(rows)
        self.seeds = [self.seeds[int(i)] for i in rows]

    def select_action(self, obs):
        a = self.policy.select_action(obs)
        for s, row in zip(self.seeds, a, strict=True):
            self.actions.setdefault(s, []).append(row.numpy().copy())
        return a


def test_batched_rollouts_match_one_at_a_time() -> None:
    """A HACT-Vq policy (TO sampling at every step, temporal ensembling) rolled out four
    episodes at a time in subprocesses, against one at a time in this process: the same
    records (outcome, steps, stages, codes of every step), actions equal to float32 rounding
    of the batched forward. The expert's rollouts above check outcomes and time costs of
    successes; this one checks what a network policy draws."""
    from tests.test_models import make_policy

    torch.manual_seed(0)
    policy = make_policy("hact_vq", temporal_ensemble_coeff=0.01)
    seeds = [4, 5, 6, 7]
    spec = RolloutSpec(
        TASK,
        max_steps=40,
        obs_type="state",
        cameras=(),
        image_hw=None,
        render={},
        settle_steps=DEFAULT_SETTLE_STEPS,
    )
    one, many = _Recorded(policy), _Recorded(policy)
    alone = evaluate_policy(lambda: one, spec, seeds)
    batched = dataclasses.replace(spec, batch_size=4, vector_env="async")
    together = evaluate_policy(lambda: many, batched, seeds)
    assert [r.to_dict() for r in alone] == [r.to_dict() for r in together]
    assert [r.codes for r in alone] == [r.codes for r in together]
    assert len({tuple(r.codes["h"]) for r in alone}) > 1  # the episodes drew different codes
    for s in seeds:
        a, b = np.stack(one.actions[s]), np.stack(many.actions[s])
        assert a.shape == b.shape == (40, 14)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-5)


def test_environment_processes_do_not_import_the_callers_main(monkeypatch) -> None:
    """A forkserver that imported the caller's script (torch with it) starts children ~20x
    slower: while the environments start, multiprocessing sees no main script to import."""
    import multiprocessing.spawn
    import sys

    from hactvq.evaluation.rollout import _main_not_imported_by_children
    from tests.conftest import REPO

    main = sys.modules["__main__"]
    # a caller started as a script, as a stage is (a pytest-xdist worker's main is `-c`)
    monkeypatch.setattr(main, "__file__", str(REPO / "stages" / "evaluate.py"), raising=False)
    before = (main.__dict__.get("__file__"), main.__dict__.get("__spec__"))
    with _main_not_imported_by_children():
        data = multiprocessing.spawn.get_preparation_data("env")
        assert not {"init_main_from_path", "init_main_from_name"} & set(data)
    assert (main.__dict__.get("__file__"), main.__dict__.get("__spec__")) == before
    assert {"init_main_from_path", "init_main_from_name"} & set(
        multiprocessing.spawn.get_preparation_data("env")
    )


def test_report_names_its_seeds_the_choices_made_on_them_and_its_departures() -> None:
    """protocol.py, on a committed study's params (written before evaluate.tuning_seed
    existed) and on today's default profile."""
    from hactvq.config import compose_profile
    from hactvq.reporting.protocol import protocol_lines
    from tests.conftest import REPO

    old = yaml.safe_load((REPO / "studies" / "image" / "params.yaml").read_text())
    md = "\n".join(protocol_lines(old, list(range(100_000, 100_050))))
    assert "**Rollout seeds** 100000-100049" in md and "before the seed ranges were named" in md
    assert (
        "`evaluate.min_pair_prob: 0.2`" in md
        and "`models.hact_vq.vq.revive_until: 1800`" in md
        and "`train_gcact.sampling: episode`" in md
        and "not a test of" in md
    )
    assert "| `evaluate.min_pair_prob` | 0.2 | 0 |" in md  # departures, image study: no sim.obs
    assert "| `high.image_encoder` | shared | own |" in md and "sim.obs_type" not in md
    now = compose_profile("default", REPO / "conf")
    report = "\n".join(protocol_lines(now, list(range(1_000_000, 1_000_050))))
    assert "the **report seeds** (`evaluate.seed`)" in report
    assert "No setting was chosen on these seeds." in report
    assert "| `sim.obs_type` | state | image |" in report and "image_encoder" not in report
    tuning = "\n".join(protocol_lines(now, [100_000, 100_001]))
    assert "the **tuning seeds**" in tuning and "not a test of" in tuning
