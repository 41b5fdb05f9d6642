"""One policy interface for every model, and the one loader of a policy directory.

Training uses the networks directly: every one has ``forward(batch) -> (loss, metrics)``.
Evaluation wraps them in a policy (LeRobot style)::

    policy.reset()                           # at the start of every episode
    action = policy.select_action(obs)       # (B, action_dim), raw units, every env step

``select_action`` either queries a chunk every ``n_action_steps`` steps and executes it open
loop, or (``temporal_ensemble_coeff`` set, ``n_action_steps == 1``) queries every step and
averages all chunks that cover the current step with weights ``exp(-m * i)``, i = 0 the
oldest (ACT). The hierarchical policy re-chooses its codes at every query; when its high
level reads the GC-ACT's image features (``high.image_encoder: shared``), it computes them
once per query and gives them to both levels: one CNN pass per control step.

Which variants are evaluated is ``hactvq.registry``. The networks are built by networks.py
(``build_model``, ``build_model_from_spec`` and ``network_class``, importable from here too);
their files are read and written by pretrained.py, below this module: :func:`load_policy`
(``hactvq.load_policy``, ``Policy.from_pretrained``) puts a policy together from them.
"""

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from hactvq.config import EvaluateConfig, ObsSpec
from hactvq.models.act import ACT
from hactvq.models.base import HACTModule, Level
from hactvq.models.gc_act import GCACT
from hactvq.models.networks import build_model as build_model
from hactvq.models.networks import build_model_from_spec as build_model_from_spec
from hactvq.models.networks import network_class as network_class
from hactvq.models.pretrained import inference_settings, load_levels, save_policy_dir
from hactvq.models.selection import PAPER_RULE, SelectionRule
from hactvq.models.to_transformer import HighLevelRegressor, TOTransformer
from hactvq.registry import MODELS, VARIANTS


class TemporalEnsembler:
    """ACT's temporal ensembling: average every stored chunk's prediction for "now".

    A chunk queried ``a`` steps ago predicts the current step at index ``a``. Candidates are
    ordered oldest first and weighted ``exp(-coeff * i)`` (i = 0 the oldest), normalized per
    batch row. A row can :meth:`forget` the chunks stored so far (its codes changed) while the
    others keep theirs: the weights of its older chunks are masked, and as the normalization
    divides out the common factor ``exp(-coeff * i0)``, its average is that of a fresh start.
    """

    def __init__(self, coeff: float, chunk_size: int) -> None:
        self.coeff = coeff
        self.chunk_size = chunk_size
        self.reset()

    def reset(self) -> None:
        self._chunks: list[Tensor] = []  # oldest first, each (B, k, A)
        self._valid: list[Tensor] = []  # per chunk, (B,) bool: the row still averages it
        self._ages: list[int] = []

    def update(self, chunk: Tensor) -> Tensor:
        self._chunks.append(chunk)
        self._valid.append(torch.ones(chunk.shape[0], dtype=torch.bool, device=chunk.device))
        self._ages.append(0)
        preds = torch.stack([c[:, a] for c, a in zip(self._chunks, self._ages, strict=True)])
        n = preds.shape[0]  # (n, B, A), oldest first
        w = torch.exp(-self.coeff * torch.arange(n, dtype=preds.dtype, device=preds.device))
        w = w[:, None] * torch.stack(self._valid).to(preds.dtype)  # (n, B)
        action = (w[..., None] * preds).sum(0) / w.sum(0)[:, None]  # (B, A)
        self._ages = [a + 1 for a in self._ages]
        keep = [i for i, a in enumerate(self._ages) if a < self.chunk_size]
        self._chunks = [self._chunks[i] for i in keep]
        self._valid = [self._valid[i] for i in keep]
        self._ages = [self._ages[i] for i in keep]
        return action

    def forget(self, rows: Tensor) -> None:
        """Rows ``rows`` ((B,) bool) average only chunks stored from now on."""
        self._valid = [v & ~rows for v in self._valid]

    def keep_rows(self, rows: Tensor) -> None:
        """Keep the batch rows ``rows`` ((B',) indices), in that order; drop the others."""
        self._chunks = [c[rows] for c in self._chunks]
        self._valid = [v[rows] for v in self._valid]


@dataclass(frozen=True)
class PretrainedConfig:
    """What a policy is, beside its weights: ``policy.config``."""

    variant: str  # what is evaluated (hactvq.registry.VARIANTS): the model or a twin of it
    model: str  # the trained model (hactvq.registry.MODELS)
    obs: ObsSpec  # what it observes: state or images, dimensions, cameras
    evaluate: EvaluateConfig  # its inference settings (ensembling, TO's samples, code period)
    scene: dict[str, Any] | None = None  # its demos' render, settle_steps, fps (policy.json)


class ChunkPolicy(nn.Module):
    """Base: turns ``predict_action_chunk(obs) -> (B, k, A)`` into ``select_action``.

    ``ChunkPolicy.from_pretrained(dir)`` loads any trained policy (:func:`load_policy`);
    ``policy.save_pretrained(dir)`` writes one (the files of models/pretrained.py).
    """

    ev: EvaluateConfig
    # the scene its demos were rendered in (a loaded policy.json's), None when unknown
    scene: dict[str, Any] | None = None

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
        self.generators: list[torch.Generator] | None = None  # per batch row (reset(seeds))

    def predict_action_chunk(self, obs: Mapping[str, Tensor]) -> Tensor:
        raise NotImplementedError

    def networks(self) -> dict[Level, HACTModule]:
        """The trained network of each level."""
        raise NotImplementedError

    @property
    def config(self) -> PretrainedConfig:
        low = self.networks()["low"]
        argmax = getattr(self, "mode", None) == "argmax"
        paper = getattr(self, "paper_rule", False)
        variant = next(
            v
            for v, spec in VARIANTS.items()
            if spec.model == low.name and spec.argmax == argmax and spec.paper_rule == paper
        )
        return PretrainedConfig(variant, low.name, low.obs, self.ev, self.scene)

    @property
    def normalizer(self) -> nn.Module:
        """The low level's normalizer: the units of its observations and actions."""
        return self.networks()["low"].normalizer

    @classmethod
    def from_pretrained(cls, path: str | Path, **kwargs: Any) -> "ChunkPolicy":
        """``hactvq.load_policy(path, **kwargs)``, checked to be a ``cls``."""
        policy = load_policy(path, **kwargs)
        if not isinstance(policy, cls):
            raise ValueError(f"{path}: holds a {type(policy).__name__}, not a {cls.__name__}")
        return policy

    def save_pretrained(self, path: str | Path) -> list[Path]:
        """Write every level (safetensors + JSON) and ``policy.json``; returns the paths."""
        cfg = self.config
        return save_policy_dir(path, self.networks().values(), cfg.variant, cfg.evaluate, cfg.scene)

    def reset(self, seeds: Sequence[int] | None = None) -> None:
        """Forget queued actions and ensembling history (call at every episode start).

        ``seeds``: one per batch row, the episodes' seeds; each row then draws its random
        choices (the TO-Transformer's samples) from a generator of its own seed, so that an
        episode is the same alone or in a batch. ``None``: torch's global generator.
        """
        self._queue.clear()
        if self.ensembler is not None:
            self.ensembler.reset()
        self.generators = (
            None if seeds is None else [torch.Generator().manual_seed(int(s)) for s in seeds]
        )

    def keep_rows(self, rows: Tensor) -> None:
        """Go on with the batch rows ``rows`` ((B',) int64 indices) only, in that order: the
        episodes still running. Every per-row state (queued actions, ensembled chunks,
        generators, codes) is narrowed; the next ``select_action`` takes B' observations."""
        self._queue = deque(a[rows] for a in self._queue)
        if self.ensembler is not None:
            self.ensembler.keep_rows(rows)
        if self.generators is not None:
            self.generators = [self.generators[int(i)] for i in rows]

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


Policy = ChunkPolicy
"""The one policy interface (LeRobot's name): ``Policy.from_pretrained(dir)``."""


class ACTPolicy(ChunkPolicy):
    """Flat ``act`` / ``act_vq`` policy."""

    def __init__(self, model: ACT, ev: EvaluateConfig) -> None:
        super().__init__(model.chunk_size, ev.n_action_steps, ev.temporal_ensemble_coeff)
        self.model = model
        self.ev = ev

    def networks(self) -> dict[Level, HACTModule]:
        return {"low": self.model}

    def forward(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        return self.model(batch)

    def predict_action_chunk(self, obs: Mapping[str, Tensor]) -> Tensor:
        return self.model.predict_chunk(obs)


class HierarchicalPolicy(ChunkPolicy):
    """GC-ACT low level + a high level choosing its codes.

    ``high`` is a ``TOTransformer`` for ``hact_vq`` (of ``ev.n_samples`` draws, the one that
    ``ev.selection``'s rule keeps, models/selection.py; with ``paper_rule`` the paper's rule,
    ``PAPER_RULE``, and ``ev`` records it: `paper_rule_settings`; or ``argmax`` codes), or a
    ``HighLevelRegressor`` for ``hact``. The codes are chosen afresh once ``ev.code_period``
    control steps have passed since the last choice (1: at every query, the paper); with
    ``ev.ensemble_same_code`` a change of codes drops the ensembled chunks of the old ones.
    The two levels are trained apart, so ``forward`` is not defined here. A high level that
    reads image features (``high.reads_image_features``) gets the low level's, computed once
    per query for both.
    """

    def __init__(
        self,
        low: GCACT,
        high: TOTransformer | HighLevelRegressor,
        argmax: bool,
        ev: EvaluateConfig,
        paper_rule: bool = False,
    ) -> None:
        super().__init__(low.chunk_size, ev.n_action_steps, ev.temporal_ensemble_coeff)
        _check_levels(low, high, argmax, paper_rule)
        self.low = low
        self.high = high
        self.mode = "argmax" if argmax else "to"
        self.paper_rule = paper_rule
        self.ev = paper_rule_settings(ev) if paper_rule else ev  # what it runs under
        # which sampled pair the TO keeps: the paper's, or evaluate.selection's
        self.rule = PAPER_RULE if paper_rule else SelectionRule.from_config(ev)
        # control steps between two queries: one with ensembling, else the executed actions
        self.query_steps = 1 if self.ensembler is not None else ev.n_action_steps
        self.last_codes: dict[str, Tensor] = {}  # the codes in use (also for logging)
        self._age = 0  # control steps since the codes were chosen
        self.share_features = high.reads_image_features

    def networks(self) -> dict[Level, HACTModule]:
        return {"low": self.low, "high": self.high}

    def reset(self, seeds: Sequence[int] | None = None) -> None:
        super().reset(seeds)
        self.last_codes = {}
        self._age = 0

    def keep_rows(self, rows: Tensor) -> None:
        super().keep_rows(rows)
        self.last_codes = {k: v[rows] for k, v in self.last_codes.items()}

    def forward(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        raise TypeError("HierarchicalPolicy is inference only: train .low and .high separately")

    def predict_action_chunk(self, obs: Mapping[str, Tensor]) -> Tensor:
        # One CNN pass for both levels: the high level reads the GC-ACT's image features.
        features = self.low.image_features(obs) if self.share_features else None
        if not self.last_codes or self._age >= self.ev.code_period:
            codes = self._choose(obs if features is None else {**obs, "image_features": features})
            if self.ev.ensemble_same_code and self.ensembler is not None and self.last_codes:
                # the rows whose codes changed average only chunks predicted under the new ones
                self.ensembler.forget(_changed(self.last_codes, codes))
            self.last_codes, self._age = codes, 0
        self._age += self.query_steps
        if isinstance(self.high, TOTransformer):
            h, z = self.last_codes["h_index"], self.last_codes["z_index"]
        else:
            h, z = self.last_codes["h_embed"], self.last_codes["z_embed"]
        return self.low.predict_chunk(obs, h, z, image_features=features)

    def _choose(self, obs: Mapping[str, Tensor]) -> dict[str, Tensor]:
        if isinstance(self.high, TOTransformer):
            return self.high.select_codes(
                obs,
                self.mode,  # type: ignore[arg-type]
                self.ev.n_samples,
                self.rule,
                generators=self.generators,
            )
        return self.high.select_codes(obs)


def _changed(old: Mapping[str, Tensor], new: Mapping[str, Tensor]) -> Tensor:
    """Per batch row ((B,) bool), whether the discrete codes (or, for hact, the embeddings)
    differ."""
    keys = ("h_index", "z_index") if "h_index" in new else ("h_embed", "z_embed")
    rows = torch.zeros(new[keys[0]].shape[0], dtype=torch.bool, device=new[keys[0]].device)
    for k in keys:
        a, b = old[k], new[k]
        rows |= (a != b) if a.dim() == 1 else (a != b).any(dim=1)
    return rows


def _check_levels(
    low: HACTModule, high: HACTModule, argmax: bool, paper_rule: bool = False
) -> None:
    """Both levels of one model, built for one obs layout and one model section."""
    lo, hi = low.spec(), high.spec()
    if lo["level"] != "low" or hi["level"] != "high" or lo["model"] != hi["model"]:
        raise ValueError(
            f"levels do not pair: {lo['model']!r} {lo['level']} with {hi['model']!r} {hi['level']}"
        )
    # policy: a high level reads the low level's image features (or has its backbone's layout)
    for key in ("obs", "model", "policy"):
        a = lo["obs"] if key == "obs" else lo["config"][key]
        b = hi["obs"] if key == "obs" else hi["config"][key]
        diff = sorted(k for k in a if a[k] != b.get(k))
        if diff:
            raise ValueError(
                f"low and high level disagree on {key} {diff}: "
                f"{[a[k] for k in diff]} vs {[b.get(k) for k in diff]}"
            )
    if argmax and not MODELS[lo["model"]].argmax:
        raise ValueError(f"model {lo['model']!r} has no argmax variant")
    if paper_rule and not MODELS[lo["model"]].paper_rule:
        raise ValueError(f"model {lo['model']!r} has no paper-rule variant")
    if paper_rule and argmax:
        raise ValueError("argmax codes choose among no samples: no selection rule to replace")


PAPER_SELECTION = {"selection": "floor", "min_pair_prob": 0.0}
"""`selection.PAPER_RULE` as `evaluate.*` settings: the least expected time among all samples."""


def paper_rule_settings(ev: EvaluateConfig) -> EvaluateConfig:
    """`ev` with the paper's selection rule (`PAPER_SELECTION`), every other setting kept:
    what a paper-rule variant runs under, and what its eval JSON and policy.json record.
    (The floor rule reads no `relative_floor` or `risk_weight`: they stay as `ev` has them.)"""
    return ev.model_copy(update=PAPER_SELECTION)


def variant_settings(variant: str, ev: EvaluateConfig) -> EvaluateConfig:
    """The inference settings `variant` (hactvq.registry.VARIANTS) runs under, given the
    params' `ev`: `ev` itself, or for a paper-rule variant `paper_rule_settings(ev)`."""
    return paper_rule_settings(ev) if VARIANTS[variant].paper_rule else ev


def build_policy(
    variant: str, low: HACTModule, high: HACTModule | None, ev: EvaluateConfig
) -> ChunkPolicy:
    """The evaluation policy of ``variant`` from its trained network(s)."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose one of {list(VARIANTS)}")
    v = VARIANTS[variant]
    if low.name != v.model or low.level != "low":
        raise ValueError(f"variant {variant!r} needs a {v.model!r} low level, got {low.name!r}")
    if MODELS[v.model].high is None:
        if high is not None:
            raise ValueError(f"variant {variant!r} has no high level")
        assert isinstance(low, ACT)
        return ACTPolicy(low, ev)
    if high is None:
        raise ValueError(f"variant {variant!r} needs a {v.model!r} high level")
    _check_levels(low, high, v.argmax, v.paper_rule)  # before the classes: one line
    assert isinstance(low, GCACT) and isinstance(high, TOTransformer | HighLevelRegressor)
    return HierarchicalPolicy(low, high, v.argmax, ev, v.paper_rule)


def load_policy(
    path: str | Path,
    variant: str | None = None,
    evaluate: EvaluateConfig | None = None,
    params: str | Path = "params.yaml",
    device: str | torch.device = "cpu",
) -> ChunkPolicy:
    """A ready policy from a policy directory, e.g. ``models/transfer_cube-uniform-hact_vq-s0``.

    Returns a policy in eval mode (``reset()``, ``select_action(obs)``) holding its networks,
    their normalizer (``policy.normalizer``) and its config (``policy.config``: variant,
    model, observations, inference settings). ``variant``: what to evaluate (default:
    ``policy.json``'s, else the trained model itself; ``hact_vq_argmax`` for argmax codes,
    ``hact_vq_paper`` for the paper's selection rule).
    ``evaluate``: the inference settings; default ``policy.json``'s, else the ``evaluate``
    section of ``params``. A hierarchical model needs both levels, trained on one another.
    Every problem with the files is one ``PretrainedError`` line (models/pretrained.py).
    """
    low, high, saved = load_levels(path, device)
    chosen = variant or saved.get("variant") or low.name
    ev = evaluate or inference_settings(Path(path), saved, params)
    policy = build_policy(chosen, low, high, ev).to(device).eval()
    policy.scene = saved.get("scene")  # policy.config.scene: where hactvq.rollout runs it
    return policy
