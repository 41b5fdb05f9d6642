"""The report's tables of numbers: Table I (success rates beside the paper's), codebook usage,
every evaluation's details and the stages' wall times (the runtime records)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hactvq.reporting.loading import codebook_stats, horizon_mean
from hactvq.reporting.markdown import (
    DISTS,
    ON_REQUEST,
    TASKS,
    VARIANTS,
    eval_name,
    num,
    paper_cell,
    paper_column,
    pct,
    seconds,
    success_cell,
    table,
)
from hactvq.reporting.metrics import code_perplexity


def table_one(evals: list[dict[str, Any]]) -> list[str]:
    by_cell = {(r["task"], r["dist"], r["model"]): r for r in evals}
    tasks = list(TASKS) + sorted({r["task"] for r in evals} - set(TASKS))
    dists = list(DISTS) + sorted({r["dist"] for r in evals} - set(DISTS))
    present = {r["model"] for r in evals}
    shown = [v for v in VARIANTS if v not in ON_REQUEST or v in present]
    variants = shown + sorted(present - set(VARIANTS))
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
        *_paper_rule_note(present & ON_REQUEST),
    ]
    for task in tasks:
        header: list[str] = ["model"]
        for d in dists:
            header += [DISTS.get(d) or str(d)] + ["paper"] * paper_column(task, d)
        rows: list[list[str]] = []
        for v in variants:
            row = [VARIANTS.get(v) or str(v)]
            for d in dists:
                row += [success_cell(by_cell.get((task, d, v))), *paper_cell(task, d, v)]
            rows.append(row)
        lines += [f"### {TASKS.get(task, task)} (`{task}`)", "", *table(header, rows), ""]
    return lines


def _paper_rule_note(variants: set[str]) -> list[str]:
    """What a paper-rule row is, where the table has one."""
    if not variants:
        return []
    names = ", ".join(f"{VARIANTS[v]} (`{v}`)" for v in VARIANTS if v in variants)
    return [
        f"{names}: the same trained models as the row above it, their TO-Transformer keeping "
        "the least expected time among all its sampled (h, z) pairs, the paper's rule (Sec. "
        "IV-B: `evaluate.selection: floor`, `evaluate.min_pair_prob: 0`), in place of "
        '`evaluate.selection`\'s; every other setting as for the other rows. Its "paper" '
        "column is the paper's HACT-Vq, which ran that rule.",
        "",
    ]


def codebook_usage(evals: list[dict[str, Any]], metrics: list[dict[str, Any]]) -> list[str]:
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
        rows.append(
            [
                str(rec.get("stage", Path(rec["_path"]).stem)),
                num(stats.get("subgoal_perplexity")),
                num(stats.get("subgoal_dead_fraction"), "{:.1%}"),
                num(stats.get("style_perplexity")),
                num(stats.get("style_dead_fraction"), "{:.1%}"),
            ]
        )
    header = ["run", "subgoal perplexity", "subgoal dead", "style perplexity", "style dead"]
    lines += table(header, rows) if rows else ["No codebook statistics in the metrics yet."]
    lines += ["", "Codes chosen during the rollouts (per control step):", ""]
    rows = []
    for r in evals:
        usage = r.get("code_usage") or {}
        if not usage:
            continue
        cells = [eval_name(r)]
        for key in ("h", "z"):
            hist = usage.get(key)
            used = sum(v > 0 for v in hist.values()) if hist else 0
            cells.append(f"{code_perplexity(hist):.2f} ({used})" if hist else "-")
        rows.append(cells)
    header = ["eval", "h perplexity (codes used)", "z perplexity (codes used)"]
    lines += table(header, rows) if rows else ["No rollout recorded codes yet."]
    return [*lines, ""]


def eval_details(evals: list[dict[str, Any]], runtime: list[dict[str, Any]]) -> list[str]:
    lines = ["## Evaluation details", ""]
    if not evals:
        return [*lines, "No eval JSON files yet.", ""]
    latency = {
        (r.get("task"), r.get("dist"), r.get("variant"), r.get("train_seed")): r.get(
            "latency_ms_mean"
        )
        for r in runtime
        if "latency_ms_mean" in r
    }
    rows = []
    for r in sorted(
        evals, key=lambda r: (r["task"], r["dist"], r["model"], r.get("train_seed", 0))
    ):
        fps = float(r.get("fps", 50.0))
        stages = " / ".join(pct(r["stage_reached"][s]) for s in sorted(r["stage_reached"], key=int))
        rows.append(
            [
                eval_name(r),
                str(r["episodes"]),
                success_cell(r),
                num(seconds(r["time_cost_mean"], fps)),
                num(seconds(r["time_cost_median"], fps)),
                num(seconds(horizon_mean(r), fps)),
                stages,
                num(latency.get((r["task"], r["dist"], r["model"], r.get("train_seed"))), "{:.1f}"),
            ]
        )
    header = [
        "eval",
        "episodes",
        "success",
        "time cost mean [s]",
        "median [s]",
        "mean, fail = horizon [s]",
        "stage 1/2/3/4 reached",
        "latency [ms]",
    ]
    return [*lines, *table(header, rows), ""]


def wall_times(records: list[dict[str, Any]]) -> list[str]:
    lines = ["## Stage wall times", ""]
    rows = sorted(
        (str(r["stage"]), float(r["wall_s"]))
        for r in records
        if "stage" in r and isinstance(r.get("wall_s"), int | float)
    )
    if not rows:
        return [*lines, "No stage runtime records yet.", ""]
    body = [[s, f"{w:.1f}"] for s, w in rows]
    body.append(["**sum**", f"**{sum(w for _, w in rows):.1f}**"])
    return [*lines, *table(["stage", "wall [s]"], body), ""]
