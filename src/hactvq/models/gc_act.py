"""GC-ACT, the low-level policy pi(a_{t:t+k} | s_t, h^q, z^q) of HACT-Vq (paper Sec. IV-A).

::

    training (teacher: the demo)                        inference (codes from the high level)
    s_j ──ObsEnc──> SubgoalEncoder phi_h ──> h ──VQ──> h^q ─┐      h^q, z^q (index or vector)
    s_i, a_{i:i+k}, h^q ──StyleEncoder phi_z──> z ──VQ──> z^q ┤             │
    s_i ──ObsEnc──> tokens ──────────────────────────────────┴──> [h^q, z^q, s_i tokens]
                                                     encoder ─> decoder(k action queries) ─> â

    loss = L1(â, a) on normalized actions, masked where action_is_pad   (eq. 6)
         + c1 * L_h + c2 * L_z                                           (eqs. 4, 5, 7)

Two latent modes, by the model section it is built with:

* ``hact_vq``: h and z are vector-quantized (vq.py), with ``n_subgoal_codes`` and
  ``n_style_codes`` codes of ``subgoal_code_dim`` / ``style_code_dim`` dimensions.
* ``hact`` (the paper's continuous baseline): no VQ. h = LayerNorm(phi_h(s_j)) without affine
  parameters, which fixes its scale so that the high-level regressor's MSE is well posed;
  z is a Gaussian latent (mean, log-variance) sampled with the reparameterization trick and
  regularized by ``kl_weight * KL(q(z) || N(0, I))`` (summed over dims, batch mean, as ACT).

The observation encoder (backbone included) is shared between s_i and s_j; both go through it
in one batched call. ``image_features(obs)`` are its image tokens before positions: the
hierarchical policy computes them once per control step and gives them to both levels
(``predict_chunk(..., image_features=...)``), and ``encode(..., image_features=True)`` stores
them for a high level that reads them (``high.image_encoder: shared``).
Positions: learned for state/latent tokens, 2-D sine for image tokens, 1-D sine for the action
tokens of phi_z, whose padded steps are masked out of attention.
"""

from collections.abc import Mapping
from typing import ClassVar

import torch
from torch import Tensor, nn

from hactvq.config import HactConfig, HactVqConfig, ObsSpec, PolicyConfig
from hactvq.models.backbones import ObservationEncoder
from hactvq.models.base import HACTModule, Level
from hactvq.models.latents import gaussian_latent, gaussian_stats, masked_l1, vq_latent
from hactvq.models.layers import ActionChunkTransformer, CLSEncoder, sinusoidal_table
from hactvq.models.vq import VectorQuantizer


class SubgoalEncoder(nn.Module):
    """phi_h(s_j): [CLS, goal observation tokens] -> h (B, subgoal_code_dim)."""

    def __init__(self, policy: PolicyConfig, code_dim: int) -> None:
        super().__init__()
        self.encoder = CLSEncoder(policy, policy.n_latent_encoder_layers, code_dim)

    def forward(self, goal_tokens: Tensor, goal_pos: Tensor) -> Tensor:
        return self.encoder(goal_tokens, goal_pos)  # (B, Dh)


class StyleEncoder(nn.Module):
    """phi_z(s_i, a_{i:i+k}, h^q): [CLS, s_i tokens, h^q token, k action tokens] -> z."""

    def __init__(
        self, policy: PolicyConfig, action_dim: int, subgoal_code_dim: int, out_dim: int
    ) -> None:
        super().__init__()
        d = policy.d_model
        self.action_proj = nn.Linear(action_dim, d)
        self.h_proj = nn.Linear(subgoal_code_dim, d)
        self.h_pos = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.register_buffer(
            "action_pos", sinusoidal_table(policy.chunk_size, d).unsqueeze(0), persistent=False
        )  # (1, k, D)
        self.encoder = CLSEncoder(policy, policy.n_latent_encoder_layers, out_dim)

    def forward(
        self, obs_tokens: Tensor, obs_pos: Tensor, h: Tensor, actions: Tensor, action_is_pad: Tensor
    ) -> Tensor:
        b, n_obs, _ = obs_tokens.shape
        tokens = torch.cat(
            (obs_tokens, self.h_proj(h).unsqueeze(1), self.action_proj(actions)), dim=1
        )  # (B, L+1+k, D)
        pos = torch.cat(
            (
                obs_pos.expand(b, -1, -1),
                self.h_pos.expand(b, -1, -1),
                self.action_pos.expand(b, -1, -1),
            ),
            dim=1,
        )  # (B, L+1+k, D)
        keep = torch.zeros(b, n_obs + 1, dtype=torch.bool, device=tokens.device)
        pad_mask = torch.cat((keep, action_is_pad), dim=1)  # (B, L+1+k), True = ignore
        return self.encoder(tokens, pos, key_padding_mask=pad_mask)  # (B, out_dim)


class GCACT(HACTModule):
    """Goal-conditioned ACT: HACT-Vq's (``models.hact_vq``) or HACT's (``models.hact``)."""

    LEVEL: ClassVar[Level] = "low"
    SECTIONS: ClassVar[dict[str, str]] = {"policy": "policy", "model": "models.{model}"}

    def __init__(
        self, obs: ObsSpec, policy: PolicyConfig, model: HactVqConfig | HactConfig
    ) -> None:
        super().__init__()
        self._init_base(
            obs,
            {"policy": policy, "model": model},
            {**obs.state_dims(qpos=True), "action": obs.action_dim},
        )
        self.vq_cfg = model if isinstance(model, HactVqConfig) else None
        self.cont_cfg = model if isinstance(model, HactConfig) else None
        self.chunk_size = policy.chunk_size
        self.subgoal_code_dim = dh = model.subgoal_code_dim
        self.style_code_dim = dz = model.style_code_dim

        self.obs_encoder = ObservationEncoder(
            obs, policy, policy.d_model, use_qpos=True, image_input="images"
        )
        self.subgoal_encoder = SubgoalEncoder(policy, dh)
        self.style_encoder = StyleEncoder(
            policy, obs.action_dim, dh, out_dim=dz if self.vq_cfg else 2 * dz
        )
        self.subgoal_vq: VectorQuantizer | None = None
        self.style_vq: VectorQuantizer | None = None
        self.subgoal_norm: nn.Module | None = None
        if self.vq_cfg is not None:
            self.subgoal_vq = VectorQuantizer(self.vq_cfg.n_subgoal_codes, dh, self.vq_cfg.vq)
            self.style_vq = VectorQuantizer(self.vq_cfg.n_style_codes, dz, self.vq_cfg.vq)
        else:
            self.subgoal_norm = nn.LayerNorm(dh, elementwise_affine=False)
        self.h_in = nn.Linear(dh, policy.d_model)
        self.z_in = nn.Linear(dz, policy.d_model)
        self.latent_pos = nn.Parameter(torch.randn(1, 2, policy.d_model) * 0.02)  # h^q, z^q
        self.transformer = ActionChunkTransformer(policy, obs.action_dim)

    def _obs_keys(self) -> list[str]:
        return self.obs_encoder.required_keys()

    # ---------------------------------------------------------------- shared pieces
    def _tokens(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
        """Current and goal observation tokens through one batched encoder call:
        (tokens (B, L, D), goal tokens (B, L, D), pos (1, L, D), image features of s_i)."""
        obs = self.normalize_obs(batch)
        goal = self.normalize_obs(batch, prefix="goal_")
        b = obs["qpos"].shape[0]
        both = {k: torch.cat((obs[k], goal[k]), dim=0) for k in obs}  # 2B rows
        features = self.obs_encoder.image_features(both)  # (2B, N_img, D) or None
        tokens, pos = self.obs_encoder(both, features)  # (2B, L, D), (1, L, D)
        return tokens[:b], tokens[b:], pos, None if features is None else features[:b]

    def image_features(self, obs: Mapping[str, Tensor]) -> Tensor:
        """The image tokens of ``obs`` before positions, ``(B, n_cam*h*w, d_model)``: what a
        high level with ``high.image_encoder: shared`` reads (image mode only)."""
        features = self.obs_encoder.image_features(self.normalize_obs(obs))
        if features is None:
            raise ValueError("image features need obs_type 'image': state mode has none")
        return features

    def _decode(self, obs_tokens: Tensor, obs_pos: Tensor, h: Tensor, z: Tensor) -> Tensor:
        b = obs_tokens.shape[0]
        latent = torch.stack((self.h_in(h), self.z_in(z)), dim=1)  # (B, 2, D)
        tokens = torch.cat((latent, obs_tokens), dim=1)  # (B, 2+L, D)
        pos = torch.cat((self.latent_pos, obs_pos), dim=1)  # (1, 2+L, D)
        return self.transformer(tokens, pos.expand(b, -1, -1))  # (B, k, A) normalized

    # ---------------------------------------------------------------- training
    def forward(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        obs_tokens, goal_tokens, pos, _ = self._tokens(batch)  # (B, L, D) each
        actions = self.normalizer.normalize("action", batch["action"])  # (B, k, A)
        is_pad = batch["action_is_pad"].bool()  # (B, k)
        metrics: dict[str, float] = {}
        h = self.subgoal_encoder(goal_tokens, pos)  # (B, Dh)
        if self.vq_cfg is not None:
            assert self.subgoal_vq is not None and self.style_vq is not None
            c1, c2 = self.vq_cfg.subgoal_weight, self.vq_cfg.style_weight
            h, h_loss, h_metrics = vq_latent(self.subgoal_vq, h, c1, "subgoal")
            style = self.style_encoder(obs_tokens, pos, h, actions, is_pad)  # given h^q (paper)
            z, z_loss, z_metrics = vq_latent(self.style_vq, style, c2, "style")
            latent_loss = h_loss + z_loss
            metrics |= h_metrics | z_metrics
        else:
            assert self.subgoal_norm is not None and self.cont_cfg is not None
            h = self.subgoal_norm(h)  # (B, Dh)
            z, kl = gaussian_latent(self.style_encoder(obs_tokens, pos, h, actions, is_pad))
            latent_loss = self.cont_cfg.kl_weight * kl
            metrics["kl"] = kl.item()
        pred = self._decode(obs_tokens, pos, h, z)  # (B, k, A)
        l1 = masked_l1(pred, actions, is_pad)
        loss = l1 + latent_loss
        metrics |= {"loss": loss.item(), "l1": l1.item()}
        return loss, metrics

    # ---------------------------------------------------------------- encode_codes stage
    @torch.no_grad()
    def encode(
        self, batch: Mapping[str, Tensor], image_features: bool = False
    ) -> dict[str, Tensor]:
        """Codes of a labelled batch, for the ``encode_codes`` stage (needs ``eval()``).

        Returns ``h_embed (B, Dh)`` and ``z_embed (B, Dz)``, the continuous encoder outputs
        (before quantization in ``hact_vq``; in ``hact`` exactly what the decoder is
        conditioned on: LayerNorm'd h and the mean of z), plus ``h_index``/``z_index``
        ``(B,)`` int64 in ``hact_vq`` only. z is encoded given the *quantized* h (paper).
        ``image_features``: also return s_i's ``image_features (B, N_img, D)`` (image mode).
        """
        if self.training:
            raise RuntimeError("GCACT.encode needs model.eval() (dropout/BatchNorm off)")
        obs_tokens, goal_tokens, pos, features = self._tokens(batch)
        extra: dict[str, Tensor] = {}
        if image_features:
            if features is None:
                raise ValueError("image features need obs_type 'image': state mode has none")
            extra["image_features"] = features
        actions = self.normalizer.normalize("action", batch["action"])  # (B, k, A)
        is_pad = batch["action_is_pad"].bool()  # (B, k)
        h = self.subgoal_encoder(goal_tokens, pos)  # (B, Dh)
        if self.vq_cfg is not None:
            assert self.subgoal_vq is not None and self.style_vq is not None
            h_index = self.subgoal_vq.nearest(h)  # (B,)
            z = self.style_encoder(
                obs_tokens, pos, self.subgoal_vq.lookup(h_index), actions, is_pad
            )  # (B, Dz)
            z_index = self.style_vq.nearest(z)  # (B,)
            return {"h_index": h_index, "z_index": z_index, "h_embed": h, "z_embed": z} | extra
        assert self.subgoal_norm is not None
        h = self.subgoal_norm(h)
        mu, _ = gaussian_stats(self.style_encoder(obs_tokens, pos, h, actions, is_pad))
        return {"h_embed": h, "z_embed": mu} | extra

    # ---------------------------------------------------------------- inference
    def _code_vector(self, code: Tensor, vq: VectorQuantizer | None, dim: int) -> Tensor:
        if not torch.is_floating_point(code):
            if vq is None:
                raise TypeError("model 'hact' has no codebook: pass float embeddings, not indices")
            return vq.lookup(code.long())  # (B, D)
        if code.dim() != 2 or code.shape[1] != dim:
            raise ValueError(f"expected a (B, {dim}) embedding, got {tuple(code.shape)}")
        return code

    def predict_chunk(
        self,
        obs: Mapping[str, Tensor],
        h_code: Tensor,
        z_code: Tensor,
        image_features: Tensor | None = None,
    ) -> Tensor:
        """Raw-unit action chunk ``(B, k, action_dim)`` for given codes.

        ``h_code``/``z_code``: code indices ``(B,)`` int64 (``hact_vq``) or embeddings
        ``(B, Dh)`` / ``(B, Dz)`` float (``hact``: the regressor's outputs).
        ``image_features``: ``self.image_features(obs)`` if already computed (no CNN pass).
        """
        obs_tokens, pos = self.obs_encoder(self.normalize_obs(obs), image_features)  # (B, L, D)
        h = self._code_vector(h_code, self.subgoal_vq, self.subgoal_code_dim)  # (B, Dh)
        z = self._code_vector(z_code, self.style_vq, self.style_code_dim)  # (B, Dz)
        pred = self._decode(obs_tokens, pos, h, z)  # (B, k, A)
        return self.normalizer.unnormalize("action", pred)
