"""The networks of every model, built from params or from a model file's ``spec``.

Which network a model has at each level is ``hactvq.registry``; each network's ``SECTIONS``
says which params sections build it. Below both the policies (policy.py) and the policy files
(pretrained.py), which build networks from here.
"""

import importlib
from collections.abc import Mapping
from typing import Any

from hactvq.config import ObsSpec, Params, section_at, section_type
from hactvq.models.base import HACTModule, Level
from hactvq.registry import MODELS


def network_class(model: str, level: Level) -> type[HACTModule]:
    """The class of `model`'s network at `level` ("low": train_gcact, "high": train_to)."""
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; choose one of {list(MODELS)}")
    where = MODELS[model].low if level == "low" else MODELS[model].high
    if where is None:
        raise ValueError(f"model {model!r} has no high level")
    module, name = where.rsplit(".", 1)
    return getattr(importlib.import_module(f"hactvq.models.{module}"), name)


def build_model(p: Params, model: str, level: Level, obs: ObsSpec) -> HACTModule:
    """`model`'s network at `level`, built from its params sections for the data `obs`."""
    cls = network_class(model, level)
    sections = {arg: section_at(p, path.format(model=model)) for arg, path in cls.SECTIONS.items()}
    return cls(obs, **sections)


def build_model_from_spec(spec: Mapping[str, Any]) -> HACTModule:
    """An untrained network with the architecture a model file's ``spec`` records (load its
    state_dict next). The sections are validated again, so a hand-edited spec fails here."""
    cls = network_class(spec["model"], spec["level"])
    sections = {
        arg: section_type(path.format(model=spec["model"])).model_validate(spec["config"][arg])
        for arg, path in cls.SECTIONS.items()
    }
    return cls(ObsSpec.model_validate(spec["obs"]), **sections)
