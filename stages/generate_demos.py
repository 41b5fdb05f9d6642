"""generate_demos@{task}-{dist}: seeded scripted-expert demonstrations at varied speeds."""

from __future__ import annotations

import math

from hactvq.data.demos import generate
from hactvq.paths import Paths
from hactvq.stage import StageContext, main


def generate_demos(ctx: StageContext) -> dict[str, float]:
    p, cfg = ctx.params, ctx.params.generate_demos
    paths = Paths(**ctx.keys)
    n_episodes = cfg.n_episodes[paths.task]
    images = p.sim.obs_type == "image"  # state-mode demos store no frames: ~20x smaller, faster
    store, summary = generate(
        task=paths.task,
        dist_name=paths.dist,
        dist=p.speed_dists[paths.dist].model_dump(),
        n_episodes=n_episodes,
        seed=cfg.seed,
        max_attempts=math.ceil(cfg.max_attempts_factor * n_episodes),
        cameras=list(p.sim.cameras) if images else [],
        image_hw=(p.sim.image_height, p.sim.image_width) if images else None,
        hold_steps=p.sim.hold_steps,
        render=p.sim.render.model_dump(),
        n_workers=cfg.n_workers,
        settle_steps=p.sim.settle_steps,
    )
    store.write(paths.demos)
    rejects = summary.pop("rejects")
    ctx.write_metrics(paths.demo_metrics, {**summary, "rejects": rejects})
    ctx.tracker.log_metrics(summary)
    ctx.tracker.log_dict({"rejects": rejects}, "rejects.json")
    return summary


if __name__ == "__main__":
    main("generate_demos", generate_demos, keys=("task", "dist"))
