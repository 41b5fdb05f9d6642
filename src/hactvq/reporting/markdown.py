"""The report's words: what it calls tasks, datasets and variants, and how it writes a number,
a cell and a table in markdown."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hactvq.registry import MODELS as REGISTRY_MODELS
from hactvq.registry import VARIANTS as REGISTRY_VARIANTS
from hactvq.task_labels import PAPER_DISTS, PAPER_TABLE_I, TASK_LABELS, paper_success

if TYPE_CHECKING:
    from hactvq.reporting.paired import ClusteredDifference

TASKS = TASK_LABELS  # Table I's sections, in order
DISTS = {"const": "Const.", "uniform": "Unif.", "normal": "Norm.", "bimodal": "Bimodal"}
VARIANTS = {name: v.label for name, v in REGISTRY_VARIANTS.items()}  # Table I's rows, in order
# Evaluated only where a sweep asks (experiment.paper_rule_models): a row or a comparison of
# one appears only where its eval JSON exist, never as "not run" in a sweep that has none.
ON_REQUEST = frozenset(name for name, v in REGISTRY_VARIANTS.items() if v.paper_rule)
MODELS = tuple(REGISTRY_MODELS)  # trained models (code store suffixes)
MODEL_LABELS = {name: e.style_label for name, e in REGISTRY_MODELS.items()}


def ordered(present: set[str], known: Iterable[str]) -> list[str]:
    """``present`` in ``known``'s order, then the unknown ones sorted."""
    return [x for x in known if x in present] + sorted(present - set(known))


def pct(x: float) -> str:
    return f"{100 * x:.0f}%"


def success_cell(r: Mapping[str, Any] | None) -> str:
    """A success rate with its intervals, (successes/episodes), strict rate and seed rates."""
    if r is None:
        return "not run"
    low, high = r["success_ci95"]
    k = r.get("successes", round(r["success_rate"] * r["episodes"]))
    seeds = r.get("success_ci95_seeds")
    aware = "" if seeds is None else f" ⟨{100 * seeds[0]:.0f}, {100 * seeds[1]:.0f}⟩"
    cell = (
        f"{pct(r['success_rate'])} [{100 * low:.0f}, {100 * high:.0f}]{aware} ({k}/{r['episodes']})"
    )
    if r.get("strict_successes") is not None:  # the final condition held success_hold steps
        strict = r.get("strict_success_rate", r["strict_successes"] / r["episodes"])
        cell += f", strict {pct(strict)}"
    rates = r.get("seed_rates")
    if rates is None:
        return cell
    if len(rates) == 1:
        return f"{cell}, **1 seed**"
    return f"{cell}, seeds {'/'.join(f'{100 * x:.0f}' for x in rates)}"


def paper_column(task: str, dist: str) -> bool:
    """Whether the paper's Table I has a (task, dist) column to show beside ours."""
    return dist in PAPER_DISTS and task in PAPER_TABLE_I


def paper_cell(task: str, dist: str, variant: str) -> list[str]:
    """The paper's Table I rate beside ours ("-": no such row); [] where it has no column."""
    if not paper_column(task, dist):
        return []
    p = paper_success(task, dist, variant)
    return ["-" if p is None else f"{p}%"]


def num(x: Any, fmt: str = "{:.2f}") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return fmt.format(x)


def table(header: list[str], rows: Iterable[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def eval_name(r: Mapping[str, Any]) -> str:
    seed = r.get("train_seed")
    return f"{r['task']}-{r['dist']}-{r['model']}" + ("" if seed is None else f"-s{seed}")


def rel(path: Path, base: Path) -> str:
    """`path` relative to the markdown file's folder `base`, as a link target."""
    return Path(os.path.relpath(path.resolve(), base.resolve())).as_posix()


def seconds(steps: Any, fps: float) -> float | None:
    return None if steps is None else float(steps) / fps


def signed(x: float, scale: float, fmt: str) -> str:
    """``x * scale`` with its sign; a value that rounds to zero is "+0.0", never "-0.0"."""
    shown = float(f"{x * scale:{fmt}}")
    return f"{shown if shown != 0 else 0.0:+{fmt}}"


def interval(ci: tuple[float, float] | None, scale: float, fmt: str, brackets: str) -> str:
    if ci is None:
        return ""
    return f" {brackets[0]}{signed(ci[0], scale, fmt)}, {signed(ci[1], scale, fmt)}{brackets[1]}"


def clustered_cell(d: ClusteredDifference | None, scale: float, fmt: str) -> str:
    """ "+x ⟨low, high⟩": the mean over matched rollouts, the training-seed-aware interval."""
    if d is None:
        return "-"
    return signed(d.mean, scale, fmt) + interval(d.ci95, scale, fmt, "⟨⟩")
