"""Studies: a named preset `conf/NAME.yaml` run as a DVC pipeline of its own, its results
committed under `studies/NAME/`.

A study runs in a git worktree of the current commit at `.studies/NAME/` (ignored by git)
that shares this repository's DVC cache:

* the main workspace is never touched, so `dvc repro` of the committed params.yaml stays a
  no-op after a study has run, and `make repro` stays the quick profile;
* a study killed halfway resumes where it stopped: its finished outputs are still in the
  worktree, and DVC's run cache restores any stage that ran before with the same command,
  dependencies and params, here or in another study;
* the study runs the committed code, so `studies/NAME/study.json` can name the commit that
  produced its numbers.

A study that outlives its machine carries its committed cells over to the next one instead
of rerunning them (`carry_over`, `hactvq.carryover`), training by training, when the code and
params their stages read are unchanged.

`collect` copies what the study produced so far (params.yaml, dvc.lock and the small files
under `reports/`) into `studies/NAME/`, and writes a partial report when the pipeline's own
`report` stage has not run yet. Models and datasets stay in the DVC cache; `dvc checkout` in
the study's worktree (with its dvc.lock) brings them back.

A study can also run one job per dataset on submitit (Slurm, or its local executor), each in
a clone of its own that resumes from a shared DVC remote (`--executor submitit`,
`hactvq.executors`); the finished datasets are gathered into the worktree, so `collect` is the
same for both, and each dataset's record (`.studies/NAME/.jobs/`) names the machine it ran on.

Why not `dvc exp run --queue`: queued experiments run in temporary copies that are deleted
when they end or are killed (a 2-core study runs for hours and outlives a shell session), and
their results live in hidden git refs, not in plain files a reader can browse on GitHub.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from hactvq import carryover
from hactvq.config import (
    ConfigError,
    ExecutorConfig,
    Params,
    compose_profile,
    dump_params,
    load_params,
    validate,
)
from hactvq.io import write_json
from hactvq.paths import CODES_DIR, EVAL_DIR, REPORT_FIGURES, REPORT_MD, Paths
from hactvq.reporting.beside import Counterpart
from hactvq.reporting.budget import report_section
from hactvq.reporting.report import report_of, report_of_raw
from hactvq.worktree import checkout, git, machine, stage_env

WORKSPACES = Path(".studies")  # one git worktree per study (ignored)
RESULTS = Path("studies")  # what a study commits: studies/<name>/
# The small files of a study's workspace that its folder keeps (models and data stay in DVC).
KEPT = ("params.yaml", "dvc.lock", "reports")
JOB_RECORDS = ".jobs"  # in the worktree: a record per dataset that an executor's job ran
# A study whose report shows each cell beside another committed study's: {study: (the other,
# what it differs in)}. The image table is the state table's matrix on camera images.
COUNTERPARTS = {"image_table": ("table", "object poses in place of camera images")}


@dataclass(frozen=True)
class Study:
    """One study of the repository at `root`."""

    name: str
    root: Path

    @property
    def preset(self) -> Path:
        return self.root / "conf" / f"{self.name}.yaml"

    @property
    def workspace(self) -> Path:
        return self.root / WORKSPACES / self.name

    @property
    def results(self) -> Path:
        return self.root / RESULTS / self.name


def repo_root(start: Path | None = None) -> Path:
    out = git(["rev-parse", "--show-toplevel"], start or Path.cwd())
    return Path(out.strip())


# ---------------------------------------------------------------------------- the matrix


def expected_evals(p: Params) -> list[str]:
    """The eval JSON names (`<task>-<dist>-<variant>-s<seed>`) of every cell of `p`'s matrix,
    `experiment.more_seeds` included: what a finished study holds."""
    return [Paths(*e).eval_cell for e in p.experiment.evaluations()]


def datasets(p: Params) -> list[str]:
    """The matrix's datasets (`<task>-<dist>`) in the order a study runs them."""
    return [Paths(t, d).dataset for t in p.experiment.tasks for d in p.experiment.dists]


def dataset_evals(p: Params, dataset: str) -> list[str]:
    return [c for c in expected_evals(p) if carryover.owns(c, dataset)]


@dataclass(frozen=True)
class Training:
    """One model a dataset trains and every evaluation of it: the unit a study runs, commits
    and carries over. `name` is its stages' matrix item (`<dataset>-<model>-<seed>`), `run`
    the stem of its files (`<dataset>-<model>-s<seed>`), `cells` its eval JSON names."""

    dataset: str
    name: str
    run: str
    cells: tuple[str, ...]


def trainings(p: Params, dataset: str) -> list[Training]:
    """The trainings of `dataset`, seed by seed (every model of the first seed first), so that
    the cells a paired comparison needs land together."""
    by_run: dict[tuple[int, int, str], list[str]] = {}
    models = p.experiment.models
    for e in p.experiment.evaluations():
        if Paths(e.task, e.dist).dataset == dataset:
            key = (e.train_seed, models.index(e.model), e.model)
            by_run.setdefault(key, []).append(Paths(*e).eval_cell)
    return [
        Training(dataset, f"{dataset}-{model}-{seed}", f"{dataset}-{model}-s{seed}", tuple(cells))
        for (seed, _, model), cells in sorted(by_run.items())
    ]


def evaluated(lock: dict[str, dict[str, Any]]) -> set[str]:
    """The eval cells whose JSON a dvc.lock's stages wrote."""
    return {
        Path(out["path"]).stem
        for entry in lock.values()
        for out in entry.get("outs", [])
        if out["path"].startswith("reports/eval/")
    }


def progress(study: Study) -> dict[str, Any]:
    """{"done": n, "total": N, "missing": [...], "committed": [...]}: the evaluations the
    workspace holds, and those of the missing ones that `studies/<name>/` holds whole
    (`committed_cells`)."""
    p = load_params(study.workspace / "params.yaml")
    want = expected_evals(p)
    eval_dir = study.workspace / "reports" / "eval"
    missing = [c for c in want if not (eval_dir / f"{c}.json").is_file()]
    kept = committed_cells(study)
    return {
        "done": len(want) - len(missing),
        "total": len(want),
        "missing": missing,
        "committed": [c for c in missing if c in kept],
    }


def committed_cells(study: Study, lock: dict[str, dict[str, Any]] | None = None) -> set[str]:
    """The cells `studies/<name>/` holds whole: their eval JSON and the entries of its dvc.lock
    (or of `lock`, some of them) that wrote them. A fresh machine's worktree holds none of them
    until a run carries them over (`carry_over`, which also checks that their code still
    agrees)."""
    on_disk = {path.stem for path in (study.results / "reports" / "eval").glob("*.json")}
    if lock is None:
        lock = carryover.read_lock(study.results / "dvc.lock")
    return evaluated(lock) & on_disk


def done_stages(study: Study) -> set[str]:
    """The stages of the study's DAG that need not run: the worktree's dvc.lock entries whose
    outputs it holds and, of the committed dvc.lock, those of each training whose cells the
    worktree holds without having run them (carried over) or `studies/<name>/` holds whole (a
    fresh machine's next run carries them over, where their code still agrees), with their
    dataset's where all of its trainings are."""
    ws = study.workspace
    p = load_params(ws / "params.yaml")
    kept = carryover.read_lock(study.results / "dvc.lock")
    on_disk = {path.stem for path in (ws / "reports" / "eval").glob("*.json")}
    on_disk |= committed_cells(study, kept)
    done = _held(ws, carryover.read_lock(ws / "dvc.lock"))
    for dataset in datasets(p):
        todo = trainings(p, dataset)
        held = [t for t in todo if set(t.cells) <= on_disk]
        whole = len(held) == len(todo)
        names = {t.name for t in held} | ({None} if whole else set())
        done |= {
            n
            for n in carryover.dataset_stages(kept, dataset)
            if carryover.stage_training(n) in names
        }
    return done


# ---------------------------------------------------------------------------- steps


def prepare(study: Study) -> str:
    """Create or update the study's worktree at the current commit, point its DVC cache at the
    repository's, and compose its params.yaml from the preset. Returns the commit."""
    if not study.preset.is_file():
        known = sorted(p.stem for p in (study.root / "conf").glob("*.yaml"))
        raise ConfigError(f"no study preset {study.preset} (presets: {', '.join(known)})")
    commit = git(["rev-parse", "HEAD"], study.root).strip()
    checkout(study.workspace, commit, study.root)
    ws = study.workspace
    dvc = str(Path(sys.executable).parent / "dvc")
    cache = study.root / ".dvc" / "cache"
    subprocess.run(
        [dvc, "cache", "dir", "--local", str(cache)],
        cwd=ws,
        check=True,
        env=stage_env(study.root),
        capture_output=True,
    )
    raw = compose_profile(study.name, ws / "conf")
    validate(raw, source=str(study.preset))
    header = (
        f"# Composed from conf/{study.name}.yaml by `hactvq study run {study.name}` "
        f"(commit {commit[:12]}).\n"
    )
    dump_params(raw, ws / "params.yaml", header)
    return commit


def dataset_targets(dataset: str) -> list[str]:
    """`dvc repro --glob` targets of one dataset: every evaluation and code store of it (with
    what they need upstream). Run dataset after dataset, a study finishes whole datasets early,
    so that their cells can be committed while the rest still runs; a plain `dvc repro` would
    train every model first."""
    return [f"evaluate*@{dataset}-*", f"encode_codes*@{dataset}-*"]


def training_targets(training: Training) -> list[str]:
    """`dvc repro --glob` targets of one training: its evaluations and code store. A study run
    here goes training by training, so that a session that ends mid-dataset leaves whole
    trainings to commit and carry over."""
    return [f"evaluate*@{training.name}", f"encode_codes*@{training.name}"]


def carry_over(study: Study) -> dict[str, str]:
    """Copy into the worktree the committed files of every training that `studies/<name>/`
    holds whole (all its cells and the lock entries that wrote them), that the worktree did
    not run, and whose stages would give the same outputs today (`hactvq.carryover`).
    Returns {training name: the commit that ran it}."""
    ws, res = study.workspace, study.results
    p = load_params(ws / "params.yaml")
    params = yaml.safe_load((ws / "params.yaml").read_text())
    record = _record(res)
    here = carryover.read_lock(ws / "dvc.lock")
    _drop_stages(ws / "dvc.lock", set(here) - _held(ws, here))  # DVC reruns them anyway
    lock, here = carryover.read_lock(res / "dvc.lock"), carryover.read_lock(ws / "dvc.lock")
    out: dict[str, str] = {}
    for dataset in datasets(p):
        todo = trainings(p, dataset)
        for training in todo:
            commit = _carry_training(study, training, lock, here, record, params)
            if commit:
                out[training.name] = commit
        n = sum(t.name in out for t in todo)
        if n:
            if n == len(todo):
                _drop_stages(ws / "dvc.lock", {dataset})  # its demos' entries: none ran here
            print(
                f"study {study.name}: {dataset}: {n} of {len(todo)} trainings carried over "
                f"from {res}",
                file=sys.stderr,
            )
    return out


def _carry_training(
    study: Study,
    training: Training,
    lock: dict[str, dict[str, Any]],
    here: dict[str, dict[str, Any]],
    record: dict[str, Any],
    params: dict[str, Any],
) -> str | None:
    """Carry one committed training into the worktree; the commit that ran it, or None when
    it is not committed whole, ran here, or would come out otherwise today."""
    ws, res = study.workspace, study.results
    want = set(training.cells)
    stages = carryover.training_stages(lock, training.dataset, training.name)
    mine = carryover.training_stages(here, training.dataset, training.name)
    if _holds(ws, mine, want) or not want <= committed_cells(study, stages):
        return None  # ran here, or not committed whole
    commit = _origin(record, training)["commit"]
    reason = carryover.stale(study.root, commit, stages, params)
    if reason:
        print(f"study {study.name}: {training.name} reruns: {reason}", file=sys.stderr)
        return None
    stems = {training.run, *training.cells}
    carryover.carry(res / "reports", ws / "reports", training.dataset, stems)
    _drop_stages(ws / "dvc.lock", {training.name})  # a partial run here: the committed one's
    return commit


def _held(ws: Path, lock: dict[str, dict[str, Any]]) -> set[str]:
    """The stages of a dvc.lock whose outputs the worktree `ws` holds: a worktree recovered on
    a new machine keeps its dvc.lock, not its models and data."""
    return {n for n, e in lock.items() if all((ws / o["path"]).exists() for o in e.get("outs", []))}


def _holds(ws: Path, stages: dict[str, dict[str, Any]], want: set[str]) -> bool:
    """Whether the lock entries `stages` evaluated every cell of `want` and the worktree still
    holds what they wrote."""
    return want <= evaluated(stages) and _held(ws, stages) == set(stages)


def _ran_here(ws: Path, lock: dict[str, dict[str, Any]], dataset: str, want: set[str]) -> bool:
    """Whether the worktree ran every cell of `dataset` and still holds what its stages wrote.

    A worktree recovered on a new machine keeps its dvc.lock but not its models and datasets
    (ignored files, and the DVC cache is gone): DVC would rerun the whole dataset, so such a
    lock does not count and the committed cells are carried over instead."""
    return _holds(ws, carryover.dataset_stages(lock, dataset), want)


def _uncollected(study: Study, dataset: str) -> bool:
    """Whether the worktree holds eval JSON of `dataset` that `studies/<name>/` lacks or holds
    otherwise: a dataset up to date since the last `collect` needs no new copy (each copy
    redraws the partial report, minutes of t-SNE)."""
    here, there = study.workspace / "reports" / "eval", study.results / "reports" / "eval"
    for path in here.glob(f"{dataset}-*.json") if here.is_dir() else ():
        kept = there / path.name
        if not kept.is_file() or kept.read_bytes() != path.read_bytes():
            return True
    return False


def _record(results: Path) -> dict[str, Any]:
    path = results / "study.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def reproduce(
    study: Study,
    targets: list[str] | None = None,
    keep_going: bool = False,
    single_item: bool = False,
    tracking_uri: str | None = None,
) -> int:
    """`dvc repro` (of `targets`, glob patterns; with `single_item`, not their upstream
    stages) in the study's worktree; its exit status."""
    dvc = str(Path(sys.executable).parent / "dvc")
    cmd = [dvc, "repro", *(["--keep-going"] if keep_going else [])]
    cmd += ["--single-item"] if single_item else []
    if targets:
        cmd += ["--glob", *targets]
    env = stage_env(study.root, study.workspace)
    if tracking_uri:
        env["MLFLOW_TRACKING_URI"] = tracking_uri
    return subprocess.run(cmd, cwd=study.workspace, env=env).returncode


def collect(study: Study) -> dict[str, Any]:
    """Copy the study's small outputs into `studies/<name>/`, replacing the previous copy
    whole (a half-copied folder is never left behind), and write `study.json`. The lock
    entries of trainings carried over from an earlier copy are kept in its dvc.lock."""
    ws, dst = study.workspace, study.results
    state = progress(study)
    head = git(["rev-parse", "HEAD"], ws).strip()
    produced = _produced_by(study, head, state["missing"])
    tmp = dst.with_name(f".{dst.name}.tmp-collect")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name in KEPT:
        src = ws / name
        if src.is_dir():
            shutil.copytree(src, tmp / name)
        elif src.is_file():
            shutil.copy2(src, tmp / name)
    _keep_carried_lock(tmp / "dvc.lock", dst / "dvc.lock", produced.carried)
    by_stage = (ws / "reports" / "README.md").is_file() and not state["missing"]
    by_stage = by_stage and not produced.carried
    by_stage = by_stage and not _reported_beyond_the_stage(study)
    if not by_stage:
        _partial_report(study, tmp)
    record = {
        "study": study.name,
        "preset": f"conf/{study.name}.yaml",
        "commit": head,
        "command": f"make study NAME={study.name}",
        "evaluations_done": state["done"],
        "evaluations_total": state["total"],
        "complete": not state["missing"],
        "report": "the report stage" if by_stage else "hactvq study collect",
        "datasets": produced.datasets,  # each finished dataset: the commits and machines
        "trainings": produced.trainings,  # that ran it, and each finished training's
    }
    write_json(tmp / "study.json", record)
    old = dst.with_name(f".{dst.name}.old-collect")
    shutil.rmtree(old, ignore_errors=True)
    if dst.exists():
        dst.rename(old)
    tmp.rename(dst)
    shutil.rmtree(old, ignore_errors=True)
    return record


def _produced_by(study: Study, head: str, missing: list[str]) -> Produced:
    """Who produced each finished training and dataset: `head` and this machine for those the
    worktree's dvc.lock ran since the last `collect`, the earlier study.json's for those
    carried over or unchanged since.

    The machine is recorded because floating point is not bit-identical across CPUs (numpy's
    and oneDNN's kernels are chosen by instruction set), so a rerun elsewhere gives another
    draw of the same cell; a dataset whose trainings ran on several machines names them all."""
    p = load_params(study.workspace / "params.yaml")
    lock = carryover.read_lock(study.workspace / "dvc.lock")
    kept = carryover.read_lock(study.results / "dvc.lock")
    here, gone = evaluated(lock), set(missing)
    before = _record(study.results)
    out = Produced({}, {}, set())
    for dataset in datasets(p):
        todo = trainings(p, dataset)
        for t in todo:
            want = set(t.cells)
            if want & gone:
                continue
            mine = carryover.training_stages(lock, dataset, t.name)
            same = mine == carryover.training_stages(kept, dataset, t.name)
            recorded = t.name in before.get("trainings", {}) or dataset in before.get(
                "datasets", {}
            )
            if not want <= here:  # carried over
                out.trainings[t.name] = _origin(before, t)
                out.carried.add(t.name)
            elif same and recorded:  # unchanged since recorded
                out.trainings[t.name] = _origin(before, t)
            else:
                out.trainings[t.name] = {
                    "commit": head,
                    "machine": _ran_on(study, dataset, head, lock),
                }
        if all(t.name in out.trainings for t in todo):
            out.datasets[dataset] = _merged([out.trainings[t.name] for t in todo])
    return out


@dataclass
class Produced:
    """What `_produced_by` finds: {finished dataset: {"commit", "machine"}}, the same for each
    finished training, and the trainings carried over from the earlier copy."""

    datasets: dict[str, dict[str, str]]
    trainings: dict[str, dict[str, str]]
    carried: set[str]


def _merged(origins: list[dict[str, str]]) -> dict[str, str]:
    """One dataset's record from its trainings': each commit and machine once, in order."""
    return {key: ", ".join(dict.fromkeys(o[key] for o in origins)) for key in ("commit", "machine")}


def _ran_on(study: Study, dataset: str, head: str, lock: dict[str, dict[str, Any]]) -> str:
    """The machine of the job that ran `dataset` (its record, if the worktree's lock entries
    are that job's), else this one."""
    record = job_record(study.workspace, dataset)
    mine = carryover.dataset_stages(lock, dataset)
    if record and record.get("commit") == head and record.get("stages") == mine:
        return str(record["machine"])
    return machine()


def job_record(ws: Path, dataset: str) -> dict[str, Any] | None:
    """The record an executor's job left of `dataset` in the worktree `ws`, if any."""
    path = ws / JOB_RECORDS / f"{dataset}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def run_elsewhere(study: Study) -> set[str]:
    """The trainings and datasets that the committed study.json records as run on a machine
    other than this one (a dataset whose trainings ran on several counts as elsewhere): their
    stage times do not price this machine's (stage_time.py)."""
    record, me = _record(study.results), machine()
    return {
        name
        for key in ("trainings", "datasets")
        for name, origin in record.get(key, {}).items()
        if origin.get("machine") != me
    }


def _origin(record: dict[str, Any], training: Training) -> dict[str, str]:
    """{"commit", "machine"} of a training in a study.json: its own, else its dataset's (a
    study.json from before trainings were recorded; older ones name only the commit)."""
    default = {"commit": record.get("commit", "unknown"), "machine": "unknown"}
    own = record.get("trainings", {}).get(training.name)
    return own or record.get("datasets", {}).get(training.dataset) or default


def _keep_carried_lock(lock: Path, before: Path, carried: set[str]) -> None:
    """Add the earlier dvc.lock's entries of the `carried` trainings to `lock` (the worktree's
    copy), and their datasets' own entries where the worktree did not rerun those: the record
    of the stages that produced their cells."""
    old = carryover.read_lock(before)
    keep = {n: e for n, e in old.items() if carryover.stage_training(n) in carried}
    if not keep:
        return
    doc = yaml.safe_load(lock.read_text()) if lock.is_file() else {"schema": "2.0"}
    stages = (doc.get("stages") or {}).items()
    ours = {n: e for n, e in stages if carryover.stage_training(n) not in carried}
    of = {carryover.stage_dataset(n) for n in keep}
    shared = {
        n: e
        for n, e in old.items()
        if carryover.stage_training(n) is None and carryover.stage_dataset(n) in of
    }
    doc["stages"] = {**shared, **keep, **ours}  # a carried training's cells are the earlier run's
    lock.write_text(yaml.safe_dump(doc, sort_keys=False))


def _drop_stages(lock: Path, drop: set[str]) -> None:
    """Remove the entries of the stages, datasets or trainings `drop` from a dvc.lock:
    a worktree recovered on a new machine (or stopped mid-dataset there) records stages whose
    outputs are gone, and the cells carried in their place were produced by the committed
    entries."""
    if not lock.is_file():
        return
    doc = yaml.safe_load(lock.read_text()) or {}
    stages = doc.get("stages") or {}
    kept = {
        n: e
        for n, e in stages.items()
        if not {n, carryover.stage_dataset(n), carryover.stage_training(n)} & drop
    }
    if len(kept) < len(stages):
        lock.write_text(yaml.safe_dump({**doc, "stages": kept}, sort_keys=False))


def _partial_report(study: Study, dst: Path) -> None:
    """The report of the cells finished so far, or of a study with carried cells, from the
    copies in `dst` (so that its links hold once `dst` is renamed); otherwise the `report`
    stage writes the final one. The t-SNE figures of the last collect come along: a dataset
    whose code stores did not change keeps its figure (report_figures.fig4's key)."""
    figures = dst / REPORT_FIGURES
    figures.mkdir(parents=True, exist_ok=True)
    for f in (study.results / REPORT_FIGURES).glob("tsne-*.png"):
        shutil.copy2(f, figures / f.name)
    report_of(
        dst,
        load_params(dst / "params.yaml"),
        codes_dir=study.workspace / CODES_DIR,
        generator=f"`hactvq study collect {study.name}` (see study.json: the cells finished so "
        "far, or carried over from the machine that ran them)",
        beside=counterpart(study),
        sections=budget_section(study, yaml.safe_load((dst / "params.yaml").read_text())),
    )


def _reported_beyond_the_stage(study: Study) -> bool:
    """Whether `study`'s report shows what the `report` stage in its worktree cannot know:
    another study's cells (COUNTERPARTS) or its committed budget screen; collect writes it."""
    return study.name in COUNTERPARTS or _screen_folder(study).is_dir()


def budget_study(study: Study) -> Study:
    """The study that screens `study`'s training budgets (conf/NAME_budget.yaml,
    budget_screen.py), its results the committed screen studies/NAME_budget/."""
    return Study(f"{study.name}_budget", study.root)


def _screen_folder(study: Study) -> Path:
    return budget_study(study).results


def budget_section(study: Study, raw: dict[str, Any]) -> tuple[str, ...]:
    """The report's training budget per task, where the study's budgets were screened
    (`hactvq budget run`: studies/NAME_budget/); `raw`: the study's params as it ran them."""
    screen = _screen_folder(study)
    if not screen.is_dir():
        return ()
    train, tasks = raw["train_gcact"], raw["experiment"]["tasks"]
    steps = {t: int((train.get("task_steps") or {}).get(t, train["steps"])) for t in tasks}
    link = Path("..", "..", screen.name, "README.md").as_posix()  # from reports/
    return tuple(report_section(screen, link, steps))


def counterpart(study: Study) -> Counterpart | None:
    """The committed study whose cells `study`'s report shows beside its own (COUNTERPARTS),
    None for none or where it has no committed eval JSON."""
    if study.name not in COUNTERPARTS:
        return None
    name, differs = COUNTERPARTS[study.name]
    other = Study(name, study.root).results
    if not (other / EVAL_DIR).is_dir():
        return None
    link = Path("..", "..", name, REPORT_MD).as_posix()  # from studies/<study>/reports/
    return Counterpart(name, other / EVAL_DIR, differs, link)


def rereport(study: Study) -> Path:
    """`hactvq study report NAME`: the report of `studies/NAME/` rebuilt from its committed
    files (eval JSON, metrics, runtime records, figures, params.yaml) under today's report
    code, never by a rollout: the way a change of the statistics reaches a finished study.
    Its params.yaml is read as it was run (report.report_of_raw); study.json records it."""
    results = study.results
    if not (results / "params.yaml").is_file():
        raise ValueError(f"{results}: no committed params.yaml: nothing to rebuild")
    if not any((results / EVAL_DIR).glob("*.json")):  # e.g. a sweep's folder, not a study's
        raise ValueError(
            f"{results / EVAL_DIR}: no committed eval JSON: nothing to report "
            f"(hactvq study run {study.name})"
        )
    raw = yaml.safe_load((results / "params.yaml").read_text())
    command = f"hactvq study report {study.name}"
    report_of_raw(
        results,
        raw,
        codes_dir=results / CODES_DIR,
        generator=f"`{command}` (no rollout rerun; study.json names the commits that ran them)",
        beside=counterpart(study),
        sections=budget_section(study, raw),
    )
    record = _record(results)
    if record:
        write_json(results / "study.json", {**record, "report": command})
    return results / REPORT_MD


def run_study(
    name: str, keep_going: bool = False, root: Path | None = None, executor: str | None = None
) -> int:
    """`hactvq study run NAME [--executor KIND]`: prepare, `dvc repro` (here, or a job per
    dataset on `executor`, else the params' `executor.kind`), collect. Returns dvc's exit
    status (1 if a job failed every try)."""
    study = Study(name, root or repo_root())
    commit = prepare(study)
    print(f"study {name}: commit {commit[:12]} in {study.workspace}", file=sys.stderr)
    raw = yaml.safe_load((study.workspace / "params.yaml").read_text())
    from hactvq.executors import settings

    cfg = settings(raw, executor, str(study.preset))
    carried = carry_over(study)
    if cfg.kind != "local":
        return _run_jobs(study, commit, cfg, carried, keep_going)
    for dataset, targets in _work(study, carried):
        rc = reproduce(study, targets, keep_going, tracking_uri=cfg.tracking_uri)
        if rc != 0 and not keep_going:
            collect(study)
            return rc
        if _uncollected(study, dataset):
            collect(study)  # commit-able as it lands
    # The report stage reads the whole matrix from disk: with carried cells (no models here)
    # DVC would rerun them all, so `collect` builds the report from the files instead.
    rc = 0 if carried else reproduce(study, keep_going=keep_going, tracking_uri=cfg.tracking_uri)
    return _collected(study, rc)


def _work(study: Study, carried: dict[str, str]) -> list[tuple[str, list[str]]]:
    """The `dvc repro` calls of a local study, in order, each with its dataset: one per
    dataset the worktree ran whole (DVC reruns what changed since), else one per training not
    carried over, so that a session that ends mid-dataset leaves whole trainings."""
    ws = study.workspace
    p = load_params(ws / "params.yaml")
    lock = carryover.read_lock(ws / "dvc.lock")
    out = []
    for dataset in datasets(p):
        if _ran_here(ws, lock, dataset, set(dataset_evals(p, dataset))):
            out.append((dataset, dataset_targets(dataset)))
            continue
        todo = [t for t in trainings(p, dataset) if t.name not in carried]
        out += [(dataset, training_targets(t)) for t in todo]
    return out


def _collected(study: Study, rc: int) -> int:
    record = collect(study)
    print(
        f"study {study.name}: {record['evaluations_done']}/{record['evaluations_total']} "
        f"evaluations in {study.results}",
        file=sys.stderr,
    )
    return rc


def _run_jobs(
    study: Study, commit: str, cfg: ExecutorConfig, carried: dict[str, str], keep_going: bool
) -> int:
    """The datasets not carried over whole nor finished, as jobs of `cfg`'s engine (a job
    runs a whole dataset), each gathered into the worktree (and collected) as it lands; then
    the report, here, from the files."""
    from hactvq import executors

    ws = study.workspace
    env = executors.job_env(ws, study.name, cfg.tracking_uri)
    assert cfg.dvc_remote is not None  # `executors.settings` refuses submitit without one
    executors.set_remote(ws, executors.absolute(cfg.dvc_remote, study.root), env)
    p = load_params(ws / "params.yaml")
    whole = {d for d in datasets(p) if all(t.name in carried for t in trainings(p, d))}
    todo = [d for d in datasets(p) if d not in whole and not _finished(study, d, commit)]
    for dataset in sorted(set(datasets(p)) - set(todo) - whole):
        print(f"study {study.name}: {dataset} finished at this commit, skipped", file=sys.stderr)

    def landed(record: dict[str, Any]) -> None:
        executors.gather(ws, record, env)
        print(f"study {study.name}: {record['dataset']} ran on {record['host']}", file=sys.stderr)
        if _uncollected(study, record["dataset"]):
            collect(study)

    specs = [
        executors.spec_for(study, d, commit, cfg, dataset_targets(d), keep_going) for d in todo
    ]
    failed = executors.SubmititEngine(cfg, study.root).run(specs, landed) if specs else {}
    for dataset, why in failed.items():
        print(f"study {study.name}: {dataset} failed every try: {why}", file=sys.stderr)
    if failed:
        return _collected(study, 1)
    # Every stage upstream of the report is the jobs' (gathered): the report alone runs here.
    rc = (
        0
        if carried
        else reproduce(study, ["report"], single_item=True, tracking_uri=cfg.tracking_uri)
    )
    return _collected(study, rc)


def _finished(study: Study, dataset: str, commit: str) -> bool:
    """Whether a job at `commit` with the study's params ran `dataset` and the worktree
    holds what it made: a rerun of `hactvq study run` skips it."""
    from hactvq.executors import params_digest

    ws = study.workspace
    record = job_record(ws, dataset)
    lock = carryover.read_lock(ws / "dvc.lock")
    p = load_params(ws / "params.yaml")
    return bool(
        record
        and record.get("commit") == commit
        and record.get("params_md5") == params_digest((ws / "params.yaml").read_text())
        and record.get("stages") == carryover.dataset_stages(lock, dataset)
        and _ran_here(ws, lock, dataset, set(dataset_evals(p, dataset)))
    )


def compare(eval_dirs: list[Path], dists: list[str] | None = None) -> str:
    """A markdown table of several runs' seed means, one row per (run, task, dist, variant):
    success with its pooled Wilson interval and each seed's rate, the strict success, and the
    time cost over successes and with failures at the horizon (steps). `eval_dirs`: folders of
    eval JSON (`reports/eval`, `studies/NAME/reports/eval`)."""
    from hactvq.reporting.loading import load_eval_results, seed_means

    lines = [
        "| run | task | dist | variant | success | seeds | strict | time (succ.) | "
        "time (fail = horizon) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for d in eval_dirs:
        if not d.is_dir():
            raise ValueError(f"{d}: no such folder of eval JSON")
        for r in seed_means(load_eval_results(d)):
            if dists and r["dist"] not in dists:
                continue
            low, high = r["success_ci95"]
            seeds = "/".join(f"{100 * x:.0f}" for x in r["seed_rates"])
            strict = r.get("strict_success_rate")
            cost = r["time_cost_mean"]
            lines.append(
                f"| {d} | {r['task']} | {r['dist']} | {r['model']} | "
                f"{100 * r['success_rate']:.1f}% [{100 * low:.0f}, {100 * high:.0f}] | {seeds} | "
                f"{'-' if strict is None else f'{100 * strict:.1f}%'} | "
                f"{'-' if cost is None else f'{cost:.0f}'} | {r['time_cost_horizon_mean']:.0f} |"
            )
    return "\n".join(lines)
