"""The report's paired comparisons: two variants of a dataset compared rollout by rollout
(paired.compare_variants), as a table of differences with intervals and their reading."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hactvq.reporting.loading import by_variant
from hactvq.reporting.markdown import (
    ON_REQUEST,
    VARIANTS,
    clustered_cell,
    interval,
    signed,
    table,
)
from hactvq.reporting.paired import (
    Bootstrap,
    ClusteredDifference,
    PairedComparison,
    compare_variants,
)

# (A, B): A - B is reported. HACT-Vq (default rule) against HACT-Vq (paper's rule): the same
# trained models, two selection rules.
PAIRS = (("hact_vq", "hact_vq_argmax"), ("hact_vq", "act"), ("hact_vq", "hact_vq_paper"))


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
    """Every `PAIRS` comparison the eval JSON allow, and the pairs missing one variant (not
    one that is evaluated only on request, `ON_REQUEST`, and that no dataset here has)."""
    groups = by_variant(evals)
    present = {v for _, _, v in groups}
    pairs = [(a, b) for a, b in PAIRS if not {a, b} & (ON_REQUEST - present)]
    out, missing = [], []
    for task, dist in sorted({(t, d) for t, d, _ in groups}):
        for a, b in pairs:
            ea, eb = groups.get((task, dist, a)), groups.get((task, dist, b))
            if ea and eb:
                out.append(
                    Compared(
                        task,
                        dist,
                        a,
                        b,
                        compare_variants(ea, eb, bootstrap),
                        float(ea[0].get("fps", 50.0)),
                    )
                )
            elif ea or eb:
                missing.append(f"{task}-{dist}: {VARIANTS.get(b if ea else a)} not run")
    return out, missing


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
        clustered_cell(cl.get("success"), 100, ".1f"),
        "-" if test is None else f"{test.p:.2g} ({test.a_only}/{test.b_only})",
        "-"
        if only is None
        else signed(only.mean, 100, ".1f") + interval(only.ci95, 100, ".1f", "[]"),
    ]
    if strict:
        row.append(clustered_cell(cl.get("strict_success"), 100, ".1f"))
    pairs = "" if matched is None else f" ({matched.n_pairs})"
    return [
        *row,
        clustered_cell(matched, 1 / x.fps, ".2f") + pairs,
        clustered_cell(cl.get("time_cost_horizon"), 1 / x.fps, ".2f"),
        f"{reading(cl.get('success'))}; {reading(matched, faster=True)}",
    ]


def paired_section(compared: list[Compared], missing: list[str], bootstrap: Bootstrap) -> list[str]:
    lines = [
        "## Paired comparisons",
        "",
        "Every variant of a dataset is rolled out on the same seeds, so two variants can be "
        "compared rollout by rollout: A's and B's outcome on the same rollout seed under the "
        'same training seed ("training × rollout seeds": how many of each both have). Each '
        "difference A − B is the mean over these matched rollouts with, in angle brackets ⟨⟩, "
        "a 95% interval that holds the training noise: a bootstrap that draws training seeds, "
        f"then each drawn seed's rollouts ({bootstrap.n_resamples} resamples, seed "
        f"{bootstrap.seed}; reporting/paired.py). A difference is **resolved** only when that "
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
    header = (
        [
            "dataset",
            "A − B",
            "training × rollout seeds",
            "Δ success [pp]",
            "McNemar p (A only / B only)",
            "Δ success, rollout seeds only [pp]",
        ]
        + ["Δ strict success [pp]"] * strict
        + ["Δ time, both succeed [s]", "Δ time, fail = horizon [s]", "reading"]
    )
    return [*lines, *table(header, rows), "", *note]
