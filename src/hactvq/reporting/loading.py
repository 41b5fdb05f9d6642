"""What the report reads, from artifacts on disk only (never a model run).

* ``reports/eval/*.json``: one eval JSON per (task, dist, variant, training seed)
  (metrics.summarize), validated on read and grouped over training seeds (`seed_means`);
* ``reports/metrics/<stage>/*.json`` and ``reports/runtime/<stage>/*.json``: stage metrics
  (with codebook statistics, `codebook_stats`) and wall times (`load_stage_metrics`);
* ``data/codes/<task>-<dist>-<model>-s<seed>.zarr``: code stores with ``data/z_embed``
  (`code_stores`, `style_embedding_sample`: Fig. 4).

``cells`` (`sweep_cells`): the stems of the files of one sweep, so that no other sweep's file
enters a report; None reads every file.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hactvq.paths import Paths
from hactvq.reporting.markdown import MODELS
from hactvq.reporting.metrics import time_cost_horizon_mean, validate_eval_metrics, wilson_interval
from hactvq.reporting.paired import Bootstrap, nested_bootstrap_ci

if TYPE_CHECKING:
    from hactvq.config import ExperimentConfig

TSNE_MAX_FRAMES = 2000
TSNE_SEED = 0
_CODEBOOK_KEY = re.compile(r"(?:^|[/_.])(subgoal|style)[/_.](perplexity|dead_frac(?:tion)?)$")


def sweep_cells(exp: ExperimentConfig) -> set[str]:
    """The names of every dataset, trained model and evaluation of a sweep (`experiment`,
    `more_seeds` included): the stems of the files the report may read, so that no file of
    another sweep enters it."""
    out: set[str] = set()
    for task, dist, model, variant, seed in exp.evaluations():
        out |= {
            Paths(task, dist).dataset,
            Paths(task, dist, model, train_seed=seed).run,
            Paths(task, dist, model, variant, seed).eval_cell,
        }
    return out


def in_cells(path: Path, cells: set[str] | None, prefix: str = "") -> bool:
    stem = path.name.removesuffix(".json").removesuffix(".zarr").removesuffix(".png")
    return cells is None or stem.removeprefix(prefix) in cells


def load_eval_results(eval_dir: str | Path, cells: set[str] | None = None) -> list[dict[str, Any]]:
    """The ``*.json`` in ``eval_dir`` (those of `cells` only, if given), validated; each gets
    ``_path`` (sorted by path)."""
    out = []
    for path in sorted(p for p in Path(eval_dir).glob("*.json") if in_cells(p, cells)):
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
        "strict_success_rate": float(np.mean([r["strict_successes"] / r["episodes"] for r in rs])),
        "strict_success_ci95": list(wilson_interval(k, n)),
    }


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
        out.append(
            {
                **{
                    key: rs[0][key]
                    for key in (
                        "task",
                        "dist",
                        "model",
                        "fps",
                        "demo_duration_mean",
                        "demo_duration_fastest10",
                    )
                    if key in rs[0]
                },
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
            }
        )
    return out


def _seeds_interval(rs: list[dict[str, Any]], bootstrap: Bootstrap | None) -> list[float] | None:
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
    found = sorted(p for p in root.rglob("*.json") if in_cells(p, cells)) if root.exists() else []
    for path in found:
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


def code_stores(
    codes_dir: Path, cells: set[str] | None = None
) -> dict[tuple[str, str], dict[str, Path]]:
    """{(task, dist): {model: path}} from ``<task>-<dist>-<model>-s<seed>.zarr`` names, the
    lowest training seed of each."""
    out: dict[tuple[str, str], dict[str, Path]] = {}
    found = (
        [p for p in codes_dir.glob("*.zarr") if in_cells(p, cells)] if codes_dir.exists() else []
    )
    paths = sorted(found, key=_by_seed)
    for path in paths:
        stem = re.sub(r"-s\d+$", "", path.name.removesuffix(".zarr"))
        model = next(
            (m for m in sorted(MODELS, key=len, reverse=True) if stem.endswith(f"-{m}")), None
        )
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

    store = EpisodeStore.open(
        path, required=("z_embed",), required_meta=("speed",), load_images=False
    )
    z = np.asarray(store.data["z_embed"], dtype=np.float32)
    speed = np.repeat(np.asarray(store.meta["speed"], dtype=np.float64), store.episode_lengths)
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(z), size=min(len(z), max_frames), replace=False))
    return z[idx], speed[idx]
