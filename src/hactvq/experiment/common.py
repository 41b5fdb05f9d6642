"""What the model stages share: the params each training reads (and their fingerprint), the
observation spec of a dataset, and the finished models: written as safetensors + JSON, read
back checked against the params."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hactvq.config import ObsSpec, Params
from hactvq.data.store import EpisodeStore
from hactvq.models.base import HACTModule, Level
from hactvq.models.networks import build_model_from_spec
from hactvq.models.pretrained import config_path, load_level, save_level
from hactvq.paths import Paths
from hactvq.registry import MODELS
from hactvq.training.checkpoint import check_fingerprint

LogFn = Callable[[dict[str, float], int], None]

# The params each training stage reads, as dvc.yaml declares them ({model}: the matrix model;
# tests/test_dvc_pipeline.py keeps the two in step). A model file records their values and
# hash, and its training seed (a matrix axis, so in the stage's command, not its params), so
# that no stage uses a model trained with other params or another seed.
TRAINED_BY: dict[Level, str] = {"low": "train_gcact", "high": "train_to"}
_SHARED_READS = (
    "experiment.device",
    "experiment.torch_threads",
    "sim.obs_type",
    "sim.cameras",
    "sim.image_height",
    "sim.image_width",
    "policy",
    "models.{model}",
)
STAGE_READS = {
    "train_gcact": (*_SHARED_READS, "train_gcact"),
    "train_to": (*_SHARED_READS, "high", "label_time", "train_to"),
}


# ------------------------------------------------------------------------- provenance


def stage_settings(p: Params, stage: str, paths: Paths) -> dict[str, Any]:
    """{"train_seed": 0, "train_gcact": {...}, ...}: the seed and the params `stage` reads."""
    dumped = p.model_dump(mode="json")
    model = str(paths.model)
    out: dict[str, Any] = {"train_seed": paths.seed}
    for dotted in STAGE_READS[stage]:
        key = dotted.format(model=model)
        node: Any = dumped
        for part in key.split("."):
            node = node[part]
        out[key] = node
    return out


def fingerprint(settings: dict[str, Any], data: Sequence[EpisodeStore] = ()) -> dict[str, str]:
    """{"params": sha256 of the settings, "data": sha256 of the input stores' manifests}."""
    out = {"params": _sha256_text(json.dumps(settings, sort_keys=True))}
    if data:
        digests = [d.digest for d in data]
        if any(d is None for d in digests):
            raise ValueError("fingerprint needs stores read from disk (with a manifest)")
        out["data"] = _sha256_text("+".join(str(d) for d in digests))
    return out


def _sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


# ------------------------------------------------------------------------- networks


def obs_spec(p: Params, store: EpisodeStore) -> ObsSpec:
    """What the networks are built for: the dataset's dimensions and the policy's cameras."""
    image = p.sim.obs_type == "image"
    return ObsSpec(
        obs_type=p.sim.obs_type,
        state_dim=int(store.data["qpos"].shape[1]),
        env_state_dim=int(store.data["env_state"].shape[1]),
        action_dim=int(store.data["action"].shape[1]),  # 14: 6 joints + gripper per arm
        cameras=list(p.sim.cameras) if image else [],
        image_hw=[p.sim.image_height, p.sim.image_width] if image else None,
    )


def high_reads_image_features(p: Params, model: str) -> bool:
    """Whether `model`'s high level reads its GC-ACT's frozen image features (which
    encode_codes then stores beside the codes) instead of the images."""
    hierarchical = MODELS[model].high is not None
    return hierarchical and p.sim.obs_type == "image" and p.high.image_encoder == "shared"


def load_trained(
    p: Params, paths: Paths, level: Level, data: Sequence[EpisodeStore] = ()
) -> tuple[HACTModule, dict[str, Any]]:
    """The finished model of `level` in `paths.model_dir` (its network and JSON config, read
    by models/pretrained.py's one loader), refused in one line if trained with other params
    or, given its training stores `data`, on other data."""
    net, cfg = load_level(paths.model_dir, level)
    settings = stage_settings(p, TRAINED_BY[level], paths)
    check_fingerprint(
        cfg, fingerprint(settings, data), config_path(paths.model_dir, level), settings
    )
    return net, cfg


# What a finished model's JSON config carries of the training's record: its provenance and
# how it was trained (no optimizer, no history: the learning curve is reports/curves/).
_PROVENANCE = ("fingerprint", "settings", "train", "step", "kept", "metrics", "low_model_sha256")


def save_model(directory: Path, record: Mapping[str, Any]) -> list[Path]:
    """Write a training's finished model (the loop's record, training/checkpoint.py) as
    `<level>.safetensors` and `<level>.json` in `directory` (models/pretrained.py): the one
    finished-model format, what `hactvq.load_policy` reads. Returns the two paths; the same
    record gives the same bytes."""
    net = build_model_from_spec(record["spec"])
    net.load_state_dict(record["model"])  # strict: the weights are those of the spec's network
    return save_level(directory, net, {k: record[k] for k in _PROVENANCE if k in record})
