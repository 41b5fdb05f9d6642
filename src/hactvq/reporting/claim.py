"""What a report's cells say about the paper's claim, task by task (Sec. V-B, Table I).

The paper claims that on demonstrations of mixed speed (its Unif. and Norm. columns) HACT-Vq
succeeds where ACT, which averages the speeds, fails, at the rates of its Table I. Two goals
are read off each task's cells here:

* **ahead of ACT**: HACT-Vq − ACT in success on a mixed-speed column, resolved by the paired
  comparison's interval that holds the training seeds (comparisons.py, paired.py);
* **at the paper's number**: HACT-Vq's success at or above the paper's HACT-Vq, or below it
  but with the paper's number inside our interval (the training-seed-aware one where there
  are two or more seeds, else Wilson's), or below it: resolved only by an interval that holds
  the training noise, else "over rollouts (1 training seed)" as for a paired difference.

Where a goal is missed, the section shows what the runs hold about why: the reward stage where
HACT-Vq's failures stopped, what the TO-Transformer's choice of (h, z) cost against the same
models run with its most probable pair (HACT-Vq − HACT-Vq w/o TO, paired), how often its (h, z)
changed between control steps and the mean probability p(h|s) p(z|s,h) of the pair it ran (eval
JSON), beside the same for w/o TO (which holds its most probable pair), how much its GC-ACT's
and its TO-Transformer's losses (validation, else training) still fell over the last quarter of
training (the learning curves: a loss still falling says the budget cut training short), and
whether ACT itself reaches the paper's ACT at constant speed (a baseline short of it there is
short of it for another reason than the speeds the paper's claim is about). Pure: eval JSON,
comparisons and curves in, markdown lines out.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hactvq.reporting.comparisons import Compared, reading
from hactvq.reporting.loading import by_variant
from hactvq.reporting.markdown import DISTS, TASKS, clustered_cell, pct, table
from hactvq.reporting.paired import ClusteredDifference
from hactvq.reporting.stability import failure_stages
from hactvq.task_labels import PAPER_DISTS, paper_success

MIXED = tuple(d for d in PAPER_DISTS if d != "const")  # the claim's columns: Unif., Norm.
OURS, BASELINE = "hact_vq", "act"
CODES = "hact_vq_argmax"  # the same models with the TO's most probable (h, z): w/o TO
LATE = 0.75  # "the last quarter" of a learning curve


@dataclass(frozen=True)
class Cell:
    """HACT-Vq on one dataset, against ACT and against the paper."""

    task: str
    dist: str
    ours: Mapping[str, Any]  # seed_means record of HACT-Vq
    act: Mapping[str, Any] | None  # of ACT
    vs_act: Compared | None  # HACT-Vq − ACT, paired
    evals: list[dict[str, Any]]  # HACT-Vq's eval JSON, one per training seed
    late_drop: float | None  # relative fall of GC-ACT's loss over the last quarter
    to_late_drop: float | None = None  # of the TO-Transformer's
    vs_codes: Compared | None = None  # HACT-Vq − HACT-Vq (w/o TO), paired: what TO's choice costs
    codes_evals: list[dict[str, Any]] = field(default_factory=list)  # w/o TO's eval JSON

    @property
    def ahead(self) -> str:
        c = None if self.vs_act is None else self.vs_act.c.clustered.get("success")
        return reading(c)

    @property
    def codes(self) -> ClusteredDifference | None:
        """HACT-Vq − HACT-Vq (w/o TO) in success, paired."""
        return None if self.vs_codes is None else self.vs_codes.c.clustered.get("success")

    @property
    def codes_reading(self) -> str:
        return reading(self.codes)

    @property
    def paper(self) -> int | None:
        return paper_success(self.task, self.dist, OURS)

    @property
    def against_paper(self) -> str:
        return against(self.ours, self.paper)

    def row(self) -> list[str]:
        x = self.vs_act
        success = None if x is None else x.c.clustered.get("success")
        matched = None if x is None else x.c.clustered.get("time_cost_matched")
        time = "-" if x is None or matched is None else clustered_cell(matched, 1 / x.fps, ".2f")
        n = "" if matched is None else f" ({matched.n_pairs})"
        codes_switch = f" ({_switch(self.codes_evals)})" if self.codes_evals else ""
        codes = self.codes
        return [
            DISTS.get(self.dist, self.dist),
            f"{pct(self.ours['success_rate'])} ×{len(self.ours['seed_rates'])}",
            "-" if self.paper is None else f"{self.paper}%",
            self.against_paper,
            "-" if self.act is None else pct(self.act["success_rate"]),
            "-" if success is None else clustered_cell(success, 100, ".0f") + f": {self.ahead}",
            f"{time}{n}" + ("" if matched is None else f": {reading(matched, faster=True)}"),
            "/".join(map(str, failure_stages(self.evals))),
            "-" if codes is None else clustered_cell(codes, 100, ".0f") + f": {self.codes_reading}",
            _switch(self.evals) + codes_switch,
            *("-" if d is None else f"{100 * d:.0f}%" for d in (self.late_drop, self.to_late_drop)),
        ]


HEADER = [
    "dist",
    "HACT-Vq ×seeds",
    "paper",
    "vs paper",
    "ACT",
    "HACT-Vq − ACT [pp] ⟨⟩",
    "Δ time, both solve [s] (n)",
    "HACT-Vq failures stop at stage 0/1/2/3",
    "HACT-Vq − w/o TO [pp] ⟨⟩",
    "(h, z) switch rate / pair prob (w/o TO's)",
    "GC-ACT loss fall, last quarter",
    "TO loss fall, last quarter",
]


BELOW, BELOW_ONE_SEED = "below, resolved", "below over rollouts (1 training seed)"


def against(r: Mapping[str, Any], paper: int | None) -> str:
    """A success rate against the paper's number: "at or above", "below (within our
    interval)", "below, resolved" or, where one training seed's Wilson interval is all there
    is, "below over rollouts (1 training seed)": resolved takes an interval that holds the
    training noise, as a paired difference does (comparisons.reading); "-" where the paper has
    no such cell."""
    if paper is None:
        return "-"
    if 100 * r["success_rate"] >= paper:
        return "at or above"
    seeds = r.get("success_ci95_seeds")
    if 100 * (seeds or r["success_ci95"])[1] >= paper:
        return "below (within our interval)"
    return BELOW if seeds else BELOW_ONE_SEED


def _switch(evals: list[dict[str, Any]]) -> str:
    """How often (h, z) changed per control step / the mean probability of the pair run."""
    return " / ".join(_mean(evals, k) for k in ("code_switch_rate", "pair_prob_mean"))


def _mean(evals: list[dict[str, Any]], key: str) -> str:
    vals = [e.get(key) for e in evals]
    known = [float(v) for v in vals if v is not None]
    return f"{np.mean(known):.2f}" if known and len(known) == len(vals) else "-"


def late_drop(curves_dir: Path | None, run: str, stage: str = "train_gcact") -> float | None:
    """How much a run's loss fell over the last quarter of its training at `stage` (the
    level: train_gcact or train_to), relative to the loss there (0.1: it fell 10%): its
    validation loss (`curves/<stage>/val/`), else the training loss of the older flat layout
    (`curves/<stage>/<run>.json`); None where no curve is on disk."""
    if curves_dir is None:
        return None
    level = curves_dir / stage
    for path, key in ((level / "val" / f"{run}.json", "val_loss"), (level / f"{run}.json", "")):
        if path.is_file():
            points = json.loads(path.read_text())
            key = key or ("val_loss" if any("val_loss" in p for p in points) else "train_loss")
            return _fall([p for p in points if key in p], key)
    return None


def _fall(points: list[dict[str, float]], key: str) -> float | None:
    steps = np.asarray([p["step"] for p in points], float)  # (n_points,)
    loss = np.asarray([p[key] for p in points], float)  # (n_points,)
    if len(loss) < 2:
        return None
    at = loss[int(np.searchsorted(steps, LATE * steps[-1]))]
    return float((at - loss[-1]) / at) if at > 0 else None


def _mean_drop(curves_dir: Path | None, runs: list[str], stage: str) -> float | None:
    known = [d for d in (late_drop(curves_dir, run, stage) for run in runs) if d is not None]
    return float(np.mean(known)) if known else None


def claim_cells(
    means: list[dict[str, Any]],
    compared: list[Compared],
    evals: list[dict[str, Any]],
    curves_dir: Path | None = None,
) -> list[Cell]:
    """HACT-Vq's cells, each with ACT and their paired comparison, in Table I's order."""
    mean = {(r["task"], r["dist"], r["model"]): r for r in means}
    pair = {(x.task, x.dist, x.b): x for x in compared if x.a == OURS}
    groups = by_variant(evals)
    out = []
    for task, dist, model in mean:
        if model != OURS:
            continue
        runs = groups[(task, dist, OURS)]
        names = [f"{task}-{dist}-{OURS}-s{r.get('train_seed', 0)}" for r in runs]
        gcact, to = (_mean_drop(curves_dir, names, stage) for stage in ("train_gcact", "train_to"))
        out.append(
            Cell(
                task,
                dist,
                mean[(task, dist, OURS)],
                mean.get((task, dist, BASELINE)),
                pair.get((task, dist, BASELINE)),
                runs,
                gcact,
                to,
                pair.get((task, dist, CODES)),
                groups.get((task, dist, CODES), []),
            )
        )
    order = {t: i for i, t in enumerate(TASKS)}, {d: i for i, d in enumerate(DISTS)}
    return sorted(out, key=lambda c: (order[0].get(c.task, 99), order[1].get(c.dist, 99), c.task))


def verdict(cells: list[Cell]) -> str:
    """One task's reading of the claim from its cells, a sentence."""
    mixed = [c for c in cells if c.dist in MIXED]
    if not mixed:
        return "The claim cannot be read yet: no mixed-speed column has run"
    ahead = [c for c in mixed if c.ahead == "ahead"]
    behind = [c for c in mixed if c.ahead == "behind"]  # resolved (two or more seeds)
    names = lambda cs: ", ".join(DISTS[c.dist] for c in cs)  # noqa: E731
    if behind:
        words = f"The runs go against the claim: HACT-Vq behind ACT, resolved, on {names(behind)}"
    elif len(ahead) == len(mixed):
        words = f"The claim holds: HACT-Vq ahead of ACT, resolved, on {names(ahead)}"
    elif ahead:
        rest = [c for c in mixed if c not in ahead]
        words = (
            f"The claim holds in part: HACT-Vq ahead of ACT, resolved, on {names(ahead)}; "
            f"not resolved on {names(rest)}"
        )
    else:
        words = "The claim is not shown: no mixed-speed column resolves HACT-Vq ahead of ACT"
    absent = [d for d in MIXED if d not in {c.dist for c in mixed}]
    if absent:
        words += f" ({', '.join(DISTS[d] for d in absent)} not run yet)"
    at = [c for c in cells if c.paper is not None and c.against_paper == "at or above"]
    paper = [c for c in cells if c.paper is not None]
    words += f"; HACT-Vq at or above the paper's number on {len(at)} of {len(paper)} columns"
    act = next((c.act for c in cells if c.dist == "const" and c.act is not None), None)
    if act is not None:
        paper_act = paper_success(cells[0].task, "const", BASELINE)
        below = against(act, paper_act)
        if below in (BELOW, BELOW_ONE_SEED):
            how = "resolved" if below == BELOW else "on one training seed's rollouts"
            words += (
                f" (ACT at constant speed, {pct(act['success_rate'])}, is below the paper's "
                f"{paper_act}%, {how}: the baseline itself falls short at this budget)"
            )
    costly = [c for c in cells if c.codes_reading == "behind"]  # resolved (two or more seeds)
    if costly:
        words += (
            f"; the TO's choice of (h, z) costs success against its most probable pair, "
            f"resolved, on {names(costly)}"
        )
    return words


def claim_section(cells: list[Cell]) -> list[str]:
    lines = [
        "## The paper's claim, task by task",
        "",
        "The paper's claim (Sec. V-B, Table I): on demonstrations of mixed speed (Unif., "
        "Norm.) HACT-Vq succeeds where ACT fails. Per task: HACT-Vq's success (×: training "
        "seeds) against the paper's HACT-Vq (\"within our interval\": the paper's number lies "
        "inside our 95% interval, the training-seed-aware one with two or more seeds); ACT; "
        "HACT-Vq − ACT on the same rollouts with the interval that holds the training noise "
        "(resolved only with two or more training seeds; Paired comparisons); the time "
        "difference on the rollouts both solve; and, for why a cell falls short, where "
        "HACT-Vq's failures stopped, what the TO's choice of (h, z) cost against the same models "
        "run with its most probable pair (HACT-Vq − w/o TO, paired), how often its (h, z) "
        "changed per control step and the "
        "probability of the pair it ran (in brackets: the same for w/o TO, which holds its most "
        "probable pair), and how much its GC-ACT's and its TO-Transformer's "
        "losses (validation, else training, where only that was recorded) still fell over the "
        "last quarter of training "
        "(large: the budget cut learning short). "
        "Generated by reporting/claim.py from the cells below, whatever they say.",
        "",
    ]
    if not cells:
        return [*lines, "No HACT-Vq cell evaluated yet.", ""]
    for task in dict.fromkeys(c.task for c in cells):
        mine = [c for c in cells if c.task == task]
        lines += [
            f"### {TASKS.get(task, task)} (`{task}`)",
            "",
            f"**{verdict(mine).removesuffix('.')}.**",  # "... on Unif." ends in one stop
            "",
            *table(HEADER, [c.row() for c in mine]),
            "",
        ]
    return lines
