"""`hactvq selection run|table`: the selection rules of time optimisation on the same trained
models, over the fast operators' share (issue 29; the rules are models/selection.py).

The `selection` study's preset (conf/selection.yaml) trains ACT and HACT-Vq per speed
distribution and training seed, in the study's worktree (.studies/selection, `hactvq study`'s
machinery). `run` rolls every `SETTINGS` entry out on the **tuning seeds**
(`evaluate.tuning_seed`, `hactvq eval`'s default: rules are chosen here, never on the report
seeds) from those models, one `hactvq eval -o` process per (setting, dist, training seed), and
writes `studies/selection/tuning/<setting>-<dist>-s<seed>.json`; a file that exists is not
rerun, so the command resumes. The evaluations read `studies/selection/params.yaml`: the preset
composed at the commit that runs them (its `evaluate` section is the rules'; the training
params are the worktree's, which `sweep.json` names with its commit).

`table` writes `studies/selection/README.md` from those files alone: per (dist, setting)
the success over training seeds, strict success, time over the fastest 10% of demonstrations,
and matched comparisons against ACT and against HACT-Vq's argmax codes (reporting/paired.py:
rollouts matched by training and rollout seed, intervals that hold the training noise; time on
the rollouts both solve).
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from hactvq.config import Params, compose_profile, dump_params, load_params, validate
from hactvq.io import write_json
from hactvq.reporting.markdown import clustered_cell, table
from hactvq.reporting.paired import Bootstrap, ClusteredDifference, compare_variants
from hactvq.reporting.stability import NAME, failure_stages
from hactvq.study import Study, prepare, repo_root, reproduce
from hactvq.worktree import git, machine, stage_env

STUDY = "selection"
SeedRange = Literal["tuning", "report"]  # where a rule is chosen; where the chosen one is shown


@dataclass(frozen=True)
class Setting:
    """One evaluated policy: a variant of the trained models and its `evaluate.*` overrides."""

    variant: str
    overrides: tuple[str, ...] = ()
    model: str = "hact_vq"

    def describe(self) -> str:
        return self.variant + "".join(f" `{o}`" for o in self.overrides)


def _rule(kind: str, **values: float) -> tuple[str, ...]:
    return (f"evaluate.selection={kind}", *(f"evaluate.{k}={v}" for k, v in values.items()))


# The grid, in the table's order; `act` and `argmax` are the references of the comparisons.
SETTINGS: dict[str, Setting] = {
    "act": Setting("act", model="act"),
    "argmax": Setting("hact_vq_argmax"),
    "paper": Setting("hact_vq", _rule("floor", min_pair_prob=0.0)),
    "floor20": Setting("hact_vq", _rule("floor", min_pair_prob=0.2)),
    "floor10": Setting("hact_vq", _rule("floor", min_pair_prob=0.1)),
    "rel50": Setting("hact_vq", _rule("relative", relative_floor=0.5)),
    "rel25": Setting("hact_vq", _rule("relative", relative_floor=0.25)),
    "risk10": Setting("hact_vq", _rule("risk", risk_weight=10.0)),
    "risk30": Setting("hact_vq", _rule("risk", risk_weight=30.0)),
}


@dataclass(frozen=True)
class Job:
    setting: str
    dist: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.setting}-{self.dist}-s{self.seed}"


@dataclass(frozen=True)
class Sweep:
    """The rules on the models of one study's worktree: `selection`'s own (its preset trains
    them), or another study's, evaluation only (e.g. `image`: the image study's cells)."""

    root: Path
    preset: str = STUDY

    @property
    def study(self) -> Study:
        return Study(self.preset, self.root)

    @property
    def out(self) -> Path:
        """studies/selection/, or studies/selection/<preset>/ for another study's models."""
        base = Study(STUDY, self.root).results
        return base if self.preset == STUDY else base / self.preset

    @property
    def params(self) -> Path:
        return self.out / "params.yaml"


def out_dir(root: Path) -> Path:
    return Sweep(root).out


def _eval_params(sweep: Sweep) -> Path:
    """<out>/params.yaml: the preset at this commit, what the evaluations read."""
    raw = compose_profile(sweep.preset, sweep.root / "conf")
    validate(raw, source=f"conf/{sweep.preset}.yaml")
    header = f"# Composed from conf/{sweep.preset}.yaml by `hactvq selection run`.\n"
    dump_params(raw, sweep.params, header)
    return sweep.params


def _check_settings(settings: Sequence[str]) -> None:
    unknown = [s for s in settings if s not in SETTINGS]
    if unknown:
        raise ValueError(f"--settings {unknown}: choose among {list(SETTINGS)}")


def jobs(
    sweep: Sweep, settings: Sequence[str], dists: Sequence[str] | None, seeds: SeedRange = "tuning"
) -> list[Job]:
    """Every (setting, dist, training seed) of the preset whose eval JSON on `seeds` is not
    written yet, dataset by dataset (the order the study trains them)."""
    p = load_params(sweep.params)
    _check_settings(settings)
    wanted = [d for d in (dists or p.experiment.dists)]
    stray = [d for d in wanted if d not in p.experiment.dists]
    if stray:
        raise ValueError(f"--dists {stray}: not in conf/{sweep.preset}.yaml's {p.experiment.dists}")
    folder = sweep.out / seeds
    return [
        Job(s, d, seed)
        for d in wanted
        for seed in p.experiment.train_seeds
        for s in settings
        if not (folder / f"{s}-{d}-s{seed}.json").is_file()
    ]


def _trained(ws: Path, task: str, job: Job) -> bool:
    model = SETTINGS[job.setting].model
    run = ws / "models" / f"{task}-{job.dist}-{model}-s{job.seed}"
    return (run / "gcact.safetensors").is_file() and (
        model == "act" or (run / "high.safetensors").is_file()
    )


def _command(job: Job, task: str, params: Path, out: Path, first: int | None = None) -> list[str]:
    """`hactvq eval` of one job, from rollout seed `first` (None: the tuning seeds)."""
    s = SETTINGS[job.setting]
    return [
        *(sys.executable, "-m", "hactvq.cli", "eval"),
        *("--params", str(params), "--task", task, "--dist", job.dist),
        *("--model", s.model, "--train-seed", str(job.seed), "--variant", s.variant),
        *(() if first is None else ("--seed", str(first))),
        *("-o", str(out), *s.overrides),
    ]


def train(sweep: Sweep, dataset: str) -> int:
    """`dvc repro` of one dataset's trainings (GC-ACT of every model, then TO) in the study's
    worktree at the current commit; the report seeds' evaluations are not run. dvc's status."""
    return reproduce(sweep.study, [f"train_gcact@{dataset}-*", f"train_to@{dataset}-*"])


def run_sweep(
    settings: Sequence[str] | None = None,
    dists: Sequence[str] | None = None,
    n_jobs: int = 1,
    root: Path | None = None,
    train_first: bool = True,
    seeds: SeedRange = "tuning",
    preset: str = STUDY,
) -> int:
    """Train (unless `train_first` is False: evaluate the worktree's models as they are) and
    evaluate what is missing on `seeds`, dataset by dataset; returns the number of failed
    evaluations. The report seeds are for the rule chosen on the tuning seeds (and its
    references), named in `settings`. `preset`: whose study's models (default this study's)."""
    sweep = Sweep(root or repo_root(), preset)
    _check_settings(settings or [])
    if seeds == "report" and not settings:
        raise ValueError("--seeds report: name the chosen rule and its references in --settings")
    ws = sweep.study.workspace
    if train_first:
        print(f"selection: commit {prepare(sweep.study)[:12]} in {ws}", flush=True)
    if not (ws / "params.yaml").is_file():
        raise ValueError(f"{ws}: no study worktree; run without --no-train first")
    p = load_params(_eval_params(sweep))
    task = p.experiment.tasks[0]
    failed = 0
    for dist in dists or p.experiment.dists:
        if train_first and train(sweep, f"{task}-{dist}") != 0:
            raise RuntimeError(f"selection: training {task}-{dist} failed")
        failed += _evaluate(sweep, p, list(settings or SETTINGS), [dist], n_jobs, seeds)
    return failed


def _evaluate(
    sweep: Sweep, p: Params, settings: list[str], dists: list[str], n_jobs: int, seeds: SeedRange
) -> int:
    ws, params = sweep.study.workspace, sweep.params
    task = p.experiment.tasks[0]
    first = p.evaluate.seed if seeds == "report" else None
    todo = jobs(sweep, settings, dists, seeds)
    ready = [j for j in todo if _trained(ws, task, j)]
    print(f"selection: {len(ready)} of {len(todo)} missing evaluations have models", flush=True)
    # the worktree's code, the commit sweep.json names (not the editable install's)
    env = stage_env(sweep.study.root, ws) | {"OMP_NUM_THREADS": "1"}
    folder = sweep.out / seeds
    folder.mkdir(parents=True, exist_ok=True)

    def one(job: Job) -> int:
        cmd = _command(job, task, params, folder / f"{job.name}.json", first)
        done = subprocess.run(cmd, cwd=ws, env=env, capture_output=True, text=True)
        tail = (done.stdout + done.stderr).strip().splitlines()[-1:] or [""]
        print(f"{job.name}: rc {done.returncode} {tail[0]}", flush=True)
        return done.returncode

    with ThreadPoolExecutor(max_workers=n_jobs) as pool:
        failed = sum(rc != 0 for rc in pool.map(one, ready))
    _record(sweep, dists)
    return failed


def _record(sweep: Sweep, dists: Sequence[str]) -> None:
    """sweep.json: each dataset's models commit (the worktree's when `dists` were evaluated;
    the other datasets keep theirs, which may be older), the evaluations' machine, the count."""
    path = sweep.out / "sweep.json"
    before = json.loads(path.read_text()) if path.is_file() else {}
    commits = before.get("models_commit", {})
    commit = git(["rev-parse", "HEAD"], sweep.study.workspace).strip()
    n = {s: len(list((sweep.out / s).glob("*.json"))) for s in ("tuning", "report")}
    write_json(
        path,
        {
            "models_commit": {**commits, **dict.fromkeys(dists, commit)},
            "machine": machine(),
            "evaluations": n,
        },
    )


# ---------------------------------------------------------------- the table


def load(folder: Path) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """{(setting, dist): eval JSON by training seed} of a sweep's folder (tuning/ or report/),
    each checked to be on the folder's seeds."""
    out: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for f in sorted(folder.glob("*.json")):
        m = NAME.match(f.name)
        if m is None:
            raise ValueError(f"{f}: not named <setting>-<dist>-s<train seed>.json")
        ev = json.loads(f.read_text())
        if ev.get("seed_range") != folder.name:
            raise ValueError(
                f"{f}: rolled out on the {ev.get('seed_range')} seeds, not the {folder.name} seeds"
            )
        out.setdefault((m["setting"], m["dist"]), []).append(ev)
    for evs in out.values():
        evs.sort(key=lambda ev: ev["train_seed"])
    return out


HEADER = [
    "dist",
    "setting",
    "success (per seed)",
    "strict",
    "time / fastest 10%",
    "matched time vs ACT, steps (n)",
    "matched time vs argmax, steps (n)",
    "success vs argmax, points",
    "pair prob",
    "failures stop at 0/1/2/3",
    "goal",
]
RATIO_GOAL = 1.05  # issue 29: time at most 1.05x the fastest 10% of the demonstrations


@dataclass(frozen=True)
class Cell:
    """One setting on one dataset, over its training seeds, against the references."""

    dist: str
    setting: str
    evals: tuple[dict[str, Any], ...]  # by training seed
    vs_act_time: ClusteredDifference | None
    vs_argmax_time: ClusteredDifference | None
    vs_argmax_success: ClusteredDifference | None

    @property
    def success(self) -> float:
        return float(np.mean([ev["success_rate"] for ev in self.evals]))

    @property
    def ratio(self) -> float | None:
        """Mean time over the successes / the fastest 10% of the demonstrations."""
        costs = [ev["time_cost_mean"] for ev in self.evals if ev["time_cost_mean"] is not None]
        fastest = self.evals[0]["demo_duration_fastest10"]
        return float(np.mean(costs)) / fastest if costs else None

    def goals(self) -> tuple[bool, bool, bool]:
        """(success not below argmax codes' within the training-seed-aware interval, time at
        most 1.05x the fastest demonstrations, faster than ACT on matched rollouts, resolved)."""
        d = self.vs_argmax_success
        kept = self.setting == "argmax" or (d is not None and d.ci95 is not None and d.ci95[1] >= 0)
        fast = self.ratio is not None and self.ratio <= RATIO_GOAL
        t = self.vs_act_time
        return kept, fast, t is not None and t.resolved and t.mean < 0

    def row(self) -> list[str]:
        rates = [100 * ev["success_rate"] for ev in self.evals]
        strict = np.mean([100 * ev["strict_success_rate"] for ev in self.evals])
        probs = [p for ev in self.evals if (p := ev.get("pair_prob_mean")) is not None]
        fails = failure_stages(self.evals)
        return [
            self.dist,
            self.setting,
            f"{np.mean(rates):.1f}% ({'/'.join(f'{r:.0f}' for r in rates)})",
            f"{strict:.1f}%",
            "-" if self.ratio is None else f"{self.ratio:.2f}",
            _time_cell(self.vs_act_time),
            _time_cell(self.vs_argmax_time),
            clustered_cell(self.vs_argmax_success, 100, ".0f"),
            f"{np.mean(probs):.2f}" if len(probs) == len(self.evals) else "-",
            "/".join(map(str, fails)),
            "" if self.setting == "act" else " ".join("✓" if g else "✗" for g in self.goals()),
        ]


def _time_cell(d: ClusteredDifference | None) -> str:
    return "-" if d is None else f"{clustered_cell(d, 1, '.1f')} ({d.n_pairs})"


def cells(folder: Path, dists: Sequence[str], bs: Bootstrap) -> list[Cell]:
    """Every (dist, setting) of a sweep folder, compared with ACT and argmax codes."""
    found = load(folder)
    out = []
    for dist in dists:
        refs = {s: found.get((s, dist)) for s in ("act", "argmax")}
        out += [_cell(dist, s, found[(s, dist)], refs, bs) for s in SETTINGS if (s, dist) in found]
    return out


def _cell(
    dist: str,
    setting: str,
    evs: list[dict[str, Any]],
    refs: dict[str, list[dict[str, Any]] | None],
    bs: Bootstrap,
) -> Cell:
    vs = {
        ref: compare_variants(evs, other, bs).clustered
        for ref, other in refs.items()
        if other and ref != setting
    }
    act, argmax = vs.get("act", {}), vs.get("argmax", {})
    return Cell(
        dist,
        setting,
        tuple(evs),
        act.get("time_cost_matched"),
        argmax.get("time_cost_matched"),
        argmax.get("success"),
    )


SUMMARY_HEADER = [
    "setting",
    "success, mean over dists",
    "dists: success kept / <= 1.05x / faster than ACT / all three",
    "time / fastest 10%, mean",
]


def rule_score(mine: Sequence[Cell]) -> tuple[int, int, int, float, float]:
    """The criterion that chooses a rule on the tuning seeds, fixed before the sweep ran:
    the most datasets meeting all three goals, then the most keeping argmax codes' success,
    then the most resolved faster than ACT, then the higher mean success, then the lower
    mean time over the fastest demonstrations."""
    goals = np.array([c.goals() for c in mine])  # (dists, 3)
    ratios = [r for c in mine if (r := c.ratio) is not None]
    return (
        int(goals.all(axis=1).sum()),
        int(goals[:, 0].sum()),
        int(goals[:, 2].sum()),
        float(np.mean([c.success for c in mine])),
        -float(np.mean(ratios)) if ratios else -np.inf,
    )


def chosen_rule(found: Sequence[Cell]) -> str | None:
    """The TO setting `rule_score` ranks first among those run on every dataset (not the
    references act and argmax); None without any."""
    dists = {c.dist for c in found}
    by = {s: [c for c in found if c.setting == s] for s in SETTINGS if s not in ("act", "argmax")}
    whole = {s: mine for s, mine in by.items() if {c.dist for c in mine} == dists and mine}
    return max(whole, key=lambda s: rule_score(whole[s])) if whole else None


def _summary(found: list[Cell]) -> list[str]:
    """Each rule over the datasets: how often it meets each of the issue's goals."""
    rows = []
    for setting in SETTINGS:
        mine = [c for c in found if c.setting == setting]
        if not mine or setting == "act":
            continue
        goals = np.array([c.goals() for c in mine])  # (dists, 3)
        ratios = [r for c in mine if (r := c.ratio) is not None]
        counts = [*goals.sum(axis=0).tolist(), int(goals.all(axis=1).sum())]
        rows.append(
            [
                setting,
                f"{100 * np.mean([c.success for c in mine]):.1f}%",
                " / ".join(str(n) for n in counts) + f" of {len(mine)}",
                f"{np.mean(ratios):.2f}" if ratios else "-",
            ]
        )
    return table(SUMMARY_HEADER, rows)


def _section(folder: Path, dists: list[str], bs: Bootstrap) -> list[str]:
    found = cells(folder, dists, bs)
    return [
        *table(HEADER, [c.row() for c in found]),
        "",
        "Goal (issue 29), per row: success not below argmax codes' (the interval of the "
        "difference reaches 0 or above) / time at most 1.05x the fastest 10% of demonstrations "
        "/ faster than ACT on matched rollouts, resolved. Over the datasets:",
        "",
        *_summary(found),
        "",
        *_choice(found, folder.name),
    ]


def _choice(found: list[Cell], seeds: str) -> list[str]:
    rule = chosen_rule(found)
    if seeds != "tuning" or rule is None:
        return []
    return [
        f"**Chosen on these seeds: `{rule}`** ({SETTINGS[rule].describe()}), by the criterion "
        "fixed before the sweep (`selection_sweep.rule_score`): the most datasets meeting all "
        "three goals, then the most keeping argmax codes' success, then the most faster than "
        "ACT, then mean success, then mean time.",
        "",
    ]


@dataclass(frozen=True)
class _Read:
    """What the tables read of a sweep's params.yaml, read raw: a committed file stays
    readable when later code adds params."""

    dists: list[str]
    first: dict[str, int]  # the first rollout seed of "tuning" and of "report"
    bootstrap: Bootstrap
    obs_type: str  # the models' input: state or image

    @classmethod
    def of(cls, path: Path) -> _Read:
        raw = yaml.safe_load(path.read_text())
        ev, rep = raw["evaluate"], raw["report"]
        return cls(
            list(raw["experiment"]["dists"]),
            {"tuning": int(ev["tuning_seed"]), "report": int(ev["seed"])},
            Bootstrap(int(rep["bootstrap_resamples"]), int(rep["bootstrap_seed"]), "percentile"),
            str(raw["sim"]["obs_type"]),
        )


def chosen(root: Path | None = None, preset: str = STUDY) -> str | None:
    """The rule chosen on the tuning seeds of `preset`'s models (`chosen_rule`): the
    selection study's (studies/selection/tuning/) or another study's, e.g. `image`."""
    d = Sweep(root or repo_root(), preset).out
    return chosen_rule(_tuning_cells(d, _Read.of(d / "params.yaml")))


def _tuning_cells(d: Path, r: _Read, bs: Bootstrap | None = None, label: str = "") -> list[Cell]:
    """A sweep folder's tuning cells (bootstrap `bs`, else its params'), each dataset named
    `label`/dist when `label` is set."""
    if not (d / "tuning").is_dir():
        return []
    found = cells(d / "tuning", r.dists, bs or r.bootstrap)
    return [replace(c, dist=f"{label}/{c.dist}") if label else c for c in found]


def _across_inputs(d: Path, subs: list[Path], bs: Bootstrap) -> list[str]:
    """One rule for every input: the criterion over the tuning datasets of this study's
    models and of the other studies' (e.g. images), beside each one's own choice."""
    folders = {STUDY: d} | {sub.name: sub for sub in subs}
    reads = {k: _Read.of(f / "params.yaml") for k, f in folders.items()}
    own = {k: _tuning_cells(f, reads[k], bs, "" if f == d else k) for k, f in folders.items()}
    own = {k: v for k, v in own.items() if v}
    if len(own) < 2:
        return []
    each = ", ".join(
        f"`{k}`'s models ({reads[k].obs_type}) `{chosen_rule(v)}`" for k, v in own.items()
    )
    rule = chosen_rule([c for v in own.values() for c in v])
    return [
        "## One rule for every input",
        "",
        f"Chosen on each study's tuning seeds: {each}. By the same criterion over all "
        f"{sum(len({c.dist for c in v}) for v in own.values())} datasets at once: **`{rule}`**.",
        "",
    ]


def sweep_table(root: Path | None = None, bootstrap: Bootstrap | None = None) -> Path:
    """Write studies/selection/README.md from its tuning/ and report/ folders; its path."""
    root = root or repo_root()
    d = out_dir(root)
    bs = bootstrap or _Read.of(d / "params.yaml").bootstrap
    lines = [
        "# The selection study (issue 29): which sampled (h, z) time optimisation keeps",
        "",
        "Generated by `hactvq selection table` from the eval JSON of `hactvq selection run` in",
        "`tuning/` (the tuning seeds, where a rule is chosen) and `report/` (the report seeds,",
        "where the chosen rule is shown); how they were produced: src/hactvq/selection_sweep.py,",
        "and `sweep.json` for each dataset's models commit and the machine. Time is in control",
        "steps; ⟨low, high⟩ is the 95% interval that holds the training seeds' noise",
        "(reporting/paired.py); a matched time is over the rollouts both policies solve.",
        "",
        "Produced by `hactvq selection run --jobs 2` (train, then every setting on the tuning",
        "seeds), `hactvq selection run --no-train --seeds report --settings act argmax <chosen>`",
        "(the report seeds), and the same with `--preset <name>` for another study's models",
        "(trained in that study's worktree, e.g. `image`).",
        "",
        "Settings: " + "; ".join(f"`{k}`: {v.describe()}" for k, v in SETTINGS.items()) + ".",
        "",
    ]
    subs = sorted(x for x in d.iterdir() if (x / "params.yaml").is_file())
    for sub in [d, *subs]:
        lines += _sweep_sections(sub, bs, d)
    lines += _across_inputs(d, subs, bs)
    out = d / "README.md"
    out.write_text("\n".join(lines))
    return out


def _sweep_sections(d: Path, bs: Bootstrap, base: Path) -> list[str]:
    """The tables of one sweep folder (studies/selection/ or a study's subfolder)."""
    r = _Read.of(d / "params.yaml")
    what = "" if d == base else f", the `{d.name}` study's models (conf/{d.name}.yaml)"
    lines = []
    for seeds, title in (("tuning", "Tuning seeds"), ("report", "Report seeds")):
        if (d / seeds).is_dir():
            lines += [f"## {title} ({r.first[seeds]}..){what}", ""]
            lines += _section(d / seeds, r.dists, bs)
    return lines


__all__ = [
    "SETTINGS",
    "Setting",
    "Sweep",
    "chosen",
    "chosen_rule",
    "jobs",
    "load",
    "run_sweep",
    "sweep_table",
]
