"""ACT baselines (Zhao et al. 2023): a CVAE action-chunking transformer, flat (no subgoal).

::

    training:  [CLS, qpos, a_{i:i+k} (1-D sine positions, pad mask)] --CVAE encoder--> style
    decoder:   [style token, s_i tokens] --encoder--> memory --k action queries--> â (B, k, A)

* ``act``: the style is a Gaussian latent (``latent_dim``); loss = masked L1 +
  ``kl_weight`` * KL (summed over dims, batch mean). At inference z = 0, the prior mean.
* ``act_vq``: the style is vector-quantized (``n_style_codes`` x ``style_code_dim``); loss =
  masked L1 + ``style_weight`` * eq. 3. There is no high level, so at inference the style is
  the *most frequent training code*: the argmax of the quantizer's usage EMA, a buffer updated
  on every training step and saved in the state_dict (``VectorQuantizer.most_used_code``).
"""

from collections.abc import Mapping
from typing import ClassVar

import torch
from torch import Tensor, nn

from hactvq.config import ActConfig, ObsSpec, PolicyConfig, VQStyleConfig
from hactvq.models.backbones import ObservationEncoder
from hactvq.models.base import HACTModule, Level
from hactvq.models.latents import gaussian_latent, masked_l1, vq_latent
from hactvq.models.layers import ActionChunkTransformer, CLSEncoder, sinusoidal_table
from hactvq.models.vq import VectorQuantizer


class ACT(HACTModule):
    """ACT (``models.act``: Gaussian style) or ACT-Vq (``models.act_vq``: VQ style)."""

    LEVEL: ClassVar[Level] = "low"
    SECTIONS: ClassVar[dict[str, str]] = {"policy": "policy", "model": "models.{model}"}

    def __init__(
        self, obs: ObsSpec, policy: PolicyConfig, model: ActConfig | VQStyleConfig
    ) -> None:
        super().__init__()
        self._init_base(
            obs,
            {"policy": policy, "model": model},
            {**obs.state_dims(qpos=True), "action": obs.action_dim},
        )
        d = policy.d_model
        self.chunk_size = policy.chunk_size
        self.vq_cfg = model if isinstance(model, VQStyleConfig) else None
        self.gauss_cfg = model if isinstance(model, ActConfig) else None
        self.style_dim = model.style_code_dim if self.vq_cfg else model.latent_dim  # type: ignore[union-attr]

        self.obs_encoder = ObservationEncoder(obs, policy, d, use_qpos=True, image_input="images")
        # CVAE encoder over [CLS, qpos, actions], as ACT (qpos and actions get their own
        # projections; the CLS position comes from CLSEncoder).
        self.enc_qpos = nn.Linear(obs.state_dim, d)
        self.enc_action = nn.Linear(obs.action_dim, d)
        self.register_buffer(
            "enc_pos", sinusoidal_table(1 + policy.chunk_size, d).unsqueeze(0), persistent=False
        )  # (1, 1+k, D): qpos at 0, actions at 1..k
        out_dim = self.style_dim if self.vq_cfg else 2 * self.style_dim  # VQ code | mean, logvar
        self.style_encoder = CLSEncoder(policy, policy.n_latent_encoder_layers, out_dim)
        self.style_vq = (
            VectorQuantizer(self.vq_cfg.n_style_codes, self.style_dim, self.vq_cfg.vq)
            if self.vq_cfg
            else None
        )
        self.z_in = nn.Linear(self.style_dim, d)
        self.z_pos = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        self.transformer = ActionChunkTransformer(policy, obs.action_dim)

    def _obs_keys(self) -> list[str]:
        return self.obs_encoder.required_keys()

    def _decode(self, obs: Mapping[str, Tensor], z: Tensor) -> Tensor:
        tokens, pos = self.obs_encoder(obs)  # (B, L, D), (1, L, D)
        b = tokens.shape[0]
        x = torch.cat((self.z_in(z).unsqueeze(1), tokens), dim=1)  # (B, 1+L, D)
        p = torch.cat((self.z_pos, pos), dim=1).expand(b, -1, -1)  # (B, 1+L, D)
        return self.transformer(x, p)  # (B, k, A) normalized

    def forward(self, batch: Mapping[str, Tensor]) -> tuple[Tensor, dict[str, float]]:
        obs = self.normalize_obs(batch)
        actions = self.normalizer.normalize("action", batch["action"])  # (B, k, A)
        is_pad = batch["action_is_pad"].bool()  # (B, k)
        return self._loss(obs, actions, is_pad, self._encode_style(obs, actions, is_pad))

    def _encode_style(self, obs: Mapping[str, Tensor], actions: Tensor, is_pad: Tensor) -> Tensor:
        """The CVAE encoder over [CLS, qpos, a_{i:i+k}]: (B, 2 Dz) mean|logvar, or (B, Dz)."""
        b = actions.shape[0]
        enc_tokens = torch.cat(
            (self.enc_qpos(obs["qpos"]).unsqueeze(1), self.enc_action(actions)), dim=1
        )  # (B, 1+k, D)
        keep = torch.zeros(b, 1, dtype=torch.bool, device=actions.device)
        return self.style_encoder(
            enc_tokens, self.enc_pos, key_padding_mask=torch.cat((keep, is_pad), dim=1)
        )  # (B, out_dim)

    @torch.no_grad()
    def encode(self, batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """Style embeddings of a labelled batch, for Fig. 4's t-SNE (needs ``eval()``).

        ``z_embed (B, Dz)``: the posterior mean (``act``) or the pre-quantization encoder
        output (``act_vq``, which also returns ``z_index (B,)``).
        """
        if self.training:
            raise RuntimeError("ACT.encode needs model.eval() (dropout off)")
        obs = self.normalize_obs(batch)
        actions = self.normalizer.normalize("action", batch["action"])  # (B, k, A)
        style = self._encode_style(obs, actions, batch["action_is_pad"].bool())
        if self.style_vq is not None:
            return {"z_index": self.style_vq.nearest(style), "z_embed": style}
        return {"z_embed": style.chunk(2, dim=1)[0]}

    def _loss(
        self, obs: Mapping[str, Tensor], actions: Tensor, is_pad: Tensor, style: Tensor
    ) -> tuple[Tensor, dict[str, float]]:
        metrics: dict[str, float] = {}
        if self.vq_cfg is not None:
            assert self.style_vq is not None
            z, latent_loss, vq_metrics = vq_latent(
                self.style_vq, style, self.vq_cfg.style_weight, "style"
            )
            metrics |= vq_metrics
        else:
            assert self.gauss_cfg is not None
            z, kl = gaussian_latent(style)  # (B, Dz)
            latent_loss = self.gauss_cfg.kl_weight * kl
            metrics["kl"] = kl.item()
        pred = self._decode(obs, z)  # (B, k, A)
        l1 = masked_l1(pred, actions, is_pad)
        loss = l1 + latent_loss
        metrics |= {"loss": loss.item(), "l1": l1.item()}
        return loss, metrics

    def inference_style(self, batch_size: int, device: torch.device) -> Tensor:
        """z used at inference: 0 (``act``) or the most frequent training code (``act_vq``)."""
        if self.style_vq is None:
            return torch.zeros(batch_size, self.style_dim, device=device)
        code = torch.full((batch_size,), self.style_vq.most_used_code(), device=device)
        return self.style_vq.lookup(code)  # (B, Dz)

    def predict_chunk(self, obs: Mapping[str, Tensor]) -> Tensor:
        """Raw-unit action chunk ``(B, k, action_dim)``."""
        norm_obs = self.normalize_obs(obs)
        b = norm_obs["qpos"].shape[0]
        z = self.inference_style(b, norm_obs["qpos"].device)  # (B, Dz)
        return self.normalizer.unnormalize("action", self._decode(norm_obs, z))
