"""End to end with camera images: the `image_smoke` profile (conf/image_smoke.yaml, 32x40
images, tiny networks) through `dvc repro` in a throw-away copy of the repository.

The high level reads the GC-ACT's image features: encode_codes stores them beside the codes,
train_to's model holds no CNN, and the rollouts run with one image-encoder pass per step."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from safetensors.torch import load_file

from hactvq.config import compose_profile, validate
from hactvq.data.store import EpisodeStore
from hactvq.reporting.metrics import validate_eval_metrics

from .conftest import REPO
from .pipeline_utils import assert_every_group_ran, copy_repo, dvc, ran_stages, write_profile


def test_image_smoke_profile_is_an_image_run_of_every_stage() -> None:
    """The cheap part: the profile composes to image observations with shared features."""
    p = validate(compose_profile("image_smoke", REPO / "conf"))
    assert p.sim.obs_type == "image" and p.sim.cameras == ["top"]
    assert p.high.image_encoder == "shared" and p.experiment.high_models == ["hact_vq"]
    assert p.experiment.argmax_models == ["hact_vq"] and "act" in p.experiment.models


@pytest.mark.slow
def test_image_smoke_profile_runs_the_whole_dag(tmp_path) -> None:
    repo = copy_repo(tmp_path / "repo")
    # MLflow off: the smoke run checks tracking; here it was a third of the run's time.
    params = write_profile(repo, "image_smoke", {"tracking.enabled": False})
    output = dvc(["repro"], repo).stdout
    stages = ran_stages(output)
    assert_every_group_ran(stages)
    lock = yaml.safe_load((repo / "dvc.lock").read_text())
    for name, stage in lock["stages"].items():
        for out in stage.get("outs", []):
            assert (repo / out["path"]).exists(), (name, out["path"])

    exp, sim = params["experiment"], params["sim"]
    for variant in ("act", "hact_vq", "hact_vq_argmax"):
        path = repo / "reports" / "eval" / f"transfer_cube-uniform-{variant}-s0.json"
        metrics = json.loads(path.read_text())
        validate_eval_metrics(metrics, where=str(path))
        assert metrics["episodes"] == params["evaluate"]["episodes"]
    assert exp["tasks"] == ["transfer_cube"] and exp["dists"] == ["uniform"]

    # encode_codes stored the GC-ACT's image features beside HACT-Vq's codes (not ACT's).
    run = "transfer_cube-uniform-hact_vq-s0"
    codes = EpisodeStore.open(
        repo / "data" / "codes" / f"{run}.zarr", required=(), required_meta=()
    )
    tokens = int(np.prod([(n - 1) // 32 + 1 for n in (sim["image_height"], sim["image_width"])]))
    assert codes.data["image_features"].shape == (
        codes.n_frames,
        tokens,
        params["policy"]["d_model"],
    )
    act = EpisodeStore.open(
        repo / "data" / "codes" / "transfer_cube-uniform-act-s0.zarr", required=(), required_meta=()
    )
    assert "image_features" not in act.data
    # the high level holds no CNN; the low level does
    high = load_file(repo / "models" / run / "high.safetensors")
    low = load_file(repo / "models" / run / "gcact.safetensors")
    assert not [k for k in high if "backbone" in k] and [k for k in low if "backbone" in k]

    assert ran_stages(dvc(["repro"], repo).stdout) == []  # nothing left to do
