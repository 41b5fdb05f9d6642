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
