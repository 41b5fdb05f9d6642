"""generate_demos@{task}-{dist}: seeded scripted-expert demonstrations at varied speeds."""

from __future__ import annotations

from hactvq.data.demos import DemoSpec, generate
from hactvq.paths import Paths
from hactvq.stage import StageContext, main


def generate_demos(ctx: StageContext) -> dict[str, float]:
    paths = Paths(**ctx.keys)
    store, summary = generate(DemoSpec.from_params(ctx.params, paths.task, paths.dist))
    store.write(paths.demos)
    rejects = summary.pop("rejects")
    ctx.write_metrics(paths.demo_metrics, {**summary, "rejects": rejects})
    ctx.tracker.log_metrics(summary)
    ctx.tracker.log_dict({"rejects": rejects}, "rejects.json")
    return summary


if __name__ == "__main__":
    main("generate_demos", generate_demos, keys=("task", "dist"))
