"""The registered gymnasium ids: gymnasium's own checker passes for each, they can be made in a
fresh interpreter, the horizon is the caller's, and the evaluation's rollouts go through them."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from hactvq.envs import GYM_IDS, bench
from hactvq.envs.bench import env_step_ms, format_benchmark, preset_camera
from hactvq.evaluation.rollout import RolloutSpec, evaluate_policy, make_vector_env
from hactvq.task_registry import TASK_REGISTRY

from .conftest import REPO, doc_block

# check_env's advice on space bounds: the observations are physical (joint velocities, object
# poses: unbounded) and so are the actions (joint targets in rad, gym-aloha's layout).
SPACE_ADVICE = ("we recommend using a symmetric and normalized space", "infinity")


@pytest.mark.parametrize("env_id", sorted(GYM_IDS.values()))
def test_check_env_passes(env_id: str) -> None:
    env = gym.make(
        f"hactvq.envs:{env_id}", max_episode_steps=20, render_mode="rgb_array", image_hw=(48, 64)
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    other = [
        str(w.message)
        for w in caught
        if not any(advice in str(w.message) for advice in SPACE_ADVICE)
    ]
    assert not other, other
    env.reset(seed=0)
    assert env.render().shape == (48, 64, 3)
    env.close()


def test_ids_match_the_task_registry_and_register_no_horizon() -> None:
    assert {name: e.gym_id for name, e in TASK_REGISTRY.items()} == GYM_IDS
    for env_id in GYM_IDS.values():
        assert gym.spec(env_id).max_episode_steps is None  # the caller's: evaluate.max_steps


def test_a_fresh_interpreter_makes_an_id_by_its_module_prefix() -> None:
    """No `import hactvq.envs` first: gymnasium imports the prefix, and the horizon passed in is
    where the episode truncates (past the expert's 400 steps at speed 1)."""
    code = (
        "import sys, gymnasium as gym\n"
        "env = gym.make('hactvq.envs:hactvq/TransferCube-v0', max_episode_steps=450)\n"
        "assert 'hactvq.envs' in sys.modules\n"
        "obs, _ = env.reset(seed=0)\n"
        "a = env.unwrapped.sim.qpos14()\n"
        "ends = [env.step(a)[3] for _ in range(450)]\n"
        "print(ends.index(True) + 1, sum(ends))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["450", "1"]


def test_the_docs_gym_example_runs_as_written() -> None:
    """docs/usage.md "Gymnasium environments": its python block makes the id with the horizon
    it names and resets to a settled scene."""
    scope: dict = {}
    exec(
        compile(doc_block("docs/usage.md", "## Gymnasium environments"), "docs/usage.md", "exec"),
        scope,
    )
    env, obs = scope["env"], scope["obs"]
    assert env.spec.id == "hactvq/TransferCube-v0" and env.spec.max_episode_steps == 600
    assert env.observation_space.contains(obs)
    env.close()


class _Hold:
    """Holds the observed joints: never succeeds, so the rollout runs to the horizon."""

    def reset(self) -> None:
        pass

    def select_action(self, obs):
        return obs["qpos"]


def test_rollouts_step_the_registered_env_to_the_evaluation_horizon() -> None:
    spec = RolloutSpec("transfer_cube", 430, "state", (), None, {}, settle_steps=20, batch_size=2)
    envs = make_vector_env(spec, [False, False])
    for env in envs.envs:
        assert env.env.spec.id == GYM_IDS["transfer_cube"]  # the made env, inside the episode
        assert env.env.spec.max_episode_steps == 430
    envs.close()
    spec = RolloutSpec(
        "transfer_cube",
        max_steps=430,
        obs_type="state",
        cameras=(),
        image_hw=None,
        render={},
        settle_steps=20,
    )
    (r,) = evaluate_policy(_Hold, spec, [0])
    assert not r.success and r.steps == 430  # not cut at the task's 400 expert steps


def test_the_env_and_the_runner_see_the_same_scene() -> None:
    env = gym.make(f"hactvq.envs:{GYM_IDS['insertion']}", max_episode_steps=5)
    obs, _ = env.reset(seed=11)
    seen: list[np.ndarray] = []

    class Record(_Hold):
        def select_action(self, o):
            seen.append(o["env_state"].numpy()[0])
            return o["qpos"]

    spec = RolloutSpec(
        "insertion",
        max_steps=1,
        obs_type="state",
        cameras=(),
        image_hw=None,
        render={},
        settle_steps=20,
    )
    evaluate_policy(Record, spec, [11])
    np.testing.assert_array_equal(seen[0], obs["env_state"].astype(np.float32))
    env.close()


def test_sim_bench_steps_the_image_presets_camera_beside_a_cameraless_env(monkeypatch) -> None:
    """`hactvq sim-bench --preset image` times the preset's camera as the rollouts render it."""
    monkeypatch.chdir(REPO)
    cam = preset_camera("image")
    render = {"shadows": False, "multisamples": 0, "fovy": {"top": 50.0}, "mesh_detail": 0.25}
    assert cam == {"camera": "top", "image_hw": (60, 80), "render": render}
    res = env_step_ms("transfer_cube", cam["camera"], cam["image_hw"], cam["render"], steps=3)
    assert res["steps"] == 3 and res["no_camera_ms"] > 0 and res["one_camera_ms"] > 0
    assert res["frame_ms"] == pytest.approx(res["one_camera_ms"] - res["no_camera_ms"])
    rate = {"expert_steps_per_s": 1.0, "raw_steps_per_s": 2.0, "ratio": 0.5}
    text = format_benchmark(
        {
            "task": "transfer_cube",
            "speed": 1.0,
            "episodes": 1,
            "camera": "top",
            "image_hw": [60, 80],
            "render": cam["render"],
            "mujoco_gl": "egl",
            "no_camera": rate,
            "one_camera": rate,
            "env_step": res,
        }
    )
    assert f"frame {res['frame_ms']:.2f} ms" in text.splitlines()[-1]
    with pytest.raises(ValueError, match="steps must be"):
        env_step_ms("transfer_cube", "top", (60, 80), steps=0)


def test_sim_bench_mesh_detail_reaches_the_render_settings(monkeypatch, capsys) -> None:
    """`--mesh-detail F` times the preset's camera with its meshes decimated to F."""
    monkeypatch.chdir(REPO)
    seen = {}
    monkeypatch.setattr(
        bench,
        "run_benchmark",
        lambda *a, render=None, **kw: seen.setdefault("render", render) and {},
    )
    assert bench.main_bench(["--preset", "image", "--mesh-detail", "0.25", "--json"]) == 0
    assert seen["render"] == {
        "shadows": False,
        "multisamples": 0,
        "fovy": {"top": 50.0},
        "mesh_detail": 0.25,
    }
    capsys.readouterr()


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_nonfinite_action_ends_the_episode_flagged_not_simulated(bad: float) -> None:
    """MuJoCo would zero a NaN control (one warning a process) and clamp inf, silently: a
    policy emitting NaN would look like one standing still."""
    env = gym.make(f"hactvq.envs:{GYM_IDS['transfer_cube']}", max_episode_steps=20)
    env.reset(seed=0)
    action = env.unwrapped.sim.qpos14()
    env.step(action)
    before = env.unwrapped.sim.physics.data.qpos.copy()
    action[3] = bad
    _, _, terminated, truncated, info = env.step(action)
    assert terminated and not truncated and info["nonfinite_action"] is True
    np.testing.assert_array_equal(env.unwrapped.sim.physics.data.qpos, before)
    assert "nonfinite_action" not in env.step(env.unwrapped.sim.qpos14())[4]
    env.close()


class _NaNAfter(_Hold):
    """Holds the joints; the second row of the batch turns NaN at step 3."""

    def __init__(self) -> None:
        self.t = 0

    def select_action(self, obs):
        a = obs["qpos"].clone()
        if self.t >= 3:
            a[1:] = float("nan")
        self.t += 1
        return a


def test_rollouts_count_the_episodes_a_nonfinite_action_ended() -> None:
    from hactvq.reporting.metrics import summarize

    spec = RolloutSpec(
        "transfer_cube",
        max_steps=8,
        obs_type="state",
        cameras=(),
        image_hw=None,
        render={},
        settle_steps=0,
        batch_size=2,
    )
    held, nan = evaluate_policy(_NaNAfter, spec, [0, 1])
    assert (held.nonfinite_action, held.steps) == (False, 8)
    assert (nan.nonfinite_action, nan.success, nan.steps) == (True, False, 3)
    s = summarize([held, nan], "transfer_cube", None, "act", None, horizon=8)
    assert s["n_nonfinite_actions"] == 1 and s["nonfinite_action_seeds"] == [1]
    assert s["per_episode"][1] == {**s["per_episode"][0], "seed": 1, "steps": 3}  # same record
