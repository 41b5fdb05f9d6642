"""What the model stages share: the params each training reads (and their fingerprint), the
observation spec of a dataset, and the finished low-level model."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from typing import Any

from hactvq.config import ObsSpec, Params
from hactvq.data.store import EpisodeStore
from hactvq.paths import Paths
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


def load_low_level(p: Params, paths: Paths, store: EpisodeStore | None = None) -> dict[str, Any]:
    """The finished low-level model file, refused (one line) if trained with other params or,
    given its training `store`, on other data."""

    settings = stage_settings(p, "train_gcact", paths)
    return load_model(paths.gcact_ckpt, fingerprint(settings, [store] if store else []),
                      settings)  # fmt: skip
