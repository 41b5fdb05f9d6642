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

from collections.abc import Mapping, Sequence
from typing import Literal

import torch
from torch import Tensor, nn

from hactvq.models.backbones import NormKind, ObservationEncoder, ObsType
from hactvq.models.base import HACTModule
from hactvq.models.gc_act import check_kind_params
from hactvq.models.latents import gaussian_latent, masked_l1, vq_latent
from hactvq.models.layers import ActionChunkTransformer, CLSEncoder, sinusoidal_table
from hactvq.models.vq import VectorQuantizer

ACTKind = Literal["act", "act_vq"]
_VQ_ONLY = (
    "n_style_codes",
    "style_code_dim",
    "commitment_weight",
    "style_weight",
    "revive_dead_codes",
    "dead_code_window",
)
_GAUSSIAN_ONLY = ("latent_dim", "kl_weight")


class ACT(HACTModule):
    """ACT / ACT-Vq; build it through ``policy.build_model("act" | "act_vq", ...)``."""

    def __init__(
        self,
        *,
        kind: ACTKind,
        obs_type: ObsType,
        state_dim: int,
        env_state_dim: int,
        action_dim: int,
        cameras: Sequence[str],
        image_hw: Sequence[int] | None,
        backbone_widths: Sequence[int],
        backbone_norm: NormKind,
        backbone_weights: str | None,
        d_model: int,
        n_heads: int,
        dim_feedforward: int,
        n_encoder_layers: int,
        n_decoder_layers: int,
        n_latent_encoder_layers: int,
        dropout: float,
        chunk_size: int,
        latent_dim: int | None,
        kl_weight: float | None,
        n_style_codes: int | None,
        style_code_dim: int | None,
        commitment_weight: float | None,
        style_weight: float | None,
        revive_dead_codes: bool | None,
        dead_code_window: int | None,
    ) -> None:
        super().__init__()
        params = {k: v for k, v in locals().items() if k not in ("self", "__class__", "kind")}
        if kind == "act":
            spec_params = check_kind_params(kind, params, _GAUSSIAN_ONLY, _VQ_ONLY)
        elif kind == "act_vq":
            spec_params = check_kind_params(kind, params, _VQ_ONLY, _GAUSSIAN_ONLY)
        else:
            raise ValueError(f"ACT kind must be 'act' or 'act_vq', got {kind!r}")
        if n_style_codes is not None and n_style_codes <= 0:
            raise ValueError(f"n_style_codes (codebook size) must be >= 1, got {n_style_codes}")
        norm_dims = {"qpos": state_dim, "action": action_dim}
        if obs_type == "state":
            norm_dims["env_state"] = env_state_dim
        self._init_base(kind, spec_params, norm_dims)
        self.use_vq = kind == "act_vq"
        self.action_dim = action_dim
        self.kl_weight = kl_weight
        self.style_weight = style_weight
        self.style_dim = int(style_code_dim if self.use_vq else latent_dim)  # type: ignore[arg-type]

        self.obs_encoder = ObservationEncoder(
            obs_type=obs_type,
            state_dim=state_dim,
            env_state_dim=env_state_dim,
            cameras=cameras,
            image_hw=image_hw,
            d_model=d_model,
            backbone_widths=backbone_widths,
            backbone_norm=backbone_norm,
            backbone_weights=backbone_weights,
            use_qpos=True,
        )
        # CVAE encoder over [CLS, qpos, actions], as ACT (qpos and actions get their own
        # projections; the CLS position comes from CLSEncoder).
        self.enc_qpos = nn.Linear(state_dim, d_model)
        self.enc_action = nn.Linear(action_dim, d_model)
        self.register_buffer(
            "enc_pos", sinusoidal_table(1 + chunk_size, d_model).unsqueeze(0), persistent=False
        )  # (1, 1+k, D): qpos at 0, actions at 1..k
        out_dim = self.style_dim if self.use_vq else 2 * self.style_dim
        self.style_encoder = CLSEncoder(
            d_model, n_heads, dim_feedforward, n_latent_encoder_layers, dropout, out_dim
        )
        self.style_vq: VectorQuantizer | None = None
        if self.use_vq:
            assert n_style_codes is not None and commitment_weight is not None
            assert dead_code_window is not None
            self.style_vq = VectorQuantizer(
                n_codes=n_style_codes,
                code_dim=self.style_dim,
                commitment_weight=commitment_weight,
                revive_dead_codes=bool(revive_dead_codes),
                dead_code_window=dead_code_window,
            )
        self.z_in = nn.Linear(self.style_dim, d_model)
        self.z_pos = nn.Parameter(torch.randn(1, 1, d_model) * 0.02)
        self.transformer = ActionChunkTransformer(
            d_model=d_model,
            n_heads=n_heads,
            dim_feedforward=dim_feedforward,
            n_encoder_layers=n_encoder_layers,
            n_decoder_layers=n_decoder_layers,
            dropout=dropout,
            chunk_size=chunk_size,
            action_dim=action_dim,
        )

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
        if self.style_vq is not None:
            z, latent_loss, vq_metrics = vq_latent(self.style_vq, style, self.style_weight, "style")
            metrics |= vq_metrics
        else:
            z, kl = gaussian_latent(style)  # (B, Dz)
            latent_loss = self.kl_weight * kl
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
