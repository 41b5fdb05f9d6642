"""`reports/README.md`: the paper's Table I and Figs. 3-5, rebuilt from artifacts on disk only.

Inputs (never a model run):

* ``reports/eval/*.json``: one eval JSON per (task, dist, variant) (metrics.summarize);
* ``reports/metrics/<stage>/*.json``: stage metrics, each with ``stage``; the training ones may
  carry codebook statistics (``subgoal/perplexity``, ``style/dead_frac``, ...);
* ``reports/runtime/<stage>/*.json``: each stage's wall time (and evaluate's control latency);
* ``data/codes/<task>-<dist>-<model>.zarr``: code stores with ``data/z_embed`` (Fig. 4);
* ``reports/figures/speeds-*.png``: Fig. 3, drawn by ``label_time``.

Outputs: the markdown file plus ``tsne-<task>-<dist>.png`` and ``time-cost.png`` in the
figures folder, all written atomically.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hactvq.evaluation.metrics import code_perplexity, validate_eval_metrics, wilson_interval
from hactvq.io import atomic_path
from hactvq.paths import Paths
from hactvq.registry import ARGMAX_SUFFIX
from hactvq.registry import MODELS as REGISTRY_MODELS
from hactvq.registry import VARIANTS as REGISTRY_VARIANTS

TASKS = {
    "transfer_cube": "Cube Transfer",
    "insertion": "Bimanual Insertion",
    "cube_stack": "Cube Stack",
    "cube_drop": "Cube Drop",
}
DISTS = {"const": "Const.", "uniform": "Unif.", "normal": "Norm.", "bimodal": "Bimodal"}
VARIANTS = {name: v.label for name, v in REGISTRY_VARIANTS.items()}  # Table I's rows, in order
MODELS = tuple(REGISTRY_MODELS)  # trained models (code store suffixes)
MODEL_LABELS = {name: e.style_label for name, e in REGISTRY_MODELS.items()}

# Paper Table I, success rates in % for (Const., Unif., Norm.); no Bimodal column there.
PAPER_TABLE_I: dict[str, dict[str, tuple[int, int, int]]] = {
    "transfer_cube": {
        "act": (70, 20, 60),
        "act_vq": (30, 20, 70),
        "hact": (40, 30, 30),
        "hact_vq_argmax": (100, 30, 70),
        "hact_vq": (100, 80, 90),
    },
    "insertion": {
        "act": (70, 40, 60),
        "act_vq": (50, 0, 30),
        "hact": (0, 0, 0),
        "hact_vq_argmax": (50, 40, 30),
        "hact_vq": (80, 80, 80),
    },
    "cube_stack": {
        "act": (100, 60, 80),
        "act_vq": (90, 80, 80),
        "hact": (90, 90, 70),
        "hact_vq_argmax": (90, 70, 20),
        "hact_vq": (90, 100, 100),
    },
    "cube_drop": {
        "act": (90, 60, 20),
        "act_vq": (80, 60, 20),
        "hact": (80, 20, 20),
        "hact_vq_argmax": (30, 10, 20),
        "hact_vq": (90, 70, 50),
    },
}
PAPER_DISTS = ("const", "uniform", "normal")

TSNE_MAX_FRAMES = 2000
TSNE_SEED = 0
_CODEBOOK_KEY = re.compile(r"(?:^|[/_.])(subgoal|style)[/_.](perplexity|dead_frac(?:tion)?)$")


def paper_success(task: str, dist: str, variant: str) -> int | None:
    """The paper's Table I success rate in %, or None where the paper has no such cell."""
    row = PAPER_TABLE_I.get(task, {}).get(variant)
    if row is None or dist not in PAPER_DISTS:
        return None
    return row[PAPER_DISTS.index(dist)]


# ---------------------------------------------------------------------------- loading


def matrix_cells(
    tasks: Iterable[str], dists: Iterable[str], models: Iterable[str],
    argmax_models: Iterable[str], train_seeds: Iterable[int],
) -> set[str]:  # fmt: skip
    """The names of every dataset, trained model and evaluation of a sweep (`experiment`):
    the stems of the files the report may read, so that no file of another sweep enters it."""
    out: set[str] = set()
    for task, dist in ((t, d) for t in tasks for d in dists):
        out.add(Paths(task, dist).dataset)
        for model, seed in ((m, s) for m in models for s in train_seeds):
            out.add(Paths(task, dist, model, train_seed=seed).run)
            variants = [model] + [model + ARGMAX_SUFFIX] * (model in argmax_models)
            out |= {Paths(task, dist, model, v, seed).eval_cell for v in variants}
    return out


def _in(path: Path, cells: set[str] | None, prefix: str = "") -> bool:
    stem = path.name.removesuffix(".json").removesuffix(".zarr").removesuffix(".png")
    return cells is None or stem.removeprefix(prefix) in cells


def load_eval_results(eval_dir: str | Path, cells: set[str] | None = None) -> list[dict[str, Any]]:
    """The ``*.json`` in ``eval_dir`` (those of `cells` only, if given), validated; each gets
    ``_path`` (sorted by path)."""
    out = []
    for path in sorted(p for p in Path(eval_dir).glob("*.json") if _in(p, cells)):
        d = _read_json(path)
        validate_eval_metrics(d, where=str(path))
        out.append({**d, "_path": str(path)})
    return out


def seed_means(evals: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One record per (task, dist, variant) from its training seeds' eval JSON.

    ``success_rate``: the mean over seeds (each seed has the same rollout seeds, so it is also
    the pooled rate); ``success_ci95``: the Wilson interval of the pooled rollouts;
    ``seed_rates``: each seed's rate (their spread is the training noise);
    ``time_cost_mean``: the mean of the seeds' mean time to success.
    """
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in evals:
        groups.setdefault((r["task"], r["dist"], r["model"]), []).append(r)
    out = []
    for rs in groups.values():
        rs = sorted(rs, key=lambda r: r.get("train_seed", 0))
        k, n = sum(r["successes"] for r in rs), sum(r["episodes"] for r in rs)
        costs = [r["time_cost_mean"] for r in rs if r["time_cost_mean"] is not None]
        out.append({
            **{key: rs[0][key] for key in ("task", "dist", "model", "fps", "demo_duration_mean",
                                            "demo_duration_fastest10") if key in rs[0]},
            "successes": k,
            "episodes": n,
            "success_rate": float(np.mean([r["success_rate"] for r in rs])),
            "success_ci95": list(wilson_interval(k, n)),
            "seed_rates": [r["success_rate"] for r in rs],
            "train_seeds": [r.get("train_seed") for r in rs],
            "time_cost_mean": float(np.mean(costs)) if costs else None,
        })  # fmt: skip
    return out


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None


def load_stage_metrics(
    metrics_dir: str | Path, cells: set[str] | None = None
) -> list[dict[str, Any]]:
    """Every JSON object under ``metrics_dir`` (recursive; of `cells` only, if given), with
    ``_path``; skips unreadable files."""
    out = []
    root = Path(metrics_dir)
    for path in sorted(p for p in root.rglob("*.json") if _in(p, cells)) if root.exists() else []:
        try:
            d = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if isinstance(d, dict):
            out.append({**d, "_path": str(path)})
    return out


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out |= _flatten(v, f"{prefix}{k}/")
        else:
            out[f"{prefix}{k}"] = v
    return out


def codebook_stats(record: Mapping[str, Any]) -> dict[str, float]:
    """``{"subgoal_perplexity", "subgoal_dead_fraction", "style_...": value}`` found in a
    metrics record under any spelling ``subgoal/perplexity``, ``style_dead_frac``, ... (nested
    dicts are searched too; the shortest key wins)."""
    found: dict[str, tuple[int, float]] = {}
    for key, value in _flatten(record).items():
        m = _CODEBOOK_KEY.search(key)
        if m is None or not isinstance(value, int | float) or isinstance(value, bool):
            continue
        stat = "perplexity" if m.group(2) == "perplexity" else "dead_fraction"
        name = f"{m.group(1)}_{stat}"
        if name not in found or len(key) < found[name][0]:
            found[name] = (len(key), float(value))
    return {k: v for k, (_, v) in found.items()}


def _code_stores(
    codes_dir: Path, cells: set[str] | None = None
) -> dict[tuple[str, str], dict[str, Path]]:
    """{(task, dist): {model: path}} from ``<task>-<dist>-<model>-s<seed>.zarr`` names, the
    lowest training seed of each."""
    out: dict[tuple[str, str], dict[str, Path]] = {}
    found = [p for p in codes_dir.glob("*.zarr") if _in(p, cells)] if codes_dir.exists() else []
    paths = sorted(found, key=_by_seed)
    for path in paths:
        stem = re.sub(r"-s\d+$", "", path.name.removesuffix(".zarr"))
        model = next((m for m in sorted(MODELS, key=len, reverse=True)
                      if stem.endswith(f"-{m}")), None)  # fmt: skip
        if model is None:
            continue
        dataset = stem[: -len(model) - 1]
        if "-" not in dataset:
            continue
        task, dist = dataset.split("-", 1)
        out.setdefault((task, dist), {}).setdefault(model, path)
    return out


def _by_seed(path: Path) -> tuple[str, int]:
    m = re.search(r"^(.*)-s(\d+)\.zarr$", path.name)
    return (m[1], int(m[2])) if m else (path.name, -1)


def style_embedding_sample(
    path: Path, max_frames: int = TSNE_MAX_FRAMES, seed: int = TSNE_SEED
) -> tuple[np.ndarray, np.ndarray]:
    """A seeded subsample of ``data/z_embed`` (n, D) and each frame's episode speed (n,)."""
    from hactvq.data.store import EpisodeStore

    store = EpisodeStore.open(path, required=("z_embed",), required_meta=("speed",),
                              load_images=False)  # fmt: skip
    z = np.asarray(store.data["z_embed"], dtype=np.float32)
    speed = np.repeat(np.asarray(store.meta["speed"], dtype=np.float64), store.episode_lengths)
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(z), size=min(len(z), max_frames), replace=False))
    return z[idx], speed[idx]


# ---------------------------------------------------------------------------- formatting


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def _cell(r: Mapping[str, Any] | None) -> str:
    if r is None:
        return "not run"
    low, high = r["success_ci95"]
    k = r.get("successes", round(r["success_rate"] * r["episodes"]))
    cell = f"{_pct(r['success_rate'])} [{100 * low:.0f}, {100 * high:.0f}] ({k}/{r['episodes']})"
    rates = r.get("seed_rates")
    if rates is None:
        return cell
    if len(rates) == 1:
        return f"{cell}, 1 seed"
    return f"{cell}, seeds {'/'.join(f'{100 * x:.0f}' for x in rates)}"


def _num(x: Any, fmt: str = "{:.2f}") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return fmt.format(x)


def _table(header: list[str], rows: Iterable[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _eval_name(r: Mapping[str, Any]) -> str:
    seed = r.get("train_seed")
    return f"{r['task']}-{r['dist']}-{r['model']}" + ("" if seed is None else f"-s{seed}")


def _rel(path: Path, base: Path) -> str:
    return Path(os.path.relpath(path.resolve(), base.resolve())).as_posix()


def _seconds(steps: Any, fps: float) -> float | None:
    return None if steps is None else float(steps) / fps


# ---------------------------------------------------------------------------- sections


def _table_one(evals: list[dict[str, Any]]) -> list[str]:
    by_cell = {(r["task"], r["dist"], r["model"]): r for r in evals}
    tasks = list(TASKS) + sorted({r["task"] for r in evals} - set(TASKS))
    dists = list(DISTS) + sorted({r["dist"] for r in evals} - set(DISTS))
    variants = list(VARIANTS) + sorted({r["model"] for r in evals} - set(VARIANTS))
    lines = [
        "## Table I: success rates",
        "",
        "Ours: success rate (the mean over training seeds), the Wilson 95% interval of all "
        "their rollouts in brackets, (successes/episodes), and each seed's rate. "
        '"paper": the paper\'s Table I (it does not state its number of trials; every rate '
        'there is a multiple of 10%); the paper has no Bimodal dataset. A cell is "not run" '
        "when its eval JSON is absent.",
        "",
    ]
    for task in tasks:
        header: list[str] = ["model"]
        for d in dists:
            header.append(DISTS.get(d) or str(d))
            if d in PAPER_DISTS and task in PAPER_TABLE_I:
                header.append("paper")
        rows: list[list[str]] = []
        for v in variants:
            row = [VARIANTS.get(v) or str(v)]
            for d in dists:
                row.append(_cell(by_cell.get((task, d, v))))
                if d in PAPER_DISTS and task in PAPER_TABLE_I:
                    p = paper_success(task, d, v)
                    row.append("-" if p is None else f"{p}%")
            rows.append(row)
        lines += [f"### {TASKS.get(task, task)} (`{task}`)", "", *_table(header, rows), ""]
    return lines


def _fig3(figures_dir: Path, base: Path, cells: set[str] | None) -> list[str]:
    lines = ["## Fig. 3: demonstration speeds", ""]
    figs = sorted(f for f in figures_dir.glob("speeds-*.png") if _in(f, cells, "speeds-")) \
        if figures_dir.exists() else []  # fmt: skip
    if not figs:
        return [*lines, "No speed figures yet (the `label_time` stage draws them).", ""]
    for f in figs:
        name = f.stem.removeprefix("speeds-")
        lines += [f"**{name}**", "", f"![speeds {name}]({_rel(f, base)})", ""]
    return lines


def _fig4(
    codes_dir: Path, figures_dir: Path, base: Path, tsne_points: int, cells: set[str] | None
) -> list[str]:
    from hactvq.evaluation.figures import save_figure, tsne_figure, tsne_projection

    lines = [
        "## Fig. 4: t-SNE of style embeddings",
        "",
        f"Style embedding `z_embed` of up to {tsne_points} demo frames per model (seeded "
        "subsample), coloured by the speed factor of the frame's episode. ACT's VAE latent "
        "against HACT-Vq's style encoder output (before quantization).",
        "",
    ]
    stores = _code_stores(codes_dir, cells)
    if not stores:
        return [*lines, "No code stores yet (`encode_codes` writes them).", ""]
    for (task, dist), models in sorted(stores.items()):
        panels = {}
        for model in MODELS:
            if model in models:
                z, speed = style_embedding_sample(models[model], tsne_points)
                panels[MODEL_LABELS[model]] = (tsne_projection(z, TSNE_SEED), speed)
        out = figures_dir / f"tsne-{task}-{dist}.png"
        save_figure(tsne_figure(panels, f"{task}-{dist}"), out)
        missing = [MODEL_LABELS[m] for m in ("act", "hact_vq") if m not in models]
        note = f" Missing code store: {', '.join(missing)}." if missing else ""
        lines += [f"**{task}-{dist}**.{note}", "", f"![t-SNE {task}-{dist}]({_rel(out, base)})", ""]
    return lines


def _fig5(evals: list[dict[str, Any]], figures_dir: Path, base: Path) -> list[str]:
    from hactvq.evaluation.figures import save_figure, time_cost_figure

    lines = [
        "## Fig. 5: time cost with and without TO",
        "",
        "Mean time to success (successful rollouts only; the mean over training seeds) of "
        "HACT-Vq with time optimization "
        "(`hact_vq`) and without it (`hact_vq_argmax`), next to the same measure on the "
        "dataset's demonstrations: the mean time to success of the fastest 10% of them (the "
        "physical floor of what imitation can retrieve) and of all of them.",
        "",
    ]
    by_cell = {(r["task"], r["dist"], r["model"]): r for r in evals}
    datasets = sorted({(r["task"], r["dist"]) for r in evals
                       if r["model"] in ("hact_vq", "hact_vq_argmax")})  # fmt: skip
    if not datasets:
        return [*lines, "No HACT-Vq evaluations yet.", ""]
    rows, without, with_to, fastest = [], [], [], []
    for task, dist in datasets:
        a, b = by_cell.get((task, dist, "hact_vq_argmax")), by_cell.get((task, dist, "hact_vq"))
        ref = b or a
        assert ref is not None
        fps = float(ref.get("fps", 50.0))
        t_a = _seconds(a["time_cost_mean"], fps) if a else None
        t_b = _seconds(b["time_cost_mean"], fps) if b else None
        t_f = _seconds(ref["demo_duration_fastest10"], fps)
        without.append(t_a)
        with_to.append(t_b)
        fastest.append(t_f)
        rows.append([
            f"{task}-{dist}",
            _num(t_a) + (f" ({a['successes']}/{a['episodes']})" if a else " (not run)"),
            _num(t_b) + (f" ({b['successes']}/{b['episodes']})" if b else " (not run)"),
            _num(t_f),
            _num(_seconds(ref["demo_duration_mean"], fps)),
        ])  # fmt: skip
    out = figures_dir / "time-cost.png"
    fig = time_cost_figure(
        [f"{t}-{d}" for t, d in datasets],
        {"HACT-Vq w/o TO": without, "HACT-Vq (TO)": with_to, "fastest 10% demos": fastest},
        ylabel="time [s]",
        title="mean time cost",
    )
    save_figure(fig, out)
    header = ["dataset", "w/o TO [s] (succ.)", "with TO [s] (succ.)", "fastest 10% demos [s]",
              "mean demo [s]"]  # fmt: skip
    return [*lines, f"![time cost]({_rel(out, base)})", "", *_table(header, rows), ""]


def _codebooks(evals: list[dict[str, Any]], metrics: list[dict[str, Any]]) -> list[str]:
    lines = [
        "## Codebook usage",
        "",
        "From the training metrics (perplexity = exp(entropy) of the code assignments; dead = "
        'fraction of codes unused over the dead-code window). "-": not recorded.',
        "",
    ]
    rows = []
    for rec in metrics:
        stats = codebook_stats(rec)
        if not stats:
            continue
        rows.append([
            str(rec.get("stage", Path(rec["_path"]).stem)),
            _num(stats.get("subgoal_perplexity")),
            _num(stats.get("subgoal_dead_fraction"), "{:.1%}"),
            _num(stats.get("style_perplexity")),
            _num(stats.get("style_dead_fraction"), "{:.1%}"),
        ])  # fmt: skip
    header = ["run", "subgoal perplexity", "subgoal dead", "style perplexity", "style dead"]
    lines += _table(header, rows) if rows else ["No codebook statistics in the metrics yet."]
    lines += ["", "Codes chosen during the rollouts (per control step):", ""]
    rows = []
    for r in evals:
        usage = r.get("code_usage") or {}
        if not usage:
            continue
        cells = [_eval_name(r)]
        for key in ("h", "z"):
            hist = usage.get(key)
            used = sum(v > 0 for v in hist.values()) if hist else 0
            cells.append(f"{code_perplexity(hist):.2f} ({used})" if hist else "-")
        rows.append(cells)
    header = ["eval", "h perplexity (codes used)", "z perplexity (codes used)"]
    lines += _table(header, rows) if rows else ["No rollout recorded codes yet."]
    return [*lines, ""]


def _eval_details(evals: list[dict[str, Any]], runtime: list[dict[str, Any]]) -> list[str]:
    lines = ["## Evaluation details", ""]
    if not evals:
        return [*lines, "No eval JSON files yet.", ""]
    latency = {(r.get("task"), r.get("dist"), r.get("variant"), r.get("train_seed")):
               r.get("latency_ms_mean") for r in runtime if "latency_ms_mean" in r}  # fmt: skip
    rows = []
    for r in sorted(evals, key=lambda r: (r["task"], r["dist"], r["model"],
                                          r.get("train_seed", 0))):  # fmt: skip
        fps = float(r.get("fps", 50.0))
        stages = " / ".join(_pct(r["stage_reached"][s])
                            for s in sorted(r["stage_reached"], key=int))  # fmt: skip
        rows.append([
            _eval_name(r),
            str(r["episodes"]),
            _cell(r),
            _num(_seconds(r["time_cost_mean"], fps)),
            _num(_seconds(r["time_cost_median"], fps)),
            stages,
            _num(latency.get((r["task"], r["dist"], r["model"], r.get("train_seed"))), "{:.1f}"),
        ])  # fmt: skip
    header = ["eval", "episodes", "success", "time cost mean [s]", "median [s]",
              "stage 1/2/3/4 reached", "latency [ms]"]  # fmt: skip
    return [*lines, *_table(header, rows), ""]


def _wall_times(records: list[dict[str, Any]]) -> list[str]:
    lines = ["## Stage wall times", ""]
    rows = sorted((str(r["stage"]), float(r["wall_s"])) for r in records
                  if "stage" in r and isinstance(r.get("wall_s"), int | float))  # fmt: skip
    if not rows:
        return [*lines, "No stage runtime records yet.", ""]
    body = [[s, f"{w:.1f}"] for s, w in rows]
    body.append(["**sum**", f"**{sum(w for _, w in rows):.1f}**"])
    return [*lines, *_table(["stage", "wall [s]"], body), ""]


# ---------------------------------------------------------------------------- entry point


def build_report(
    eval_dir: str | Path,
    metrics_dir: str | Path,
    figures_dir: str | Path,
    codes_dir: str | Path,
    out_md: str | Path,
    out_figures_dir: str | Path,
    tsne_points: int = TSNE_MAX_FRAMES,
    runtime_dir: str | Path | None = None,
    cells: set[str] | None = None,
) -> None:
    """Write ``out_md`` and the Fig. 4/5 PNGs (into ``out_figures_dir``) from what is on disk.

    ``figures_dir`` holds the label_time stage's Fig. 3 PNGs; the report's own figures go to a
    directory of their own so that the DVC stage's inputs and outputs do not overlap.
    ``cells`` (`matrix_cells`): read only the files of these datasets, runs and evaluations;
    None reads every file.
    """
    eval_dir, metrics_dir = Path(eval_dir), Path(metrics_dir)
    figures_dir, codes_dir, out_md = Path(figures_dir), Path(codes_dir), Path(out_md)
    out_figures_dir = Path(out_figures_dir)
    base = out_md.parent
    base.mkdir(parents=True, exist_ok=True)
    evals = load_eval_results(eval_dir, cells) if eval_dir.exists() else []
    metrics = load_stage_metrics(metrics_dir, cells)
    runtime = load_stage_metrics(runtime_dir, cells) if runtime_dir is not None else []
    md = [
        "# HACT-Vq reproduction: results",
        "",
        "Generated by the `report` stage from the artifacts on disk (eval JSON, stage metrics, "
        "code stores); do not edit by hand. Times are seconds at the 50 Hz control rate.",
        "",
        *_table_one(seed_means(evals)),
        *_fig3(figures_dir, base, cells),
        *_fig4(codes_dir, out_figures_dir, base, tsne_points, cells),
        *_fig5(seed_means(evals), out_figures_dir, base),
        *_codebooks(evals, metrics),
        *_eval_details(evals, runtime),
        *_wall_times(runtime),
    ]
    with atomic_path(out_md) as tmp:
        tmp.write_text("\n".join(md).rstrip() + "\n")
