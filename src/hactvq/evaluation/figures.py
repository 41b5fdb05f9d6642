"""The paper's figures, drawn from stored arrays only (never by running a model)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: stages and CI have no display
import matplotlib.pyplot as plt
import numpy as np

from hactvq.io import atomic_path


def save_figure(fig: plt.Figure, path: str | Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)


def speed_histogram(
    speeds: np.ndarray, lengths: np.ndarray, title: str, fps: float
) -> plt.Figure:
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
    tsne = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed,
                max_iter=max_iter)  # fmt: skip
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
    datasets: list[str], series: dict[str, list[float | None]], ylabel: str, title: str
) -> plt.Figure:
    """Fig. 5: grouped bars per dataset, one bar per series (``None``: drawn as "n/a")."""
    n = len(series)
    width = 0.8 / max(n, 1)
    x = np.arange(len(datasets))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(datasets) + 4), 3.5))
    known = [v for values in series.values() for v in values if v is not None]
    y_na = 0.03 * max(known, default=1.0)
    for i, (name, values) in enumerate(series.items()):
        pos = x - 0.4 + width * (i + 0.5)
        heights = [np.nan if v is None else v for v in values]
        ax.bar(pos, heights, width, label=name)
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
