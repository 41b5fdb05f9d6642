"""Camera-image augmentation, in training only: what a CNN trained from scratch on 100
demonstrations needs to generalize beyond the pixels it saw.

::

    shift (DrQ, Kostrikov et al. 2020; https://github.com/denisyarats/drq):
        train: pad every image by p pixels (edge replicated), crop it back to (H, W) at a random
               offset: a shift of up to +-p pixels, drawn per image
        eval:  the image as it is
    crop (diffusion_policy's CropRandomizer; https://github.com/real-stanford/diffusion_policy):
        train: a random (h, w) = crop_fraction * (H, W) window, drawn per image
        eval:  the centre window, so the network always sees (h, w)

The offsets come from torch's global generator, which the training loop seeds and saves in
every checkpoint (as dropout's masks), so a resumed run draws the same ones. In eval mode
nothing is drawn. torchvision's transforms would do the same, but torchvision cannot be
installed beside the CPU build of torch 2.13 (its wheels link CUDA); kornia would be a new
dependency for ten lines.
"""

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from hactvq.config import AugmentConfig


class ImageAugment(nn.Module):
    """``policy.augment`` on ``(N, 3, H, W)`` images; ``out_hw`` is what the backbone sees."""

    def __init__(self, cfg: AugmentConfig, image_hw: tuple[int, int]) -> None:
        super().__init__()
        self.kind = cfg.kind
        self.pad = cfg.shift_pad
        self.image_hw = image_hw
        if cfg.kind == "crop":
            self.out_hw = (
                round(cfg.crop_fraction * image_hw[0]),
                round(cfg.crop_fraction * image_hw[1]),
            )
        else:
            self.out_hw = image_hw
        if min(self.out_hw) < 1:
            raise ValueError(f"augment crop of {image_hw} images is empty: {self.out_hw}")

    def forward(self, x: Tensor) -> Tensor:
        n, _, h, w = x.shape
        if self.kind == "none" or (self.kind == "shift" and (not self.training or self.pad == 0)):
            return x
        if self.kind == "shift":
            x = F.pad(x, (self.pad,) * 4, mode="replicate")  # (N, 3, H+2p, W+2p)
            top = torch.randint(0, 2 * self.pad + 1, (n,), device=x.device)
            left = torch.randint(0, 2 * self.pad + 1, (n,), device=x.device)
            return crop(x, top, left, (h, w))  # (N, 3, H, W)
        ch, cw = self.out_hw
        if not self.training:
            y0, x0 = (h - ch) // 2, (w - cw) // 2
            return x[:, :, y0 : y0 + ch, x0 : x0 + cw]  # (N, 3, h, w)
        top = torch.randint(0, h - ch + 1, (n,), device=x.device)
        left = torch.randint(0, w - cw + 1, (n,), device=x.device)
        return crop(x, top, left, (ch, cw))  # (N, 3, h, w)


def crop(x: Tensor, top: Tensor, left: Tensor, hw: tuple[int, int]) -> Tensor:
    """Image n of ``x (N, C, H, W)`` cropped to ``hw`` at ``(top[n], left[n])``, all at once."""
    rows = top[:, None] + torch.arange(hw[0], device=x.device)  # (N, h)
    cols = left[:, None] + torch.arange(hw[1], device=x.device)  # (N, w)
    n = torch.arange(x.shape[0], device=x.device)[:, None, None]  # (N, 1, 1)
    out = x.permute(0, 2, 3, 1)[n, rows[:, :, None], cols[:, None, :]]  # (N, h, w, C)
    return out.permute(0, 3, 1, 2)  # (N, C, h, w)
