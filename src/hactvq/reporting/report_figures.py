"""The report's figures and their sections: success rate (Table I as bars), Fig. 3 (the
label_time stage's speed histograms, linked), Fig. 4 (t-SNE of style embeddings) and Fig. 5
(time cost with and without TO). Drawn by figures.py (imported on use: matplotlib is slow to
load), written into the report's own figures folder.

A t-SNE figure carries in its PNG text chunk a key of the embeddings it was drawn from; a
report rebuilt over unchanged code stores keeps it instead of rerunning t-SNE (seconds per
model on 2 cores, for every dataset at each of a study's collects)."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hactvq.io import atomic_path
from hactvq.reporting.comparisons import Compared
from hactvq.reporting.loading import TSNE_SEED, code_stores, in_cells, style_embedding_sample
from hactvq.reporting.markdown import (
    DISTS,
    MODEL_LABELS,
    MODELS,
    TASKS,
    VARIANTS,
    clustered_cell,
    num,
    ordered,
    rel,
    seconds,
    table,
)
from hactvq.reporting.paired import ClusteredDifference
from hactvq.task_labels import paper_success


def success_figure(means: list[dict[str, Any]], figures_dir: Path, base: Path) -> list[str]:
    """Table I as a figure (figures.success_rate_figure): ``success-rate.png``."""
    from hactvq.reporting.figures import SuccessBar, palette, save_figure, success_rate_figure

    if not means:
        return []
    tasks = ordered({r["task"] for r in means}, TASKS)
    dists = ordered({r["dist"] for r in means}, DISTS)
    variants = ordered({r["model"] for r in means}, VARIANTS)
    panels: dict[str, dict[tuple[str, str], SuccessBar]] = {TASKS.get(t, t): {} for t in tasks}
    for r in means:
        paper = paper_success(r["task"], r["dist"], r["model"])
        bar = SuccessBar(
            r["success_rate"],
            tuple(r["success_ci95"]),
            r["seed_rates"],
            None if paper is None else paper / 100,
        )
        key = (DISTS.get(r["dist"], r["dist"]), VARIANTS.get(r["model"], r["model"]))
        panels[TASKS.get(r["task"], r["task"])][key] = bar
    out = figures_dir / "success-rate.png"
    labels = [VARIANTS.get(v, v) for v in variants]
    colors = palette(list(dict.fromkeys([*VARIANTS.values(), *labels])))  # registry's first
    fig = success_rate_figure(panels, [DISTS.get(d, d) for d in dists], labels, colors)
    save_figure(fig, out)
    return [
        "Bars: the mean success rate over training seeds, with the Wilson 95% interval of all "
        "their rollouts; dots: each training seed's rate; white diamonds: the paper's Table I.",
        "",
        f"![success rate]({rel(out, base)})",
        "",
    ]


def fig3(figures_dir: Path, base: Path, cells: set[str] | None) -> list[str]:
    lines = ["## Fig. 3: demonstration speeds", ""]
    figs = (
        sorted(f for f in figures_dir.glob("speeds-*.png") if in_cells(f, cells, "speeds-"))
        if figures_dir.exists()
        else []
    )
    if not figs:
        return [*lines, "No speed figures yet (the `label_time` stage draws them).", ""]
    for f in figs:
        name = f.stem.removeprefix("speeds-")
        lines += [f"**{name}**", "", f"![speeds {name}]({rel(f, base)})", ""]
    return lines


def fig4(
    codes_dir: Path, figures_dir: Path, base: Path, tsne_points: int, cells: set[str] | None
) -> list[str]:
    from hactvq.reporting.figures import tsne_figure, tsne_projection

    lines = [
        "## Fig. 4: t-SNE of style embeddings",
        "",
        f"Style embedding `z_embed` of up to {tsne_points} demo frames per model (seeded "
        "subsample), coloured by the speed factor of the frame's episode. ACT's VAE latent "
        "against HACT-Vq's style encoder output (before quantization).",
        "",
    ]
    stores = code_stores(codes_dir, cells)
    kept = _kept_tsne(figures_dir, stores, cells)
    if not stores and not kept:
        return [*lines, "No code stores yet (`encode_codes` writes them).", ""]
    for dataset, out in kept:
        lines += [
            f"**{dataset}**. Drawn by the study run that made these cells; their code "
            "stores stay in that run's worktree and are not read here (a committed study "
            "keeps figures, not stores; carried-over cells ran on another machine).",
            "",
            f"![t-SNE {dataset}]({rel(out, base)})",
            "",
        ]
    for (task, dist), models in sorted(stores.items()):
        samples = {
            MODEL_LABELS[m]: style_embedding_sample(models[m], tsne_points)
            for m in MODELS
            if m in models
        }  # label -> (z (n, D), speed (n,))
        out, key = figures_dir / f"tsne-{task}-{dist}.png", tsne_key(samples)
        if figure_key(out) != key:  # never drawn, or from other embeddings
            panels = {k: (tsne_projection(z, TSNE_SEED), v) for k, (z, v) in samples.items()}
            _save_keyed(tsne_figure(panels, f"{task}-{dist}"), out, key)
        missing = [MODEL_LABELS[m] for m in ("act", "hact_vq") if m not in models]
        note = f" Missing code store: {', '.join(missing)}." if missing else ""
        lines += [f"**{task}-{dist}**.{note}", "", f"![t-SNE {task}-{dist}]({rel(out, base)})", ""]
    return lines


TSNE_KEY = "hactvq-embeddings"  # the PNG text chunk holding a t-SNE figure's key
TSNE_DRAWING = "tsne-v1"  # bump when Fig. 4's drawing changes: every kept figure is redrawn


def tsne_key(samples: Mapping[str, tuple[Any, Any]]) -> str:
    """A digest of what a t-SNE figure is drawn from: each panel's embeddings and speeds."""
    h = hashlib.sha256(f"{TSNE_DRAWING} seed={TSNE_SEED}".encode())
    for label, (z, speed) in samples.items():
        h.update(label.encode() + z.tobytes() + speed.tobytes())
    return h.hexdigest()


def figure_key(path: Path) -> str | None:
    """The key a figure was saved with; None for a missing, unreadable or unkeyed PNG."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            return getattr(im, "text", {}).get(TSNE_KEY)
    except (OSError, ValueError):
        return None


def _save_keyed(fig: Any, path: Path, key: str) -> None:
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:  # as figures.save_figure, with the key in a text chunk
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight", metadata={TSNE_KEY: key})
    plt.close(fig)


def _kept_tsne(
    figures_dir: Path, stores: dict[tuple[str, str], dict[str, Path]], cells: set[str] | None
) -> list[tuple[str, Path]]:
    """(dataset, figure) of the matrix's datasets that have a t-SNE figure in `figures_dir`
    but no code store: a study's cells carried over from another machine keep the figure
    drawn where they ran. The `report` stage never sees one (DVC clears its outputs first)."""
    have = {f"{task}-{dist}" for task, dist in stores}
    datasets = {c for c in cells or () if c.count("-") == 1}  # `<task>-<dist>` names
    figs = ((d, figures_dir / f"tsne-{d}.png") for d in sorted(datasets - have))
    return [(d, f) for d, f in figs if f.is_file()]


FIG5_SERIES = {  # Fig. 5's bars: name -> (variant, seed_means key); None: the demonstrations
    "w/o TO, successes only": ("hact_vq_argmax", "time_cost_mean"),
    "w/o TO, failures at horizon": ("hact_vq_argmax", "time_cost_horizon_mean"),
    "TO, successes only": ("hact_vq", "time_cost_mean"),
    "TO, failures at horizon": ("hact_vq", "time_cost_horizon_mean"),
    "fastest 10% demos": (None, "demo_duration_fastest10"),
}


def _fig5_values(
    by_cell: Mapping[tuple[str, str, str], Mapping[str, Any]],
    task: str,
    dist: str,
    matched: ClusteredDifference | None,
) -> tuple[dict[str, float | None], list[str]]:
    """One dataset's Fig. 5 bars (seconds) and its table row; `matched`: TO − w/o TO on
    the rollouts both succeed in (paired.clustered_difference)."""
    a, b = by_cell.get((task, dist, "hact_vq_argmax")), by_cell.get((task, dist, "hact_vq"))
    ref = b or a
    assert ref is not None
    fps = float(ref.get("fps", 50.0))
    values: dict[str, float | None] = {}
    for name, (variant, key) in FIG5_SERIES.items():
        r = ref if variant is None else by_cell.get((task, dist, variant))
        values[name] = seconds(r.get(key), fps) if r else None

    def succ(r: Mapping[str, Any] | None) -> str:
        return f" ({r['successes']}/{r['episodes']})" if r else " (not run)"

    pairs = "" if matched is None else f" ({matched.n_pairs})"
    row = [
        f"{task}-{dist}",
        num(values["w/o TO, successes only"]) + succ(a),
        num(values["TO, successes only"]) + succ(b),
        clustered_cell(matched, 1 / fps, ".2f") + pairs,
        num(values["w/o TO, failures at horizon"]),
        num(values["TO, failures at horizon"]),
        num(values["fastest 10% demos"]),
        num(seconds(ref["demo_duration_mean"], fps)),
    ]
    return values, row


def fig5(
    evals: list[dict[str, Any]], compared: list[Compared], figures_dir: Path, base: Path
) -> list[str]:
    from hactvq.reporting.figures import palette, save_figure, time_cost_figure

    lines = [
        "## Fig. 5: time cost with and without TO",
        "",
        "Time cost of HACT-Vq with time optimization (`hact_vq`) and without it "
        "(`hact_vq_argmax`), the mean over training seeds, measured two ways: the mean time "
        "to success over each variant's successful rollouts only (the paper's Fig. 5; it "
        "rewards a variant that fails its slow rollouts), and the mean over every rollout "
        "with a failure counted at the horizon (`evaluate.max_steps`; hatched bars), which is "
        "defined even when nothing succeeded but mixes the success gap in. Neither compares "
        'like with like: the table\'s "TO − w/o TO, both succeed" does, on the rollouts both '
        "succeed in (same rollout and training seed; the interval ⟨⟩ holds the training "
        "noise, as in the paired comparisons), and is the one that says faster or slower. "
        "Beside them, the same measure on the dataset's "
        "demonstrations: the mean time to success of the fastest 10% of them (the physical "
        "floor of what imitation can retrieve) and of all of them.",
        "",
    ]
    by_cell = {(r["task"], r["dist"], r["model"]): r for r in evals}
    datasets = sorted(
        {(r["task"], r["dist"]) for r in evals if r["model"] in ("hact_vq", "hact_vq_argmax")}
    )
    if not datasets:
        return [*lines, "No HACT-Vq evaluations yet.", ""]
    series: dict[str, list[float | None]] = {name: [] for name in FIG5_SERIES}
    rows = []
    matched = {
        (x.task, x.dist): x.c.clustered.get("time_cost_matched")
        for x in compared
        if (x.a, x.b) == ("hact_vq", "hact_vq_argmax")
    }
    for task, dist in datasets:
        values, row = _fig5_values(by_cell, task, dist, matched.get((task, dist)))
        for name, v in values.items():
            series[name].append(v)
        rows.append(row)
    out = figures_dir / "time-cost.png"
    by_variant_color = palette(list(VARIANTS))  # the success-rate figure's colours
    colors = {
        name: by_variant_color.get(v, "tab:gray") if v else "tab:gray"
        for name, (v, _) in FIG5_SERIES.items()
    }
    fig = time_cost_figure(
        [f"{t}-{d}" for t, d in datasets],
        series,
        ylabel="time [s]",
        title="mean time cost",
        colors=colors,
        hatched=[n for n in series if "horizon" in n],
    )
    save_figure(fig, out)
    header = [
        "dataset",
        "w/o TO, successes only [s] (succ.)",
        "with TO, successes only [s] (succ.)",
        "TO − w/o TO, both succeed [s] (pairs)",
        "w/o TO, fail = horizon [s]",
        "with TO, fail = horizon [s]",
        "fastest 10% demos [s]",
        "mean demo [s]",
    ]
    return [*lines, f"![time cost]({rel(out, base)})", "", *table(header, rows), ""]
