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
    return ObsSpec(
        **{
            "obs_type": obs_type,
            "state_dim": 14,
            "env_state_dim": 7,
            "action_dim": 14,
            "cameras": ["top", "left"] if image else [],
            "image_hw": [32, 40] if image else None,
            **overrides,
        }
    )


def trained_record(net: Any, **extra: Any) -> dict[str, Any]:
    """A finished training's record of `net`, as the loop hands it to its `save_model`
    (training/loop.py), with `extra` keys (fingerprint, settings, low_model_sha256, ...)."""
    return {
        "fingerprint": {"params": "test"},
        "settings": {},
        "model": net.state_dict(),
        "spec": net.spec(),
        "train": {},
        "step": 0,
        "metrics": {},
        **extra,
    }


def save_trained(directory: Path, *nets: Any) -> None:
    """What the training stages leave in models/<run>/: each network's finished model
    (safetensors + JSON), written as train_gcact and train_to write them
    (experiment/common.py: save_model), the high level linked to the low level's codes."""
    from hactvq.experiment.common import save_model
    from hactvq.models.pretrained import model_sha256

    for net in nets:
        link = {"low_model_sha256": model_sha256(directory, "low")} if net.level == "high" else {}
        save_model(directory, trained_record(net, **link))
