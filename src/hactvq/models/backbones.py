"""Observation tokenizers: a from-scratch ResNet-18 for cameras and linear state tokens.

::

    images (B, n_cam, 3, H, W) --augment (training only)--> --ResNet-18 (shared by cameras)-->
        (B*n_cam, C, h, w), h, w = the (cropped) size / 32 (/ 16 with DC5) --1x1 conv--> features
        (B, n_cam*h*w, D) + positions: 2-D sine + a learned camera embedding
    image_features (B, n_cam*h*w, D_low) --Linear--> tokens    (a high level reading GC-ACT's)
    qpos (B, 14)      --Linear--> 1 token   (learned position)
    env_state (B, S)  --Linear--> 1 token   (learned position, state mode)

``ObservationEncoder(obs, policy, d_model, use_qpos, image_input)`` is the one way every model
(ACT, GC-ACT, the TO-Transformer and the regressor) tokenizes what it sees; it returns
``tokens (B, L, D)`` and ``pos (1, L, D)``; positions are kept apart from the content so the
transformer adds them to queries and keys only (see layers.py). ``image_input="features"``
(a high level with ``high.image_encoder: shared``) reads the low level's image features
instead of the images: the hierarchical policy runs one CNN per control step, and train_to
none (docs/DESIGN.md, "Image observations").
Inputs must already be normalized (qpos/env_state by the model's Normalizer; images in [0, 1],
standardized here with fixed ImageNet statistics so optional torchvision weights still fit).
"""

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from hactvq.config import AugmentConfig, ObsSpec, PolicyConfig
from hactvq.models.augment import ImageAugment
from hactvq.models.layers import sine_position_2d

NormKind = Literal["batch", "group"]
ImageInput = Literal["images", "features"]

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


def _norm(kind: NormKind, channels: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "group":
        # GroupNorm does not depend on the batch, so train and eval behave alike at batch 1.
        return GroupNorm32(math.gcd(32, channels), channels)
    raise ValueError(f"backbone_norm must be 'batch' or 'group', got {kind!r}")


class GroupNorm32(nn.GroupNorm):
    """GroupNorm that normalizes in fp32 when a bf16 autocast hands it bf16 activations
    (train_*.precision), then hands bf16 on. Statistics over a group want fp32, and with
    torch 2.13's CPU GroupNorm on bf16 conv outputs an image HACT-Vq step ran at 0.78x fp32's
    rate, against 1.08x with this one (reports/throughput/README.md). On fp32 input it is
    nn.GroupNorm, bit for bit; the state_dict is nn.GroupNorm's."""

    def forward(self, x: Tensor) -> Tensor:
        if x.dtype == torch.float32:
            return super().forward(x)
        with torch.autocast(x.device.type, enabled=False):
            y = F.group_norm(x.float(), self.num_groups, self.weight, self.bias, self.eps)
        return y.to(x.dtype)  # (N, C, H, W) in the autocast dtype


class FrozenBatchNorm2d(nn.BatchNorm2d):
    """BatchNorm with fixed statistics, scale and shift, as ACT (DETR's FrozenBatchNorm2d) keeps
    a pretrained ResNet's: it normalizes with the loaded running statistics in training as in
    eval. Its state_dict is BatchNorm2d's, so a model file rebuilt with plain BatchNorm2d (which
    eval mode makes the same function) loads it."""

    @classmethod
    def from_batch_norm(cls, bn: nn.BatchNorm2d) -> "FrozenBatchNorm2d":
        frozen = cls(bn.num_features, eps=bn.eps, momentum=bn.momentum)
        frozen.load_state_dict(bn.state_dict())
        frozen.requires_grad_(False)
        return frozen

    def forward(self, x: Tensor) -> Tensor:
        return F.batch_norm(
            x,
            self.running_mean,
            self.running_var,
            self.weight,
            self.bias,
            training=False,
            eps=self.eps,
        )


def freeze_batch_norms(root: nn.Module) -> int:
    """Replace every BatchNorm2d under `root` by a FrozenBatchNorm2d; returns how many."""
    n = 0
    for parent in list(root.modules()):
        for name, child in list(parent.named_children()):
            if type(child) is nn.BatchNorm2d:
                setattr(parent, name, FrozenBatchNorm2d.from_batch_norm(child))
                n += 1
    return n


def feature_hw(image_hw: tuple[int, int], dilation: bool = False) -> tuple[int, int]:
    """The layer4 map size of a (H, W) input: five stride-2 stages (conv1, maxpool, layer2-4),
    four with `dilation` (layer4 dilated instead), each ceil(x / 2), so the tokens of an image
    are known without running the CNN."""
    h, w = image_hw
    for _ in range(4 if dilation else 5):
        h, w = (h - 1) // 2 + 1, (w - 1) // 2 + 1
    return h, w


def backbone_input_hw(augment: AugmentConfig, image_hw: tuple[int, int]) -> tuple[int, int]:
    """What the backbone sees: the image, or its crop (policy.augment.kind: crop)."""
    return ImageAugment(augment, image_hw).out_hw


class BasicBlock(nn.Module):
    """ResNet basic block; attribute names follow torchvision so its weights can be loaded."""

    def __init__(
        self,
        in_ch: int,
        out_ch: int,
        stride: int,
        norm: NormKind,
        dilation: int = 1,
        project: bool = False,
    ) -> None:
        super().__init__()
        d = dilation  # dilated 3x3 convs keep their weights' shapes (torchvision-loadable)
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, d, dilation=d, bias=False)
        self.bn1 = _norm(norm, out_ch)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, d, dilation=d, bias=False)
        self.bn2 = _norm(norm, out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.downsample: nn.Module | None = None
        if project or stride != 1 or in_ch != out_ch:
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
    ``dilation`` is DETR's DC5 (https://arxiv.org/abs/2005.12872, Sec. 4): layer4 keeps
    layer3's resolution (stride 1, its later convolutions dilated by 2), so the map has twice
    the rows and columns (stride 16) with the same weights.
    """

    def __init__(self, widths: Sequence[int], norm: NormKind, dilation: bool = False) -> None:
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
            # torchvision's replace_stride_with_dilation: the stage's first block at the old
            # dilation, the second at twice it; the 1x1 projection stays (the same weights)
            dc5 = dilation and i == 3
            blocks = nn.Sequential(
                BasicBlock(ins[i], w[i], 1 if dc5 else strides[i], norm, project=strides[i] > 1),
                BasicBlock(w[i], w[i], 1, norm, dilation=2 if dc5 else 1),
            )
            self.add_module(f"layer{i + 1}", blocks)
        self.out_channels = w[3]

    def forward(self, x: Tensor) -> Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))  # (N, w0, H/4, W/4)
        x = self.layer1(x)
        x = self.layer2(x)
        x = self.layer3(x)
        return self.layer4(x)  # (N, w3, H/32, W/32); H/16, W/16 with dilation

    def load_weights(self, path: str | Path) -> None:
        """Load a torchvision-format ResNet-18 state_dict from a local file (fc is ignored);
        batch norms are then frozen (FrozenBatchNorm2d)."""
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
        # ACT freezes a pretrained ResNet's batch statistics: 100 demos' batches would drag the
        # loaded ones off before the rest of the network has learned to use them.
        freeze_batch_norms(self)


class _TokenGrid(nn.Module):
    """Positions of a camera grid of tokens: 2-D sine per feature map, plus a learned embedding
    per camera, camera-major (the order of the tokens)."""

    cameras: list[str]
    tokens_per_camera: int
    pos_2d: Tensor

    def _init_grid(self, cameras: list[str], fmap_hw: tuple[int, int], d_model: int) -> None:
        self.cameras = list(cameras)
        fh, fw = fmap_hw
        self.tokens_per_camera = fh * fw
        self.register_buffer("pos_2d", sine_position_2d(fh, fw, d_model), persistent=False)
        self.camera_embed = nn.Parameter(torch.randn(len(cameras), 1, d_model) * 0.02)

    @property
    def n_tokens(self) -> int:
        return len(self.cameras) * self.tokens_per_camera

    def positions(self) -> Tensor:
        d = self.pos_2d.shape[-1]
        return (self.pos_2d.unsqueeze(0) + self.camera_embed).reshape(1, -1, d)  # (1, N_img, D)


class ImageTokenizer(_TokenGrid):
    """Cameras -> image features: augment (training only), ResNet-18, a 1x1 projection."""

    def __init__(self, obs: ObsSpec, policy: PolicyConfig, d_model: int) -> None:
        super().__init__()
        if not obs.cameras or obs.image_hw is None:
            raise ValueError("obs_type 'image' needs at least one camera and image_hw")
        self.image_hw = (obs.image_hw[0], obs.image_hw[1])
        self.augment = ImageAugment(policy.augment, self.image_hw)
        bb = policy.backbone
        self.backbone = ResNet18(bb.widths, bb.norm, bb.dilation)
        self.proj = nn.Conv2d(self.backbone.out_channels, d_model, 1)
        self._init_grid(obs.cameras, feature_hw(self.augment.out_hw, bb.dilation), d_model)
        self.register_buffer(
            "mean", torch.tensor(_IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False
        )
        self.register_buffer("std", torch.tensor(_IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def features(self, images: Tensor) -> Tensor:
        """``images (B, n_cam, 3, H, W)`` in [0, 1] -> ``(B, n_cam*h*w, D)``, no positions."""
        b, n_cam, c, h, w = images.shape
        if n_cam != len(self.cameras) or (h, w) != self.image_hw or c != 3:
            raise ValueError(
                f"images must be (B, {len(self.cameras)}, 3, {self.image_hw[0]}, "
                f"{self.image_hw[1]}) for cameras {self.cameras}, got {tuple(images.shape)}"
            )
        x = (images.reshape(b * n_cam, c, h, w) - self.mean) / self.std  # (B*n_cam, 3, H, W)
        x = self.augment(x)  # (B*n_cam, 3, H', W'): shifted or cropped in training
        x = self.proj(self.backbone(x))  # (B*n_cam, D, h, w)
        d = x.shape[1]
        x = x.flatten(2).transpose(1, 2)  # (B*n_cam, h*w, D)
        return x.reshape(b, n_cam * self.tokens_per_camera, d)  # (B, n_cam*h*w, D)


class FeatureTokenizer(_TokenGrid):
    """The low level's image features (``ImageTokenizer.features`` of GC-ACT, policy.d_model
    wide) -> this network's tokens: a linear map and positions of its own, no CNN."""

    def __init__(self, obs: ObsSpec, policy: PolicyConfig, d_model: int) -> None:
        super().__init__()
        if not obs.cameras or obs.image_hw is None:
            raise ValueError("obs_type 'image' needs at least one camera and image_hw")
        self.in_dim = policy.d_model
        self.proj = nn.Linear(policy.d_model, d_model)
        hw = backbone_input_hw(policy.augment, (obs.image_hw[0], obs.image_hw[1]))
        self._init_grid(obs.cameras, feature_hw(hw, policy.backbone.dilation), d_model)

    def features(self, image_features: Tensor) -> Tensor:
        """``(B, n_cam*h*w, D_low)`` -> ``(B, n_cam*h*w, D)``."""
        if image_features.shape[1:] != (self.n_tokens, self.in_dim):
            raise ValueError(
                f"image_features must be (B, {self.n_tokens}, {self.in_dim}) (the low level's, "
                f"cameras {self.cameras}), got {tuple(image_features.shape)}"
            )
        return self.proj(image_features)  # (B, N_img, D)


class ObservationEncoder(nn.Module):
    """Observation -> tokens. ``state``: [qpos, env_state]; ``image``: [qpos?, image tokens],
    from the images or (``image_input="features"``) from the low level's image features."""

    def __init__(
        self,
        obs: ObsSpec,
        policy: PolicyConfig,
        d_model: int,
        use_qpos: bool,
        image_input: ImageInput,
    ) -> None:
        super().__init__()
        self.obs_type = obs.obs_type
        self.use_qpos = use_qpos
        self.qpos_proj = nn.Linear(obs.state_dim, d_model) if use_qpos else None
        self.env_proj: nn.Linear | None = None
        self.images: ImageTokenizer | FeatureTokenizer | None = None
        self.image_key = "image_features" if image_input == "features" else "images"
        n_state_tokens = int(use_qpos)
        if obs.obs_type == "state":
            if obs.env_state_dim < 1:
                raise ValueError(f"obs_type 'state' needs env_state_dim >= 1, got {obs}")
            self.env_proj = nn.Linear(obs.env_state_dim, d_model)
            n_state_tokens += 1
        elif image_input == "features":
            self.images = FeatureTokenizer(obs, policy, d_model)
        else:
            self.images = ImageTokenizer(obs, policy, d_model)
        if n_state_tokens == 0 and self.images is None:
            raise ValueError("observation encoder would produce no tokens")
        self.state_pos = nn.Parameter(torch.randn(1, max(n_state_tokens, 1), d_model) * 0.02)
        self.n_state_tokens = n_state_tokens

    @property
    def n_tokens(self) -> int:
        return self.n_state_tokens + (0 if self.images is None else self.images.n_tokens)

    @property
    def reads_features(self) -> bool:
        """Whether it reads another network's image features (and has no CNN of its own)."""
        return isinstance(self.images, FeatureTokenizer)

    def load_backbone_weights(self, path: str | Path) -> None:
        """Initialize the ResNet from a torchvision-layout file (train.backbone_weights)."""
        if self.images is None:
            raise ValueError("backbone weights need obs_type 'image': state mode has no backbone")
        if not isinstance(self.images, ImageTokenizer):
            raise ValueError(
                "backbone weights: this network reads the low level's image "
                "features (high.image_encoder=shared): it has no backbone"
            )
        self.images.backbone.load_weights(path)

    def required_keys(self) -> list[str]:
        keys = ["qpos"] if self.use_qpos else []
        keys += ["env_state"] if self.obs_type == "state" else [self.image_key]
        return keys

    def image_features(self, obs: Mapping[str, Tensor]) -> Tensor | None:
        """This encoder's image tokens before positions, ``(B, N_img, D)``; None in state mode.
        Computed once, they can be passed to ``forward`` (and to a high level) again."""
        return None if self.images is None else self.images.features(obs[self.image_key])

    def forward(
        self, obs: Mapping[str, Tensor], image_features: Tensor | None = None
    ) -> tuple[Tensor, Tensor]:
        """``obs``: normalized ``qpos (B, 14)``, ``env_state (B, S)`` / ``images`` (or
        ``image_features``); ``image_features``: ``self.image_features(obs)``, if computed."""
        tokens: list[Tensor] = []
        if self.qpos_proj is not None:
            tokens.append(self.qpos_proj(obs["qpos"]).unsqueeze(1))  # (B, 1, D)
        if self.env_proj is not None:
            tokens.append(self.env_proj(obs["env_state"]).unsqueeze(1))  # (B, 1, D)
        pos = [self.state_pos[:, : self.n_state_tokens]]  # (1, n_state, D)
        if self.images is not None:
            if image_features is None:
                image_features = self.images.features(obs[self.image_key])  # (B, N_img, D)
            tokens.append(image_features)
            pos.append(self.images.positions())  # (1, N_img, D)
        return torch.cat(tokens, dim=1), torch.cat(pos, dim=1)  # (B, L, D), (1, L, D)
