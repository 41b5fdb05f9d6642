"""The latent blocks ACT, ACT-Vq, HACT and HACT-Vq share, written once.

* `gaussian_latent`: a CVAE style (ACT; HACT's continuous z): reparameterized sample and KL.
* `vq_latent`: a vector-quantized code (eqs. 2-3): straight-through code, weighted VQ loss and
  codebook metrics.
* `masked_l1`: the action loss, L1 over the real steps of a chunk (padding past the episode
  end does not count), as in ACT and eq. 7.
"""

from __future__ import annotations

import torch
from torch import Tensor

from hactvq.models.vq import VectorQuantizer

LOGVAR_CLAMP = 10.0  # keeps exp(logvar) finite early in training


def gaussian_stats(out: Tensor) -> tuple[Tensor, Tensor]:
    """(B, 2 Dz) encoder output -> mean and clamped log-variance, (B, Dz) each, in fp32 (the
    KL's exp and squares lose too much in bf16 under autocast; a no-op on fp32 outputs)."""
    mu, logvar = out.float().chunk(2, dim=1)
    return mu, logvar.clamp(-LOGVAR_CLAMP, LOGVAR_CLAMP)


def gaussian_latent(out: Tensor) -> tuple[Tensor, Tensor]:
    """Sample z ~ N(mu, exp(logvar)) with the reparameterization trick; returns (z, KL to
    N(0, I) summed over dims and averaged over the batch)."""
    mu, logvar = gaussian_stats(out)
    z = mu + torch.randn_like(mu) * (0.5 * logvar).exp()  # (B, Dz)
    kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp())).sum(1).mean()
    return z, kl


def vq_latent(
    vq: VectorQuantizer, x: Tensor, weight: float, name: str
) -> tuple[Tensor, Tensor, dict[str, float]]:
    """Quantize x (B, D): (straight-through code, weight * eq. 3 loss, `name/...` metrics)."""
    out = vq(x)
    return out.quantized, weight * out.loss, vq.metrics(out, name)


def masked_l1(pred: Tensor, target: Tensor, is_pad: Tensor) -> Tensor:
    """Mean |pred - target| over the valid steps of (B, k, A) chunks; is_pad (B, k). In fp32:
    a bf16 autocast's prediction is cast up before the loss (a no-op on fp32)."""
    pred = pred.float()  # (B, k, A)
    valid = (~is_pad).unsqueeze(-1).to(pred.dtype)  # (B, k, 1)
    return ((pred - target).abs() * valid).sum() / (valid.sum() * pred.shape[-1]).clamp_min(1)
