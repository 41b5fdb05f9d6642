"""Observation tokenizers: a from-scratch ResNet-18 for cameras and linear state tokens.

::

    images (B, n_cam, 3, H, W) --ResNet-18 (shared by cameras)--> (B*n_cam, C, H/32, W/32)
        --1x1 conv--> (B, n_cam*h*w, D) tokens, positions = 2-D sine + learned camera embedding
    qpos (B, 14)      --Linear--> 1 token   (learned position)
    env_state (B, S)  --Linear--> 1 token   (learned position, state mode)

``ObservationEncoder(obs, backbone, d_model, use_qpos)`` is the one way every model (ACT,
GC-ACT, the TO-Transformer and the regressor) tokenizes what it sees; it returns
``tokens (B, L, D)`` and ``pos (1, L, D)``; positions are kept apart from the content so the
transformer adds them to queries and keys only (see layers.py).
Inputs must already be normalized (qpos/env_state by the model's Normalizer; images in [0, 1],
standardized here with fixed ImageNet statistics so optional torchvision weights still fit).
"""

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

import torch
from torch import Tensor, nn

from hactvq.config import BackboneConfig, ObsSpec
from hactvq.models.layers import sine_position_2d

NormKind = Literal["batch", "group"]

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


def _norm(kind: NormKind, channels: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        # GroupNorm does not depend on the batch, so train and eval behave alike at batch 1.
        return nn.GroupNorm(math.gcd(32, channels), channels)
    raise ValueError(f"backbone_norm must be 'batch' or 'group', got {kind!r}")


class BasicBlock(nn.Module):
    """ResNet basic block; attribute names follow torchvision so its weights can be loaded."""

    def __init__(self, in_ch: int, out_ch: int, stride: int, norm: NormKind) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, 1, bias=False)
        self.bn1 = _norm(norm, out_ch)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, 1, bias=False)
        self.bn2 = _norm(norm, out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), _norm(norm, out_ch)
            )

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """ResNet-18 trunk (2 basic blocks per stage, stride 32), widths configurable.

    ``widths=(64, 128, 256, 512)`` is torchvision's layout; smaller widths make CPU training
    affordable. The classifier head is dropped: ``forward`` returns the layer4 feature map.
    """

    def __init__(self, widths: Sequence[int], norm: NormKind) -> None:
        super().__init__()
        if len(widths) != 4:
            raise ValueError(f"backbone_widths needs 4 stage widths, got {list(widths)}")
        w = list(widths)
        self.conv1 = nn.Conv2d(3, w[0], 7, 2, 3, bias=False)
        self.bn1 = _norm(norm, w[0])
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        ins = [w[0], *w[:3]]
        strides = [1, 2, 2, 2]
        for i in range(4):
            blocks = nn.Sequential(
                BasicBlock(ins[i], w[i], strides[i], norm), BasicBlock(w[i], w[i], 1, norm)
            )
            self.add_module(f"layer{i + 1}", blocks)
        self.out_channels = w[3]

    def forward(self, x: Tensor) -> Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))  # (N, w0, H/4, W/4)
        x = self.layer1(x)
        x = self.layer2(x)
        x = self.layer3(x)
        return self.layer4(x)  # (N, w3, H/32, W/32)

    def load_weights(self, path: str | Path) -> None:
        """Load a torchvision-format ResNet-18 state_dict from a local file (fc is ignored)."""
        try:
            state = torch.load(Path(path), map_location="cpu", weights_only=True)
        except Exception as e:  # torch raises many types, each with a many-line message
            first = " ".join(str(e).split())[:120]
            raise ValueError(f"backbone weights {path}: unreadable ({first})") from None
        if not isinstance(state, dict):
            raise ValueError(f"backbone weights {path}: not a state_dict")
        state = {k: v for k, v in state.items() if not k.startswith("fc.")}
        own = self.state_dict()
        missing = sorted(set(own) - set(state))
        unexpected = sorted(set(state) - set(own))
        wrong = [k for k in own if k in state and state[k].shape != own[k].shape]
        if missing or unexpected or wrong:
            raise ValueError(
                f"backbone weights {path} do not fit (widths/norm differ?): missing "
                f"{missing[:3]}, unexpected {unexpected[:3]}, wrong shape {wrong[:3]}"
            )
        self.load_state_dict(state)


class ImageTokenizer(nn.Module):
    """Cameras -> image tokens with 2-D sine positions plus a learned per-camera embedding."""

    def __init__(self, obs: ObsSpec, backbone: BackboneConfig, d_model: int) -> None:
        super().__init__()
        if not obs.cameras or obs.image_hw is None:
            raise ValueError("obs_type 'image' needs at least one camera and image_hw")
        self.cameras = list(obs.cameras)
        self.image_hw = (obs.image_hw[0], obs.image_hw[1])
        self.backbone = ResNet18(backbone.widths, backbone.norm)
        self.proj = nn.Conv2d(self.backbone.out_channels, d_model, 1)
        with torch.no_grad():  # the feature-map size fixes the number of tokens
            fmap = self.backbone.eval()(torch.zeros(1, 3, *self.image_hw))
        self.backbone.train()
        fh, fw = fmap.shape[-2:]
        self.tokens_per_camera = fh * fw
        self.register_buffer("pos_2d", sine_position_2d(fh, fw, d_model), persistent=False)
        self.camera_embed = nn.Parameter(torch.randn(len(self.cameras), 1, d_model) * 0.02)
        self.register_buffer(
            "mean", torch.tensor(_IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False
        )
        self.register_buffer("std", torch.tensor(_IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @property
    def n_tokens(self) -> int:
        return len(self.cameras) * self.tokens_per_camera

    def forward(self, images: Tensor) -> tuple[Tensor, Tensor]:
        b, n_cam, c, h, w = images.shape
        if n_cam != len(self.cameras) or (h, w) != self.image_hw or c != 3:
            raise ValueError(
                f"images must be (B, {len(self.cameras)}, 3, {self.image_hw[0]}, "
                f"{self.image_hw[1]}) for cameras {self.cameras}, got {tuple(images.shape)}"
            )
        x = (images.reshape(b * n_cam, c, h, w) - self.mean) / self.std  # (B*n_cam, 3, H, W)
        x = self.proj(self.backbone(x))  # (B*n_cam, D, h', w')
        d = x.shape[1]
        x = x.flatten(2).transpose(1, 2)  # (B*n_cam, h'w', D)
        tokens = x.reshape(b, n_cam * self.tokens_per_camera, d)  # (B, n_cam*h'w', D)
        pos = (self.pos_2d.unsqueeze(0) + self.camera_embed).reshape(1, -1, d)  # (1, n_cam*h'w', D)
        return tokens, pos


class ObservationEncoder(nn.Module):
    """Observation -> tokens. ``state``: [qpos, env_state]; ``image``: [qpos?, image tokens]."""

    def __init__(
        self, obs: ObsSpec, backbone: BackboneConfig, d_model: int, use_qpos: bool
    ) -> None:
        super().__init__()
        self.obs_type = obs.obs_type
        self.use_qpos = use_qpos
        self.qpos_proj = nn.Linear(obs.state_dim, d_model) if use_qpos else None
        self.env_proj: nn.Linear | None = None
        self.images: ImageTokenizer | None = None
        n_state_tokens = int(use_qpos)
        if obs.obs_type == "state":
            if obs.env_state_dim < 1:
                raise ValueError(f"obs_type 'state' needs env_state_dim >= 1, got {obs}")
            self.env_proj = nn.Linear(obs.env_state_dim, d_model)
            n_state_tokens += 1
        else:
            self.images = ImageTokenizer(obs, backbone, d_model)
        if n_state_tokens == 0 and self.images is None:
            raise ValueError("observation encoder would produce no tokens")
        self.state_pos = nn.Parameter(torch.randn(1, max(n_state_tokens, 1), d_model) * 0.02)
        self.n_state_tokens = n_state_tokens

    @property
    def n_tokens(self) -> int:
        return self.n_state_tokens + (0 if self.images is None else self.images.n_tokens)

    def load_backbone_weights(self, path: str | Path) -> None:
        """Initialize the ResNet from a torchvision-layout file (train.backbone_weights)."""
        if self.images is None:
            raise ValueError("backbone weights need obs_type 'image': state mode has no backbone")
        self.images.backbone.load_weights(path)

    def required_keys(self) -> list[str]:
        keys = ["qpos"] if self.use_qpos else []
        keys += ["env_state"] if self.obs_type == "state" else ["images"]
        return keys

    def forward(self, obs: Mapping[str, Tensor]) -> tuple[Tensor, Tensor]:
        """``obs``: normalized ``qpos (B, 14)``, ``env_state (B, S)`` / ``images``."""
        tokens: list[Tensor] = []
        if self.qpos_proj is not None:
            tokens.append(self.qpos_proj(obs["qpos"]).unsqueeze(1))  # (B, 1, D)
        if self.env_proj is not None:
            tokens.append(self.env_proj(obs["env_state"]).unsqueeze(1))  # (B, 1, D)
        pos = [self.state_pos[:, : self.n_state_tokens]]  # (1, n_state, D)
        if self.images is not None:
            img_tokens, img_pos = self.images(obs["images"])  # (B, N_img, D), (1, N_img, D)
            tokens.append(img_tokens)
            pos.append(img_pos)
        return torch.cat(tokens, dim=1), torch.cat(pos, dim=1)  # (B, L, D), (1, L, D)
