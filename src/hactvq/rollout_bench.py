"""`hactvq bench --rollouts`: wall time of an evaluation's rollouts, one at a time and batched.

Each model's policy is built at the params' sizes with untrained weights (identity
normalizers), so the figure needs no trained model: a rollout's cost is the simulator, the
frames and the policy's forward passes, not what the weights say. Every episode runs the same
``max_steps`` (an untrained policy never succeeds; the default is about a trained one's mean
episode, e.g. 290 steps in studies/table's transfer_cube/uniform HACT-Vq), once with
``batch_size: 1, vector_env: sync`` (one episode after another in this process) and once with
the params' ``evaluate.batch_size`` and ``vector_env``, in one run, so load falls on both.
"""

from __future__ import annotations

import functools
import time
from typing import Any

from hactvq.config import Params


def untrained_policy(p: Params, model: str, env_state_dim: int) -> Any:
    """`model`'s evaluation policy at the params' sizes, untrained (a picklable factory)."""
    import torch

    from hactvq.bench import identity_stats, synthetic_store
    from hactvq.experiment.common import obs_spec
    from hactvq.models.policy import build_model, build_policy
    from hactvq.registry import MODELS

    torch.manual_seed(0)
    store = synthetic_store(p, n_episodes=2, length=max(2 * p.policy.chunk_size, 120))
    obs = obs_spec(p, store).model_copy(update={"env_state_dim": env_state_dim})
    low = build_model(p, model, "low", obs)
    low.set_normalizer_stats(identity_stats(low))
    high = None
    if MODELS[model].high is not None:
        high = build_model(p, model, "high", obs)
        high.set_normalizer_stats(identity_stats(high))
    return build_policy(model, low.eval(), high and high.eval(), p.evaluate).eval()


def time_rollouts(
    p: Params, model: str, task: str, max_steps: int, batch_size: int, vector_env: str
) -> dict[str, Any]:
    """One evaluation's rollouts (`evaluate.episodes` seeds) of an untrained `model`."""
    from hactvq.envs import make_task
    from hactvq.evaluation.rollout import RolloutSpec, evaluate_policy

    image = p.sim.obs_type == "image"
    factory = functools.partial(untrained_policy, p, model, make_task(task).env_state_dim)
    spec = RolloutSpec(
        task,
        max_steps=max_steps,
        obs_type=p.sim.obs_type,
        cameras=tuple(p.sim.cameras),
        image_hw=(p.sim.image_height, p.sim.image_width) if image else None,
        render=p.sim.render.model_dump(),
        settle_steps=p.sim.settle_steps,
        batch_size=batch_size,
        vector_env=vector_env,  # type: ignore[arg-type]
        torch_threads=p.evaluate.torch_threads,
    )
    seeds = range(p.evaluate.seed, p.evaluate.seed + p.evaluate.episodes)
    t0 = time.perf_counter()
    results = evaluate_policy(factory, spec, seeds)
    wall = time.perf_counter() - t0
    steps = sum(r.steps for r in results)
    return {
        "model": model,
        "obs": p.sim.obs_type,
        "batch_size": batch_size,
        "vector_env": vector_env,
        "episodes": len(results),
        "episode_steps": steps,
        "wall_s": round(wall, 2),
        "ms_per_episode_step": round(1e3 * wall / steps, 3),
    }


def run_rollout_bench(
    p: Params, models: list[str], task: str = "transfer_cube", max_steps: int = 290
) -> list[dict[str, Any]]:
    """Per model: one at a time, then the params' batch; the second row's `speedup` is the
    ratio of the two wall times."""
    rows = []
    for model in models:
        one = time_rollouts(p, model, task, max_steps, 1, "sync")
        batched = time_rollouts(
            p, model, task, max_steps, p.evaluate.batch_size, p.evaluate.vector_env
        )
        batched["speedup"] = round(one["wall_s"] / batched["wall_s"], 2)
        rows += [one, batched]
    return rows


def print_rollout_bench(rows: list[dict[str, Any]], source: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"hactvq bench --rollouts ({source})")
    for col in (
        "model",
        "obs",
        "batch",
        "vector env",
        "episodes x steps",
        "wall s",
        "ms/episode-step",
        "speedup",
    ):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(
            r["model"],
            r["obs"],
            str(r["batch_size"]),
            r["vector_env"],
            f"{r['episodes']} x {r['episode_steps'] // r['episodes']}",
            f"{r['wall_s']:.1f}",
            f"{r['ms_per_episode_step']:.2f}",
            f"{r['speedup']:.2f}x" if "speedup" in r else "",
        )
    Console(stderr=True).print(table)
