"""Tiny networks for the model and training tests: validated params, built like the pipeline's."""

from __future__ import annotations

import copy
import functools
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hactvq.config import ObsSpec, Params, compose_profile, validate

CONF = Path(__file__).resolve().parents[1] / "conf"


@functools.cache
def _smoke_raw() -> str:
    return json.dumps(compose_profile("smoke", CONF))


def tiny_params(
    sizes: Mapping[str, Any], vq: Mapping[str, Any], overrides: Mapping[str, Any] | None = None
) -> Params:
    """The smoke preset with `sizes` merged into its sections (`sizes["models"][m]` into each
    model section, `vq` into every quantizer), then `overrides` by dotted key, validated."""
    raw = json.loads(_smoke_raw())
    for section, values in sizes.items():
        for key, value in values.items():
            if section == "models":
                raw["models"][key].update(copy.deepcopy(value))
            else:
                raw[section][key] = copy.deepcopy(value)
    for section in raw["models"].values():
        if "vq" in section:
            section["vq"] = {**section["vq"], **vq}
    for dotted, value in (overrides or {}).items():
        *parents, key = dotted.split(".")
        node = raw
        for part in parents:
            node = node[part]
        node[key] = value
    return validate(raw)


def obs_spec(obs_type: str = "state", **overrides: Any) -> ObsSpec:
    """14-D qpos and actions; two 32x40 cameras in image mode."""
    image = obs_type == "image"
    return ObsSpec(**{
        "obs_type": obs_type, "state_dim": 14, "env_state_dim": 7, "action_dim": 14,
        "cameras": ["top", "left"] if image else [], "image_hw": [32, 40] if image else None,
        **overrides,
    })  # fmt: skip


def save_trained(directory: Path, *nets: Any) -> None:
    """What the training stages leave in models/<run>/: each network's finished model file
    (`gcact.pt`, `high.pt`) and its export (safetensors + JSON), written as train_gcact and
    train_to write them (training/checkpoint.py, experiment/common.py: export_model)."""
    from hactvq.experiment.common import export_model
    from hactvq.io import file_sha256
    from hactvq.training.checkpoint import FORMAT_VERSION, save_checkpoint

    for net in nets:
        path = directory / ("gcact.pt" if net.level == "low" else "high.pt")
        link = {"low_model_sha256": file_sha256(directory / "gcact.pt")} \
            if net.level == "high" else {}  # fmt: skip
        save_checkpoint(path, {
            "format_version": FORMAT_VERSION, "kind": "model", "finished": True,
            "fingerprint": {"params": "test"}, "settings": {}, "model": net.state_dict(),
            "spec": net.spec(), "normalizer": None, "train": {}, "step": 0, "metrics": {},
            "history": [], **link,
        })  # fmt: skip
        export_model(path)
