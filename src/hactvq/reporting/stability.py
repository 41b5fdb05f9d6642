"""The stability study's table (reports/stability/README.md): each setting over training seeds.

A study directory holds one folder per training recipe, each with eval JSON files named
`<setting>-<dist>-s<train seed>.json` (written by the pipeline's evaluate stages or by
`hactvq eval -o`). A row is one (dist, recipe, setting): the mean success over training seeds,
each seed's rate, their spread (max - min), the time cost against the fastest 10% of
demonstrations, and what the high level did: how often (h, z) changed between steps, the
probability p(h|s) p(z|s,h) of the codes in use, and the reward stage where failures stopped.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

NAME = re.compile(r"^(?P<setting>[A-Za-z0-9_]+)-(?P<dist>[A-Za-z0-9_]+)-s(?P<seed>\d+)\.json$")
HEADER = (
    "| dist | training | setting | success, mean | per seed | spread | time cost (per seed) "
    "| time / fastest 10% | (h, z) switch rate | pair prob | failures stop at stage 0/1/2/3 |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|"
)


@dataclass(frozen=True)
class Cell:
    dist: str
    recipe: str
    setting: str
    runs: tuple[tuple[int, dict[str, Any]], ...]  # (train seed, eval JSON), by seed

    def row(self) -> str:
        rates = [100 * d["success_rate"] for _, d in self.runs]
        costs = [d["time_cost_mean"] for _, d in self.runs]
        fast = self.runs[0][1]["demo_duration_fastest10"]
        done = [c for c in costs if c is not None]
        cost = f"{np.mean(done):.0f} ({'/'.join(_num(c) for c in costs)})" if done else "-"
        ratio = f"{np.mean(done) / fast:.2f}" if done else "-"
        fails = failure_stages([d for _, d in self.runs])
        return (
            f"| {self.dist} | {self.recipe} | {self.setting} | {np.mean(rates):.1f}% "
            f"| {'/'.join(f'{r:.0f}' for r in rates)} | {max(rates) - min(rates):.0f} "
            f"| {cost} | {ratio} | {self._mean('code_switch_rate')} "
            f"| {self._mean('pair_prob_mean')} | {'/'.join(map(str, fails))} |"
        )

    def _mean(self, key: str) -> str:
        vals = [d.get(key) for _, d in self.runs]
        return "-" if any(v is None for v in vals) else f"{np.mean(vals):.2f}"


def failure_stages(evals: Sequence[dict[str, Any]]) -> list[int]:
    """Failed rollouts by the reward stage (0-3) where they stopped, summed over eval JSON."""
    return [sum(d["failure_max_reward"].get(str(k), 0) for d in evals) for k in range(4)]


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f}"


def load_cells(root: Path) -> list[Cell]:
    """Every (dist, recipe, setting) under `root`, uniform first; a misnamed file is an error."""
    groups: dict[tuple[str, str, str], list[tuple[int, dict[str, Any]]]] = {}
    for f in sorted(root.glob("*/*.json")):
        m = NAME.match(f.name)
        if m is None:
            raise ValueError(f"{f}: not named <setting>-<dist>-s<train seed>.json")
        key = (m["dist"], f.parent.name, m["setting"])
        groups.setdefault(key, []).append((int(m["seed"]), json.loads(f.read_text())))
    if not groups:
        raise ValueError(f"{root}: no <recipe>/<setting>-<dist>-s<seed>.json files")
    order = sorted(groups, key=lambda k: (k[0] != "uniform", k))
    return [Cell(*k, tuple(sorted(groups[k], key=lambda r: r[0]))) for k in order]


def stability_table(root: Path) -> str:
    """The markdown table of every cell under `root`."""
    return "\n".join([HEADER, *(cell.row() for cell in load_cells(root))])


__all__ = ["Cell", "failure_stages", "load_cells", "stability_table"]
