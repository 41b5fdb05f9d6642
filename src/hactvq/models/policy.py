"""One policy interface for every model, plus the model registry and the eval variants.

Training uses the models directly: every model has ``forward(batch) -> (loss, metrics)``.
Evaluation wraps them in a policy (LeRobot style)::

    policy.reset()                           # at the start of every episode
    action = policy.select_action(obs)       # (B, action_dim), raw units, every env step

``select_action`` either queries a chunk every ``n_action_steps`` steps and executes it open
loop, or (``temporal_ensemble_coeff`` set, ``n_action_steps == 1``) queries every step and
averages all chunks that cover the current step with weights ``exp(-m * i)``, i = 0 the
oldest (ACT). The hierarchical policy re-chooses its codes at every query.

Kinds (``build_model``): ``act``, ``act_vq``, ``hact``, ``hact_vq`` (low level), ``to``
(TO-Transformer), ``hact_high`` (regressor). ``KIND_PARAMS[kind]`` lists the exact keyword
parameters of each kind; all are required (experiment settings have no code defaults).
Variants (``VARIANTS``): what ``evaluate`` runs, mapped to (low kind, high kind, mode).
"""

import inspect
from collections import deque
from collections.abc import Mapping
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

from hactvq.models.act import ACT
from hactvq.models.base import HACTModule, make_spec
from hactvq.models.gc_act import GCACT
from hactvq.models.to_transformer import HighLevelRegressor, TOTransformer

_OBS = (
    "obs_type",
    "state_dim",
    "env_state_dim",
    "cameras",
    "image_hw",
    "backbone_widths",
    "backbone_norm",
    "backbone_weights",
)
_TRANSFORMER = (
    "d_model",
    "n_heads",
    "dim_feedforward",
    "n_encoder_layers",
    "n_decoder_layers",
    "dropout",
)
_LOW = (*_OBS, "action_dim", *_TRANSFORMER, "n_latent_encoder_layers", "chunk_size")
_VQ = ("commitment_weight", "revive_dead_codes", "dead_code_window")

KIND_PARAMS: dict[str, tuple[str, ...]] = {
    "act": (*_LOW, "latent_dim", "kl_weight"),
    "act_vq": (*_LOW, "n_style_codes", "style_code_dim", "style_weight", *_VQ),
    "hact": (*_LOW, "subgoal_code_dim", "style_code_dim", "kl_weight"),
    "hact_vq": (
        *_LOW,
        "subgoal_code_dim",
        "style_code_dim",
        "n_subgoal_codes",
        "n_style_codes",
        "subgoal_weight",
        "style_weight",
        *_VQ,
    ),
    "to": (
        *_OBS,
        *_TRANSFORMER,
        "n_subgoal_codes",
        "n_style_codes",
        "n_time_bins",
        "bin_size",
        "style_ce_weight",
        "time_weight",
        "n_samples",
    ),
    "hact_high": (
        *_OBS,
        "d_model",
        "n_heads",
        "dim_feedforward",
        "n_encoder_layers",
        "dropout",
        "subgoal_code_dim",
        "style_code_dim",
    ),
}
_CLASSES: dict[str, type[HACTModule]] = {
    "act": ACT,
    "act_vq": ACT,
    "hact": GCACT,
    "hact_vq": GCACT,
    "to": TOTransformer,
    "hact_high": HighLevelRegressor,
}


def _check_params(kind: str, hyperparams: Mapping[str, Any]) -> None:
    if kind not in KIND_PARAMS:
        raise ValueError(f"unknown model kind {kind!r}; choose one of {sorted(KIND_PARAMS)}")
    expected = set(KIND_PARAMS[kind])
    missing, extra = sorted(expected - set(hyperparams)), sorted(set(hyperparams) - expected)
    if missing or extra:
        raise TypeError(f"model {kind!r}: missing parameters {missing}, unexpected {extra}")


def build_model(kind: str, **hyperparams: Any) -> HACTModule:
    """Build a model of ``kind`` from exactly the parameters in ``KIND_PARAMS[kind]``."""
    _check_params(kind, hyperparams)
    cls = _CLASSES[kind]
    sig = inspect.signature(cls.__init__).parameters
    full: dict[str, Any] = {n: None for n in sig if n not in ("self", "kind")}
    full |= hyperparams
    if "kind" in sig:
        full["kind"] = kind
    return cls(**full)


def expected_spec(kind: str, **hyperparams: Any) -> dict[str, Any]:
    """The ``spec()`` a model built with these parameters would have (no model is built)."""
    _check_params(kind, hyperparams)
    return make_spec(kind, hyperparams)


def build_model_from_spec(spec: Mapping[str, Any], **not_in_spec: Any) -> HACTModule:
    """Rebuild an (untrained) model from a saved ``spec()``, then load its state_dict.

    ``not_in_spec`` gives the settings a spec leaves out (``base.NOT_IN_SPEC``):
    ``backbone_weights`` defaults to None (the state_dict has the weights); a ``to`` model
    needs ``n_samples``.
    """
    params = {**spec["obs"], **spec["hyperparams"], "backbone_weights": None, **not_in_spec}
    return build_model(spec["kind"], **params)


class Variant(NamedTuple):
    low: str  # trained model kind
    high: str | None  # high-level model kind, None for the flat baselines
    mode: str | None  # TO selection mode


VARIANTS: dict[str, Variant] = {
    "act": Variant("act", None, None),
    "act_vq": Variant("act_vq", None, None),
    "hact": Variant("hact", "hact_high", None),
    "hact_vq_argmax": Variant("hact_vq", "to", "argmax"),
    "hact_vq": Variant("hact_vq", "to", "to"),
}


class TemporalEnsembler:
    """ACT's temporal ensembling: average every stored chunk's prediction for "now".

    A chunk queried ``a`` steps ago predicts the current step at index ``a``. Candidates are
    ordered oldest first and weighted ``exp(-coeff * i)`` (i = 0 the oldest), normalized.
    """

    def __init__(self, coeff: float, chunk_size: int) -> None:
        self.coeff = coeff
        self.chunk_size = chunk_size
        self.reset()

    def reset(self) -> None:
        self._chunks: list[Tensor] = []  # oldest first, each (B, k, A)
        self._ages: list[int] = []

    def update(self, chunk: Tensor) -> Tensor:
        self._chunks.append(chunk)
        self._ages.append(0)
        preds = torch.stack([c[:, a] for c, a in zip(self._chunks, self._ages, strict=True)])
        n = preds.shape[0]  # (n, B, A), oldest first
        w = torch.exp(-self.coeff * torch.arange(n, dtype=preds.dtype, device=preds.device))
        action = (w[:, None, None] * preds).sum(0) / w.sum()  # (B, A)
        self._ages = [a + 1 for a in self._ages]
        keep = [i for i, a in enumerate(self._ages) if a < self.chunk_size]
        self._chunks = [self._chunks[i] for i in keep]
        self._ages = [self._ages[i] for i in keep]
        return action


class ChunkPolicy(nn.Module):
    """Base: turns ``predict_action_chunk(obs) -> (B, k, A)`` into ``select_action``."""

    def __init__(
        self, chunk_size: int, n_action_steps: int, temporal_ensemble_coeff: float | None
    ) -> None:
        super().__init__()
        if not 1 <= n_action_steps <= chunk_size:
            raise ValueError(
                f"n_action_steps ({n_action_steps}) must be in [1, chunk_size ({chunk_size})]"
            )
        if temporal_ensemble_coeff is not None and n_action_steps != 1:
            raise ValueError(
                f"temporal ensembling queries every step: n_action_steps must be 1, "
                f"got {n_action_steps}"
            )
        self.chunk_size = chunk_size
        self.n_action_steps = n_action_steps
        self.ensembler = (
            None
            if temporal_ensemble_coeff is None
            else TemporalEnsembler(temporal_ensemble_coeff, chunk_size)
        )
        self._queue: deque[Tensor] = deque()

    def predict_action_chunk(self, obs: Mapping[str, Tensor]) -> Tensor:
        raise NotImplementedError

    def reset(self) -> None:
        """Forget queued actions and ensembling history (call at every episode start)."""
        self._queue.clear()
        if self.ensembler is not None:
            self.ensembler.reset()

    @torch.no_grad()
    def select_action(self, obs: Mapping[str, Tensor]) -> Tensor:
        """One raw-unit action ``(B, action_dim)`` for the current observation."""
        if self.training:
            raise RuntimeError("select_action needs policy.eval() (dropout/BatchNorm off)")
        if self.ensembler is not None:
            return self.ensembler.update(self.predict_action_chunk(obs))
        if not self._queue:
            chunk = self.predict_action_chunk(obs)  # (B, k, A)
            self._queue.extend(chunk[:, : self.n_action_steps].unbind(1))
        return self._queue.popleft()


class ACTPolicy(ChunkPolicy):
    """Flat ``act`` / ``act_vq`` policy."""

    def __init__(
        self, model: ACT, n_action_steps: int, temporal_ensemble_coeff: float | None
    ) -> None:
        super().__init__(
            model.spec()["hyperparams"]["chunk_size"], n_action_steps, temporal_ensemble_coeff
        )
        self.model = model

    def forward(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        return self.model(batch)

    def predict_action_chunk(self, obs: Mapping[str, Tensor]) -> Tensor:
        return self.model.predict_chunk(obs)


class HierarchicalPolicy(ChunkPolicy):
    """GC-ACT low level + a high level choosing its codes at every query.

    ``high`` is a ``TOTransformer`` (``mode`` "to" or "argmax") for ``hact_vq``, or a
    ``HighLevelRegressor`` (``mode`` None) for ``hact``. The two levels are trained apart, so
    ``forward`` is not defined here: train ``low`` and ``high`` with their own ``forward``.
    """

    def __init__(
        self,
        low: GCACT,
        high: TOTransformer | HighLevelRegressor,
        mode: str | None,
        n_action_steps: int,
        temporal_ensemble_coeff: float | None,
    ) -> None:
        super().__init__(low.chunk_size, n_action_steps, temporal_ensemble_coeff)
        _check_levels(low, high, mode)
        self.low = low
        self.high = high
        self.mode = mode
        self.last_codes: dict[str, Tensor] = {}  # for logging: the codes of the last query

    def forward(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        raise TypeError("HierarchicalPolicy is inference only: train .low and .high separately")

    def predict_action_chunk(self, obs: Mapping[str, Tensor]) -> Tensor:
        if isinstance(self.high, TOTransformer):
            codes = self.high.select_codes(obs, self.mode)  # type: ignore[arg-type]
            self.last_codes = codes
            return self.low.predict_chunk(obs, codes["h_index"], codes["z_index"])
        codes = self.high.select_codes(obs)
        self.last_codes = codes
        return self.low.predict_chunk(obs, codes["h_embed"], codes["z_embed"])


def _check_levels(low: GCACT, high: TOTransformer | HighLevelRegressor, mode: str | None) -> None:
    lo, hi = low.spec(), high.spec()
    for field in ("obs_type", "cameras", "image_hw", "state_dim", "env_state_dim"):
        if lo["obs"][field] != hi["obs"][field]:
            raise ValueError(
                f"low and high level disagree on obs.{field}: {lo['obs'][field]!r} vs "
                f"{hi['obs'][field]!r}"
            )
    if isinstance(high, TOTransformer):
        if low.kind != "hact_vq":
            raise ValueError(f"a TO-Transformer needs a 'hact_vq' low level, got {low.kind!r}")
        if mode not in ("to", "argmax"):
            raise ValueError(f"TO mode must be 'to' or 'argmax', got {mode!r}")
        for name in ("n_subgoal_codes", "n_style_codes"):
            if lo["hyperparams"][name] != hi["hyperparams"][name]:
                raise ValueError(
                    f"{name}: low level has {lo['hyperparams'][name]}, "
                    f"TO-Transformer has {hi['hyperparams'][name]}"
                )
    else:
        if low.kind != "hact":
            raise ValueError(f"the regressor needs a 'hact' low level, got {low.kind!r}")
        if mode is not None:
            raise ValueError(f"the hact regressor has no mode, got {mode!r}")
        for name in ("subgoal_code_dim", "style_code_dim"):
            if lo["hyperparams"][name] != hi["hyperparams"][name]:
                raise ValueError(
                    f"{name}: low level has {lo['hyperparams'][name]}, "
                    f"regressor has {hi['hyperparams'][name]}"
                )


def build_policy(
    variant: str,
    low: HACTModule,
    high: HACTModule | None,
    n_action_steps: int,
    temporal_ensemble_coeff: float | None,
) -> ChunkPolicy:
    """The evaluation policy of ``variant`` from its trained model(s)."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose one of {sorted(VARIANTS)}")
    v = VARIANTS[variant]
    if low.kind != v.low:
        raise ValueError(f"variant {variant!r} needs model {v.low!r}, got {low.kind!r}")
    if v.high is None:
        if high is not None:
            raise ValueError(f"variant {variant!r} has no high level")
        assert isinstance(low, ACT)
        return ACTPolicy(low, n_action_steps, temporal_ensemble_coeff)
    if high is None or high.kind != v.high:
        got = None if high is None else high.kind
        raise ValueError(f"variant {variant!r} needs a {v.high!r} high level, got {got!r}")
    assert isinstance(low, GCACT) and isinstance(high, TOTransformer | HighLevelRegressor)
    return HierarchicalPolicy(low, high, v.mode, n_action_steps, temporal_ensemble_coeff)
