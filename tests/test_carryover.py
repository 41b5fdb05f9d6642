"""Carrying a study's committed cells to a machine without their DVC cache (hactvq.carryover).

The study here never runs DVC: its committed folder is built by hand, as a finished dataset
would leave it (eval JSON, figures, the lock entries that wrote them, study.json).
"""

from __future__ import annotations

import json
import shutil

import pytest
import yaml

from hactvq import carryover
from hactvq.cli import main
from hactvq.config import load_params
from hactvq.stage_time import dag_stages, kind, time_left
from hactvq.study import (
    Study,
    _uncollected,
    _work,
    carry_over,
    collect,
    dataset_evals,
    done_stages,
    prepare,
    run_elsewhere,
    run_study,
    training_targets,
    trainings,
)
from hactvq.worktree import machine

from .pipeline_utils import copy_repo, run
from .test_budget_screen import _land
from .test_evaluation import _write_eval

DATASET = "transfer_cube-uniform"
PRESET = "defaults:\n  - smoke\n  - _self_\n"
CODE = "src/hactvq/experiment/evaluate.py"


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    repo = copy_repo(tmp_path_factory.mktemp("carry") / "repo")
    (repo / "conf" / "study_t.yaml").write_text(PRESET)
    run(["git", "add", "-A"], repo)
    run(["git", "commit", "-qm", "a study preset"], repo)
    return repo


def _head(repo) -> str:
    return run(["git", "rev-parse", "HEAD"], repo).stdout.strip()


def _commit_study(study: Study) -> dict:
    """studies/study_t/ as a finished run of DATASET at HEAD leaves it; its lock stages."""
    ws, res = study.workspace, study.results
    shutil.rmtree(res, ignore_errors=True)
    shutil.rmtree(ws / "reports", ignore_errors=True)
    (ws / "dvc.lock").unlink(missing_ok=True)  # a fresh worktree: it ran nothing
    params = yaml.safe_load((ws / "params.yaml").read_text())
    cells = dataset_evals(load_params(ws / "params.yaml"), DATASET)
    (res / "reports" / "eval").mkdir(parents=True)
    stages = {}
    for cell in cells:
        task, dist, variant, seed = cell.replace("-s", "-").split("-")
        _write_eval(res / "reports" / "eval", task, dist, variant, 3, 4, seed=int(seed))
        name = ("evaluate_argmax" if variant.endswith("_argmax") else "evaluate") + (
            f"@{DATASET}-{variant.removesuffix('_argmax')}-{seed}"
        )
        stages[name] = {
            "cmd": "python stages/evaluate.py",
            "deps": [{"path": CODE, "md5": "0"}, {"path": f"models/{DATASET}-x", "md5": "0"}],
            "params": {"params.yaml": {"evaluate": params["evaluate"]}},
            "outs": [{"path": f"reports/eval/{cell}.json", "md5": "0"}],
        }
    stages[f"generate_demos@{DATASET}"] = {
        "cmd": "x",
        "params": {"params.yaml": {"generate_demos.n_episodes.transfer_cube": 4}},
    }
    (res / "dvc.lock").write_text(yaml.safe_dump({"schema": "2.0", "stages": stages}))
    (res / "reports" / "figures").mkdir()
    (res / "reports" / "figures" / f"speeds-{DATASET}.png").write_bytes(b"png")
    _write_eval(res / "reports" / "eval", "transfer_cube", "normal", "act", 1, 4)  # not its
    (res / "params.yaml").write_text((ws / "params.yaml").read_text())
    (res / "study.json").write_text(json.dumps({"commit": _head(study.root)}))
    return stages


def _whole(study: Study, commit: str) -> dict[str, str]:
    """What carry_over returns for DATASET carried whole from `commit`: each of its trainings."""
    p = load_params(study.workspace / "params.yaml")
    return {t.name: commit for t in trainings(p, DATASET)}


def test_a_committed_dataset_is_carried_to_a_fresh_workspace(repo) -> None:
    study = Study("study_t", repo)
    prepare(study)
    _commit_study(study)
    head = _head(repo)

    assert carry_over(study) == _whole(study, head)
    ws_eval = study.workspace / "reports" / "eval"
    res_eval = study.results / "reports" / "eval"
    assert sorted(p.name for p in ws_eval.glob("*.json")) == sorted(
        p.name for p in res_eval.glob(f"{DATASET}-*.json")
    )
    assert (ws_eval / f"{DATASET}-act-s0.json").read_bytes() == (
        res_eval / f"{DATASET}-act-s0.json"
    ).read_bytes()
    assert (study.workspace / "reports" / "figures" / f"speeds-{DATASET}.png").is_file()

    record = collect(study)
    assert record["complete"]
    assert record["datasets"] == {DATASET: {"commit": head, "machine": "unknown"}}
    assert record["trainings"] == {t: record["datasets"][DATASET] for t in _whole(study, head)}
    assert record["report"] == "hactvq study collect"  # no models here: DVC's stage can't run
    lock = carryover.read_lock(study.results / "dvc.lock")
    assert f"evaluate@{DATASET}-act-0" in lock and f"generate_demos@{DATASET}" in lock
    assert "Table I" in (study.results / "reports" / "README.md").read_text()
    # Nothing new in the worktree: no new copy is needed until an eval JSON changes.
    assert not _uncollected(study, DATASET)
    cell = ws_eval / f"{DATASET}-act-s0.json"
    cell.write_bytes(cell.read_bytes() + b" ")
    assert _uncollected(study, DATASET)
    collect(study)

    # The folder it rebuilt carries over again, and a study run has nothing left to run.
    assert carry_over(study) == _whole(study, head)
    evals = {p.name: p.read_bytes() for p in res_eval.glob("*.json")}
    assert run_study("study_t", root=repo) == 0
    assert {p.name: p.read_bytes() for p in res_eval.glob("*.json")} == evals


def test_a_dataset_run_here_keeps_the_record_of_its_first_run(repo) -> None:
    study = Study("study_t", repo)
    prepare(study)
    stages = _commit_study(study)
    first = {"commit": "0" * 40, "machine": "the machine that ran it"}
    (study.results / "study.json").write_text(json.dumps({"datasets": {DATASET: first}}))
    # The worktree ran it: its lock holds the same stages, its reports the same files.
    shutil.copy(study.results / "dvc.lock", study.workspace / "dvc.lock")
    carryover.carry(study.results / "reports", study.workspace / "reports", DATASET)
    assert collect(study)["datasets"] == {DATASET: first}  # resumed later: still its first run

    stages[f"generate_demos@{DATASET}"]["cmd"] = "rerun"
    lock = {"schema": "2.0", "stages": stages}
    (study.workspace / "dvc.lock").write_text(yaml.safe_dump(lock))
    assert collect(study)["datasets"][DATASET]["commit"] == _head(repo)  # rerun here and now


def test_a_study_with_a_committed_budget_screen_is_reported_by_collect(repo) -> None:
    """The `report` stage in the worktree knows nothing of studies/NAME_budget/: a finished
    study with a screen gets collect's report, with its training budget per task."""
    study = Study("study_t", repo)
    prepare(study)
    _commit_study(study)
    shutil.copy(study.results / "dvc.lock", study.workspace / "dvc.lock")  # it ran here
    carryover.carry(study.results / "reports", study.workspace / "reports", DATASET)
    (study.workspace / "reports" / "README.md").write_text("# the report stage's\n")
    assert collect(study)["report"] == "the report stage"
    screen = repo / "studies" / "study_t_budget"
    _land(screen, "transfer_cube", 20, 40)  # the smoke preset's 20 GC-ACT steps, screened
    try:
        assert collect(study)["report"] == "hactvq study collect"
        text = (study.results / "reports" / "README.md").read_text()
        assert "## Training budget per task" in text and "| transfer_cube | 20 | 80% [" in text
    finally:
        shutil.rmtree(screen)


def test_a_worktree_lock_without_its_outputs_does_not_stop_the_carry(repo) -> None:
    """A worktree recovered on a new machine: its dvc.lock lists the dataset as run, but the
    files its stages wrote are gone, so DVC would rerun it all; the committed cells carry."""
    study = Study("study_t", repo)
    prepare(study)
    _commit_study(study)
    first = {"commit": _head(repo), "machine": "the machine that ran it"}
    (study.results / "study.json").write_text(json.dumps({"datasets": {DATASET: first}}))
    committed = carryover.read_lock(study.results / "dvc.lock")
    # It had started rerunning here before it was stopped: one stage with new hashes.
    stale = {
        **committed,
        f"generate_demos@{DATASET}": {"cmd": "x", "outs": [{"path": "data/demos/x", "md5": "1"}]},
    }
    lock = {"schema": "2.0", "stages": stale}
    (study.workspace / "dvc.lock").write_text(yaml.safe_dump(lock))

    assert carry_over(study) == _whole(study, _head(repo))  # no outputs here: carried
    assert (
        carryover.dataset_stages(carryover.read_lock(study.workspace / "dvc.lock"), DATASET) == {}
    )
    record = collect(study)
    assert record["datasets"] == {DATASET: first}  # the cells are still its first run's
    assert carryover.read_lock(study.results / "dvc.lock") == committed


def test_a_dataset_cut_off_midway_carries_its_finished_trainings(repo) -> None:
    """A session that ended mid-dataset committed one training of two: on a fresh worktree it
    carries over and only the other runs; once that lands here, the dataset names both
    machines, each training its own."""
    study = Study("study_t", repo)
    prepare(study)
    stages = _commit_study(study)
    head, res, ws = _head(repo), study.results, study.workspace
    done, left = trainings(load_params(ws / "params.yaml"), DATASET)
    cells = {c: (res / "reports" / "eval" / f"{c}.json").read_bytes() for c in left.cells}
    for cell in cells:  # the session ended while `left` trained: none of it was committed
        (res / "reports" / "eval" / f"{cell}.json").unlink()
    ran = {n: e for n, e in stages.items() if carryover.stage_training(n) != left.name}
    (res / "dvc.lock").write_text(yaml.safe_dump({"schema": "2.0", "stages": ran}))
    first = {"commit": head, "machine": "the machine that ran it"}
    (res / "study.json").write_text(json.dumps({"trainings": {done.name: first}}))

    # The worktree came along from the machine that was cut off: its lock names `left`'s
    # training, whose model stayed behind.
    lost = {f"train_gcact@{left.name}": {"cmd": "x", "outs": [{"path": "models/x", "md5": "1"}]}}
    (ws / "dvc.lock").write_text(yaml.safe_dump({"schema": "2.0", "stages": lost}))

    assert carry_over(study) == {done.name: head}
    assert carryover.read_lock(ws / "dvc.lock") == {}  # DVC reruns it: not counted as run
    assert {p.stem for p in (ws / "reports" / "eval").glob("*.json")} == set(done.cells)
    assert _work(study, {done.name: head}) == [(DATASET, training_targets(left))]
    assert done_stages(study) == {n for n in ran if carryover.stage_training(n) == done.name}
    record = collect(study)
    assert (record["complete"], record["datasets"]) == (False, {})
    assert record["trainings"] == {done.name: first}
    assert carryover.read_lock(res / "dvc.lock") == ran  # its demos' entries with it

    # `left` runs here: its stages' entries and cells land in the worktree.
    lock = {n: e for n, e in stages.items() if carryover.stage_training(n) == left.name}
    (ws / "dvc.lock").write_text(yaml.safe_dump({"schema": "2.0", "stages": lock}))
    for cell, data in cells.items():
        (ws / "reports" / "eval" / f"{cell}.json").write_bytes(data)
    record = collect(study)
    assert record["complete"]
    here = {"commit": head, "machine": machine()}
    assert record["trainings"] == {done.name: first, left.name: here}
    both = f"{first['machine']}, {machine()}"
    assert record["datasets"] == {DATASET: {"commit": head, "machine": both}}
    assert carryover.read_lock(res / "dvc.lock") == stages


def test_the_machine_record_names_the_cpu_generation(tmp_path) -> None:
    info = tmp_path / "cpuinfo"
    info.write_text("cpu family\t: 26\nmodel\t\t: 2\nmodel name\t: AMD EPYC\nstepping\t: 1\n")
    assert machine(info).startswith("AMD EPYC (family 26, model 2), ")
    info.write_text("model name\t: Apple M2\n")  # no family numbers: the name alone
    assert machine(info).startswith("Apple M2, ")


def test_a_dataset_whose_inputs_changed_is_not_carried(repo, capsys) -> None:
    study = Study("study_t", repo)
    prepare(study)
    stages = _commit_study(study)
    head = _head(repo)
    params = yaml.safe_load((study.workspace / "params.yaml").read_text())
    assert carryover.stale(repo, head, stages, params) is None

    params["evaluate"]["episodes"] += 1
    assert "param evaluate is no longer" in carryover.stale(repo, head, stages, params)
    params["evaluate"]["episodes"] -= 1
    assert "not in this repository" in carryover.stale(repo, "0" * 40, stages, params)

    (repo / CODE).write_text((repo / CODE).read_text() + "\n# changed\n")
    run(["git", "commit", "-qam", "evaluate changed"], repo)
    assert carryover.stale(repo, head, stages, params) == (
        f"code changed since {head[:12]}: {CODE}"
    )
    assert carry_over(study) == {}
    assert f"{DATASET}-act-0 reruns: code changed" in capsys.readouterr().err
    run(["git", "revert", "--no-edit", "HEAD"], repo)

    # Where DVC keeps an output is not what the stage writes; a new command is.
    before, dvc_yaml = _head(repo), repo / "dvc.yaml"
    demos = "      - data/demos/${item.task}-${item.dist}.zarr\n"
    assert demos in dvc_yaml.read_text()
    dvc_yaml.write_text(
        dvc_yaml.read_text().replace(
            demos, demos.replace(".zarr\n", ".zarr:\n          cache: false\n"), 1
        )
    )
    run(["git", "commit", "-qam", "demos uncached"], repo)
    assert carryover.stale(repo, head, stages, params) is None
    dvc_yaml.write_text(dvc_yaml.read_text().replace("python stages/", "python -u stages/"))
    run(["git", "commit", "-qam", "another command"], repo)
    assert carryover.stale(repo, head, stages, params) == (
        f"dvc.yaml's stages changed since {head[:12]}"
    )
    run(["git", "reset", "-q", "--hard", before], repo)


def test_which_files_and_stages_are_a_datasets() -> None:
    assert carryover.stage_dataset("train_gcact@transfer_cube-uniform-act-0") == DATASET
    assert carryover.stage_dataset(f"generate_demos@{DATASET}") == DATASET
    assert carryover.stage_dataset("report") is None
    training = f"{DATASET}-hact_vq-2"
    assert carryover.stage_training(f"evaluate_argmax_more_seeds@{training}") == training
    assert carryover.stage_training(f"label_time@{DATASET}") is None
    assert carryover.stage_training("report") is None
    for name in (
        f"{DATASET}.json",
        f"{DATASET}-act-s0.json",
        f"speeds-{DATASET}.png",
        f"tsne-{DATASET}.png",
    ):
        assert carryover.owns(name, DATASET), name
    for name in (
        "transfer_cube-uniformish-act-s0.json",
        "transfer_cube-normal-act-s0.json",
        "success-rate.png",
    ):
        assert not carryover.owns(name, DATASET), name


def test_a_stage_is_priced_at_the_mean_of_its_kind() -> None:
    assert kind("train_gcact_more_seeds@transfer_cube-uniform-hact_vq-1") == (
        "train_gcact",
        "hact_vq",
    )
    assert kind(f"label_time@{DATASET}") == ("label_time", None)
    walls = {
        "train_gcact@transfer_cube-const-act-0": 600.0,
        "train_gcact@transfer_cube-uniform-act-0": 1000.0,
        "train_gcact@transfer_cube-const-hact_vq-0": 2000.0,
    }
    stages = [*walls, "train_gcact_more_seeds@insertion-normal-act-1"]
    stages += ["train_gcact@insertion-normal-hact_vq-0", "train_to@insertion-normal-hact_vq-0"]
    left = time_left([*stages, "report"], set(walls), walls)
    assert (left.stages, left.total, left.unpriced) == (3, 6, 1)  # train_to: not measured yet
    assert left.priced_s == 800.0 + 2000.0
    assert left.brief() == "3 of 6 stages to run, about 0.8 h (1 of a kind not measured yet)"
    assert left.line() == (
        "3 of 6 stages to run, about 0.8 h of stage time at the wall times measured so far"
        " (1 of a kind not measured yet)"
    )
    # a kind this machine measured is priced at this machine's times only
    here = {"train_gcact@transfer_cube-uniform-act-0"}
    assert time_left(stages, set(walls), walls, here).priced_s == 1000.0 + 2000.0


def test_study_status_says_what_is_left_from_the_stages_measured(repo, monkeypatch, capsys) -> None:
    """A committed dataset's records price the worktree's stages of their kind."""
    study = Study("study_t", repo)
    prepare(study)
    _commit_study(study)
    ws, res = study.workspace, study.results
    dag = [s for s in dag_stages(ws) if s != "report"]  # the smoke matrix, from dvc.yaml
    demos = f"generate_demos@{DATASET}"
    assert demos in dag and f"train_gcact@{DATASET}-act-0" in dag
    (ws / "dvc.lock").write_text(yaml.safe_dump({"schema": "2.0", "stages": {demos: {"cmd": "x"}}}))
    for root, stage, wall in (
        (res, "train_gcact@transfer_cube-normal-act-0", 36000.0),  # another dataset's
        (ws, demos, 100.0),  # ran here: not left
    ):
        record = root / "reports" / "runtime" / stage.partition("@")[0] / "x.json"
        record.parent.mkdir(parents=True, exist_ok=True)
        record.write_text(json.dumps({"stage": stage, "wall_s": wall}))
    monkeypatch.chdir(repo)
    # a fresh machine: the committed cells are not carried over yet, and their stages not left
    assert main(["study", "status", "study_t"]) == 0
    lines = capsys.readouterr().out.splitlines()
    cells = dataset_evals(load_params(ws / "params.yaml"), DATASET)
    assert lines[0] == (
        f"study study_t: 0/{len(cells)} evaluations; {len(cells)} more committed in {res},"
        " not carried over yet"
    )
    assert lines[-1].startswith("  missing ") and lines[-1].endswith(" (committed)")
    ran = {n for n in carryover.read_lock(res / "dvc.lock") if n in dag} | {demos}
    assert lines[1].startswith(f"  {len(dag) - len(ran)} of {len(dag)} stages to run")
    # none committed (a session cut off before it committed its cells): all but demos left
    for cell in cells:
        (res / "reports" / "eval" / f"{cell}.json").unlink()
    assert main(["study", "status", "study_t"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"study study_t: 0/{len(cells)} evaluations"
    assert lines[1] == (
        f"  {len(dag) - 1} of {len(dag)} stages to run, about 10.0 h of stage time at the"
        f" wall times measured so far ({len(dag) - 2} of a kind not measured yet)"
    )
    assert lines[2] == f"  next to finish: {DATASET}, " + lines[1][2:].replace(
        " of stage time at the wall times measured so far", ""
    )  # the smoke matrix is one dataset
    assert lines[3].startswith("  missing ")
    # the committed training ran on another machine; one here prices this machine's stages
    record = json.loads((res / "study.json").read_text())
    other = {"commit": record["commit"], "machine": "a slower machine, 2 cores"}
    record["trainings"] = {"transfer_cube-normal-act-0": other}
    (res / "study.json").write_text(json.dumps(record))
    assert run_elsewhere(study) == {"transfer_cube-normal-act-0"}
    here = ws / "reports" / "runtime" / "train_gcact" / "y.json"
    here.parent.mkdir(parents=True, exist_ok=True)
    here.write_text(json.dumps({"stage": "train_gcact@insertion-const-act-0", "wall_s": 7200.0}))
    assert main(["study", "status", "study_t"]) == 0
    assert "about 2.0 h of stage time" in capsys.readouterr().out.splitlines()[1]
