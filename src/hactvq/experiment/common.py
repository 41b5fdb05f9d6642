"""What the model stages share: the params each training reads (and their fingerprint), the
observation spec of a dataset, the finished low-level model, and its safetensors export."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hactvq.config import ObsSpec, Params
from hactvq.data.store import EpisodeStore
from hactvq.io import file_sha256
from hactvq.models.networks import build_model_from_spec
from hactvq.models.pretrained import save_level
from hactvq.paths import Paths
from hactvq.registry import MODELS
from hactvq.training.checkpoint import load_model

LogFn = Callable[[dict[str, float], int], None]

# The params each training stage reads, as dvc.yaml declares them ({model}: the matrix model;
# tests/test_dvc_pipeline.py keeps the two in step). A model file records their values and
# hash, and its training seed (a matrix axis, so in the stage's command, not its params), so
# that no stage uses a model trained with other params or another seed.
_SHARED_READS = (
    "experiment.device", "experiment.torch_threads", "sim.obs_type",
    "sim.cameras", "sim.image_height", "sim.image_width", "policy", "models.{model}",
)  # fmt: skip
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


def load_low_level(p: Params, paths: Paths, store: EpisodeStore | None = None) -> dict[str, Any]:
    """The finished low-level model file, refused (one line) if trained with other params or,
    given its training `store`, on other data."""

    settings = stage_settings(p, "train_gcact", paths)
    return load_model(paths.gcact_ckpt, fingerprint(settings, [store] if store else []),
                      settings)  # fmt: skip


# What the safetensors config carries of the model file: where it came from and how it was
# trained (no optimizer, no history: the learning curve is reports/curves/).
_PROVENANCE = ("fingerprint", "settings", "train", "step", "metrics", "low_model_sha256")


def export_model(model_file: Path) -> list[Path]:
    """Write a finished model file (`gcact.pt`, `high.pt`) as `<level>.safetensors` and
    `<level>.json` beside it (models/pretrained.py), what `hactvq.load_policy` reads. Returns
    the two paths. The same model file gives the same bytes."""
    ckpt = load_model(model_file)
    net = build_model_from_spec(ckpt["spec"])
    net.load_state_dict(ckpt["model"])
    meta = {"source": model_file.name, "source_sha256": file_sha256(model_file),
            **{k: ckpt[k] for k in _PROVENANCE if k in ckpt}}  # fmt: skip
    return save_level(model_file.parent, net, meta)
