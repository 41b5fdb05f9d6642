"""Image observations: one image-encoder pass shared by both levels, augmentation in training
only, a pretrained ResNet's frozen batch norm, and train_to on stored features without a CNN.

Tiny networks (tests/test_models.py's sizes, 32x40 images) on one thread."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
import torch
from torch import nn

from hactvq.config import AugmentConfig, ConfigError, compose_profile, validate
from hactvq.data.dataset import ChunkDataset
from hactvq.models.augment import ImageAugment
from hactvq.models.backbones import FrozenBatchNorm2d, ResNet18, feature_hw
from hactvq.models.selection import SelectionRule
from hactvq.training.loop import build_optimizer
from tests.test_models import (
    N_IMG,
    B,
    eval_config,
    make,
    make_batch,
    obs_of,
)

from .conftest import REPO

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _policy(variant: str, image_encoder: str, **ev: Any) -> Any:
    from hactvq.models import build_policy

    model = "hact" if variant == "hact" else "hact_vq"
    over = {"high.image_encoder": image_encoder}
    low = make(model, "image", over)
    high = make("hact_high" if model == "hact" else "to", "image", over)
    return build_policy(variant, low, high, eval_config(**ev)).eval()


def _count_cnn_passes(policy: nn.Module) -> list[int]:
    """A one-element counter of ResNet-18 forward passes anywhere in `policy`."""
    calls = [0]

    def hook(*_: Any) -> None:
        calls[0] += 1

    for module in policy.modules():
        if isinstance(module, ResNet18):
            module.register_forward_hook(hook)
    return calls


# ---------------------------------------------------------------- one encoder pass


def test_feature_map_size_is_the_backbones() -> None:
    net = ResNet18([8, 8, 16, 16], "group").eval()
    for hw in ((32, 40), (60, 80), (64, 80), (120, 160), (33, 47)):
        with torch.no_grad():
            out = net(torch.zeros(1, 3, *hw))
        assert tuple(out.shape[-2:]) == feature_hw(hw), hw


def test_dc5_doubles_the_feature_map_with_the_same_weights() -> None:
    plain, dc5 = ResNet18([8, 8, 16, 16], "group"), ResNet18([8, 8, 16, 16], "group", True)
    assert {k: v.shape for k, v in plain.state_dict().items()} == {
        k: v.shape for k, v in dc5.state_dict().items()
    }  # a torchvision file loads into both
    dc5.load_state_dict(plain.state_dict())
    for hw in ((60, 80), (33, 47)):
        with torch.no_grad():
            out = dc5.eval()(torch.zeros(1, 3, *hw))
        assert tuple(out.shape[-2:]) == feature_hw(hw, dilation=True), hw
    assert feature_hw((60, 80), dilation=True) == (4, 5) and feature_hw((60, 80)) == (2, 3)


@pytest.mark.parametrize("variant", ["hact_vq", "hact_vq_argmax", "hact"])
def test_shared_features_give_the_same_actions_as_the_unshared_path(variant: str) -> None:
    torch.manual_seed(0)
    policy = _policy(variant, "shared", n_samples=5)
    low, high = policy.low, policy.high
    assert high.reads_image_features
    obs = obs_of(make_batch("image", b=2))
    features = low.image_features(obs)
    assert features.shape == (2, N_IMG, 32)
    with torch.no_grad():  # GC-ACT with given features is GC-ACT on the images
        codes = torch.tensor([1, 3]), torch.tensor([0, 2])
        if variant == "hact":
            codes = torch.randn(2, 8), torch.randn(2, 8)
        torch.testing.assert_close(
            low.predict_chunk(obs, *codes, image_features=features),
            low.predict_chunk(obs, *codes),
            rtol=0,
            atol=0,
        )
    for seed in (0, 1):  # the policy against its two levels called apart, same draws
        torch.manual_seed(seed)
        chunk = policy.predict_action_chunk(obs)
        torch.manual_seed(seed)
        high_obs = {"image_features": low.image_features(obs)}
        if variant == "hact":
            chosen = high.select_codes(high_obs)
            h, z = chosen["h_embed"], chosen["z_embed"]
        else:
            rule = SelectionRule.from_config(policy.ev)
            chosen = high.select_codes(high_obs, policy.mode, 5, rule)
            h, z = chosen["h_index"], chosen["z_index"]
        torch.testing.assert_close(chunk, low.predict_chunk(obs, h, z), rtol=0, atol=0)


@pytest.mark.parametrize(("image_encoder", "per_step"), [("shared", 1), ("own", 2)])
def test_one_cnn_pass_per_control_step(image_encoder: str, per_step: int) -> None:
    torch.manual_seed(0)
    policy = _policy("hact_vq", image_encoder, n_samples=4)
    calls = _count_cnn_passes(policy)
    obs = obs_of(make_batch("image", b=1))
    for _ in range(3):
        policy.select_action(obs)
    assert calls[0] == 3 * per_step


def test_shared_high_level_has_no_cnn_and_its_loss_reaches_none() -> None:
    torch.manual_seed(0)
    batch = make_batch("image")
    shared = make("to", "image", {"high.image_encoder": "shared"})
    assert not [m for m in shared.modules() if isinstance(m, nn.Conv2d | ResNet18)]
    loss, _ = shared({k: v for k, v in batch.items() if "images" not in k})  # no image at all
    loss.backward()
    assert all(p.grad is not None for p in shared.obs_encoder.images.proj.parameters())
    # The paper's own encoder, for contrast: its ResNet is trained by the TO loss.
    own = make("to", "image", {"high.image_encoder": "own"})
    loss, _ = own({k: v for k, v in batch.items() if k != "image_features"})
    loss.backward()
    grads = [p.grad for p in own.obs_encoder.images.backbone.parameters()]
    assert grads and all(g is not None and g.abs().sum() > 0 for g in grads)
    with pytest.raises(ValueError, match="image_features must be"):
        shared({**batch, "image_features": batch["image_features"][:, :1]})


def test_a_shared_high_level_needs_its_low_levels_policy_section() -> None:
    from hactvq.models import build_policy

    low = make("hact_vq", "image")
    high = make("to", "image", {"policy.d_model": 64, "policy.n_heads": 2})
    with pytest.raises(ValueError, match=r"disagree on policy \['d_model'\]"):
        build_policy("hact_vq", low, high, eval_config())


# ---------------------------------------------------------------- augmentation


def _augment(kind: str, pad: int = 3, fraction: float = 0.75) -> ImageAugment:
    cfg = AugmentConfig(kind=kind, shift_pad=pad, crop_fraction=fraction)  # type: ignore[arg-type]
    return ImageAugment(cfg, (16, 20))


def test_augmentation_is_off_in_eval() -> None:
    x = torch.rand(6, 3, 16, 20)
    for kind in ("none", "shift", "crop"):
        aug = _augment(kind).eval()
        rng = torch.get_rng_state()
        out = aug(x)
        assert torch.equal(torch.get_rng_state(), rng), kind  # nothing drawn
        assert torch.equal(out, x[:, :, 2:14, 2:17] if kind == "crop" else x), kind
    assert _augment("crop").out_hw == (12, 15)


@pytest.mark.parametrize("kind", ["shift", "crop"])
def test_augmentation_is_seeded_and_drawn_per_image(kind: str) -> None:
    x = torch.rand(8, 3, 16, 20)
    aug = _augment(kind).train()
    torch.manual_seed(0)
    first = aug(x)
    torch.manual_seed(0)
    assert torch.equal(aug(x), first)
    torch.manual_seed(1)
    assert not torch.equal(aug(x), first)
    # Every image is a window of its own (padded) image, at offsets that differ across images.
    pad = 3 if kind == "shift" else 0
    padded = nn.functional.pad(x, (pad,) * 4, mode="replicate")
    h, w = first.shape[-2:]
    offsets = []
    for n in range(len(x)):
        found = [
            (t, u)
            for t in range(padded.shape[2] - h + 1)
            for u in range(padded.shape[3] - w + 1)
            if torch.equal(padded[n, :, t : t + h, u : u + w], first[n])
        ]
        assert found, n
        offsets.append(found[0])
    assert len(set(offsets)) > 1


def test_a_model_augments_in_training_only() -> None:
    torch.manual_seed(0)
    batch = make_batch("image")
    shift = make("hact_vq", "image", {"policy.augment.kind": "shift"})
    plain = make("hact_vq", "image", {"policy.augment.kind": "none"})
    plain.load_state_dict(shift.state_dict())  # augmentation has no weights
    obs, codes = obs_of(batch), (torch.arange(B) % 3, torch.arange(B) % 2)
    with torch.no_grad():
        torch.testing.assert_close(
            shift.eval().predict_chunk(obs, *codes),
            plain.eval().predict_chunk(obs, *codes),
            rtol=0,
            atol=0,
        )
    shift.train()
    plain.train()
    losses = []
    for seed in (0, 0, 1):
        torch.manual_seed(seed)
        losses.append(float(shift(batch)[0].detach()))
    torch.manual_seed(0)
    assert losses[0] == losses[1] != losses[2]
    assert float(plain(batch)[0].detach()) != losses[0]


# ---------------------------------------------------------------- pretrained weights


def test_loaded_resnet_weights_freeze_batch_norm(tmp_path: Any) -> None:
    torch.manual_seed(0)
    over = {"policy.backbone.norm": "batch"}
    donor = ResNet18([8, 8, 16, 16], "batch")
    state = {
        k: torch.randn_like(v) if v.is_floating_point() else v
        for k, v in donor.state_dict().items()
    }
    for k in state:
        if k.endswith("running_var"):
            state[k] = state[k].abs() + 0.5
    path = tmp_path / "resnet18.pt"
    torch.save({**state, "fc.weight": torch.zeros(2, 16), "fc.bias": torch.zeros(2)}, path)
    model = make("act", "image", over)
    model.obs_encoder.load_backbone_weights(path)
    backbone = model.obs_encoder.images.backbone
    norms = [m for m in backbone.modules() if isinstance(m, nn.BatchNorm2d)]
    assert norms and all(type(m) is FrozenBatchNorm2d for m in norms)
    before = {k: v.clone() for k, v in backbone.state_dict().items()}
    model.train()(make_batch("image"))
    for key, value in backbone.state_dict().items():  # statistics stay the loaded ones
        assert torch.equal(value, before[key]), key
    x = torch.rand(2, 3, 32, 40)
    torch.testing.assert_close(backbone.train()(x), backbone.eval()(x))
    groups = {
        g["name"]: g
        for g in build_optimizer(model, lr=1e-3, weight_decay=0.0, backbone_lr=1e-5).param_groups
    }
    frozen = {id(p) for m in norms for p in m.parameters()}
    assert groups["backbone"]["lr"] == 1e-5 and frozen.isdisjoint(
        id(p) for g in groups.values() for p in g["params"]
    )
    # A model file rebuilt from its spec (plain batch norm) acts the same in eval.
    rebuilt = make("act", "image", over)
    rebuilt.load_state_dict(model.state_dict())
    obs = obs_of(make_batch("image", b=1))
    with torch.no_grad():
        expect = model.eval().predict_chunk(obs)
        torch.testing.assert_close(rebuilt.eval().predict_chunk(obs), expect)
    assert "weights" not in json.dumps(model.spec())


def test_backbone_lr_reaches_the_resnet_only() -> None:
    image = make("hact_vq", "image")
    groups = {
        g["name"]: g
        for g in build_optimizer(image, lr=1e-3, weight_decay=0.0, backbone_lr=1e-4).param_groups
    }
    resnet = {id(p) for p in image.obs_encoder.images.backbone.parameters()}
    assert {id(p) for p in groups["backbone"]["params"]} == resnet
    assert groups["backbone"]["lr"] == 1e-4 and groups["default"]["lr"] == 1e-3
    state = build_optimizer(make("hact_vq"), lr=1e-3, weight_decay=0.0, backbone_lr=1e-4)
    assert [g["name"] for g in state.param_groups] == ["default"]


# ---------------------------------------------------------------- data and params


def test_image_features_dataset_carries_features_and_no_images() -> None:
    n, ends = 9, np.array([5, 9])
    feats = np.arange(n * 2 * 3, dtype=np.float32).reshape(n, 2, 3)
    arrays = {
        "qpos": np.zeros((n, 14), np.float32),
        "action": np.zeros((n, 14), np.float32),
        "image_features": feats,
    }
    ds = ChunkDataset(arrays, ends, np.array([0, 1]), 2, 1, obs_type="image_features")
    b = ds.sample_batch(np.array([0, 4, 6]))
    assert torch.equal(b["image_features"], torch.from_numpy(feats[[0, 4, 6]]))
    assert torch.equal(b["goal_image_features"], torch.from_numpy(feats[[1, 4, 7]]))
    assert not [k for k in b if "images" in k or "env_state" in k]


def test_image_presets_and_their_checks() -> None:
    image = validate(compose_profile("image", REPO / "conf"))
    assert image.sim.obs_type == "image" and image.high.image_encoder == "shared"
    paper = validate(compose_profile("paper", REPO / "conf"))
    assert paper.high.image_encoder == "own"  # the paper's TO has its own image input
    raw = compose_profile("image_smoke", REPO / "conf")
    raw["train_to"]["backbone_weights"] = "resnet18.pt"
    with pytest.raises(ConfigError, match=r"train_to\.backbone_weights"):
        validate(raw)
    raw = compose_profile("image_smoke", REPO / "conf")
    raw["policy"]["augment"].update(kind="crop", crop_fraction=0.01)
    with pytest.raises(ConfigError, match="crop_fraction"):
        validate(raw)


# ---------------------------------------------------------------- bf16 autocast


def test_groupnorm32_is_groupnorm_in_fp32_and_normalizes_bf16_in_fp32() -> None:
    from hactvq.models.backbones import GroupNorm32

    torch.manual_seed(0)
    gn = GroupNorm32(4, 16)
    ref = nn.GroupNorm(4, 16)
    ref.load_state_dict(gn.state_dict())  # the same state_dict as torch's
    x = torch.randn(2, 16, 5, 6)  # (N, C, H, W)
    assert torch.equal(gn(x), ref(x))  # fp32: torch's GroupNorm, bit for bit
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = gn(x.bfloat16())
    assert y.dtype == torch.bfloat16
    assert torch.equal(y, ref(x.bfloat16().float()).bfloat16())


def test_bf16_image_gcact_steps_repeat_and_keep_losses_and_codes_fp32() -> None:
    """Two seeded bf16 training steps of the image GC-ACT give the same losses; the VQ picks
    its codes in fp32 and the loss comes out fp32."""
    from hactvq.training.device import autocast

    losses = []
    for _ in range(2):
        torch.manual_seed(0)
        net = make("hact_vq", "image").train()
        opt = build_optimizer(net, lr=1e-3, weight_decay=0.0)
        seen = []
        for step in range(2):
            with autocast(torch.device("cpu"), "bf16"):
                loss, metrics = net(make_batch("image", seed=step))
            assert loss.dtype == torch.float32
            opt.zero_grad()
            loss.backward()
            opt.step()
            seen.append((loss.item(), metrics["subgoal/perplexity"]))
        losses.append(seen)
        assert net.subgoal_vq is not None and net.subgoal_vq.codebook.dtype == torch.float32
    assert losses[0] == losses[1]


# ---------------------------------------------------------------- the stages in-process


def _image_store(p: Any, n_episodes: int = 4, length: int = 48) -> Any:
    from hactvq.data.labels import label_store
    from hactvq.data.store import EpisodeStore

    rng = np.random.default_rng(0)
    h, w = p.sim.image_height, p.sim.image_width
    eps = [
        {
            "qpos": rng.normal(size=(length, 14)).astype(np.float32),
            "qvel": np.zeros((length, 14), np.float32),
            "action": rng.normal(size=(length, 14)).astype(np.float32),
            "env_state": rng.normal(size=(length, 7)).astype(np.float32),
            "images/top": rng.integers(0, 255, (length, h, w, 3), dtype=np.uint8),
        }
        for _ in range(n_episodes)
    ]
    meta = {
        "speed": [1.0] * n_episodes,
        "seed": range(n_episodes),
        "success_step": [length] * n_episodes,
    }
    store = EpisodeStore.from_episodes(eps, meta, {"fps": 50, "task": "transfer_cube"})
    return label_store(store, p.label_time.bin_size, p.label_time.n_bins)


def _stage_params(image_encoder: str) -> Any:
    raw = compose_profile("image_smoke", REPO / "conf")
    raw["experiment"]["torch_threads"] = 1
    raw["policy"].update(chunk_size=8, subgoal_offset=8)
    raw["high"]["image_encoder"] = image_encoder
    for section in ("train_gcact", "train_to"):
        raw[section].update(steps=2, log_every=1, val_every=2, ckpt_every=2, batch_size=8)
    raw["train_gcact"]["task_steps"] = {"transfer_cube": 3}  # the task's budget, not steps
    return validate(raw)


def test_train_to_reads_stored_features_and_runs_no_cnn(tmp_path: Any, monkeypatch) -> None:
    from hactvq.experiment.encode import encode_codes
    from hactvq.experiment.train import train_high_level, train_low_level
    from hactvq.models.pretrained import load_level
    from hactvq.paths import Paths

    p = _stage_params("shared")
    paths = Paths("transfer_cube", "uniform", "hact_vq", train_seed=0, root=tmp_path)
    store = _image_store(p)
    store.write(paths.labeled)
    train_low_level(p, paths, lambda m, s: None)  # safetensors + JSON: what encode_codes reads
    codes = encode_codes(p, paths)
    features = codes.data["image_features"]  # (N, N_img, policy.d_model)
    assert features.shape == (store.n_frames, 2, p.policy.d_model)
    codes.write(paths.codes)

    low, low_cfg = load_level(paths.model_dir, "low")
    assert low_cfg["train"]["steps"] == 3  # train_gcact.task_steps.transfer_cube
    frames = np.array([0, 17, store.n_frames - 1])
    images = torch.from_numpy(store.data["images/top"][frames]).permute(0, 3, 1, 2)[:, None]
    with torch.no_grad():  # the stored features are the frozen GC-ACT's, in eval mode
        expect = low.image_features({"qpos": torch.zeros(3, 14), "images": images / 255.0})
    # (batches of other sizes sum the convolutions in another order: float32 rounding apart)
    torch.testing.assert_close(torch.from_numpy(features[frames]), expect, rtol=0, atol=1e-3)

    def no_cnn(*_: Any) -> None:
        raise AssertionError("train_to ran a CNN")

    monkeypatch.setattr(ResNet18, "forward", no_cnn)
    train_high_level(p, paths, lambda m, s: None)
    high, _ = load_level(paths.model_dir, "high")
    assert not [k for k in high.state_dict() if "backbone" in k]
    monkeypatch.undo()

    # evaluate: the two model files roll out in the simulator, one CNN pass per control step
    from hactvq.evaluation.rollout import RolloutSpec, evaluate_policy
    from hactvq.models.policy import load_policy

    counted: dict[str, list[int]] = {}

    def factory() -> Any:
        policy = load_policy(paths.model_dir, "hact_vq", p.evaluate)
        counted["calls"] = _count_cnn_passes(policy)
        return policy

    spec = RolloutSpec(
        "transfer_cube",
        max_steps=5,
        obs_type="image",
        cameras=tuple(p.sim.cameras),
        image_hw=(p.sim.image_height, p.sim.image_width),
        render=p.sim.render.model_dump(),
        settle_steps=0,
    )
    (result,) = evaluate_policy(factory, spec, [p.evaluate.seed])
    assert result.steps == 5 and counted["calls"] == [5] and result.codes is not None

    # own: nothing stored beside the codes (the GC-ACT does not depend on high.*)
    assert "image_features" not in encode_codes(_stage_params("own"), paths).data
