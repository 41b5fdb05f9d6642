"""`reports/README.md`: the paper's Table I and Figs. 3-5, rebuilt from artifacts on disk only.

Inputs (never a model run):

* ``reports/eval/*.json``: one eval JSON per (task, dist, variant) (metrics.summarize);
* ``reports/metrics/<stage>/*.json``: stage metrics, each with ``stage``; the training ones may
  carry codebook statistics (``subgoal/perplexity``, ``style/dead_frac``, ...);
* ``reports/runtime/<stage>/*.json``: each stage's wall time (and evaluate's control latency);
* ``data/codes/<task>-<dist>-<model>.zarr``: code stores with ``data/z_embed`` (Fig. 4);
* ``reports/figures/speeds-*.png``: Fig. 3, drawn by ``label_time``.

Outputs: the markdown file plus ``success-rate.png``, ``tsne-<task>-<dist>.png`` and
``time-cost.png`` in the figures folder, all written atomically.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hactvq.evaluation.metrics import (
    code_perplexity,
    time_cost_horizon_mean,
    validate_eval_metrics,
    wilson_interval,
)
from hactvq.evaluation.paired import (
    Bootstrap,
    ClusteredDifference,
    PairedComparison,
    compare_variants,
    nested_bootstrap_ci,
)
from hactvq.evaluation.protocol import protocol_lines
from hactvq.evaluation.summary import write_sweep_views
from hactvq.io import atomic_path
from hactvq.paths import (
    CODES_DIR,
    CURVES_DIR,
    EVAL_DIR,
    FIGURES_DIR,
    METRICS_DIR,
    REPORT_FIGURES,
    REPORT_MD,
    REPORT_PLOTS,
    REPORT_SUMMARY,
    RUNTIME_DIR,
    Paths,
)
from hactvq.registry import MODELS as REGISTRY_MODELS
from hactvq.registry import VARIANTS as REGISTRY_VARIANTS

if TYPE_CHECKING:
    from hactvq.config import ExperimentConfig, Params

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


def sweep_cells(exp: ExperimentConfig) -> set[str]:
    """The names of every dataset, trained model and evaluation of a sweep (`experiment`,
    `more_seeds` included): the stems of the files the report may read, so that no file of
    another sweep enters it."""
    out: set[str] = set()
    for task, dist, model, variant, seed in exp.evaluations():
        out |= {Paths(task, dist).dataset, Paths(task, dist, model, train_seed=seed).run,
                Paths(task, dist, model, variant, seed).eval_cell}  # fmt: skip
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


def by_variant(evals: list[dict[str, Any]]) -> dict[tuple[str, str, str], list[dict[str, Any]]]:
    """The eval JSON grouped by (task, dist, variant), each group sorted by training seed."""
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in evals:
        groups.setdefault((r["task"], r["dist"], r["model"]), []).append(r)
    return {key: sorted(rs, key=lambda r: r.get("train_seed", 0)) for key, rs in groups.items()}


def horizon_mean(r: Mapping[str, Any]) -> float:
    """An eval JSON's ``time_cost_horizon_mean`` (steps), derived from its ``per_episode``
    where it predates the key (metrics.time_cost_horizon_mean)."""
    if r.get("time_cost_horizon_mean") is not None:
        return float(r["time_cost_horizon_mean"])
    return time_cost_horizon_mean(r["per_episode"], r.get("horizon"))


def _strict_means(rs: list[dict[str, Any]]) -> dict[str, Any]:
    """The strict success of a group (pooled like `success_*`), where every seed has it."""
    if not rs or not all(r.get("strict_successes") is not None for r in rs):
        return {}
    k, n = sum(r["strict_successes"] for r in rs), sum(r["episodes"] for r in rs)
    return {
        "strict_successes": k,
        "strict_success_rate": float(np.mean([r["strict_successes"] / r["episodes"]
                                              for r in rs])),
        "strict_success_ci95": list(wilson_interval(k, n)),
    }  # fmt: skip


def seed_means(
    evals: list[dict[str, Any]], bootstrap: Bootstrap | None = None
) -> list[dict[str, Any]]:
    """One record per (task, dist, variant) from its training seeds' eval JSON.

    ``success_rate``: the mean over seeds (each seed has the same rollout seeds, so it is also
    the pooled rate); ``success_ci95``: the Wilson interval of the pooled rollouts, which
    leaves the training noise out; ``success_ci95_seeds``: with two or more training seeds and
    a `bootstrap`, the two-stage bootstrap interval over training seeds, then their rollouts
    (paired.nested_bootstrap_ci), else None;
    ``seed_rates``: each seed's rate (their spread is the training noise);
    ``time_cost_mean``: the mean of the seeds' mean time to success (successes only);
    ``time_cost_horizon_mean``: the mean over seeds of the mean over every rollout, a failure
    counted at the horizon (always defined); ``strict_success_*`` where every seed has it.
    """
    out = []
    for rs in by_variant(evals).values():
        k, n = sum(r["successes"] for r in rs), sum(r["episodes"] for r in rs)
        costs = [r["time_cost_mean"] for r in rs if r["time_cost_mean"] is not None]
        out.append({
            **{key: rs[0][key] for key in ("task", "dist", "model", "fps", "demo_duration_mean",
                                            "demo_duration_fastest10") if key in rs[0]},
            "successes": k,
            "episodes": n,
            "success_rate": float(np.mean([r["success_rate"] for r in rs])),
            "success_ci95": list(wilson_interval(k, n)),
            "success_ci95_seeds": _seeds_interval(rs, bootstrap),
            "seed_rates": [r["success_rate"] for r in rs],
            "train_seeds": [r.get("train_seed") for r in rs],
            "time_cost_mean": float(np.mean(costs)) if costs else None,
            "time_cost_horizon_mean": float(np.mean([horizon_mean(r) for r in rs])),
            **_strict_means(rs),
        })  # fmt: skip
    return out


def _seeds_interval(
    rs: list[dict[str, Any]], bootstrap: Bootstrap | None
) -> list[float] | None:
    """The training-seed-aware interval of a group's success (None: one seed, no bootstrap)."""
    if bootstrap is None or len(rs) < 2:
        return None
    groups = [np.asarray([float(bool(e["success"])) for e in r["per_episode"]]) for r in rs]
    return list(nested_bootstrap_ci(groups, bootstrap))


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
    seeds = r.get("success_ci95_seeds")
    aware = "" if seeds is None else f" ⟨{100 * seeds[0]:.0f}, {100 * seeds[1]:.0f}⟩"
    cell = (f"{_pct(r['success_rate'])} [{100 * low:.0f}, {100 * high:.0f}]{aware} "
            f"({k}/{r['episodes']})")  # fmt: skip
    if r.get("strict_successes") is not None:  # the final condition held success_hold steps
        strict = r.get("strict_success_rate", r["strict_successes"] / r["episodes"])
        cell += f", strict {_pct(strict)}"
    rates = r.get("seed_rates")
    if rates is None:
        return cell
    if len(rates) == 1:
        return f"{cell}, **1 seed**"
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
        "their rollouts in brackets (rollout noise only), the 95% interval that also holds "
        "the training noise in angle brackets ⟨⟩ (a bootstrap over training seeds, then their "
        "rollouts; with two or more seeds), (successes/episodes), and each seed's rate, or "
        '"**1 seed**" where only one training seed was evaluated (its training noise is '
        'unmeasured); "strict": the rate at which the final condition also held for '
        "`evaluate.success_hold` steps, where the eval JSON records it. "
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


def _ordered(present: set[str], known: Iterable[str]) -> list[str]:
    """``present`` in ``known``'s order, then the unknown ones sorted."""
    return [x for x in known if x in present] + sorted(present - set(known))


def _success_figure(means: list[dict[str, Any]], figures_dir: Path, base: Path) -> list[str]:
    """Table I as a figure (figures.success_rate_figure): ``success-rate.png``."""
    from hactvq.evaluation.figures import SuccessBar, palette, save_figure, success_rate_figure

    if not means:
        return []
    tasks = _ordered({r["task"] for r in means}, TASKS)
    dists = _ordered({r["dist"] for r in means}, DISTS)
    variants = _ordered({r["model"] for r in means}, VARIANTS)
    panels: dict[str, dict[tuple[str, str], SuccessBar]] = {TASKS.get(t, t): {} for t in tasks}
    for r in means:
        paper = paper_success(r["task"], r["dist"], r["model"])
        bar = SuccessBar(r["success_rate"], tuple(r["success_ci95"]), r["seed_rates"],
                         None if paper is None else paper / 100)  # fmt: skip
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
        f"![success rate]({_rel(out, base)})",
        "",
    ]


PAIRS = (("hact_vq", "hact_vq_argmax"), ("hact_vq", "act"))  # (A, B): A - B is reported


@dataclass(frozen=True)
class Compared:
    """One pair of variants of one dataset, compared (paired.compare_variants)."""

    task: str
    dist: str
    a: str
    b: str
    c: PairedComparison
    fps: float


def paired_comparisons(
    evals: list[dict[str, Any]], bootstrap: Bootstrap
) -> tuple[list[Compared], list[str]]:
    """Every `PAIRS` comparison the eval JSON allow, and the pairs missing one variant."""
    groups = by_variant(evals)
    out, missing = [], []
    for task, dist in sorted({(t, d) for t, d, _ in groups}):
        for a, b in PAIRS:
            ea, eb = groups.get((task, dist, a)), groups.get((task, dist, b))
            if ea and eb:
                out.append(Compared(task, dist, a, b, compare_variants(ea, eb, bootstrap),
                                    float(ea[0].get("fps", 50.0))))  # fmt: skip
            elif ea or eb:
                missing.append(f"{task}-{dist}: {VARIANTS.get(b if ea else a)} not run")
    return out, missing


def _signed(x: float, scale: float, fmt: str) -> str:
    """``x * scale`` with its sign; a value that rounds to zero is "+0.0", never "-0.0"."""
    shown = float(f"{x * scale:{fmt}}")
    return f"{shown if shown != 0 else 0.0:+{fmt}}"


def _interval(ci: tuple[float, float] | None, scale: float, fmt: str, brackets: str) -> str:
    if ci is None:
        return ""
    return f" {brackets[0]}{_signed(ci[0], scale, fmt)}, {_signed(ci[1], scale, fmt)}{brackets[1]}"


def _clustered_cell(d: ClusteredDifference | None, scale: float, fmt: str) -> str:
    """"+x ⟨low, high⟩": the mean over matched rollouts, the training-seed-aware interval."""
    if d is None:
        return "-"
    return _signed(d.mean, scale, fmt) + _interval(d.ci95, scale, fmt, "⟨⟩")


def reading(d: ClusteredDifference | None, faster: bool = False) -> str:
    """A difference in words: resolved only by an interval that holds the training noise."""
    if d is None or d.ci95 is None:
        return "-"
    if not d.excludes_zero:
        return "not resolved"
    words = ("faster", "slower") if faster else ("behind", "ahead")  # (mean < 0, mean > 0)
    word = words[0] if d.mean < 0 else words[1]
    return word if d.resolved else f"{word} over rollouts (1 training seed)"


def _paired_row(x: Compared, strict: bool) -> list[str]:
    c, cl = x.c, x.c.clustered
    test = c.mcnemar.get("success")
    matched = cl.get("time_cost_matched")
    only = c.outcomes.get("success")
    na, nb = len(c.train_seeds_a), len(c.train_seeds_b)
    row = [
        f"{x.task}-{x.dist}",
        f"{VARIANTS.get(x.a, x.a)} − {VARIANTS.get(x.b, x.b)}",
        f"{cl['success'].n_train_seeds if 'success' in cl else 0} × {len(c.seeds)}"
        + ("" if na == nb else f" (A {na}, B {nb})"),
        _clustered_cell(cl.get("success"), 100, ".1f"),
        "-" if test is None else f"{test.p:.2g} ({test.a_only}/{test.b_only})",
        "-" if only is None else _signed(only.mean, 100, ".1f") +
        _interval(only.ci95, 100, ".1f", "[]"),
    ]  # fmt: skip
    if strict:
        row.append(_clustered_cell(cl.get("strict_success"), 100, ".1f"))
    pairs = "" if matched is None else f" ({matched.n_pairs})"
    return [*row, _clustered_cell(matched, 1 / x.fps, ".2f") + pairs,
            _clustered_cell(cl.get("time_cost_horizon"), 1 / x.fps, ".2f"),
            f"{reading(cl.get('success'))}; {reading(matched, faster=True)}"]  # fmt: skip


def _paired(compared: list[Compared], missing: list[str], bootstrap: Bootstrap) -> list[str]:
    lines = [
        "## Paired comparisons",
        "",
        "Every variant of a dataset is rolled out on the same seeds, so two variants can be "
        "compared rollout by rollout: A's and B's outcome on the same rollout seed under the "
        'same training seed ("training × rollout seeds": how many of each both have). Each '
        "difference A − B is the mean over these matched rollouts with, in angle brackets ⟨⟩, "
        "a 95% interval that holds the training noise: a bootstrap that draws training seeds, "
        f"then each drawn seed's rollouts ({bootstrap.n_resamples} resamples, seed "
        f"{bootstrap.seed}; evaluation/paired.py). A difference is **resolved** only when that "
        "interval excludes 0 over two or more training seeds; with one training seed the "
        "interval holds the rollout noise only. Success in percentage points, with the exact "
        "McNemar p of the rollouts only A / only B succeeded in, and the interval over rollout "
        "seeds alone (each seed's outcome averaged over training seeds; paired "
        f"{bootstrap.method} bootstrap) in brackets. **Time cost** in seconds, negative is "
        "faster: on the matched rollouts that both variants succeed in (their number in "
        "parentheses), the headline faster/slower; and over every rollout with a failure "
        "counted at the horizon, which mixes the success gap into the time.",
        "",
    ]
    note = [f"Not compared: {'; '.join(missing)}.", ""] if missing else []
    if not compared:
        return [*lines, "No dataset has both variants of a pair evaluated yet.", "", *note]
    strict = any("strict_success" in x.c.clustered for x in compared)
    rows = [_paired_row(x, strict) for x in compared]
    header = ["dataset", "A − B", "training × rollout seeds", "Δ success [pp]",
              "McNemar p (A only / B only)", "Δ success, rollout seeds only [pp]"] + \
        ["Δ strict success [pp]"] * strict + \
        ["Δ time, both succeed [s]", "Δ time, fail = horizon [s]", "reading"]  # fmt: skip
    return [*lines, *_table(header, rows), "", *note]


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
    kept = _kept_tsne(figures_dir, stores, cells)
    if not stores and not kept:
        return [*lines, "No code stores yet (`encode_codes` writes them).", ""]
    for dataset, out in kept:
        lines += [f"**{dataset}**. Drawn when these cells ran; their code stores are not on "
                  "this machine (the cells were carried over, `hactvq.carryover`).", "",
                  f"![t-SNE {dataset}]({_rel(out, base)})", ""]  # fmt: skip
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


def _fig5_values(by_cell: Mapping[tuple[str, str, str], Mapping[str, Any]], task: str,
                 dist: str, matched: ClusteredDifference | None,
                 ) -> tuple[dict[str, float | None], list[str]]:  # fmt: skip
    """One dataset's Fig. 5 bars (seconds) and its table row; `matched`: TO − w/o TO on
    the rollouts both succeed in (paired.clustered_difference)."""
    a, b = by_cell.get((task, dist, "hact_vq_argmax")), by_cell.get((task, dist, "hact_vq"))
    ref = b or a
    assert ref is not None
    fps = float(ref.get("fps", 50.0))
    values: dict[str, float | None] = {}
    for name, (variant, key) in FIG5_SERIES.items():
        r = ref if variant is None else by_cell.get((task, dist, variant))
        values[name] = _seconds(r.get(key), fps) if r else None

    def succ(r: Mapping[str, Any] | None) -> str:
        return f" ({r['successes']}/{r['episodes']})" if r else " (not run)"

    pairs = "" if matched is None else f" ({matched.n_pairs})"
    row = [
        f"{task}-{dist}",
        _num(values["w/o TO, successes only"]) + succ(a),
        _num(values["TO, successes only"]) + succ(b),
        _clustered_cell(matched, 1 / fps, ".2f") + pairs,
        _num(values["w/o TO, failures at horizon"]),
        _num(values["TO, failures at horizon"]),
        _num(values["fastest 10% demos"]),
        _num(_seconds(ref["demo_duration_mean"], fps)),
    ]
    return values, row


def _fig5(evals: list[dict[str, Any]], compared: list[Compared], figures_dir: Path,
          base: Path) -> list[str]:  # fmt: skip
    from hactvq.evaluation.figures import palette, save_figure, time_cost_figure

    lines = [
        "## Fig. 5: time cost with and without TO",
        "",
        "Time cost of HACT-Vq with time optimization (`hact_vq`) and without it "
        "(`hact_vq_argmax`), the mean over training seeds, measured two ways: the mean time "
        "to success over each variant's successful rollouts only (the paper's Fig. 5; it "
        "rewards a variant that fails its slow rollouts), and the mean over every rollout "
        "with a failure counted at the horizon (`evaluate.max_steps`; hatched bars), which is "
        "defined even when nothing succeeded but mixes the success gap in. Neither compares "
        "like with like: the table's \"TO − w/o TO, both succeed\" does, on the rollouts both "
        "succeed in (same rollout and training seed; the interval ⟨⟩ holds the training "
        "noise, as in the paired comparisons), and is the one that says faster or slower. "
        "Beside them, the same measure on the dataset's "
        "demonstrations: the mean time to success of the fastest 10% of them (the physical "
        "floor of what imitation can retrieve) and of all of them.",
        "",
    ]
    by_cell = {(r["task"], r["dist"], r["model"]): r for r in evals}
    datasets = sorted({(r["task"], r["dist"]) for r in evals
                       if r["model"] in ("hact_vq", "hact_vq_argmax")})  # fmt: skip
    if not datasets:
        return [*lines, "No HACT-Vq evaluations yet.", ""]
    series: dict[str, list[float | None]] = {name: [] for name in FIG5_SERIES}
    rows = []
    matched = {(x.task, x.dist): x.c.clustered.get("time_cost_matched") for x in compared
               if (x.a, x.b) == ("hact_vq", "hact_vq_argmax")}  # fmt: skip
    for task, dist in datasets:
        values, row = _fig5_values(by_cell, task, dist, matched.get((task, dist)))
        for name, v in values.items():
            series[name].append(v)
        rows.append(row)
    out = figures_dir / "time-cost.png"
    by_variant_color = palette(list(VARIANTS))  # the success-rate figure's colours
    colors = {name: by_variant_color.get(v, "tab:gray") if v else "tab:gray"
              for name, (v, _) in FIG5_SERIES.items()}  # fmt: skip
    fig = time_cost_figure([f"{t}-{d}" for t, d in datasets], series, ylabel="time [s]",
                           title="mean time cost", colors=colors,
                           hatched=[n for n in series if "horizon" in n])  # fmt: skip
    save_figure(fig, out)
    header = ["dataset", "w/o TO, successes only [s] (succ.)",
              "with TO, successes only [s] (succ.)", "TO − w/o TO, both succeed [s] (pairs)",
              "w/o TO, fail = horizon [s]", "with TO, fail = horizon [s]",
              "fastest 10% demos [s]", "mean demo [s]"]  # fmt: skip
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
            _num(_seconds(horizon_mean(r), fps)),
            stages,
            _num(latency.get((r["task"], r["dist"], r["model"], r.get("train_seed"))), "{:.1f}"),
        ])  # fmt: skip
    header = ["eval", "episodes", "success", "time cost mean [s]", "median [s]",
              "mean, fail = horizon [s]", "stage 1/2/3/4 reached", "latency [ms]"]  # fmt: skip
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


def report_of(
    root: str | Path, p: Params, *, codes_dir: str | Path | None = None,
    generator: str = "the `report` stage",
) -> None:  # fmt: skip
    """The report of `p`'s matrix from a results folder laid out as the pipeline's
    (`root`/reports/..., paths.py): the `report` stage's (root ".") and a study's partial one.
    ``codes_dir``: the code stores for the t-SNE figures, where they are not under `root`."""
    report_of_raw(root, p.model_dump(mode="json"), codes_dir=codes_dir, generator=generator)


def report_of_raw(
    root: str | Path, raw: Mapping[str, Any], *, codes_dir: str | Path | None = None,
    generator: str = "the `report` stage",
) -> None:  # fmt: skip
    """`report_of` from a params dict: only its `experiment` and `report` sections are
    validated, so a committed study's params.yaml, written under an older schema, is read as
    it was run (the protocol section reads the rest raw, evaluation/protocol.py)."""
    from hactvq.config import ExperimentConfig, ReportConfig

    root = Path(root)
    exp = ExperimentConfig.model_validate(raw["experiment"])
    rep = ReportConfig.model_validate(raw["report"])
    build_report(
        eval_dir=root / EVAL_DIR, metrics_dir=root / METRICS_DIR, figures_dir=root / FIGURES_DIR,
        codes_dir=codes_dir or root / CODES_DIR, out_md=root / REPORT_MD,
        out_figures_dir=root / REPORT_FIGURES, tsne_points=rep.tsne_points,
        runtime_dir=root / RUNTIME_DIR, cells=sweep_cells(exp), settings=raw,
        bootstrap=Bootstrap(rep.bootstrap_resamples, rep.bootstrap_seed, rep.bootstrap_method),
        generator=generator, curves_dir=root / CURVES_DIR,
        out_summary=root / REPORT_SUMMARY,  # what `dvc metrics show` shows
        out_plots=root / REPORT_PLOTS,  # what `dvc plots show` shows
    )  # fmt: skip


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
    *,
    bootstrap: Bootstrap,
    generator: str = "the `report` stage",
    curves_dir: str | Path | None = None,
    out_summary: str | Path | None = None,
    out_plots: str | Path | None = None,
    settings: Mapping[str, Any] | None = None,
) -> None:
    """Write ``out_md`` and its PNGs (success rate, Fig. 4/5, into ``out_figures_dir``) from
    what is on disk.

    ``figures_dir`` holds the label_time stage's Fig. 3 PNGs; the report's own figures go to a
    directory of their own so that the DVC stage's inputs and outputs do not overlap.
    ``cells`` (`sweep_cells`): read only the files of these datasets, runs and evaluations;
    None reads every file. ``bootstrap``: the paired comparisons' (`report.bootstrap_*`).
    ``generator``: what wrote the report, named in its header. ``out_summary`` and
    ``out_plots``, if given: the compact metrics and the overlaid learning curves of the runs
    in ``curves_dir`` that DVC shows (evaluation/summary.py). ``settings``: the params dict
    the numbers were made under, for the seeds and departures they stand on (protocol.py).
    """
    eval_dir, metrics_dir = Path(eval_dir), Path(metrics_dir)
    figures_dir, codes_dir, out_md = Path(figures_dir), Path(codes_dir), Path(out_md)
    out_figures_dir = Path(out_figures_dir)
    base = out_md.parent
    base.mkdir(parents=True, exist_ok=True)
    evals = load_eval_results(eval_dir, cells) if eval_dir.exists() else []
    metrics = load_stage_metrics(metrics_dir, cells)
    runtime = load_stage_metrics(runtime_dir, cells) if runtime_dir is not None else []
    means = seed_means(evals, bootstrap)
    compared, missing = paired_comparisons(evals, bootstrap)
    seeds = sorted({int(e["seed"]) for r in evals for e in r["per_episode"]})
    md = [
        "# HACT-Vq reproduction: results",
        "",
        f"Generated by {generator} from the artifacts on disk (eval JSON, stage metrics, "
        "code stores); do not edit by hand. Times are seconds at the 50 Hz control rate.",
        "",
        *protocol_lines(settings, seeds),
        *_table_one(means),
        *_success_figure(means, out_figures_dir, base),
        *_paired(compared, missing, bootstrap),
        *_fig3(figures_dir, base, cells),
        *_fig4(codes_dir, out_figures_dir, base, tsne_points, cells),
        *_fig5(means, compared, out_figures_dir, base),
        *_codebooks(evals, metrics),
        *_eval_details(evals, runtime),
        *_wall_times(runtime),
    ]
    with atomic_path(out_md) as tmp:
        tmp.write_text("\n".join(md).rstrip() + "\n")
    if out_summary is not None and out_plots is not None and curves_dir is not None:
        write_sweep_views(means, Path(curves_dir), Path(out_summary), Path(out_plots), cells)
