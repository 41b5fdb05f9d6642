"""End to end: the `smoke` profile through `dvc repro` in a throw-away copy of the repository.

The repro runs once per session (`smoke_run`, tests/conftest.py) and every test here reads it;
a test that changes the repository (a forced rerun, a sweep point, a study) works on a copy of
it (`smoke_copy`). Every declared output must exist and every metrics file must validate.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest
import yaml

from hactvq.reporting.metrics import validate_eval_metrics
from hactvq.tracking import find_runs

from .pipeline_utils import assert_every_group_ran, dvc, ran_stages, run

# Run-to-run figures (wall time, latency, MLflow ids) and the report that shows them.
UNSTABLE = ("reports/runtime/", "reports/report_runtime.json", "reports/README.md")


def _stable_outs(repo) -> dict[str, str]:
    """{out path: md5} from dvc.lock, plus the eval JSON bytes, for the stable outputs."""
    lock = yaml.safe_load((repo / "dvc.lock").read_text())
    outs = {
        out["path"]: out["md5"]
        for stage in lock["stages"].values()
        for out in stage.get("outs", [])
        if not out["path"].startswith(UNSTABLE)
    }
    assert any(p.endswith("gcact.safetensors") for p in outs) and any(".zarr" in p for p in outs)
    evals = {p.name: p.read_text() for p in (repo / "reports" / "eval").glob("*.json")}
    return outs | evals


@pytest.mark.slow
def test_smoke_profile_runs_the_whole_dag(smoke_run) -> None:
    repo, params, output = smoke_run
    stages = ran_stages(output)
    assert_every_group_ran(stages)

    # Every declared output and metrics file exists.
    lock = yaml.safe_load((repo / "dvc.lock").read_text())
    for name, stage in lock["stages"].items():
        for out in stage.get("outs", []):
            assert (repo / out["path"]).exists(), (name, out["path"])
    exp = params["experiment"]
    for task in exp["tasks"]:
        for dist in exp["dists"]:
            variants = exp["models"] + [f"{m}_argmax" for m in exp["argmax_models"]]
            for variant, seed in ((v, s) for v in variants for s in exp["train_seeds"]):
                path = repo / "reports" / "eval" / f"{task}-{dist}-{variant}-s{seed}.json"
                metrics = json.loads(path.read_text())
                validate_eval_metrics(metrics, where=str(path))
                assert metrics["model"] == variant and metrics["episodes"] == 2
                assert metrics["train_seed"] == seed
                runtime = repo / "reports" / "runtime" / "evaluate" / path.name
                assert json.loads(runtime.read_text())["mlflow_run_id"]
    report = (repo / "reports" / "README.md").read_text()
    assert "Table I" in report and "not run" in report
    assert (repo / "mlflow.db").is_file()

    # A second repro has nothing to do.
    assert ran_stages(dvc(["repro"], repo).stdout) == []


# The stages a forced rerun repeats: a training and a rollout evaluation, where the run-to-run
# noise of a pipeline would show (threads, RNG streams, batch order); the data stages'
# byte-identity is tests/test_demos.py's, and every stage's in tests/test_faults.py.
FORCED = ("train_gcact@transfer_cube-uniform-hact_vq-0", "evaluate@transfer_cube-uniform-hact_vq-0")


@pytest.mark.slow
def test_a_forced_rerun_gives_every_output_back_byte_for_byte(smoke_copy) -> None:
    """Forced, the stages rerun, and every output but the runtime records comes back
    byte-identical: the model, its codes' inputs, the eval JSON, metrics and curves."""
    before = _stable_outs(smoke_copy)
    forced = dvc(["repro", "--force", "--single-item", *FORCED], smoke_copy)
    assert ran_stages(forced.stdout) == sorted(FORCED)
    after = _stable_outs(smoke_copy)
    assert after == before, sorted(k for k in before if before[k] != after.get(k))


@pytest.mark.slow
def test_a_sweep_point_is_a_second_experiment_in_dvc_and_mlflow(smoke_run, smoke_copy) -> None:
    """`dvc exp run -S` on a setting that only the report reads reruns the report alone, and
    the point shows as an experiment in DVC and, by its tag, in MLflow (the other stages'
    runs get theirs the same way: tracking.py tags every stage run)."""
    repo = smoke_copy
    run(["git", "add", "-A"], repo)
    run(["git", "commit", "-qm", "smoke"], repo)
    point = dvc(
        ["exp", "run", "-n", "fewer-resamples", "-S", "report.bootstrap_resamples=500"], repo
    )
    assert ran_stages(point.stdout) == ["report"]
    shown = json.loads(dvc(["exp", "show", "--json"], repo).stdout)
    names = [e.get("name") for rev in shown for e in rev.get("experiments") or []]
    assert "fewer-resamples" in names, shown
    runs = find_runs(
        smoke_run[1]["experiment"]["name"],
        "tags.`dvc.exp` = 'fewer-resamples'",
        uri=f"sqlite:///{repo / 'mlflow.db'}",
    )
    assert [r.data.tags["dvc.stage"] for r in runs] == ["report"]


# Tracking off: the study's runs are not what this test reads (the smoke run's are), and no
# stage declares tracking.*, so the smoke cells still come back from the run cache.
STUDY = """defaults:
  - smoke
  - _self_
experiment:
  more_seeds: {train_seeds: [1], dists: [uniform], models: [act], high_models: [],
               argmax_models: []}
tracking:
  enabled: false
"""


@pytest.mark.slow
def test_a_study_runs_in_its_own_worktree_and_commits_its_matrix(smoke_copy) -> None:
    repo = smoke_copy
    (repo / "conf" / "study_smoke.yaml").write_text(STUDY)
    run(["git", "add", "-A"], repo)
    run(["git", "commit", "-qm", "a study preset"], repo)
    before = run(["git", "status", "--porcelain"], repo).stdout
    hactvq = str(Path(sys.executable).parent / "hactvq")

    first = run([hactvq, "study", "run", "study_smoke"], repo)
    # The smoke cells' models and evaluations come back from DVC's run cache; the extra seed's
    # stages and the report run.
    cell, ran = "transfer_cube-uniform-act-1", ran_stages(first.stdout)
    assert {
        f"train_gcact_more_seeds@{cell}",
        f"encode_codes_more_seeds@{cell}",
        f"evaluate_more_seeds@{cell}",
        "report",
    } <= set(ran), ran
    assert not [
        s
        for s in ran
        if s.startswith(("train_gcact@", "train_to@", "evaluate")) and "more_seeds" not in s
    ], ran
    out = repo / "studies" / "study_smoke"
    record = json.loads((out / "study.json").read_text())
    assert record["complete"] and record["evaluations_total"] == 4
    assert sorted(p.stem for p in (out / "reports" / "eval").glob("*.json")) == [
        "transfer_cube-uniform-act-s0",
        "transfer_cube-uniform-act-s1",
        "transfer_cube-uniform-hact_vq-s0",
        "transfer_cube-uniform-hact_vq_argmax-s0",
    ]
    assert "Table I" in (out / "reports" / "README.md").read_text()
    assert yaml.safe_load((out / "params.yaml").read_text())["experiment"]["more_seeds"][
        "train_seeds"
    ] == [1]
    assert "train_gcact_more_seeds@transfer_cube-uniform-act-1" in (out / "dvc.lock").read_text()
    # The main workspace is untouched: only the study's folder is new.
    after = run(["git", "status", "--porcelain"], repo).stdout.splitlines()
    assert [ln for ln in after if not ln.startswith("?? studies/")] == before.splitlines()

    evals = {p.name: p.read_bytes() for p in (out / "reports" / "eval").glob("*.json")}
    again = run([hactvq, "study", "run", "study_smoke"], repo)
    assert ran_stages(again.stdout) == []
    assert {p.name: p.read_bytes() for p in (out / "reports" / "eval").glob("*.json")} == evals

    # A machine without the study's worktree and DVC cache (a new session's): the committed
    # cells carry over, nothing reruns, and the report is rebuilt from them.
    shutil.rmtree(repo / ".studies")
    shutil.rmtree(repo / ".dvc" / "cache")
    fresh = run([hactvq, "study", "run", "study_smoke"], repo)
    assert ran_stages(fresh.stdout) == []
    assert "transfer_cube-uniform: 3 of 3 trainings carried over" in fresh.stderr
    assert {p.name: p.read_bytes() for p in (out / "reports" / "eval").glob("*.json")} == evals
    carried = json.loads((out / "study.json").read_text())
    assert carried["complete"] and carried["report"] == "hactvq study collect"
    assert carried["datasets"] == record["datasets"]  # the commit and machine that ran them
    assert "Table I" in (out / "reports" / "README.md").read_text()

    bad = run([hactvq, "study", "run", "nosuch"], repo, check=False)
    assert bad.returncode == 2 and "conf/nosuch.yaml" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
