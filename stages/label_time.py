"""label_time@{task}-{dist}: T_i and its time bin for every frame; Fig. 3 of the dataset."""

from __future__ import annotations

from hactvq.data.labels import duration_summary, label_store
from hactvq.data.store import EpisodeStore
from hactvq.paths import Paths
from hactvq.reporting.figures import save_figure, speed_histogram
from hactvq.stage import StageContext, main


def label_time(ctx: StageContext) -> dict[str, float]:
    cfg = ctx.params.label_time
    paths = Paths(**ctx.keys)
    demos = EpisodeStore.open(paths.demos)
    labeled = label_store(demos, cfg.bin_size, cfg.n_bins)
    summary = duration_summary(
        demos.episode_lengths, demos.meta["success_step"], demos.meta["speed"]
    )
    fig = speed_histogram(
        demos.meta["speed"],
        demos.episode_lengths,
        title=f"{paths.task} / {paths.dist}: {demos.n_episodes} demonstrations",
        fps=demos.attrs["fps"],
    )
    labeled.write(paths.labeled)
    save_figure(fig, paths.speed_figure)
    ctx.write_metrics(paths.label_metrics, summary)
    ctx.tracker.log_metrics(summary)
    ctx.tracker.log_artifact(paths.speed_figure)
    return summary


if __name__ == "__main__":
    main("label_time", label_time, keys=("task", "dist"))
