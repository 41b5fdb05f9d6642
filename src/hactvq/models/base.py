"""What every network shares: built from config objects, a ``spec()`` to rebuild it, raw units.

A network is built from an ``ObsSpec`` (the dataset's layout) and validated params sections,
one constructor argument each; ``SECTIONS`` says where each argument lives in params
(``{model}``: the trained model's own section, ``models.<name>``), so ``policy.build_model``
builds any network from ``Params`` and ``policy.build_model_from_spec`` from a model file.
``spec()`` is a plain, JSON-safe dict::

    {"model": "hact_vq", "level": "high",          # registry name; "low" or "high"
     "obs": {"obs_type": "state", "state_dim": 14, ...},
     "config": {"policy": {...}, "high": {...}, "model": {...}, "time": {...}}}

Models receive batches and observations in *raw units* (docs/contracts.md) and normalize
inside, with statistics held as buffers (normalizer.py).
"""

from collections.abc import Mapping
from typing import Any, ClassVar, Literal

from pydantic import BaseModel
from torch import Tensor, nn

from hactvq.config import ObsSpec, model_name_of
from hactvq.models.backbones import ResNet18
from hactvq.models.normalizer import Normalizer

Level = Literal["low", "high"]
STD_FLOOR = 1e-2  # ACT's clamp for per-dimension std (https://github.com/tonyzhaozh/act, utils.py)


def to_plain(value: Any) -> Any:
    """Tuples -> lists, numpy scalars -> python, recursively: a spec equals its own JSON round
    trip, and specs compare by value."""
    if isinstance(value, tuple | list):
        return [to_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): to_plain(v) for k, v in value.items()}
    if hasattr(value, "item") and callable(value.item) and getattr(value, "ndim", 1) == 0:
        return value.item()
    return value


class HACTModule(nn.Module):
    """Base class: holds the spec and the normalizer, normalizes observations."""

    LEVEL: ClassVar[Level]
    SECTIONS: ClassVar[dict[str, str]]  # constructor argument -> its params section
    name: str  # the trained model this network belongs to (hactvq.registry.MODELS)
    obs: ObsSpec
    normalizer: Normalizer

    def _init_base(
        self, obs: ObsSpec, configs: Mapping[str, BaseModel], norm_dims: Mapping[str, int]
    ) -> None:
        if set(configs) != set(self.SECTIONS):
            raise TypeError(f"{type(self).__name__} takes {sorted(self.SECTIONS)}")
        self.name = model_name_of(configs["model"])
        self.obs = obs
        self._configs = dict(configs)
        self.normalizer = Normalizer(norm_dims, STD_FLOOR)

    @property
    def level(self) -> Level:
        return self.LEVEL

    def spec(self) -> dict[str, Any]:
        return {
            "model": self.name,
            "level": self.LEVEL,
            "obs": self.obs.model_dump(mode="json"),
            "config": {k: self._configs[k].model_dump(mode="json") for k in self.SECTIONS},
        }

    def param_groups(self) -> dict[str, list[nn.Parameter]]:
        """{"backbone": the ResNet's parameters}, trained at ``train_*.backbone_lr`` (ACT: 1e-5
        for its pretrained ResNet); the training loop puts every other parameter at ``lr``."""
        return {
            "backbone": [
                p for m in self.modules() if isinstance(m, ResNet18) for p in m.parameters()
            ]
        }

    def set_normalizer_stats(self, stats: Mapping[str, Mapping[str, Any]]) -> None:
        """Set ``{key: {"mean", "std"}}`` for every key in ``normalizer.dims``."""
        self.normalizer.set_stats(stats)

    def _obs_keys(self) -> list[str]:
        raise NotImplementedError

    def normalize_obs(self, obs: Mapping[str, Tensor], prefix: str = "") -> dict[str, Tensor]:
        """Pick ``{prefix}qpos`` etc. out of a batch/obs dict and normalize the state keys."""
        out: dict[str, Tensor] = {}
        for key in self._obs_keys():
            name = prefix + key
            if name not in obs:
                raise KeyError(
                    f"{self.name} {self.LEVEL} level: input is missing {name!r} (needs "
                    f"{[prefix + k for k in self._obs_keys()]})"
                )
            value = obs[name]
            raw = key in ("images", "image_features")  # in [0, 1]; the low level's outputs
            out[key] = value if raw else self.normalizer.normalize(key, value)
        return out
