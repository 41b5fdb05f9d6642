"""A sweep at a glance, in the forms DVC shows: one compact metrics file and one learning-curve
file per (level, metric) with every run side by side.

* ``reports/summary.json`` (`summary_metrics`), the only file dvc.yaml declares as metrics, so
  that `dvc metrics show` and `dvc exp show` have a few columns per cell::

      {task: {dist: {variant: {"success", "success_ci95_low", "success_ci95_high",
                               ["success_seeds_ci95_low", "success_seeds_ci95_high",]
                               "time_cost", "seeds"}}}}

  ``success``: the mean success rate over training seeds, with the Wilson interval of all
  their rollouts (rollout noise only) and, with two or more training seeds, the report's ⟨⟩
  interval that also holds the training noise (``success_seeds_ci95_*``); ``time_cost``: the
  mean over seeds of the mean steps to success (successful rollouts only; null when none
  succeeded). The detail stays in the eval JSON.
* ``reports/plots/<stage>-<metric>.json`` (`sweep_curves`): the rows of every run's curve file
  (``reports/curves/<stage>/{train,val}/<run>.json``) with a ``run`` field, so that one plot per
  metric overlays the runs (DVC overlays several files only when dvc.yaml lists each).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from hactvq.io import write_json

CURVES = {"train": "train_loss", "val": "val_loss"}  # curve kind -> its metric
LEVELS = ("train_gcact", "train_to")


def summary_metrics(means: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """`loading.seed_means` records as ``{task: {dist: {variant: {...}}}}`` (rounded)."""
    out: dict[str, Any] = {}
    for m in sorted(means, key=lambda r: (r["task"], r["dist"], r["model"])):
        low, high = m["success_ci95"]
        cost = m["time_cost_mean"]
        out.setdefault(m["task"], {}).setdefault(m["dist"], {})[m["model"]] = {
            "success": round(float(m["success_rate"]), 4),
            "success_ci95_low": round(float(low), 4),
            "success_ci95_high": round(float(high), 4),
            **_seeds_interval(m.get("success_ci95_seeds")),
            "time_cost": None if cost is None else round(float(cost), 2),
            "seeds": len(m["seed_rates"]),
        }
    return out


def _seeds_interval(ci: Any) -> dict[str, float]:
    """The training-seed-aware interval's two columns, or none (one training seed)."""
    if ci is None:
        return {}
    return {
        "success_seeds_ci95_low": round(float(ci[0]), 4),
        "success_seeds_ci95_high": round(float(ci[1]), 4),
    }


def sweep_curves(curves_dir: Path, cells: set[str] | None) -> dict[str, list[dict[str, Any]]]:
    """``{"<stage>-<metric>": rows}``: every run's rows (of `cells` only, if given), each with
    its ``run``, runs in name order."""
    out: dict[str, list[dict[str, Any]]] = {}
    for level in LEVELS:
        for kind, metric in CURVES.items():
            rows: list[dict[str, Any]] = []
            for path in sorted((curves_dir / level / kind).glob("*.json")):
                if cells is not None and path.stem not in cells:
                    continue
                rows += [
                    {"step": r["step"], metric: r[metric], "run": path.stem} for r in _rows(path)
                ]
            out[f"{level}-{metric}"] = rows
    return out


def _rows(path: Path) -> list[dict[str, Any]]:
    try:
        rows = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(rows, list):
        raise ValueError(f"{path}: a learning curve is a list of rows")
    return rows


def write_sweep_views(
    means: Iterable[Mapping[str, Any]],
    curves_dir: Path,
    out_summary: Path,
    out_plots: Path,
    cells: set[str] | None,
) -> None:
    """Write the summary metrics and the overlaid curves (each file atomically)."""
    write_json(out_summary, summary_metrics(means))
    for name, rows in sweep_curves(curves_dir, cells).items():
        write_json(out_plots / f"{name}.json", rows)
