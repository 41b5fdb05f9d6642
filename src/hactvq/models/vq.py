"""Vector quantizer (paper eqs. 2-3) with usage statistics and dead-code revival.

::

    x (B, D) --nearest code by L2 (eq. 2)--> index (B,) --codebook--> x_q (B, D)
    output = x + sg[x_q - x]      straight-through: d output / d x = identity
    loss   = ||sg[x] - x_q||^2 + beta * ||x - sg[x_q]||^2     (mean over elements)

The paper's eq. 3 weights both terms 1 (beta = 1, `conf/paper.yaml`); beta < 1 is VQ-VAE's
commitment weight (van den Oord et al. 2017 use 0.25, the default profile's).

Codebook size ``n_codes`` and ``code_dim`` are independent (the authors' code forced them
equal through mis-sized projections: https://github.com/SamsungLabs/hierarchical-act at
commit 9b75cc8).

Collapse handling, in training mode only:

* the codebook is initialized from the first training batch (random encoder outputs plus a
  little noise), so codes start where the encoder outputs are instead of around the origin;
* every code counts the training steps since it was last chosen; with
  ``revive_dead_codes=True`` a code unused for ``dead_code_window`` steps is re-initialised
  from a recent encoder output (a ring buffer of the last few batches), until
  ``revive_until`` training steps (a code revived at the very end is one the decoder never
  learned to follow). Choose the window
  well above ``n_codes / batch_size`` so rare but live codes survive.

Usage is reported per batch (perplexity of the batch histogram), as the fraction of dead
codes, as a cumulative histogram (``code_counts``) and as an EMA of usage whose argmax is the
"most frequent training code" used by ``act_vq`` at inference.
"""

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from hactvq.config import VQConfig

_EMA_DECAY = 0.99  # usage EMA: ~100 steps of memory


def _distributed() -> bool:
    return torch.distributed.is_available() and torch.distributed.is_initialized()


def _sync_from_rank0(t: Tensor) -> None:
    """Codebook writes that DDP does not see (init, revival) are copied from rank 0.

    DDP only averages gradients; without this each rank would seed its codebook from its own
    batch and the replicas would drift apart.
    """
    if _distributed():
        torch.distributed.broadcast(t, src=0)


class VQOutput(NamedTuple):
    quantized: Tensor  # (B, D) straight-through x_q
    indices: Tensor  # (B,) int64
    loss: Tensor  # () eq. 3
    perplexity: Tensor  # () exp(entropy) of this batch's code histogram


class VectorQuantizer(nn.Module):
    """``n_codes`` codes of ``code_dim`` dimensions; ``cfg`` (validated params) sets beta and
    the dead-code revival."""

    def __init__(self, n_codes: int, code_dim: int, cfg: VQConfig) -> None:
        super().__init__()
        if n_codes <= 0 or code_dim <= 0:
            raise ValueError(f"a codebook needs n_codes, code_dim >= 1, got {n_codes}, {code_dim}")
        self.n_codes = n_codes
        self.code_dim = code_dim
        self.commitment_weight = cfg.commitment_weight
        self.revive_dead_codes = cfg.revive_dead_codes
        self.dead_code_window = cfg.dead_code_window
        self.revive_until = cfg.revive_until
        self.codebook = nn.Parameter(torch.randn(n_codes, code_dim))
        ring = max(256, 4 * n_codes)
        self.register_buffer("initialized", torch.tensor(False))
        self.register_buffer("steps_unused", torch.zeros(n_codes, dtype=torch.long))
        self.register_buffer("code_counts", torch.zeros(n_codes, dtype=torch.long))
        self.register_buffer("ema_usage", torch.full((n_codes,), 1.0 / n_codes))
        self.register_buffer("recent", torch.zeros(ring, code_dim))
        self.register_buffer("recent_filled", torch.tensor(0))
        self.register_buffer("recent_ptr", torch.tensor(0))
        self.register_buffer("n_revived", torch.tensor(0))
        self.register_buffer("train_steps", torch.tensor(0))  # training forward passes

    def lookup(self, indices: Tensor) -> Tensor:
        """Code vectors for ``indices (B,)`` -> ``(B, D)``."""
        if indices.numel() and (int(indices.min()) < 0 or int(indices.max()) >= self.n_codes):
            raise IndexError(f"code index out of range [0, {self.n_codes})")
        return F.embedding(indices, self.codebook)

    def nearest(self, x: Tensor) -> Tensor:
        """Eq. 2: index of the closest code for each row of ``x (B, D)``, in fp32 whatever the
        autocast (see ``forward``)."""
        with torch.autocast(x.device.type, enabled=False):
            return self._nearest(x.float())

    def _nearest(self, x: Tensor) -> Tensor:
        dist = (
            x.pow(2).sum(1, keepdim=True)
            - 2 * x @ self.codebook.t()
            + self.codebook.pow(2).sum(1)[None, :]
        )  # (B, K)
        return dist.argmin(dim=1)  # (B,)

    def forward(self, x: Tensor) -> VQOutput:
        if x.dim() != 2 or x.shape[1] != self.code_dim:
            raise ValueError(f"expected (B, {self.code_dim}), got {tuple(x.shape)}")
        # fp32 under a bf16 autocast (train_*.precision): bf16's 8-bit mantissa would round
        # ||x||^2 - 2 x.c + ||c||^2 enough to flip the nearest code of close pairs, and the
        # codebook, its revival ring and the eq. 3 losses are fp32 state. x.float() is x in fp32.
        with torch.autocast(x.device.type, enabled=False):
            return self._quantize(x.float())

    def _quantize(self, x: Tensor) -> VQOutput:
        if self.training:
            self._before_step(x.detach())
        indices = self._nearest(x.detach())  # (B,)
        x_q = F.embedding(indices, self.codebook)  # (B, D), gradient to the codebook
        codebook_loss = F.mse_loss(x_q, x.detach())
        commitment_loss = F.mse_loss(x, x_q.detach())
        loss = codebook_loss + self.commitment_weight * commitment_loss
        quantized = x + (x_q - x).detach()  # (B, D) straight-through
        counts = torch.bincount(indices, minlength=self.n_codes)  # (K,)
        if self.training:
            if _distributed():
                # Usage over the global batch: every rank then counts the same dead codes.
                torch.distributed.all_reduce(counts)
            self._after_step(x.detach(), counts)
        probs = counts.float() / counts.sum()
        perplexity = torch.exp(-(probs * torch.log(probs.clamp_min(1e-10))).sum())
        return VQOutput(quantized, indices, loss, perplexity)

    @torch.no_grad()
    def _before_step(self, x: Tensor) -> None:
        if not bool(self.initialized):
            pick = torch.randint(0, x.shape[0], (self.n_codes,), device=x.device)
            noise = 0.01 * x.std().clamp_min(1e-3) * torch.randn_like(self.codebook)
            self.codebook.data.copy_(x[pick] + noise)
            self.initialized.fill_(True)
            _sync_from_rank0(self.codebook.data)
        late = self.revive_until is not None and int(self.train_steps) >= self.revive_until
        if self.revive_dead_codes and not late and int(self.recent_filled) > 0:
            dead = self.steps_unused >= self.dead_code_window  # (K,)
            n_dead = int(dead.sum())
            if n_dead:
                pool = self.recent[: int(self.recent_filled)]  # (R, D)
                pick = torch.randint(0, pool.shape[0], (n_dead,), device=x.device)
                noise = 0.01 * pool.std().clamp_min(1e-3) * torch.randn(n_dead, self.code_dim)
                self.codebook.data[dead] = pool[pick] + noise.to(pool)
                self.steps_unused[dead] = 0
                self.n_revived += n_dead
                _sync_from_rank0(self.codebook.data)

    @torch.no_grad()
    def _after_step(self, x: Tensor, counts: Tensor) -> None:
        used = counts > 0
        self.train_steps += 1
        self.steps_unused.copy_(torch.where(used, 0, self.steps_unused + 1))
        self.code_counts += counts
        self.ema_usage.mul_(_EMA_DECAY).add_((1 - _EMA_DECAY) * counts.float() / counts.sum())
        ring = self.recent.shape[0]
        rows = x[-ring:]
        idx = (int(self.recent_ptr) + torch.arange(rows.shape[0], device=x.device)) % ring
        self.recent[idx] = rows
        self.recent_ptr.fill_((int(self.recent_ptr) + rows.shape[0]) % ring)
        self.recent_filled.fill_(min(ring, int(self.recent_filled) + rows.shape[0]))

    def dead_fraction(self) -> float:
        """Fraction of codes not chosen during the last ``dead_code_window`` training steps."""
        return float((self.steps_unused >= self.dead_code_window).float().mean())

    def usage_histogram(self) -> Tensor:
        """Cumulative training counts per code, ``(K,)`` int64."""
        return self.code_counts.clone()

    def most_used_code(self) -> int:
        """Argmax of the usage EMA: the recently most frequent training code."""
        return int(self.ema_usage.argmax())

    def metrics(self, out: VQOutput, prefix: str) -> dict[str, float]:
        return {
            f"{prefix}/vq_loss": out.loss.item(),
            f"{prefix}/perplexity": out.perplexity.item(),
            f"{prefix}/dead_frac": self.dead_fraction(),
            # Codes chosen in this batch: with revival on, dead_frac stays near 0 by
            # construction, so this is the direct view of collapse.
            f"{prefix}/usage_frac": out.indices.unique().numel() / self.n_codes,
            f"{prefix}/revived": float(self.n_revived),  # codes revived so far
        }
