"""The paper's figures, drawn from stored arrays only (never by running a model)."""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import matplotlib

matplotlib.use("Agg")  # headless: stages and CI have no display
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import PercentFormatter

from hactvq.io import atomic_path


def palette(names: Sequence[str]) -> dict[str, Any]:
    """A fixed colour per name, by its position (matplotlib's tab10): the report passes every
    variant of the registry, so a variant has one colour in every figure and every sweep."""
    cmap = plt.get_cmap("tab10")
    return {name: cmap(i % 10) for i, name in enumerate(names)}


def save_figure(fig: plt.Figure, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)


def speed_histogram(speeds: np.ndarray, lengths: np.ndarray, title: str, fps: float) -> plt.Figure:
    """Fig. 3: the speed factor and the episode duration of every demonstration."""
    fig, (ax_v, ax_t) = plt.subplots(1, 2, figsize=(8, 3))
    ax_v.hist(speeds, bins=20, color="tab:blue", alpha=0.8)
    ax_v.set_xlabel("speed factor v")
    ax_v.set_ylabel("episodes")
    ax_t.hist(np.asarray(lengths) / fps, bins=20, color="tab:orange", alpha=0.8)
    ax_t.set_xlabel("episode duration [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def tsne_projection(x: np.ndarray, seed: int = 0, max_iter: int = 1000) -> np.ndarray:
    """2-D t-SNE of ``x`` (n, D): fixed seed, PCA init, one thread.

    One thread is both faster and reproducible here: sklearn's OpenMP gradient ran 3-6x slower
    on 2 threads of a loaded 2-core machine (2000 points: 20 s on 1 thread, 84 s on 2).
    """
    from sklearn.manifold import TSNE
    from threadpoolctl import threadpool_limits

    x = np.asarray(x, dtype=np.float32).reshape(len(x), -1)
    if len(x) < 4:
        raise ValueError(f"t-SNE needs at least 4 points, got {len(x)}")
    perplexity = float(min(30.0, (len(x) - 1) / 3))
    tsne = TSNE(
        n_components=2, perplexity=perplexity, init="pca", random_state=seed, max_iter=max_iter
    )
    with threadpool_limits(1):
        return tsne.fit_transform(x)


def tsne_figure(panels: dict[str, tuple[np.ndarray, np.ndarray]], title: str) -> plt.Figure:
    """Fig. 4: one t-SNE scatter per model, ``{label: (xy (n, 2), speed (n,))}``.

    All panels share the colour scale of the episode speed factor v, so a model whose style
    embedding separates fast from slow demonstrations shows colour-sorted clusters.
    """
    if not panels:
        raise ValueError("tsne_figure: no panels")
    speeds = np.concatenate([np.asarray(v) for _, v in panels.values()])
    vmin, vmax = float(speeds.min()), float(speeds.max())
    if vmax <= vmin:
        vmin, vmax = vmin - 0.5, vmax + 0.5
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels) + 1, 3.8), squeeze=False)
    sc = None
    for ax, (label, (xy, v)) in zip(axes[0], panels.items(), strict=True):
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=v, s=4, cmap="viridis", vmin=vmin, vmax=vmax)
        ax.set_title(label)
        ax.set_xticks([])
        ax.set_yticks([])
    assert sc is not None
    fig.colorbar(sc, ax=list(axes[0]), label="episode speed factor v")
    fig.suptitle(title, y=1.03)
    return fig


def time_cost_figure(
    datasets: list[str],
    series: dict[str, list[float | None]],
    ylabel: str,
    title: str,
    hatched: Collection[str] = (),
    colors: Mapping[str, Any] | None = None,
) -> plt.Figure:
    """Fig. 5: grouped bars per dataset, one bar per series (``None``: drawn as "n/a");
    the series named in ``hatched`` are drawn hatched, ``colors`` (by series) fixes colours."""
    n = len(series)
    width = 0.8 / max(n, 1)
    x = np.arange(len(datasets))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(datasets) + 4), 3.5))
    known = [v for values in series.values() for v in values if v is not None]
    y_na = 0.03 * max(known, default=1.0)
    for i, (name, values) in enumerate(series.items()):
        pos = x - 0.4 + width * (i + 0.5)
        heights = [np.nan if v is None else v for v in values]
        ax.bar(
            pos,
            heights,
            width,
            label=name,
            hatch="//" if name in hatched else None,
            edgecolor="white" if name in hatched else None,
            color=(colors or {}).get(name),
        )
        for p, v in zip(pos, values, strict=True):
            if v is None:
                ax.text(p, y_na, "n/a", ha="center", va="bottom", fontsize=7, rotation=90)
    ax.set_xticks(x)
    ax.set_xticklabels(datasets, rotation=20, ha="right")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return fig


class SuccessBar(NamedTuple):
    """One (task, dist, variant) bar of the success-rate figure; rates are fractions in [0, 1]."""

    rate: float  # the mean over training seeds
    ci95: tuple[float, float]  # the Wilson interval of all their rollouts
    seed_rates: Sequence[float]  # each training seed's rate
    paper: float | None  # the paper's Table I rate, where it has one


def _success_panel(
    ax: plt.Axes,
    bars: Mapping[tuple[str, str], SuccessBar],
    dists: list[str],
    variants: list[str],
    colors: Mapping[str, str],
) -> None:
    width = 0.8 / max(len(variants), 1)
    for i, v in enumerate(variants):
        for j, d in enumerate(dists):
            b = bars.get((d, v))
            if b is None:
                continue
            x = j - 0.4 + width * (i + 0.5)
            err = [[max(b.rate - b.ci95[0], 0.0)], [max(b.ci95[1] - b.rate, 0.0)]]
            ax.bar(
                x,
                b.rate,
                width,
                color=colors[v],
                yerr=err,
                capsize=2,
                error_kw={"elinewidth": 0.8, "ecolor": "0.2"},
            )
            k = len(b.seed_rates)  # dots spread across the bar, in training-seed order
            dx = np.linspace(-0.25, 0.25, k) * width if k > 1 else np.zeros(1)
            ax.scatter(x + dx, b.seed_rates, s=9, color="black", zorder=3, linewidths=0)
            if b.paper is not None:
                ax.scatter(
                    [x],
                    [b.paper],
                    marker="D",
                    s=22,
                    facecolors="white",
                    edgecolors="black",
                    zorder=4,
                    linewidths=1.0,
                )
    ax.set_xticks(np.arange(len(dists)))
    ax.set_xticklabels(dists)
    ax.set_ylim(0, 1.08)
    ax.yaxis.set_major_formatter(PercentFormatter(1.0))
    ax.grid(axis="y", alpha=0.3)


def success_rate_figure(
    panels: Mapping[str, Mapping[tuple[str, str], SuccessBar]],
    dists: list[str],
    variants: list[str],
    colors: Mapping[str, Any],
) -> plt.Figure:
    """Table I as bars: per task a panel, speed distributions on the x axis, one bar per
    variant (in ``variants``' order) at its seed mean with the pooled Wilson interval, each
    training seed's rate as a dot and the paper's rate as a white diamond.

    ``panels``: ``{task title: {(dist label, variant label): SuccessBar}}``; a missing bar
    leaves a gap. ``colors``: by variant label (:func:`palette`).
    """
    if not panels:
        raise ValueError("success_rate_figure: no panels")
    fig, axes = plt.subplots(
        1,
        len(panels),
        figsize=(1.2 * len(dists) * len(panels) + 3, 3.4),
        sharey=True,
        squeeze=False,
    )
    for ax, (title, bars) in zip(axes[0], panels.items(), strict=True):
        _success_panel(ax, bars, dists, variants, colors)
        ax.set_title(title)
    axes[0][0].set_ylabel("success rate")
    handles = [Patch(color=colors[v], label=v) for v in variants]
    handles += [
        Line2D([], [], ls="", marker="o", ms=3, color="black", label="training seed"),
        Line2D(
            [], [], ls="", marker="D", ms=4.5, mfc="white", mec="black", label="paper (Table I)"
        ),
    ]
    axes[0][-1].legend(handles=handles, fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return fig
