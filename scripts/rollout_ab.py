"""Time one evaluation's rollouts of an untrained policy under any commit of hactvq.

Run it from a checkout of the commit to time (``PYTHONPATH=<checkout>/src``), so that the same
file times the old code (``n_workers=2``) and the new (``batch_size=50 vector_env='"sync"'``)
back to back on one machine (reports/throughput, issue 25)::

    python scripts/rollout_ab.py PARAMS MODEL MAX_STEPS [KEY=JSON ...] [override='{"a.b": 1}']

KEY=JSON pairs are rollout settings: ``RolloutSpec``'s fields (``evaluate_policy``'s keyword
arguments on commits before issue 28) and ``n_videos``; ``override`` holds params
overrides. Prints one JSON line: the wall time of ``evaluate.episodes`` episodes of
``MAX_STEPS`` steps from ``evaluate.seed``. Networks are untrained (identity normalizers): a
rollout's cost is the simulator, the frames and the forward passes, not what the weights say.
"""

from __future__ import annotations

import functools
import json
import sys
import time
from typing import Any

import numpy as np
import torch


def _identity(net: Any) -> dict[str, dict[str, list[float]]]:
    return {
        k: {"mean": np.zeros(d).tolist(), "std": np.ones(d).tolist()}
        for k, d in net.normalizer.dims.items()
    }


def factory(params: str, overrides: list[str], model: str) -> Any:
    """The untrained policy (a module-level function: worker processes rebuild it). The
    same as ``hactvq.rollout_bench.untrained_policy``, written out because this script must
    also run on commits from before that module (072c8c9)."""
    try:
        from hactvq.bench import synthetic_store
    except ImportError:  # its name before issue 28
        from hactvq.bench import _synthetic_store as synthetic_store
    from hactvq.config import load_params
    from hactvq.envs import make_task
    from hactvq.experiment.common import obs_spec
    from hactvq.models.policy import build_model, build_policy
    from hactvq.registry import MODELS

    p = load_params(params, overrides)
    torch.manual_seed(0)
    store = synthetic_store(p, n_episodes=2, length=max(2 * p.policy.chunk_size, 120))
    state_dim = make_task("transfer_cube").env_state_dim
    obs = obs_spec(p, store).model_copy(update={"env_state_dim": state_dim})
    low = build_model(p, model, "low", obs)
    low.set_normalizer_stats(_identity(low))
    high = None
    if MODELS[model].high is not None:
        high = build_model(p, model, "high", obs)
        high.set_normalizer_stats(_identity(high))
        high.eval()
    return build_policy(model, low.eval(), high, p.evaluate).eval()


def main() -> None:
    import inspect

    from hactvq.config import load_params
    from hactvq.evaluation import rollout

    params, model, max_steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
    extra = {k: json.loads(v) for k, v in (a.split("=", 1) for a in sys.argv[4:])}
    overrides = [f"{k}={v}" for k, v in extra.pop("override", {}).items()]
    p = load_params(params, overrides)
    image = p.sim.obs_type == "image"
    render = p.sim.render
    kwargs = (
        dict(
            max_steps=max_steps,
            obs_type=p.sim.obs_type,
            cameras=p.sim.cameras,
            image_hw=(p.sim.image_height, p.sim.image_width) if image else None,
            render=render.model_dump() if hasattr(render, "model_dump") else render,
            settle_steps=p.sim.settle_steps,
        )
        | extra
    )
    seeds = list(range(p.evaluate.seed, p.evaluate.seed + p.evaluate.episodes))
    t0 = time.perf_counter()
    policy = functools.partial(factory, params, overrides, model)
    if "spec" in inspect.signature(rollout.evaluate_policy).parameters:  # a RolloutSpec
        n_videos = kwargs.pop("n_videos", 0)
        spec = rollout.RolloutSpec("transfer_cube", **kwargs)
        results = rollout.evaluate_policy(policy, spec, seeds, n_videos)
    else:  # before issue 28: the settings as keyword arguments
        results = rollout.evaluate_policy(policy, "transfer_cube", seeds, **kwargs)
    wall = time.perf_counter() - t0
    steps = sum(r.steps for r in results)
    print(
        json.dumps(
            {
                "model": model,
                "obs": p.sim.obs_type,
                "kwargs": extra,
                "overrides": overrides,
                "episodes": len(results),
                "steps": steps,
                "wall_s": round(wall, 1),
            }
        )
    )


if __name__ == "__main__":
    main()
