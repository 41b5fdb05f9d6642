"""Behaviour of hactvq.models: shapes, VQ, overfitting, TO selection, policies, specs.

Everything is tiny (d_model 32, 32x40 images, chunk 8) and single-threaded: the CI machine
has 2 shared cores, and tiny matmuls run faster on one thread than on two contended ones.
"""

import json
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest
import torch

from hactvq.config import ConfigError, ObsSpec, Params
from hactvq.models import (
    ChunkPolicy,
    Normalizer,
    TemporalEnsembler,
    TOTransformer,
    VectorQuantizer,
    build_model,
    build_model_from_spec,
    build_policy,
    network_class,
)
from hactvq.models.layers import causal_mask, sine_position_2d, sinusoidal_table
from hactvq.models.policy import PAPER_SELECTION
from hactvq.models.selection import PAPER_RULE, SelectionRule, choose
from hactvq.registry import MODELS, VARIANTS
from tests import model_utils

B, K, A, S = 4, 8, 14, 7  # batch, chunk, action dim, env_state dim
N_IMG = 4  # image tokens: 2 cameras x a 1x2 feature map of 32x40 images
N_H, N_Z, N_BINS, BIN = 6, 4, 10, 5
LOW_KINDS = ("act", "act_vq", "hact", "hact_vq")
# Test names of the six networks: (trained model, level).
NETWORKS = {
    **{m: (m, "low") for m in LOW_KINDS},
    "to": ("hact_vq", "high"),
    "hact_high": ("hact", "high"),
}
TINY = {  # every size small, dropout off; the rest is the smoke preset
    "policy": {
        "chunk_size": K,
        "subgoal_offset": K,
        "d_model": 32,
        "n_heads": 2,
        "dim_feedforward": 64,
        "n_encoder_layers": 1,
        "n_decoder_layers": 1,
        "n_latent_encoder_layers": 1,
        "dropout": 0.0,
        "backbone": {"widths": [8, 8, 16, 16], "norm": "group", "dilation": False},
    },
    "high": {
        "d_model": 32,
        "n_heads": 2,
        "dim_feedforward": 64,
        "n_encoder_layers": 1,
        "n_decoder_layers": 1,
        "dropout": 0.0,
        "style_ce_weight": 1.0,
        "time_weight": 1.0,
    },
    "label_time": {"n_bins": N_BINS, "bin_size": BIN},
    "models": {
        "act": {"latent_dim": 8, "kl_weight": 10.0},
        "act_vq": {"n_style_codes": N_Z, "style_code_dim": 8, "style_weight": 1.0},
        "hact": {"subgoal_code_dim": 8, "style_code_dim": 8, "kl_weight": 1.0},
        "hact_vq": {
            "n_subgoal_codes": N_H,
            "n_style_codes": N_Z,
            "subgoal_code_dim": 8,
            "style_code_dim": 8,
            "subgoal_weight": 1.0,
            "style_weight": 1.0,
        },
    },
    "evaluate": {"n_action_steps": 1, "temporal_ensemble_coeff": None, "n_samples": 10},
}
VQ = {"commitment_weight": 0.25, "revive_dead_codes": True, "dead_code_window": 50}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny_params(overrides: Mapping[str, Any] | None = None) -> Params:
    """Validated tiny params; `overrides`: {"models.hact_vq.subgoal_weight": 0.0, ...}."""
    return model_utils.tiny_params(TINY, VQ, overrides)


def obs_spec(obs_type: str = "state", **overrides: Any) -> ObsSpec:
    return model_utils.obs_spec(obs_type, env_state_dim=S, **overrides)


STATS = {
    "qpos": {"mean": [0.1] * 14, "std": [0.5] * 14},
    "env_state": {"mean": [0.0] * S, "std": [2.0] * S},
    "action": {"mean": [0.2] * A, "std": [0.5] * A},
}


def make(kind: str, obs_type: str = "state", overrides: Mapping[str, Any] | None = None) -> Any:
    model, level = NETWORKS[kind]
    net = build_model(tiny_params(overrides), model, level, obs_spec(obs_type))
    net.set_normalizer_stats(STATS)
    return net


def eval_config(**overrides: Any) -> Any:
    return tiny_params().evaluate.model_copy(update=overrides)


def make_batch(obs_type: str = "state", b: int = B, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    batch = {
        "qpos": torch.randn(b, 14, generator=g),
        "env_state": torch.randn(b, S, generator=g),
        # Smooth random trajectories (start + ramp), like joint targets; a per-step random
        # target would test memorization capacity rather than learning.
        "action": torch.randn(b, 1, A, generator=g)
        + torch.linspace(0, 1, K)[None, :, None] * torch.randn(b, 1, A, generator=g),
        "action_is_pad": torch.zeros(b, K, dtype=torch.bool),
        "goal_qpos": torch.randn(b, 14, generator=g),
        "goal_env_state": torch.randn(b, S, generator=g),
        "time_remaining": torch.randint(0, N_BINS * BIN, (b,), generator=g),
        "h_index": torch.randint(0, N_H, (b,), generator=g),
        "z_index": torch.randint(0, N_Z, (b,), generator=g),
        "h_embed": torch.randn(b, 8, generator=g),
        "z_embed": torch.randn(b, 8, generator=g),
    }
    batch["time_bin"] = (batch["time_remaining"] // BIN).clamp(max=N_BINS - 1)
    batch["action_is_pad"][0, K // 2 :] = True  # one sample ends inside its chunk
    if obs_type == "image":
        batch["images"] = torch.rand(b, 2, 3, 32, 40, generator=g)
        batch["goal_images"] = torch.rand(b, 2, 3, 32, 40, generator=g)
        # what a high level with high.image_encoder=shared reads: GC-ACT's (d_model 32) features
        batch["image_features"] = torch.randn(b, N_IMG, 32, generator=g)
    return batch


def obs_of(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: batch[k] for k in ("qpos", "env_state", "images") if k in batch}


def high_obs_of(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """What a high level sees: obs_of, and the image features a shared one reads."""
    return obs_of(batch) | (
        {"image_features": batch["image_features"]} if "image_features" in batch else {}
    )


def make_policy(variant: str, obs_type: str = "state", **ev: Any) -> ChunkPolicy:
    model = VARIANTS[variant].model
    low = make(model, obs_type)
    high = None if MODELS[model].high is None else make(_high_of(model), obs_type)
    return build_policy(variant, low, high, eval_config(**ev)).eval()


def _high_of(model: str) -> str:
    return next(k for k, (m, level) in NETWORKS.items() if m == model and level == "high")


# ---------------------------------------------------------------- shapes


@pytest.mark.parametrize("obs_type", ["state", "image"])
def test_shapes_every_model(obs_type: str) -> None:
    torch.manual_seed(0)
    batch = make_batch(obs_type)
    for kind in NETWORKS:
        model = make(kind, obs_type)
        loss, metrics = model(batch)
        assert loss.dim() == 0 and torch.isfinite(loss), kind
        assert all(isinstance(v, float) for v in metrics.values()), kind
        loss.backward()
    obs = obs_of(batch)
    for variant in VARIANTS:
        policy = make_policy(variant, obs_type)
        assert policy.predict_action_chunk(obs).shape == (B, K, A), variant
        assert policy.select_action(obs).shape == (B, A), variant


@pytest.mark.parametrize("obs_type", ["state", "image"])
def test_encode_and_codes(obs_type: str) -> None:
    batch = make_batch(obs_type)
    vq = make("hact_vq", obs_type)
    vq(batch)  # one training step initializes the codebooks
    codes = vq.eval().encode(batch)
    assert codes["h_index"].shape == (B,) and codes["h_index"].dtype == torch.int64
    assert int(codes["h_index"].min()) >= 0 and int(codes["h_index"].max()) < N_H
    assert int(codes["z_index"].min()) >= 0 and int(codes["z_index"].max()) < N_Z
    assert codes["h_embed"].shape == (B, 8) and codes["z_embed"].shape == (B, 8)
    cont = make("hact", obs_type).eval().encode(batch)
    assert set(cont) == {"h_embed", "z_embed"} and cont["z_embed"].shape == (B, 8)
    with pytest.raises(RuntimeError, match="eval"):
        vq.train().encode(batch)

    to = make("to", obs_type).eval()
    for mode in ("to", "argmax"):
        out = to.select_codes(high_obs_of(batch), mode, n_samples=10)
        assert out["h_index"].shape == (B,) and out["z_index"].shape == (B,)
        assert int(out["h_index"].max()) < N_H and int(out["z_index"].max()) < N_Z
        assert out["expected_time"].shape == (B,)
    reg = make("hact_high", obs_type).eval().select_codes(high_obs_of(batch))
    assert reg["h_embed"].shape == (B, 8) and reg["z_embed"].shape == (B, 8)


def test_image_mode_needs_matching_images() -> None:
    model = make("hact_vq", "image")
    batch = make_batch("image")
    for key in ("images", "goal_images"):
        batch[key] = batch[key][:, :1]  # one camera instead of two
    with pytest.raises(ValueError, match="cameras"):
        model(batch)
    with pytest.raises(KeyError, match="env_state"):
        make("act").predict_chunk({"qpos": torch.zeros(1, 14)})


def test_batchnorm_backbone_and_local_weights(tmp_path: Any) -> None:
    torch.manual_seed(0)
    batch_norm = {"policy.backbone.norm": "batch"}
    model = make("act", "image", batch_norm)
    model(make_batch("image"))  # BatchNorm running stats move in training
    backbone = model.obs_encoder.images.backbone
    path = tmp_path / "resnet18.pt"
    torch.save({**backbone.state_dict(), "fc.weight": torch.zeros(1)}, path)  # torchvision-like
    loaded = make("act", "image", batch_norm)
    loaded.obs_encoder.load_backbone_weights(path)
    for key, value in backbone.state_dict().items():
        torch.testing.assert_close(loaded.obs_encoder.images.backbone.state_dict()[key], value)
    assert "weights" not in json.dumps(loaded.spec())  # an initialization, not architecture
    obs = obs_of(make_batch("image", b=1))  # batch 1 works in eval (running stats)
    assert loaded.eval().predict_chunk(obs).shape == (1, K, A)
    narrow = make("act", "image", {"policy.backbone.widths": [8, 8, 16, 32]})
    with pytest.raises(ValueError, match="do not fit"):
        narrow.obs_encoder.load_backbone_weights(path)
    with pytest.raises(ValueError, match="state mode has no backbone"):
        make("act").obs_encoder.load_backbone_weights(path)
    path.write_bytes(path.read_bytes()[:100])  # truncated: one line, no torch advice
    with pytest.raises(ValueError, match=r"resnet18\.pt: unreadable") as err:
        loaded.obs_encoder.load_backbone_weights(path)
    assert "\n" not in str(err.value) and "weights_only" not in str(err.value)


# ---------------------------------------------------------------- positions and masks


def test_positional_tables() -> None:
    t = sinusoidal_table(10, 16)
    assert t.shape == (10, 16) and len({tuple(r.tolist()) for r in t}) == 10
    p = sine_position_2d(3, 4, 16)
    assert p.shape == (12, 16) and len({tuple(r.tolist()) for r in p}) == 12
    assert causal_mask(3).tolist() == [[False, True, True], [False, False, True], [False] * 3]


def test_style_encoder_sees_order_and_ignores_padding() -> None:
    torch.manual_seed(0)
    model = make("hact_vq").eval()
    batch = make_batch()
    obs_tokens, _, pos, _ = model._tokens(batch)
    actions = model.normalizer.normalize("action", batch["action"])
    h = torch.randn(B, 8)
    pad = batch["action_is_pad"]
    z = model.style_encoder(obs_tokens, pos, h, actions, pad)
    z_rev = model.style_encoder(obs_tokens, pos, h, actions.flip(1), pad.flip(1))
    assert not torch.allclose(z[1:], z_rev[1:], atol=1e-4)  # the authors' PE bug: equal
    changed = actions.clone()
    changed[0, K // 2 :] += 100.0  # only padded steps of sample 0
    z_changed = model.style_encoder(obs_tokens, pos, h, changed, pad)
    torch.testing.assert_close(z_changed, z)


def test_to_causal_prefixes_match_teacher_forcing() -> None:
    torch.manual_seed(0)
    to = make("to").eval()
    batch = make_batch()
    memory, pos = to.encode_obs(batch)
    h, z = batch["h_index"], batch["z_index"]
    full = to._run_decoder(memory, pos, h, z)  # (B, 3, D)
    torch.testing.assert_close(to._run_decoder(memory, pos, None, None)[:, 0], full[:, 0])
    torch.testing.assert_close(to._run_decoder(memory, pos, h, None)[:, 1], full[:, 1])
    # ...and h really conditions z: another h changes position 1.
    other = to._run_decoder(memory, pos, (h + 1) % N_H, None)[:, 1]
    assert not torch.allclose(other, full[:, 1])


# ---------------------------------------------------------------- VQ


def vq_config(**overrides: Any) -> Any:
    return tiny_params().models.hact_vq.vq.model_copy(update=overrides)


def test_vq_indices_and_straight_through() -> None:
    torch.manual_seed(0)
    vq = VectorQuantizer(5, 3, vq_config(revive_dead_codes=False, dead_code_window=10))
    x = torch.randn(16, 3, requires_grad=True)
    out = vq(x)
    assert out.indices.shape == (16,) and int(out.indices.min()) >= 0
    assert int(out.indices.max()) < 5
    # eq. 2: each index is the nearest code.
    dist = torch.cdist(x.detach(), vq.codebook.detach())
    assert torch.equal(out.indices, dist.argmin(1))
    out.quantized.sum().backward(retain_graph=True)
    torch.testing.assert_close(x.grad, torch.ones_like(x))  # straight-through: identity
    assert vq.codebook.grad is None  # the decoder path does not move codes...
    out.loss.backward()
    assert vq.codebook.grad is not None and vq.codebook.grad.abs().sum() > 0  # ...eq. 3 does
    assert out.loss >= 0 and 1.0 <= float(out.perplexity) <= 5.0


def test_gcact_decoder_gradient_reaches_encoders_through_codes() -> None:
    torch.manual_seed(0)
    only_l1 = {"models.hact_vq.subgoal_weight": 0.0, "models.hact_vq.style_weight": 0.0}
    model = make("hact_vq", overrides=only_l1)
    model(make_batch())  # initialize the codebooks from data
    loss, _ = model(make_batch(seed=1))
    loss.backward()
    for name in ("subgoal_encoder", "style_encoder"):
        grads = [p.grad for p in getattr(model, name).parameters()]
        assert all(g is not None for g in grads), name
        assert sum(float(g.abs().sum()) for g in grads) > 0, name


def test_dead_code_revival() -> None:
    torch.manual_seed(0)

    def collapsed(revive: bool) -> VectorQuantizer:
        until = 1 if revive == "until 1" else None  # revival ends before the codes ever die
        cfg = vq_config(revive_dead_codes=bool(revive), dead_code_window=5, revive_until=until)
        vq = VectorQuantizer(16, 4, cfg)
        vq.initialized.fill_(True)
        with torch.no_grad():
            vq.codebook.copy_(torch.full((16, 4), 50.0))  # all codes far away and equal
        return vq

    for revive, expect_alive in ((False, False), (True, True), ("until 1", False)):
        vq = collapsed(revive)
        for _ in range(12):
            out = vq(torch.randn(64, 4))
        used = out.indices.unique().numel()
        if expect_alive:
            assert used >= 10 and float(out.perplexity) > 6.0 and int(vq.n_revived) >= 15
        else:
            assert used == 1 and vq.dead_fraction() > 0.9
    assert vq.usage_histogram().sum() == 12 * 64


def test_codebook_size_must_be_positive() -> None:
    for n in (0, -3):
        with pytest.raises(ValueError, match="n_codes"):
            VectorQuantizer(n, 4, vq_config())
    # params refuse it first, naming the key
    for key in ("models.hact_vq.n_subgoal_codes", "models.act_vq.n_style_codes"):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            tiny_params({key: 0})


# ---------------------------------------------------------------- learning


@pytest.mark.parametrize("kind", list(NETWORKS))
def test_overfits_a_tiny_batch(kind: str) -> None:
    torch.manual_seed(0)
    model = make(kind)
    batch = make_batch(b=8)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    steps = 250 if kind in LOW_KINDS else 150
    losses, l1 = [], []
    for _ in range(steps):
        loss, metrics = model(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
        l1.append(metrics.get("l1", 0.0))
    assert min(losses[-10:]) <= losses[0] / 10, (kind, losses[0], losses[-10:])
    if kind in LOW_KINDS:  # the action term itself, not only a shrinking KL/VQ term
        assert min(l1[-10:]) <= l1[0] / 10, (kind, l1[0], l1[-10:])


def test_overfits_in_image_mode() -> None:
    torch.manual_seed(0)
    model = make("hact_vq", "image")
    batch = make_batch("image", b=8)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(180):
        loss, _ = model(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert min(losses[-10:]) <= losses[0] / 10, (losses[0], losses[-10:])


def test_act_vq_uses_most_frequent_code() -> None:
    torch.manual_seed(0)
    model = make("act_vq")
    for seed in range(5):
        model(make_batch(seed=seed))
    top = model.style_vq.most_used_code()
    z = model.inference_style(3, torch.device("cpu"))
    torch.testing.assert_close(z, model.style_vq.codebook[top].expand(3, -1))
    assert model.eval().inference_style(1, torch.device("cpu")).shape == (1, 8)
    torch.testing.assert_close(
        make("act").inference_style(2, torch.device("cpu")), torch.zeros(2, 8)
    )


# ---------------------------------------------------------------- TO selection


def _hand_built_to(mode_bias: torch.Tensor | None = None) -> TOTransformer:
    """h, z uniform (unless biased); only (h=2, z=1) is fast: all mass on time bin 0."""
    to = make("to").eval()

    def h_logits(memory: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        base = torch.zeros(memory.shape[0], N_H)
        return base if mode_bias is None else base + mode_bias

    def z_logits(memory: torch.Tensor, pos: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        return torch.zeros(h.shape[0], N_Z)

    def time_logits(memory, pos, h, z):  # type: ignore[no-untyped-def]
        logits = torch.full((h.shape[0], N_BINS), -30.0)
        fast = (h == 2) & (z == 1)
        logits[fast, 0] = 30.0
        logits[~fast, N_BINS - 1] = 30.0
        return logits

    to.h_logits, to.z_logits, to.time_logits = h_logits, z_logits, time_logits  # type: ignore[method-assign]
    return to


def test_to_picks_least_expected_time() -> None:
    to = _hand_built_to()
    obs = obs_of(make_batch(b=3))
    out = to.select_codes(
        obs, "to", n_samples=200, generators=[torch.Generator().manual_seed(r) for r in range(3)]
    )
    assert out["h_index"].tolist() == [2, 2, 2] and out["z_index"].tolist() == [1, 1, 1]
    torch.testing.assert_close(out["expected_time"], torch.full((3,), 0.5 * BIN))
    # With one sample there is no choice: the time is almost always the slow one.
    slow = to.select_codes(
        obs, "to", n_samples=1, generators=[torch.Generator().manual_seed(9 + r) for r in range(3)]
    )
    assert float(slow["expected_time"].max()) == pytest.approx((N_BINS - 0.5) * BIN)


def test_to_argmax_mode() -> None:
    bias = torch.zeros(N_H)
    bias[4] = 5.0
    out = _hand_built_to(bias).select_codes(obs_of(make_batch(b=2)), "argmax", n_samples=10)
    assert out["h_index"].tolist() == [4, 4] and out["z_index"].tolist() == [0, 0]
    with pytest.raises(ValueError, match="mode"):
        _hand_built_to().select_codes(obs_of(make_batch()), "best", 10)  # type: ignore[arg-type]


def test_expected_time_uses_bin_centres() -> None:
    to = make("to")
    logits = torch.full((1, N_BINS), -1e9)
    logits[0, 3] = 0.0
    assert float(to.expected_time(logits)) == pytest.approx(3.5 * BIN)


# ---------------------------------------------------------------- policies


class _FakePolicy(ChunkPolicy):
    """Chunk queried at step t is [100 t + j for j in range(k)], one action dim."""

    def __init__(self, k: int, n_action_steps: int, coeff: float | None) -> None:
        super().__init__(k, n_action_steps, coeff)
        self.t = 0

    def predict_action_chunk(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        chunk = 100.0 * self.t + torch.arange(self.chunk_size, dtype=torch.float32)
        return chunk.view(1, -1, 1)

    def step(self) -> float:
        action = float(self.select_action({}))
        self.t += 1
        return action


def test_temporal_ensembling_weights_and_order() -> None:
    m, k = 0.5, 3
    policy = _FakePolicy(k, 1, m).eval()
    actions = [policy.step() for _ in range(4)]
    w = [math.exp(-m * i) for i in range(3)]
    assert actions[0] == pytest.approx(0.0)
    # step 1: chunk@0 predicts 1 (oldest, weight 1), chunk@1 predicts 100 (weight e^-m).
    assert actions[1] == pytest.approx((1 * w[0] + 100 * w[1]) / (w[0] + w[1]))
    # step 3: chunk@0 has expired (k = 3); chunks @1, @2, @3 predict 102, 201, 300.
    assert actions[3] == pytest.approx((102 * w[0] + 201 * w[1] + 300 * w[2]) / sum(w))
    policy.reset()
    policy.t = 10
    assert policy.step() == pytest.approx(1000.0)  # history forgotten
    ens = TemporalEnsembler(0.0, 2)
    assert float(ens.update(torch.ones(1, 2, 1))) == 1.0


def test_chunk_execution_open_loop() -> None:
    policy = _FakePolicy(4, 3, None).eval()
    assert [policy.step() for _ in range(7)] == [0, 1, 2, 300, 301, 302, 600]
    with pytest.raises(ValueError, match="n_action_steps"):
        _FakePolicy(4, 5, None)
    with pytest.raises(ValueError, match="n_action_steps must be 1"):
        _FakePolicy(4, 2, 0.01)
    with pytest.raises(RuntimeError, match="eval"):
        _FakePolicy(4, 1, None).select_action({})


def test_hierarchical_policy_requeries_codes_each_query() -> None:
    torch.manual_seed(0)
    policy = make_policy("hact_vq", n_action_steps=2)
    obs = obs_of(make_batch(b=1))
    policy.select_action(obs)
    first = policy.last_codes
    policy.select_action(obs)  # from the queue: no new query
    assert policy.last_codes is first
    policy.select_action(obs)
    assert policy.last_codes is not first


class _CountingHigh:
    """Wraps a TO-Transformer: counts its choices, and can cycle through given h codes."""

    def __init__(self, to: TOTransformer, cycle: list[int] | None = None) -> None:
        self.to, self.cycle, self.calls = to, cycle, 0

    def __call__(self, obs, mode, n_samples, rule, generators=None):  # type: ignore[no-untyped-def]
        out = self.to.__class__.select_codes(self.to, obs, mode, n_samples, rule, generators)
        if self.cycle is not None:
            out["h_index"] = torch.tensor([self.cycle[self.calls % len(self.cycle)]])
        self.calls += 1
        return out


def test_codes_are_held_for_code_period_steps() -> None:
    torch.manual_seed(0)
    obs = obs_of(make_batch(b=1))
    for period, chunked, expect in ((1, 1, 6), (3, 1, 2), (4, 2, 2), (5, 2, 1)):
        policy = make_policy("hact_vq", code_period=period, n_action_steps=chunked)
        high = policy.high.select_codes = _CountingHigh(policy.high)  # type: ignore[method-assign]
        for _ in range(6):
            policy.select_action(obs)
        # 6 steps in queries of `chunked` steps: a new choice once `period` steps have passed
        assert high.calls == expect, (period, chunked, high.calls)
        policy.reset()
        policy.select_action(obs)
        assert high.calls == expect + 1  # an episode starts with a fresh choice


def test_ensembling_only_chunks_of_the_current_codes() -> None:
    torch.manual_seed(0)
    obs = obs_of(make_batch(b=1))
    for same_code, kept in ((False, [1, 2, 3, 4]), (True, [1, 1, 2, 1])):
        policy = make_policy("hact_vq", temporal_ensemble_coeff=0.01, ensemble_same_code=same_code)
        policy.high.select_codes = _CountingHigh(policy.high, [0, 1, 1, 2])  # type: ignore
        sizes = []
        for _ in range(4):
            policy.select_action(obs)
            sizes.append(int(sum(v[0] for v in policy.ensembler._valid)))  # chunks averaged
        assert sizes == kept, (same_code, sizes)  # codes 0, 1, 1, 2: reset at each change


def _rule(kind: str, value: float) -> SelectionRule:
    """A selection rule of `kind` with its one setting at `value`."""
    return SelectionRule(
        kind,  # type: ignore[arg-type]
        value if kind == "floor" else 0.0,
        value if kind == "relative" else 0.0,
        value if kind == "risk" else 0.0,
    )


def test_selection_rules_on_hand_built_samples() -> None:
    """Each rule's choice where it is known by hand (models/selection.py). Row 0: a likely slow
    pair, a rare fast one and a likely middling one; row 1: a flat distribution (many modes)
    that a fixed floor of 0.2 shuts out entirely; row 2: a tie in time goes to the first."""
    t = torch.tensor([[100.0, 40.0, 60.0], [90.0, 30.0, 50.0], [50.0, 50.0, 80.0]])  # (B, N)
    prob = torch.tensor([[0.6, 0.05, 0.3], [0.12, 0.08, 0.1], [0.2, 0.4, 0.2]])
    cases = {
        ("floor", 0.0): [1, 1, 0],  # the paper: least time, whatever its probability
        ("floor", 0.2): [2, 0, 0],  # row 1: none qualifies, the most probable
        ("floor", 0.1): [2, 2, 0],  # row 1: 0.12 and 0.1 qualify, 0.1 is faster
        ("relative", 0.5): [2, 1, 0],  # row 1: every pair is within half of the best
        ("relative", 0.05): [1, 1, 0],  # low enough: the paper's rule again
        ("relative", 0.9): [0, 0, 1],  # only the most probable competes
        # 10 steps per nat: row 0, 40 + 10 ln 12 = 64.8 < 60 + 10 ln 2 = 66.9 < 100
        ("risk", 10.0): [1, 1, 1],  # row 2: 50 + 10 ln 2 against 50 at the most probable
        ("risk", 30.0): [2, 1, 1],  # 40 + 74.5 > 60 + 20.8; row 1: 30 + 12.2 still wins
        ("risk", 100.0): [0, 2, 1],  # 60 + 69.3 > 100; row 1: 50 + 18.2 < 30 + 40.5 < 90
        ("risk", 0.0): [1, 1, 0],  # the paper's rule
    }
    for (kind, value), want in cases.items():
        assert choose(t, prob, _rule(kind, value)).tolist() == want, (kind, value)
    assert choose(t, prob, PAPER_RULE).tolist() == [1, 1, 0]
    zero = torch.tensor([[0.9, 0.0, 0.1]])  # a draw of probability 0 (a rounding tail)
    assert choose(torch.tensor([[9.0, 0.0, 5.0]]), zero, _rule("risk", 1.0)).tolist() == [2]
    with pytest.raises(ValueError, match="selection rule 'best'"):
        choose(t, prob, SelectionRule("best", 0, 0, 0))  # type: ignore[arg-type]


def test_selection_rules_through_the_to_network() -> None:
    """select_codes with each rule. The fast pair (2, 1) is one of 24 equally probable ones:
    a fixed floor above 1/24 loses it (the first sample is kept), while the relative floor
    and the risk penalty, measured against the most probable sample, keep finding it."""
    to = _hand_built_to()
    obs = obs_of(make_batch(b=2))
    gens = [torch.Generator().manual_seed(0), torch.Generator().manual_seed(1)]
    out = to.select_codes(obs, "to", 50, generators=gens)
    torch.testing.assert_close(out["pair_prob"], torch.full((2,), 1 / (N_H * N_Z)))
    slow, fast = pytest.approx((N_BINS - 0.5) * BIN), pytest.approx(0.5 * BIN)
    for rule, want in (
        (_rule("floor", 0.05), slow),
        (_rule("floor", 0.01), fast),
        (_rule("relative", 0.9), fast),
        (_rule("risk", 100.0), fast),
    ):
        gens = [torch.Generator().manual_seed(0), torch.Generator().manual_seed(1)]
        got = to.select_codes(obs, "to", 200, rule, gens)  # 200 draws: the fast pair is among them
        assert got["expected_time"].tolist() == [want, want], rule
        if want == fast:
            assert got["h_index"].tolist() == [2, 2] and got["z_index"].tolist() == [1, 1]
    # a likelier slow mode (h = 4, 20x as probable): the risk rule pays for the rare fast pair
    # only while it costs fewer steps than it saves
    bias = torch.zeros(N_H)
    bias[4] = float(np.log(20.0))
    biased = _hand_built_to(bias)
    saved = (N_BINS - 1) * BIN  # steps the fast pair saves
    for weight, want in ((0.9 * saved / np.log(20.0), fast), (1.1 * saved / np.log(20.0), slow)):
        gens = [torch.Generator().manual_seed(0), torch.Generator().manual_seed(1)]
        got = biased.select_codes(obs, "to", 1000, _rule("risk", float(weight)), gens)
        assert got["expected_time"].tolist() == [want, want], weight


def test_policy_chooses_by_the_params_selection_rule() -> None:
    """evaluate.selection and its setting reach the TO's choice (policy -> select_codes)."""
    seen: list[SelectionRule] = []
    for ev, want in (
        ({}, SelectionRule("risk", 0.2, 0.5, 10.0)),  # the smoke profile's: the default's
        ({"selection": "relative", "relative_floor": 0.3}, SelectionRule("relative", 0.2, 0.3, 10)),
        ({"selection": "risk", "risk_weight": 12.0}, SelectionRule("risk", 0.2, 0.5, 12.0)),
    ):
        policy = make_policy("hact_vq", **ev)
        high = policy.high

        def spy(obs, mode, n, rule, generators=None, high=high):  # type: ignore[no-untyped-def]
            seen.append(rule)
            return type(high).select_codes(high, obs, mode, n, rule, generators)

        high.select_codes = spy  # type: ignore[method-assign]
        policy.select_action(obs_of(make_batch(b=1)))
        assert seen[-1] == want, ev


def test_the_paper_rule_variant_chooses_by_the_papers_rule_whatever_the_params_say() -> None:
    """hact_vq_paper: the same networks, the TO keeping the least expected time among all
    samples (PAPER_RULE) under every evaluate.selection; its config records floor 0 and the
    params' other settings, hact_vq beside it keeps the params' rule."""
    seen: dict[str, SelectionRule] = {}
    for ev in ({}, {"selection": "risk", "risk_weight": 12.0}, {"selection": "relative"}):
        params_rule = SelectionRule.from_config(eval_config(**ev))
        for variant in ("hact_vq", "hact_vq_paper"):
            policy = make_policy(variant, **ev, n_samples=7)
            high = policy.high

            def spy(obs, mode, n, rule, generators=None, high=high, variant=variant):  # type: ignore[no-untyped-def]
                seen[variant] = rule
                return type(high).select_codes(high, obs, mode, n, rule, generators)

            high.select_codes = spy  # type: ignore[method-assign]
            policy.select_action(obs_of(make_batch(b=1)))
            assert policy.config.variant == variant
        assert seen["hact_vq"] == params_rule, ev
        assert seen["hact_vq_paper"] == PAPER_RULE, ev
        used = make_policy("hact_vq_paper", **ev, n_samples=7).config.evaluate.model_dump()
        asked = eval_config(**ev, n_samples=7).model_dump()
        assert (used["selection"], used["min_pair_prob"]) == ("floor", 0.0)
        assert {k: v for k, v in used.items() if k not in PAPER_SELECTION} == {
            k: v for k, v in asked.items() if k not in PAPER_SELECTION
        }
    with pytest.raises(ValueError, match="needs a 'hact_vq' low level"):
        build_policy("hact_vq_paper", make("hact"), make("hact_high"), eval_config())
    assert [v for v, spec in VARIANTS.items() if spec.paper_rule] == ["hact_vq_paper"]


def test_level_mismatch_is_rejected() -> None:
    low, ev = make("hact_vq"), eval_config()
    other_codes = make("to", overrides={"models.hact_vq.n_style_codes": N_Z + 1})
    with pytest.raises(ValueError, match=r"disagree on model \['n_style_codes'\]"):
        build_policy("hact_vq", low, other_codes, ev)
    with pytest.raises(ValueError, match="needs a 'hact' low level"):
        build_policy("hact", low, make("hact_high"), ev)
    with pytest.raises(ValueError, match=r"disagree on obs \['cameras', 'image_hw', 'obs_type'\]"):
        build_policy("hact_vq", low, make("to", "image"), ev)
    with pytest.raises(ValueError, match="do not pair"):
        build_policy("hact_vq", make("hact_vq"), make("hact_vq"), ev)
    with pytest.raises(ValueError, match="has no high level"):
        build_policy("act", make("act"), make("to"), ev)


# ---------------------------------------------------------------- persistence and specs


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_state_dict_round_trip_gives_identical_actions(variant: str) -> None:
    torch.manual_seed(0)
    model = VARIANTS[variant].model
    low = make(model)
    low(make_batch())  # a training step: codebooks, usage EMA and buffers get non-default
    high = None if MODELS[model].high is None else make(_high_of(model))
    obs = obs_of(make_batch(seed=3))
    policy = build_policy(variant, low, high, eval_config()).eval()
    torch.manual_seed(1)
    expected = policy.predict_action_chunk(obs)

    def rebuilt(net: Any) -> Any:  # from the JSON of its spec alone, then its weights
        torch.manual_seed(123)  # another init: everything must come from the state_dict
        copy = build_model_from_spec(json.loads(json.dumps(net.spec())))
        copy.load_state_dict(net.state_dict())
        assert copy.spec() == net.spec()
        return copy

    policy2 = build_policy(
        variant, rebuilt(low), None if high is None else rebuilt(high), eval_config()
    ).eval()
    torch.manual_seed(1)
    torch.testing.assert_close(policy2.predict_action_chunk(obs), expected, rtol=0, atol=0)


def test_spec_records_the_sections_that_built_it() -> None:
    p = tiny_params()
    to = make("to")
    spec = to.spec()
    assert (spec["model"], spec["level"]) == ("hact_vq", "high")
    assert spec["obs"] == obs_spec().model_dump(mode="json")
    assert spec["config"] == {
        "policy": p.policy.model_dump(mode="json"),
        "high": p.high.model_dump(mode="json"),
        "model": p.models.hact_vq.model_dump(mode="json"),
        "time": p.label_time.model_dump(mode="json"),
    }
    assert make("act").spec()["config"]["model"] == {"latent_dim": 8, "kl_weight": 10.0}
    bad = json.loads(json.dumps(spec))
    bad["config"]["high"]["n_heads"] = 0  # a hand-edited file is validated like params
    with pytest.raises(ValueError, match="n_heads"):
        build_model_from_spec(bad)


def test_registry_builds_every_network() -> None:
    for model, entry in MODELS.items():
        assert network_class(model, "low").__name__ == entry.low.rsplit(".")[-1]
        if entry.high is None:
            with pytest.raises(ValueError, match="has no high level"):
                network_class(model, "high")
        else:
            assert network_class(model, "high").__name__ == entry.high.rsplit(".")[-1]
    with pytest.raises(ValueError, match="unknown model 'diffusion'"):
        network_class("diffusion", "low")
    with pytest.raises(TypeError, match="model"):
        network_class("act", "low")(obs_spec(), policy=tiny_params().policy)  # type: ignore[call-arg]


# ---------------------------------------------------------------- normalizer


def test_normalizer_errors_and_floor() -> None:
    norm = Normalizer({"qpos": 2, "action": 2}, std_floor=0.01)
    with pytest.raises(RuntimeError, match=r"'qpos'.*never set"):
        norm.normalize("qpos", torch.zeros(1, 2))
    with pytest.raises(KeyError, match="'action'"):
        norm.set_stats({"qpos": {"mean": [0, 0], "std": [1, 1]}})
    with pytest.raises(ValueError, match="shape"):
        norm.set_stats({k: {"mean": [0, 0, 0], "std": [1, 1, 1]} for k in ("qpos", "action")})
    norm.set_stats(
        {"qpos": {"mean": [1, 2], "std": [0.0, 2.0]}, "action": {"mean": [0, 0], "std": [1, 1]}}
    )
    x = torch.tensor([[1.5, 4.0]])
    torch.testing.assert_close(norm.normalize("qpos", x), torch.tensor([[50.0, 1.0]]))  # floor
    torch.testing.assert_close(norm.unnormalize("qpos", norm.normalize("qpos", x)), x)
    with pytest.raises(KeyError, match="'env_state'"):
        norm.normalize("env_state", x)
    model = build_model(tiny_params(), "act", "low", obs_spec())
    with pytest.raises(KeyError, match="'env_state'"):
        model.set_normalizer_stats({k: v for k, v in STATS.items() if k != "env_state"})
    with pytest.raises(RuntimeError, match="never set"):
        model(make_batch())
    restored = Normalizer({"qpos": 2, "action": 2}, std_floor=0.01)
    restored.load_state_dict(norm.state_dict())
    torch.testing.assert_close(restored.normalize("qpos", x), norm.normalize("qpos", x))
    assert restored.stats()["qpos"]["std"] == pytest.approx([0.01, 2.0])


def test_a_batch_row_acts_as_the_episode_alone() -> None:
    """Each row draws the TO's samples from its own seed's generator and keeps its own
    ensembling history: row r of a batch acts as episode r alone (to float32 rounding of the
    batched forward), and a row that leaves the batch (keep_rows) changes nobody's actions."""
    torch.manual_seed(0)
    policy = make_policy("hact_vq", temporal_ensemble_coeff=0.01, ensemble_same_code=True)
    obs = obs_of(make_batch(b=3))
    seeds = [7, 8, 9]

    def alone(r: int, steps: int) -> list[torch.Tensor]:
        policy.reset(seeds=[seeds[r]])
        one = {k: v[r : r + 1] for k, v in obs.items()}
        return [policy.select_action(one)[0] for _ in range(steps)]

    want = {r: alone(r, 4) for r in range(3)}
    codes = {}
    policy.reset(seeds=seeds)
    got: dict[int, list[torch.Tensor]] = {r: [] for r in range(3)}
    for t in range(4):
        rows = [0, 1, 2] if t < 2 else [0, 2]  # episode 1 ends after two steps
        if t == 2:
            policy.keep_rows(torch.tensor([0, 2]))
        a = policy.select_action({k: v[rows] for k, v in obs.items()})
        for i, r in enumerate(rows):
            got[r].append(a[i])
        codes[t] = policy.last_codes["h_index"].tolist()
    for r in range(3):
        for w, g in zip(want[r], got[r], strict=False):
            torch.testing.assert_close(g, w, rtol=0, atol=1e-5)
    assert len(codes[3]) == 2


def test_to_decodes_each_distinct_draw_once() -> None:
    """select_codes decodes a repeated (row, h) or (row, h, z) once: its choice is the one of
    decoding every draw, as the chain reads (eqs. 8-10), and fewer rows reach the decoder."""
    from hactvq.models.to_transformer import _inverse_cdf, _uniforms

    torch.manual_seed(0)
    to = make("to").eval()
    obs, n = obs_of(make_batch(b=3)), 40  # 40 draws of 6 h codes: many repeat
    calls: list[int] = []
    z_logits = to.z_logits
    to.z_logits = lambda m, p, h: calls.append(len(h)) or z_logits(m, p, h)  # type: ignore
    with torch.no_grad():
        gens = [torch.Generator().manual_seed(s) for s in range(3)]
        got = to.select_codes(obs, "to", n, _rule("floor", 0.01), gens)
        memory, pos = to.encode_obs(obs)
        p_h = to.h_logits(memory, pos).softmax(1)
        gens = [torch.Generator().manual_seed(s) for s in range(3)]  # the same draws again
        u = _uniforms(3, 2 * n, gens, memory.device)
        h = _inverse_cdf(p_h, u[:, :n]).reshape(-1)
        mem_n = memory.repeat_interleave(n, 0)
        p_z = z_logits(mem_n, pos, h).softmax(1)
        z = _inverse_cdf(p_z, u[:, n:].reshape(-1, 1)).squeeze(1)
        prob = p_h.gather(1, h.view(3, n)) * p_z.gather(1, z[:, None]).view(3, n)
        t = to.expected_time(to.time_logits(mem_n, pos, h, z)).view(3, n)
        best = choose(t, prob, _rule("floor", 0.01))
    rows = torch.arange(3)
    assert got["h_index"].tolist() == h.view(3, n)[rows, best].tolist()
    assert got["z_index"].tolist() == z.view(3, n)[rows, best].tolist()
    torch.testing.assert_close(got["expected_time"], t[rows, best])
    assert calls[0] <= 3 * N_H < 3 * n  # at most one decode per (row, h)


# ---------------------------------------------------------------- issue 26: loss weights, TO


def test_commitment_weight_weights_eq3s_second_term() -> None:
    """loss = ||sg[x] - x_q||^2 + beta ||x - sg[x_q]||^2: equal values, so (1 + beta) mse;
    the gradient reaching x is the second term's alone (beta), the codebook's the first's."""
    from hactvq.config import VQConfig

    x0 = torch.randn(16, 8, generator=torch.Generator().manual_seed(0))
    for beta in (0.0, 0.25, 1.0):
        vq = VectorQuantizer(
            N_H,
            8,
            VQConfig(
                commitment_weight=beta,
                revive_dead_codes=False,
                dead_code_window=50,
                revive_until=None,
            ),
        ).eval()
        x = x0.clone().requires_grad_(True)
        out = vq(x)
        x_q = vq.codebook[out.indices].detach()
        mse = ((x0 - x_q) ** 2).mean()
        torch.testing.assert_close(out.loss, (1 + beta) * mse)
        out.loss.backward()
        torch.testing.assert_close(x.grad, beta * 2 * (x0 - x_q) / x0.numel())
        codebook_grad = torch.zeros_like(vq.codebook).index_add_(
            0, out.indices, 2 * (x_q - x0) / x0.numel()
        )
        torch.testing.assert_close(vq.codebook.grad, codebook_grad)


def test_c1_c2_weight_the_vq_losses_of_eq7() -> None:
    """L_GC-ACT = L_bc + c1 L_h + c2 L_z (eq. 7), on one batch with the same weights."""
    net = make("hact_vq").eval()  # no dropout, no revival: the same forward every time
    batch = make_batch()
    losses = {}
    for c1, c2 in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (2.0, 3.0)):
        net.vq_cfg = net.vq_cfg.model_copy(update={"subgoal_weight": c1, "style_weight": c2})
        loss, m = net(batch)
        losses[c1, c2] = loss.item()
        assert float(loss) == pytest.approx(
            m["l1"] + c1 * m["subgoal/vq_loss"] + c2 * m["style/vq_loss"], rel=1e-5
        )
    l_h, l_z = losses[1, 0] - losses[0, 0], losses[0, 1] - losses[0, 0]
    assert l_h > 0 and l_z > 0
    assert losses[2, 3] == pytest.approx(losses[0, 0] + 2 * l_h + 3 * l_z, rel=1e-5)


def test_c3_c4_weight_the_to_losses_of_eq8_and_eq10() -> None:
    """L_TO = CE_h + c3 CE_z + c4 CE_time (eqs. 8-10)."""
    to = make("to").eval()
    batch = make_batch()
    for c3, c4 in ((0.0, 0.0), (1.0, 1.0), (0.5, 3.0)):
        to.style_ce_weight, to.time_weight = c3, c4
        loss, m = to(batch)
        assert float(loss) == pytest.approx(
            m["ce_h"] + c3 * m["ce_z"] + c4 * m["ce_time"], rel=1e-5
        )
        assert c3 + c4 > 0 or float(loss) == pytest.approx(m["ce_h"], rel=1e-6)


FAST = {0: (2, 1), 1: (4, 0)}  # scene kind -> its one fast (h, z)


def _to_batch(b: int, g: torch.Generator) -> dict[str, torch.Tensor]:
    """Scenes of two kinds (the sign of qpos[0]); (h, z) drawn uniformly; the remaining time
    is short (bin 0) only under the kind's fast pair, long (the last bin) otherwise."""
    kind = torch.randint(0, 2, (b,), generator=g)
    qpos = torch.randn(b, 14, generator=g)
    qpos[:, 0] = torch.where(kind == 0, -1.0, 1.0) * (1 + qpos[:, 0].abs())
    h, z = torch.randint(0, N_H, (b,), generator=g), torch.randint(0, N_Z, (b,), generator=g)
    fast_h, fast_z = (torch.tensor([FAST[k][i] for k in (0, 1)])[kind] for i in (0, 1))
    fast = (h == fast_h) & (z == fast_z)
    return {
        "qpos": qpos,
        "env_state": torch.randn(b, S, generator=g),
        "h_index": h,
        "z_index": z,
        "time_bin": torch.where(fast, 0, N_BINS - 1),
        "kind": kind,
    }


def test_to_trained_on_a_known_fast_mode_selects_it_row_by_row() -> None:
    """A tiny TO-Transformer trained on synthetic data whose fast (h, z) depends on the scene:
    select_codes, through the real network, picks each row's own fast pair (its samples stay
    with their batch row), while argmax codes pick by frequency, not time."""
    torch.manual_seed(0)
    to = make("to")
    g = torch.Generator().manual_seed(1)
    opt = torch.optim.Adam(to.parameters(), lr=3e-3)
    for _ in range(600):
        batch = _to_batch(96, g)
        loss, _ = to(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    to.eval()
    test = _to_batch(12, torch.Generator().manual_seed(2))
    obs = {k: test[k] for k in ("qpos", "env_state")}
    gens = [torch.Generator().manual_seed(r) for r in range(12)]
    out = to.select_codes(obs, "to", n_samples=60, generators=gens)
    want = [FAST[int(k)] for k in test["kind"]]
    assert list(zip(out["h_index"].tolist(), out["z_index"].tolist(), strict=True)) == want
    assert float(out["expected_time"].max()) < 0.3 * N_BINS * BIN  # a short remaining time
    # (h, z) were drawn uniformly: the rules that measure a pair against the most probable
    # sample find the fast pair as the paper's rule does
    for rule in (_rule("relative", 0.5), _rule("risk", 10.0)):
        gens = [torch.Generator().manual_seed(r) for r in range(12)]
        got = to.select_codes(obs, "to", 60, rule, gens)
        assert list(zip(got["h_index"].tolist(), got["z_index"].tolist(), strict=True)) == want
    # one row alone draws what it drew in the batch: its samples are its own
    alone = to.select_codes(
        {k: v[5:6] for k, v in obs.items()},
        "to",
        n_samples=60,
        generators=[torch.Generator().manual_seed(5)],
    )
    assert (int(alone["h_index"]), int(alone["z_index"])) == want[5]
