"""The DVC frame: repro is a no-op when nothing changed, and a param change reruns only the
stages that read it. Runs the two data stages for real on a tiny profile."""

from __future__ import annotations

import json
import sys

import pytest
import yaml

from .conftest import REPO
from .pipeline_utils import copy_repo, dvc, ran_stages, run, write_profile

DATA_STAGES = ["generate_demos", "label_time"]
DEMOS = "generate_demos.n_episodes.transfer_cube"


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    dst = copy_repo(tmp_path_factory.mktemp("repo"))
    write_profile(dst, "smoke", {DEMOS: 2, "tracking.enabled": False})
    return dst


def test_repro_then_noop_then_only_dependents(repo) -> None:
    first = dvc(["repro", *DATA_STAGES], repo)
    assert ran_stages(first.stdout) == [
        "generate_demos@transfer_cube-uniform",
        "label_time@transfer_cube-uniform",
    ]
    assert (repo / "data/labeled/transfer_cube-uniform.zarr").is_dir()
    metrics = json.loads(
        (repo / "reports/metrics/label_time/transfer_cube-uniform.json").read_text()
    )
    assert metrics["episodes"] == 2

    again = dvc(["repro", *DATA_STAGES], repo)
    assert ran_stages(again.stdout) == []
    status = dvc(["status", *DATA_STAGES], repo)
    assert "up to date" in status.stdout.lower()
    # Bytecode that Python writes beside the sources (a study's worktree imports its own src/)
    # is not part of the folders the stages depend on: .dvcignore.
    run([sys.executable, "-m", "compileall", "-q", "src"], repo)
    assert list((repo / "src" / "hactvq" / "envs").glob("__pycache__/*.pyc"))
    assert "up to date" in dvc(["status", *DATA_STAGES], repo).stdout.lower()

    write_profile(repo, "smoke", {DEMOS: 2, "tracking.enabled": False, "label_time.bin_size": 5})
    third = dvc(["repro", *DATA_STAGES], repo)
    assert ran_stages(third.stdout) == ["label_time@transfer_cube-uniform"]

    # Back to the first value: DVC's run cache restores the first run's outputs, detail files
    # included, instead of running the stage again (a sweep returning to a point).
    metrics_path = repo / "reports/metrics/label_time/transfer_cube-uniform.json"
    metrics_path.unlink()
    write_profile(repo, "smoke", {DEMOS: 2, "tracking.enabled": False})
    back = dvc(["repro", *DATA_STAGES], repo)
    assert ran_stages(back.stdout) == []
    assert "Stage 'label_time@transfer_cube-uniform' is cached" in back.stdout, back.stdout
    assert json.loads(metrics_path.read_text()) == metrics


def test_every_stage_but_the_report_can_be_restored_from_the_run_cache(repo) -> None:
    """DVC keeps no run cache of a stage with a persistent output, or with an uncached one that
    is neither a metric nor a plot (Stage.run in dvc/stage/__init__.py; treeverse/dvc#8738): such
    a stage would retrain whenever a sweep or a study's worktree meets params it ran before."""
    from dvc.repo import Repo

    with Repo(str(repo)) as dvc_repo:
        stages = list(dvc_repo.index.stages)
    assert len(stages) > 10
    never = {
        s.name
        for s in stages
        if any(o.persist or not (o.use_cache or o.is_metric or o.is_plot) for o in s.outs)
    }
    assert never == {"report"}  # its outputs are git's: README, figures, plots, summary


def test_bad_params_stop_the_stage_before_writing(repo) -> None:
    out = repo / "data/labeled/transfer_cube-uniform.zarr"
    before = sorted(p.name for p in out.iterdir()) if out.exists() else None
    write_profile(
        repo, "smoke", {DEMOS: 2, "tracking.enabled": False, "label_time.bin_size": "ten"}
    )
    res = run(
        ["python", "stages/label_time.py", "--task", "transfer_cube", "--dist", "uniform"],
        repo,
        check=False,
    )
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and "label_time.bin_size" in lines[0]
    after = sorted(p.name for p in out.iterdir()) if out.exists() else None
    assert after == before


@pytest.mark.parametrize("stage", ["train_gcact", "train_to"])
def test_model_fingerprint_hashes_exactly_the_params_dvc_declares(stage: str) -> None:
    """A model records (and downstream stages check) the params its stage reads: the same
    list that dvc.yaml declares, so a param that reruns training is one a model is checked on."""
    from hactvq.experiment.common import STAGE_READS

    declared = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"][stage]["params"]
    assert [p.replace("${item.model}", "{model}") for p in declared] == list(STAGE_READS[stage])
