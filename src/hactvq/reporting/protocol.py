"""What a report's numbers stand on: their rollout seeds, the settings chosen on those seeds,
and the departures from the paper's method that were active for them.

A number that a setting was chosen on is not a test of that setting (issue 26), so every
report names its rollout seeds' range (config.Params.seed_ranges: tuning or report seeds)
and lists the settings chosen there (`CHOICES`, the project's record of where each was
chosen). `PAPER_RULES` are the rules the paper states; `departures` lists those a params
file breaks. A variant that runs a rule the paper's way whatever the params say (HACT-Vq
(paper's rule): the selection rule) is named beside that rule's departure, which does not hold
for its rows. All read the raw params dict, so the report of a study whose params.yaml
predates a field (a committed study) still says them.
Pure: dicts in, markdown lines out.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

MISSING = object()


@dataclass(frozen=True)
class Choice:
    """Settings whose values were chosen by looking at rollouts on `seeds` (`source`)."""

    keys: tuple[str, ...]  # dotted params keys; "models.*" expands over the sweep's models
    seeds: range
    source: str


# The stability study (issue 10) chose these on the pipeline's seeds of the time, which are
# the tuning seeds now (evaluate.tuning_seed).
STABILITY_SEEDS = range(100_000, 100_050)
# The selection study (issue 29) chose the rule on the tuning seeds.
SELECTION_SEEDS = range(100_000, 100_050)
CHOICES = (
    Choice(
        ("evaluate.selection", "evaluate.risk_weight"),
        SELECTION_SEEDS,
        "studies/selection/README.md",
    ),
    Choice(("evaluate.min_pair_prob",), STABILITY_SEEDS, "reports/stability/README.md"),
    Choice(("models.*.vq.revive_until",), STABILITY_SEEDS, "reports/stability/README.md"),
    Choice(
        ("train_gcact.sampling", "train_to.sampling"),
        STABILITY_SEEDS,
        "reports/stability/README.md",
    ),
)


@dataclass(frozen=True)
class Rule:
    """A setting the paper fixes: its value there and where the paper says so."""

    key: str  # dotted; "models.*" expands over the sweep's models that have the key
    paper: Any
    where: str
    image_only: bool = False  # a rule of the image input: void with state observations
    # (dotted key, value): the rule holds only where that key has that value (or is absent)
    only_if: tuple[str, Any] | None = None
    # the variants that keep this rule whatever the params say, and the experiment lists that
    # ask for them: the departure is not theirs
    kept_by: tuple[str, ...] = ()


# HACT-Vq (paper's rule) (registry: paper_rule) replaces the evaluate settings' selection rule
# with the paper's; experiment.paper_rule_models (and more_seeds') ask for it.
PAPER_RULE_VARIANT = "HACT-Vq (paper's rule)"
PAPER_RULE_LISTS = ("experiment.paper_rule_models", "experiment.more_seeds.paper_rule_models")


PAPER_RULES = (
    Rule("sim.obs_type", "image", "Sec. V-A: GC-ACT sees images and joint positions, TO images"),
    Rule(
        "high.image_encoder",
        "own",
        "Sec. V-A: TO's input is the images s_t = (I_t)",
        image_only=True,
    ),
    Rule(
        "evaluate.selection",
        "floor",
        "Sec. IV-B: the sample of minimum expected time cost",
        kept_by=PAPER_RULE_LISTS,
    ),
    Rule(
        "evaluate.min_pair_prob",
        0,
        "Sec. IV-B: the sample of minimum expected time cost",
        only_if=("evaluate.selection", "floor"),
        kept_by=PAPER_RULE_LISTS,
    ),
    Rule("models.*.vq.commitment_weight", 1, "eq. 3-5: both VQ terms weighted 1"),
    Rule("models.*.vq.revive_dead_codes", False, "eq. 2-3: a plain VQ-VAE, no code revival"),
    Rule("generate_demos.n_episodes.transfer_cube", 100, "Sec. V-B: 100 demonstrations"),
    Rule("generate_demos.n_episodes.insertion", 100, "Sec. V-B: 100 demonstrations"),
    Rule("generate_demos.n_episodes.cube_stack", 300, "Sec. V-B: 300 demonstrations"),
    Rule("generate_demos.n_episodes.cube_drop", 300, "Sec. V-B: 300 demonstrations"),
)


@dataclass(frozen=True)
class Departure:
    key: str
    value: Any
    rule: Rule


def lookup(raw: Mapping[str, Any], dotted: str) -> Any:
    """The value at a dotted key of a nested dict, or MISSING."""
    node: Any = raw
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            return MISSING
        node = node[part]
    return node


def expand(raw: Mapping[str, Any], key: str) -> list[str]:
    """`key` with "models.*" replaced by each model of the sweep that has the rest of it."""
    if not key.startswith("models.*."):
        return [key]
    rest = key.removeprefix("models.*.")
    models = lookup(raw, "experiment.models")
    names = models if isinstance(models, list) else list(raw.get("models", {}))
    return [f"models.{m}.{rest}" for m in names if lookup(raw, f"models.{m}.{rest}") is not MISSING]


def _task_of(key: str) -> str | None:
    return key.rsplit(".", 1)[1] if key.startswith("generate_demos.n_episodes.") else None


def departures(raw: Mapping[str, Any]) -> list[Departure]:
    """The paper's rules that `raw` (a params dict) breaks, for the tasks and models of its
    sweep; an image rule only with image observations."""
    tasks = lookup(raw, "experiment.tasks")
    image = lookup(raw, "sim.obs_type") == "image"
    out = []
    for rule in PAPER_RULES:
        if rule.image_only and not image:
            continue
        if rule.only_if is not None and lookup(raw, rule.only_if[0]) not in (
            MISSING,
            rule.only_if[1],
        ):
            continue
        for key in expand(raw, rule.key):
            task, value = _task_of(key), lookup(raw, key)
            if task is not None and isinstance(tasks, list) and task not in tasks:
                continue
            if value is not MISSING and value != rule.paper:
                out.append(Departure(key, value, rule))
    return out


# ---------------------------------------------------------------- seeds


def seed_spans(seeds: Iterable[int]) -> str:
    """Sorted integers as runs: "100000-100049, 100060"."""
    spans: list[list[int]] = []
    for s in sorted(set(seeds)):
        if spans and s == spans[-1][1] + 1:
            spans[-1][1] = s
        else:
            spans.append([s, s])
    return ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b in spans)


def seed_range_name(raw: Mapping[str, Any], seeds: Sequence[int]) -> str:
    """What `seeds` are among `raw`'s named ranges (config.Params.seed_ranges)."""
    first, tuning = lookup(raw, "evaluate.seed"), lookup(raw, "evaluate.tuning_seed")
    n = lookup(raw, "evaluate.episodes")

    def within(start: Any) -> bool:
        return (
            isinstance(start, int)
            and isinstance(n, int)
            and all(start <= s < start + n for s in seeds)
        )

    if tuning is MISSING:
        return (
            "`evaluate.seed` of a params file written before the seed ranges were named (issue 26)"
        )
    if within(tuning):
        return "the **tuning seeds** (`evaluate.tuning_seed`), where settings are chosen"
    if within(first):
        return "the **report seeds** (`evaluate.seed`), on which no setting is chosen"
    return "seeds outside the named ranges"


def chosen_on(raw: Mapping[str, Any], seeds: Sequence[int]) -> list[tuple[str, Any, Choice]]:
    """(key, its value in `raw`, the choice) of every setting chosen on some of `seeds`."""
    used = set(seeds)
    return [
        (key, lookup(raw, key), c)
        for c in CHOICES
        if used & set(c.seeds)
        for k in c.keys
        for key in expand(raw, k)
        if lookup(raw, key) is not MISSING
    ]


def kept_by(raw: Mapping[str, Any], rule: Rule) -> bool:
    """Whether `raw`'s sweep evaluates a variant that keeps `rule` the paper's way (a
    non-empty `rule.kept_by` list; absent in a params file that predates it)."""
    return any(isinstance(v := lookup(raw, k), list) and v for k in rule.kept_by)


def _shown(value: Any) -> str:
    return (
        "null" if value is None else str(value).lower() if isinstance(value, bool) else str(value)
    )


def protocol_lines(raw: Mapping[str, Any] | None, seeds: Sequence[int]) -> list[str]:
    """The report's "What these numbers stand on" section: seeds, choices, departures."""
    lines = ["## What these numbers stand on", ""]
    if not seeds:
        return [*lines, "No eval JSON yet.", ""]
    if raw is None:
        return [*lines, f"Rollout seeds {seed_spans(seeds)}; the params are unknown.", ""]
    lines.append(
        f"**Rollout seeds** {seed_spans(seeds)} (every variant and training seed on "
        f"the same ones): {seed_range_name(raw, seeds)}."
    )
    chosen = chosen_on(raw, seeds)
    if chosen:
        sources = sorted({c.source for _, _, c in chosen})
        items = ", ".join(f"`{k}: {_shown(v)}`" for k, v, _ in chosen)
        lines.append(
            f"Chosen on these seeds ({', '.join(sources)}): {items}. These numbers "
            "are not a test of those choices."
        )
    else:
        lines.append("No setting was chosen on these seeds.")
    found = departures(raw)
    kept = [d for d in found if kept_by(raw, d.rule)]
    but = ", except where a row names a variant that keeps the paper's rule" if kept else ""
    lines += [
        "",
        f"**Departures from the paper** active for every number below{but} (the rules "
        "the paper states; where it is silent, this repository's choices are not "
        "departures, docs/DESIGN.md):",
        "",
    ]
    if not found:
        return [*lines, "None.", ""]
    rows = [
        f"| `{d.key}` | {_shown(d.value)} | {_shown(d.rule.paper)} | {d.rule.where}"
        + (f"; not for {PAPER_RULE_VARIANT}, which runs the paper's rule |" if d in kept else " |")
        for d in found
    ]
    return [
        *lines,
        "| setting | here | paper | where the paper says it |",
        "|---|---|---|---|",
        *rows,
        "",
    ]
