"""High-level policies: the TO-Transformer (paper Sec. IV-B, eqs. 8-10) and, for the
continuous ``hact`` baseline, a regressor of the h and z embeddings.

TO-Transformer: an encoder over the current observation (image tokens in image mode, as the
paper does; qpos + env_state tokens in state mode) and a *causal* decoder over three tokens::

    position 0: subgoal query              -> p(h | s)          (n_subgoal_codes logits)
    position 1: embed_h(h) + style query   -> p(z | s, h)       (n_style_codes logits)
    position 2: embed_z(z) + time query    -> p(T-bin | s, h, z) (n_time_bins logits)

The queries are the learned positions of the three slots. The causal mask makes position 1
see only (query_h, h) and position 2 see (query_h, h, z), so one teacher-forced pass trains all
three heads (loss = CE_h + c3 * CE_z + c4 * CE_time), and at inference the prefixes give the
autoregressive chain. h and z enter through the TO's own index embeddings: the GC-ACT codebooks
are frozen lookup tables, so a learned embedding of the index carries the same information
without coupling the two checkpoints. (The authors sampled h and z independently; §9.5.)

Inference (``select_codes``):

* ``mode="to"``: draw ``n_samples`` pairs in one batched pass (h ~ p(h|s), then z ~ p(z|s,h)
  with the observation memory repeated per sample), score each by its expected remaining time
  ``sum_b p_b * (b + 0.5) * bin_size`` (steps), keep the pair with the least, per batch row
  (the paper), or the one another rule of models/selection.py keeps (``evaluate.selection``);
* ``mode="argmax"``: h = argmax p(h|s), z = argmax p(z|s,h) (the ``hact_vq_argmax`` variant).

Image tokens (``high.image_encoder``): ``shared`` reads the GC-ACT's frozen image features
(``image_features (B, N_img, policy.d_model)``, stored by encode_codes, computed once per
control step by the hierarchical policy) through a linear map; ``own`` runs a ResNet-18 of its
own on the images (the paper). Both high levels (TO and the regressor) take ``policy`` for it:
the backbone and augmentation of ``own``, the feature width and grid of ``shared``.
"""

from collections.abc import Mapping, Sequence
from typing import ClassVar, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from hactvq.config import (
    HactConfig,
    HactVqConfig,
    HighConfig,
    LabelTimeConfig,
    ObsSpec,
    PolicyConfig,
)
from hactvq.models.backbones import ImageInput, ObservationEncoder
from hactvq.models.base import HACTModule, Level
from hactvq.models.layers import TransformerDecoder, TransformerEncoder, causal_mask
from hactvq.models.selection import PAPER_RULE, SelectionRule, choose

SelectMode = Literal["to", "argmax"]


def high_obs_encoder(obs: ObsSpec, policy: PolicyConfig, high: HighConfig) -> ObservationEncoder:
    # Paper Sec. V-A: the high level sees the images only; in state mode it sees the state.
    image_input: ImageInput = "features" if high.image_encoder == "shared" else "images"
    return ObservationEncoder(
        obs, policy, high.d_model, use_qpos=obs.obs_type == "state", image_input=image_input
    )


class _HighLevel(HACTModule):
    obs_encoder: ObservationEncoder

    @property
    def reads_image_features(self) -> bool:
        """Whether it reads its low level's ``image_features`` instead of the images."""
        return self.obs_encoder.reads_features


class TOTransformer(_HighLevel):
    """Time-Optimization Transformer: HACT-Vq's high level, over its ``models.hact_vq`` codes."""

    LEVEL: ClassVar[Level] = "high"
    SECTIONS: ClassVar[dict[str, str]] = {
        "policy": "policy",
        "high": "high",
        "model": "models.{model}",
        "time": "label_time",
    }

    def __init__(
        self,
        obs: ObsSpec,
        policy: PolicyConfig,
        high: HighConfig,
        model: HactVqConfig,
        time: LabelTimeConfig,
    ) -> None:
        super().__init__()
        configs = {"policy": policy, "high": high, "model": model, "time": time}
        self._init_base(obs, configs, obs.state_dims(qpos=obs.obs_type == "state"))
        self.n_subgoal_codes = model.n_subgoal_codes
        self.n_style_codes = model.n_style_codes
        self.n_time_bins = time.n_bins
        self.bin_size = time.bin_size
        self.style_ce_weight = high.style_ce_weight
        self.time_weight = high.time_weight
        d = high.d_model
        self.obs_encoder = high_obs_encoder(obs, policy, high)
        self.encoder = TransformerEncoder(high, high.n_encoder_layers)
        self.decoder = TransformerDecoder(high, high.n_decoder_layers)
        self.queries = nn.Parameter(torch.randn(1, 3, d) * 0.02)  # subgoal, style, time
        self.start = nn.Parameter(torch.zeros(1, 1, d))
        self.h_embed = nn.Embedding(model.n_subgoal_codes, d)
        self.z_embed = nn.Embedding(model.n_style_codes, d)
        self.h_head = nn.Linear(d, model.n_subgoal_codes)
        self.z_head = nn.Linear(d, model.n_style_codes)
        self.time_head = nn.Linear(d, time.n_bins)
        self.register_buffer(
            "bin_centres",
            (torch.arange(time.n_bins, dtype=torch.float32) + 0.5) * time.bin_size,
            persistent=False,
        )  # (n_bins,) steps

    def _obs_keys(self) -> list[str]:
        return self.obs_encoder.required_keys()

    # ---------------------------------------------------------------- pieces
    def encode_obs(self, obs: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        tokens, pos = self.obs_encoder(self.normalize_obs(obs))  # (B, L, D), (1, L, D)
        return self.encoder(tokens, pos), pos  # memory (B, L, D)

    def _run_decoder(
        self, memory: Tensor, pos: Tensor, h: Tensor | None, z: Tensor | None
    ) -> Tensor:
        """Decode the prefix [start, emb(h)?, emb(z)?] causally -> outputs (B, T, D)."""
        b = memory.shape[0]
        tokens = [self.start.expand(b, -1, -1)]  # (B, 1, D)
        if h is not None:
            tokens.append(self.h_embed(h).unsqueeze(1))  # (B, 1, D)
            if z is not None:
                tokens.append(self.z_embed(z).unsqueeze(1))  # (B, 1, D)
        x = torch.cat(tokens, dim=1)  # (B, T, D)
        t = x.shape[1]
        return self.decoder(
            x,
            memory,
            query_pos=self.queries[:, :t].expand(b, -1, -1),
            memory_pos=pos,
            self_attn_mask=causal_mask(t, x.device),
        )  # (B, T, D)

    # Three overridable steps of the chain (the tests replace them with hand-built logits).
    def h_logits(self, memory: Tensor, pos: Tensor) -> Tensor:
        return self.h_head(self._run_decoder(memory, pos, None, None)[:, 0])  # (B, n_h)

    def z_logits(self, memory: Tensor, pos: Tensor, h: Tensor) -> Tensor:
        return self.z_head(self._run_decoder(memory, pos, h, None)[:, 1])  # (B, n_z)

    def time_logits(self, memory: Tensor, pos: Tensor, h: Tensor, z: Tensor) -> Tensor:
        return self.time_head(self._run_decoder(memory, pos, h, z)[:, 2])  # (B, n_bins)

    def expected_time(self, time_logits: Tensor) -> Tensor:
        """Expected remaining steps ``sum_b p_b (b + 0.5) bin_size``: ``(...,)``."""
        return time_logits.softmax(dim=-1) @ self.bin_centres

    @staticmethod
    def _per_distinct(row: Tensor, codes: tuple[Tensor, ...], decode) -> Tensor:  # type: ignore[no-untyped-def]
        """``decode(rows, *codes)`` once per distinct (row, codes...) -> (M, ...), in order."""
        first, inverse = _distinct(row, *codes)  # (U,), (M,)
        return decode(row[first], *(c[first] for c in codes))[inverse]

    # ---------------------------------------------------------------- training
    def forward(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        """Teacher-forced CE_h + c3 CE_z + c4 CE_time on ``h_index``, ``z_index``, ``time_bin``."""
        memory, pos = self.encode_obs(batch)  # (B, L, D)
        h, z, t = batch["h_index"].long(), batch["z_index"].long(), batch["time_bin"].long()
        out = self._run_decoder(memory, pos, h, z)  # (B, 3, D)
        ce_h = F.cross_entropy(self.h_head(out[:, 0]), h)
        ce_z = F.cross_entropy(self.z_head(out[:, 1]), z)
        ce_t = F.cross_entropy(self.time_head(out[:, 2]), t)
        loss = ce_h + self.style_ce_weight * ce_z + self.time_weight * ce_t
        return loss, {
            "loss": loss.item(),
            "ce_h": ce_h.item(),
            "ce_z": ce_z.item(),
            "ce_time": ce_t.item(),
        }

    # ---------------------------------------------------------------- inference
    @torch.no_grad()
    def select_codes(
        self,
        obs: Mapping[str, Tensor],
        mode: SelectMode,
        n_samples: int,
        rule: SelectionRule = PAPER_RULE,
        generators: Sequence[torch.Generator] | None = None,
    ) -> dict[str, Tensor]:
        """Choose (h, z) per batch row -> ``h_index (B,)``, ``z_index (B,)``,
        ``expected_time (B,)`` in steps and ``pair_prob (B,)`` = p(h|s) p(z|s,h).

        ``n_samples``: N, the pairs drawn per row ("to"); ``rule``: which of them time
        optimisation keeps (models/selection.py; default the paper's least expected time).
        ``generators``: one per batch row (CPU), so that row r's draws depend on its own
        generator alone, not on the rows beside it: a batched rollout draws what each episode
        would draw alone (evaluation/rollout.py). ``None``: torch's global generator.
        """
        memory, pos = self.encode_obs(obs)  # (B, L, D), (1, L, D)
        b = memory.shape[0]
        p_h = self.h_logits(memory, pos).softmax(1)  # (B, n_h)
        if mode == "argmax":
            h = p_h.argmax(dim=1)  # (B,)
            p_z = self.z_logits(memory, pos, h).softmax(1)  # (B, n_z)
            z = p_z.argmax(dim=1)  # (B,)
            t = self.expected_time(self.time_logits(memory, pos, h, z))  # (B,)
            prob = p_h.gather(1, h[:, None]).squeeze(1) * p_z.gather(1, z[:, None]).squeeze(1)
            return {"h_index": h, "z_index": z, "expected_time": t, "pair_prob": prob}
        if mode != "to":
            raise ValueError(f"TO-Transformer mode must be 'to' or 'argmax', got {mode!r}")
        n = n_samples
        u = _uniforms(b, 2 * n, generators, memory.device)  # (B, 2N): N for h, N for z
        h = _inverse_cdf(p_h, u[:, :n])  # (B, N)
        prob_h = p_h.gather(1, h)  # (B, N)
        h = h.reshape(b * n)  # (B*N,), row-major: sample s of row r at r*N + s
        row = torch.arange(b, device=memory.device).repeat_interleave(n)  # (B*N,)
        # Each distinct (row, h) and (row, h, z) is decoded once: draws repeat (p(h|s) is
        # peaked), and a repeated prefix decodes to the same logits.
        z_probs = self._per_distinct(
            row, (h,), lambda r, h_: self.z_logits(memory[r], pos, h_)
        ).softmax(1)  # (B*N, n_z)
        z = _inverse_cdf(z_probs, u[:, n:].reshape(b * n, 1)).squeeze(1)  # (B*N,)
        prob = prob_h * z_probs.gather(1, z[:, None]).reshape(b, n)  # (B, N)
        t = self.expected_time(
            self._per_distinct(
                row, (h, z), lambda r, h_, z_: self.time_logits(memory[r], pos, h_, z_)
            )
        ).reshape(b, n)  # (B, N)
        best = choose(t, prob, rule)  # (B,)
        rows = torch.arange(b, device=memory.device)
        return {
            "h_index": h.reshape(b, n)[rows, best],
            "z_index": z.reshape(b, n)[rows, best],
            "expected_time": t[rows, best],
            "pair_prob": prob[rows, best],
        }


def _distinct(*keys: Tensor) -> tuple[Tensor, Tensor]:
    """The first index of each distinct tuple of the (M,) ``keys`` -> ``(first (U,), inverse
    (M,))``, with ``inverse`` mapping every position to its tuple's place in ``first``."""
    key = torch.stack(keys, dim=1)  # (M, k)
    _, inverse = torch.unique(key, dim=0, return_inverse=True)  # (M,)
    first = torch.full(
        (int(inverse.max()) + 1,), key.shape[0], dtype=torch.long, device=key.device
    ).scatter_reduce_(0, inverse, torch.arange(key.shape[0], device=key.device), "amin")  # (U,)
    return first, inverse


def _uniforms(
    b: int, n: int, generators: Sequence[torch.Generator] | None, device: torch.device
) -> Tensor:
    """(B, n) uniforms in [0, 1): row r from ``generators[r]`` (or all from the global one)."""
    if generators is None:
        return torch.rand(b, n).to(device)
    if len(generators) != b:
        raise ValueError(f"select_codes: {len(generators)} generators for {b} batch rows")
    return torch.stack([torch.rand(n, generator=g) for g in generators]).to(device)  # (B, n)


def _inverse_cdf(p: Tensor, u: Tensor) -> Tensor:
    """Per row of ``p (R, K)``, the categories that the uniforms ``u (R, n)`` fall in -> (R, n).

    Inverse-CDF sampling, not ``torch.multinomial``: each draw is a function of its row's
    probabilities and uniform alone, whatever the batch around it.
    """
    cdf = p.cumsum(1)  # (R, K)
    idx = torch.searchsorted(cdf, u.to(cdf.dtype) * cdf[:, -1:], right=True)  # (R, n)
    return idx.clamp_max(p.shape[1] - 1)


class HighLevelRegressor(_HighLevel):
    """High level of the continuous ``hact`` baseline: regress h and z embeddings (MSE).

    A transformer encoder over [h query, z query, observation tokens]; the two query outputs
    are projected to ``subgoal_code_dim`` and ``style_code_dim``. Targets are ``h_embed`` and
    ``z_embed`` from ``GCACT.encode`` (kind ``hact``). MSE regression predicts the conditional
    mean, so it cannot represent several speeds: that is the baseline's point.
    """

    LEVEL: ClassVar[Level] = "high"
    SECTIONS: ClassVar[dict[str, str]] = {
        "policy": "policy",
        "high": "high",
        "model": "models.{model}",
    }

    def __init__(
        self, obs: ObsSpec, policy: PolicyConfig, high: HighConfig, model: HactConfig
    ) -> None:
        super().__init__()
        configs = {"policy": policy, "high": high, "model": model}
        self._init_base(obs, configs, obs.state_dims(qpos=obs.obs_type == "state"))
        d = high.d_model
        self.obs_encoder = high_obs_encoder(obs, policy, high)
        self.queries = nn.Parameter(torch.randn(1, 2, d) * 0.02)
        self.query_pos = nn.Parameter(torch.randn(1, 2, d) * 0.02)
        self.encoder = TransformerEncoder(high, high.n_encoder_layers)
        self.h_head = nn.Linear(d, model.subgoal_code_dim)
        self.z_head = nn.Linear(d, model.style_code_dim)

    def _obs_keys(self) -> list[str]:
        return self.obs_encoder.required_keys()

    def _predict(self, obs: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        tokens, pos = self.obs_encoder(self.normalize_obs(obs))  # (B, L, D), (1, L, D)
        b = tokens.shape[0]
        x = torch.cat((self.queries.expand(b, -1, -1), tokens), dim=1)  # (B, 2+L, D)
        p = torch.cat((self.query_pos, pos), dim=1).expand(b, -1, -1)  # (B, 2+L, D)
        x = self.encoder(x, p)  # (B, 2+L, D)
        return self.h_head(x[:, 0]), self.z_head(x[:, 1])  # (B, Dh), (B, Dz)

    def forward(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        h_hat, z_hat = self._predict(batch)
        mse_h = F.mse_loss(h_hat, batch["h_embed"])
        mse_z = F.mse_loss(z_hat, batch["z_embed"])
        loss = mse_h + mse_z
        return loss, {"loss": loss.item(), "mse_h": mse_h.item(), "mse_z": mse_z.item()}

    @torch.no_grad()
    def select_codes(self, obs: Mapping[str, Tensor], mode: None = None) -> dict[str, Tensor]:
        """``h_embed (B, Dh)``, ``z_embed (B, Dz)`` for ``GCACT.predict_chunk``."""
        if mode is not None:
            raise ValueError(f"the hact regressor has no selection mode, got {mode!r}")
        h, z = self._predict(obs)
        return {"h_embed": h, "z_embed": z}
