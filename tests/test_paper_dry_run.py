"""A dry run of the `paper` preset, the GPU profile: every stage of its DAG through `dvc repro`
with the paper's networks (d_model 512, 4 + 7 layers, chunk 100, 240x320 images, the TO's own
ResNet), on two episodes and two training steps, so that the profile is known to run before
anyone pays for a GPU.

What it shrinks is the data and the loop counts, never a network: one task and distribution,
one training seed (the others run the same code and would triple the run and its paper-sized
model files), two demonstrations, two optimizer steps per level, one rollout per variant
executing a whole chunk per query (temporal ensembling queries the paper-sized network at
every one of up to 1000 steps, which on a CPU is the rollout's whole cost and says nothing
about whether the profile runs). HACT-Vq goes through the DAG: the hierarchical path, GC-ACT
with its quantizers and the TO with its own ResNet, every stage. The flat path is built at the
paper's sizes, trained a step and queried through its policy by `hactvq bench`'s cell, as
ACT-Vq (the stages it runs are HACT-Vq's, its flat rollouts run through the DAG in the smoke
profiles); so is HACT, GC-ACT with continuous codes and the regressor high level. ACT is
ACT-Vq's network with a VAE latent in place of the quantizer (registry.py: one class; its
latent path runs through the DAG in the smoke profiles). Each paper-sized model through the
DAG costs a 2-core suite minutes (its training, the encoding of every frame and goal frame,
its rollouts, DVC hashing its 336 MB weights): with two, the suite ran over its 15 minutes.

The least rendering and disk that still run every stage: demonstrations at 3.5-4x the
expert's speed, the shortest the expert still solves (about 125 frames, against the 100 that
the paper's chunk and subgoal offset need; encode_codes passes every frame, and its goal
frame, through the paper's ResNet: the run's largest cost), a horizon just long enough for
them, and DVC's cache hard-linked to the workspace (a paper-sized GC-ACT file is 336 MB)."""

from __future__ import annotations

import json
from typing import Any

import pytest
import yaml

from hactvq.config import compose_profile, validate
from hactvq.registry import MODELS
from hactvq.reporting.metrics import validate_eval_metrics

from .conftest import REPO
from .pipeline_utils import assert_every_group_ran, copy_repo, dvc, ran_stages, write_profile

TASK, DIST = "transfer_cube", "uniform"
DAG_MODELS = ["hact_vq"]  # through dvc repro
CELL_MODELS = ["act_vq", "hact"]  # built, trained a step and queried (the cell test below)
SAME_CLASS = ["act"]  # act_vq's network with a VAE latent (registry.py)
LOOPS = {"steps": 2, "log_every": 1, "val_every": 2, "ckpt_every": 2, "val_batches": 1}
OVERRIDES: dict[str, Any] = {
    "experiment.tasks": [TASK],
    "experiment.train_seeds": [0],
    "experiment.dists": [DIST],
    "experiment.models": DAG_MODELS,
    "experiment.high_models": ["hact_vq"],
    "tracking.enabled": False,
    "generate_demos.n_episodes": dict.fromkeys(
        ("transfer_cube", "insertion", "cube_stack", "cube_drop"), 2
    ),
    "generate_demos.n_workers": 2,
    "speed_dists.uniform": {"kind": "uniform", "low": 3.5, "high": 4.0},
    "experiment.torch_threads": 1,  # `make test` runs a worker per core
    "evaluate.episodes": 1,
    "evaluate.vector_env": "sync",
    "evaluate.n_action_steps": 100,
    "evaluate.temporal_ensemble_coeff": None,
    "report.tsne_points": 100,
    "report.bootstrap_resamples": 100,
    **{f"{s}.{k}": v for s in ("train_gcact", "train_to") for k, v in LOOPS.items()},
}


def dry_run_params() -> dict[str, Any]:
    raw = compose_profile("paper", REPO / "conf")
    for dotted, value in OVERRIDES.items():
        *parents, key = dotted.split(".")
        node = raw
        for part in parents:
            node = node[part]
        node[key] = value
    return raw


def horizon() -> dict[str, int]:
    """The shortest horizon the params allow: the longest demonstration of the dry run's."""
    return {"evaluate.max_steps": validate(dry_run_params()).longest_episode(TASK, DIST)}


def test_the_dry_run_keeps_the_papers_networks() -> None:
    """The cheap part: the shrunk params validate, and no network setting is shrunk."""
    paper, dry = compose_profile("paper", REPO / "conf"), dry_run_params()
    dry["evaluate"] |= {"max_steps": horizon()["evaluate.max_steps"]}
    validate(dry)
    assert horizon()["evaluate.max_steps"] < paper["evaluate"]["max_steps"] / 3
    for section in ("sim", "policy", "models", "high", "label_time"):
        assert dry[section] == paper[section], section
    every = dry["experiment"]["models"] + CELL_MODELS + SAME_CLASS
    assert sorted(every) == sorted(MODELS)  # every network
    assert dry["sim"]["obs_type"] == "image" and dry["high"]["image_encoder"] == "own"


@pytest.mark.parametrize("model", CELL_MODELS)
def test_a_model_off_the_dag_trains_and_acts_at_the_papers_sizes(model: str) -> None:
    """ACT-Vq and HACT at the paper's sizes on the dry run's images: a training step of the
    low level, then the policy queried at control steps (HACT: the regressor with its own
    ResNet, untrained)."""
    from hactvq.bench import _cell

    dry = dry_run_params()
    dry["evaluate"]["max_steps"] = horizon()["evaluate.max_steps"]
    row = _cell(validate(dry), model, steps=1, queries=1, warmup=0)  # a step, two queries
    assert row["model"] == model and row["obs"] == "image 240x320 x1"
    assert row["train_samples_per_s"] > 0 and row["infer_ms_per_step"] > 0


@pytest.mark.slow
def test_paper_preset_dry_run(tmp_path) -> None:
    repo = copy_repo(tmp_path / "repo")
    dvc(["config", "--local", "cache.type", "hardlink,copy"], repo)
    write_profile(repo, "paper", OVERRIDES | horizon())
    params = yaml.safe_load((repo / "params.yaml").read_text())
    stages = ran_stages(dvc(["repro"], repo).stdout)
    assert_every_group_ran(stages)
    exp = params["experiment"]
    variants = exp["models"] + [f"{m}_argmax" for m in exp["argmax_models"]]
    for variant in variants:
        path = repo / "reports" / "eval" / f"{TASK}-{DIST}-{variant}-s0.json"
        validate_eval_metrics(json.loads(path.read_text()), where=str(path))
    for model in exp["models"]:
        metrics = repo / "reports" / "metrics" / "train_gcact" / f"{TASK}-{DIST}-{model}-s0.json"
        assert json.loads(metrics.read_text())["steps"] == 2
    assert "Table I" in (repo / "reports" / "README.md").read_text()
