"""What every model shares: a ``spec()`` for checkpoint compatibility and raw-unit I/O.

``spec()`` is a plain, JSON-safe dict::

    {"kind": "hact_vq",
     "obs": {"obs_type": "state", "state_dim": 14, "env_state_dim": 7, "action_dim": 14,
             "cameras": [], "image_hw": None},
     "hyperparams": {"d_model": 128, ...}}

``check_compatible(saved, expected)`` raises ``ValueError`` with one line naming the first
mismatching field, e.g. ``checkpoint is model 'act' but params ask for 'hact_vq'``.

Models receive batches and observations in *raw units* (docs/contracts.md) and normalize
inside, with statistics held as buffers (normalizer.py).
"""

from collections.abc import Mapping
from typing import Any

from torch import Tensor, nn

from hactvq.models.normalizer import Normalizer

OBS_FIELDS = ("obs_type", "state_dim", "env_state_dim", "action_dim", "cameras", "image_hw")
# Not part of what a checkpoint *is*: backbone_weights only initializes weights that the
# checkpoint already holds; n_samples (TO draws at inference) changes no weight, so it can be
# varied at evaluation without retraining.
NOT_IN_SPEC = ("backbone_weights", "n_samples")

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


def make_spec(kind: str, params: Mapping[str, Any]) -> dict[str, Any]:
    obs = {k: to_plain(params[k]) for k in OBS_FIELDS if k in params}
    hyper = {
        k: to_plain(v) for k, v in params.items() if k not in OBS_FIELDS and k not in NOT_IN_SPEC
    }
    return {"kind": kind, "obs": obs, "hyperparams": dict(sorted(hyper.items()))}


def check_compatible(saved_spec: Mapping[str, Any], expected_spec: Mapping[str, Any]) -> None:
    """Raise ``ValueError`` naming the first field where a checkpoint differs from the params."""
    saved_kind, expected_kind = saved_spec.get("kind"), expected_spec.get("kind")
    if saved_kind != expected_kind:
        raise ValueError(f"checkpoint is model {saved_kind!r} but params ask for {expected_kind!r}")
    for section in ("obs", "hyperparams"):
        saved = to_plain(saved_spec.get(section, {}))
        expected = to_plain(expected_spec.get(section, {}))
        for key in sorted(set(saved) | set(expected)):
            if key not in saved:
                raise ValueError(
                    f"checkpoint has no field '{section}.{key}' but params set it to "
                    f"{expected[key]!r}"
                )
            if key not in expected:
                raise ValueError(
                    f"checkpoint field '{section}.{key}' = {saved[key]!r} is not in the params"
                )
            if saved[key] != expected[key]:
                raise ValueError(
                    f"checkpoint field '{section}.{key}' is {saved[key]!r} "
                    f"but params ask for {expected[key]!r}"
                )


class HACTModule(nn.Module):
    """Base class: holds the spec and the normalizer, normalizes observations."""

    kind: str
    normalizer: Normalizer

    def _init_base(
        self, kind: str, params: Mapping[str, Any], norm_dims: Mapping[str, int]
    ) -> None:
        self.kind = kind
        self._spec = make_spec(kind, params)
        self.normalizer = Normalizer(norm_dims, STD_FLOOR)

    def spec(self) -> dict[str, Any]:
        return {
            "kind": self._spec["kind"],
            "obs": dict(self._spec["obs"]),
            "hyperparams": dict(self._spec["hyperparams"]),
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
                    f"{self.kind}: input is missing {name!r} (needs "
                    f"{[prefix + k for k in self._obs_keys()]})"
                )
            value = obs[name]
            out[key] = value if key == "images" else self.normalizer.normalize(key, value)
        return out
