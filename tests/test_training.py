"""Dataset, stats, checkpoints and the shared training loop, on a toy policy (CPU, seconds)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.multiprocessing as mp
from torch import nn

from hactvq.config import TrainConfig
from hactvq.data.dataset import ChunkDataset, episode_frames, split_episodes
from hactvq.data.stats import compute_stats
from hactvq.experiment.train import learning_curves
from hactvq.training import device as device_mod
from hactvq.training.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_model,
    save_checkpoint,
    spec_mismatch,
)
from hactvq.training.device import resolve_device
from hactvq.training.loop import (
    TrainingDiverged,
    TrainRun,
    build_optimizer,
    lr_scale,
    train,
)
from hactvq.training.passes import evaluate_loss, full_pass

# --------------------------------------------------------------------------- fixtures


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    """TrainRun(threads=1) sets a process-wide torch setting; give other tests theirs back."""
    n = torch.get_num_threads()
    yield
    torch.set_num_threads(n)


def hand_arrays() -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Two episodes, frames [0, 5) and [5, 9); every value encodes its frame number t."""
    n = 9
    t = np.arange(n, dtype=np.float32)
    arrays = {
        "qpos": t[:, None] + np.arange(14, dtype=np.float32) / 100,  # (9, 14)
        "qvel": np.zeros((n, 14), np.float32),
        "action": 100 + t[:, None].repeat(14, 1),  # (9, 14)
        "env_state": -t[:, None].repeat(3, 1),  # (9, 3)
        "images/top": np.broadcast_to(t.astype(np.uint8)[:, None, None, None], (n, 4, 6, 3)).copy(),
        "time_remaining": np.array([5, 4, 3, 2, 1, 4, 3, 2, 1], np.int32),
        "time_bin": np.array([2, 2, 1, 1, 0, 2, 1, 1, 0], np.int32),
    }
    return arrays, np.array([5, 9], np.int64)


def toy_arrays(n_episodes: int = 6, length: int = 30, seed: int = 0):
    """Smooth random trajectories; the action is the next qpos (learnable from the state)."""
    rng = np.random.default_rng(seed)
    qpos = np.cumsum(rng.normal(0, 0.1, (n_episodes * length, 14)), axis=0).astype(np.float32)
    action = np.roll(qpos, -1, axis=0)
    ends = np.arange(1, n_episodes + 1, dtype=np.int64) * length
    env = rng.normal(0, 1, (n_episodes * length, 3)).astype(np.float32)
    return {"qpos": qpos, "action": action, "env_state": env}, ends


class ToyPolicy(nn.Module):
    """MLP from (s_i, s_j) to the action chunk, masked L1; dropout so the RNG matters.

    `crash_at`: the training step (1-based) whose forward raises KeyboardInterrupt, as a kill
    would stop every rank at the same step."""

    def __init__(self, chunk_size: int, env_dim: int = 3, hidden: int = 32) -> None:
        super().__init__()
        self.chunk_size = chunk_size
        self.calls, self.crash_at = 0, 0
        self.backbone = nn.Sequential(nn.Linear(2 * (14 + env_dim), hidden), nn.ReLU())
        self.head = nn.Sequential(nn.Dropout(0.1), nn.Linear(hidden, chunk_size * 14))

    def forward(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        self.calls += self.training  # training steps only: validation runs on rank 0 alone
        if self.training and self.calls == self.crash_at:
            raise KeyboardInterrupt
        x = torch.cat(
            [batch["qpos"], batch["env_state"], batch["goal_qpos"], batch["goal_env_state"]], -1
        )
        pred = self.head(self.backbone(x)).view(len(x), self.chunk_size, 14)  # (B, k, 14)
        l1 = (pred - batch["action"]).abs().mean(-1)  # (B, k)
        keep = (~batch["action_is_pad"]).float()
        loss = (l1 * keep).sum() / keep.sum().clamp(min=1)
        return loss, {"pad_frac": float(batch["action_is_pad"].float().mean())}

    def spec(self) -> dict:
        return {"model": "toy", "obs_type": "state", "chunk_size": self.chunk_size}


def toy_data(chunk_size: int = 4, label_keys: tuple[str, ...] = ()):
    arrays, ends = toy_arrays()
    tr, va = split_episodes(len(ends), 0.34, seed=0)
    make = lambda eps: ChunkDataset(arrays, ends, eps, chunk_size, 3, "state")  # noqa: E731
    return make(tr), make(va), arrays, ends, tr


def toy_policy(seed: int = 0, chunk_size: int = 4) -> ToyPolicy:
    torch.manual_seed(seed)
    return ToyPolicy(chunk_size)


def resume_path(model_path: Path) -> Path:
    return model_path.with_suffix(".resume.pt")


TRAIN = {
    "steps": 20,
    "batch_size": 8,
    "lr": 1e-2,
    "lr_schedule": "constant",
    "backbone_lr": 1e-2,
    "backbone_weights": None,
    "weight_decay": 1e-4,
    "grad_clip": 1.0,
    "val_fraction": 0.34,
    "sampling": "frame",
    "log_every": 1,
    "val_every": 5,
    "val_batches": 2,
    "ckpt_every": 10,
    "keep": "last",
    "compile": False,
    "precision": "fp32",
}


def run(policy, tr, va, model_path, **kw):
    """Train to `model_path`, with the resumable checkpoint beside it (`resume_path`); `kw`
    overrides fields of the train section, of the TrainRun, or sets `log_fn`."""
    cfg = TrainConfig(**(TRAIN | {k: v for k, v in kw.items() if k in TRAIN}))
    args = dict(
        seed=0,
        fingerprint={"params": "p0", "data": "d0"},
        device="cpu",
        progress=False,
        threads=1,
    )
    args.update({k: v for k, v in kw.items() if k not in TRAIN and k != "log_fn"})
    spec = TrainRun(cfg, ckpt_path=resume_path(model_path), model_path=model_path, **args)
    return train(policy, tr, va, spec, log_fn=kw.get("log_fn"))


# --------------------------------------------------------------------------- dataset


def test_state_batch_values_padding_and_goal():
    arrays, ends = hand_arrays()
    ds = ChunkDataset(
        arrays,
        ends,
        np.array([0, 1]),
        chunk_size=3,
        subgoal_offset=2,
        label_keys=("time_remaining", "time_bin"),
    )
    assert len(ds) == 9 and ds.frame_index.tolist() == list(range(9))
    b = ds.sample_batch(np.array([3, 4, 5, 8]))
    assert b["qpos"].shape == (4, 14) and b["qpos"].dtype == torch.float32
    assert b["env_state"].shape == (4, 3)
    assert b["action"].shape == (4, 3, 14) and b["action"].dtype == torch.float32
    assert b["action_is_pad"].dtype == torch.bool
    assert b["time_remaining"].dtype == torch.int64 and b["time_bin"].dtype == torch.int64
    assert "images" not in b and "goal_images" not in b
    # frame 3 of episode [0, 5): a_3 a_4 then the last action a_4 repeated
    assert b["action"][:, :, 0].tolist() == [
        [103, 104, 104],
        [104, 104, 104],
        [105, 106, 107],
        [108, 108, 108],
    ]
    assert b["action_is_pad"].tolist() == [
        [False, False, True],
        [False, True, True],
        [False, False, False],
        [False, True, True],
    ]
    # j = min(i + 2, end - 1): 3 -> 4, 4 -> 4, 5 -> 7, 8 -> 8
    assert b["goal_qpos"][:, 0].tolist() == [4, 4, 7, 8]
    assert b["goal_env_state"][:, 0].tolist() == [-4, -4, -7, -8]
    assert torch.allclose(b["qpos"][:, 1], torch.tensor([3.01, 4.01, 5.01, 8.01]))
    assert b["time_remaining"].tolist() == [2, 1, 4, 1]
    assert b["time_bin"].tolist() == [1, 0, 2, 0]


def test_split_subset_positions_map_to_its_frames():
    arrays, ends = hand_arrays()
    ds = ChunkDataset(arrays, ends, np.array([1]), chunk_size=2, subgoal_offset=10)
    assert ds.frame_index.tolist() == [5, 6, 7, 8]
    b = ds.sample_batch(np.arange(4))
    assert b["action"][:, :, 0].tolist() == [[105, 106], [106, 107], [107, 108], [108, 108]]
    assert b["goal_qpos"][:, 0].tolist() == [8, 8, 8, 8]  # offset past the end: last frame


def test_image_batch():
    arrays, ends = hand_arrays()
    ds = ChunkDataset(arrays, ends, np.array([0, 1]), 2, 1, obs_type="image", cameras=["top"])
    b = ds.sample_batch(np.array([0, 4, 6]))
    assert "env_state" not in b
    assert b["images"].shape == (3, 1, 3, 4, 6) and b["images"].dtype == torch.float32
    assert b["goal_images"].shape == (3, 1, 3, 4, 6)
    assert torch.allclose(b["images"][:, 0, 2, 3, 5], torch.tensor([0, 4, 6]) / 255)
    assert torch.allclose(b["goal_images"][:, 0, 0, 0, 0], torch.tensor([1, 4, 7]) / 255)


def test_chunk_longer_than_shortest_episode_is_an_error():
    arrays, ends = hand_arrays()
    with pytest.raises(ValueError, match=r"chunk_size=5 .*episode 1, 4 frames"):
        ChunkDataset(arrays, ends, np.array([0, 1]), chunk_size=5, subgoal_offset=1)
    ChunkDataset(arrays, ends, np.array([0]), chunk_size=5, subgoal_offset=1)  # 5 frames: fine


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({}, "env_state"),
        ({"obs_type": "image", "cameras": ["wrist"]}, "images/wrist"),
        ({"obs_type": "image", "cameras": ["top"], "label_keys": ("h_index",)}, "h_index"),
    ],
)
def test_missing_array_key_names_it(kwargs, key):
    arrays, ends = hand_arrays()
    arrays.pop("env_state")
    with pytest.raises(ValueError, match=f"missing array key '{key}'"):
        ChunkDataset(arrays, ends, np.array([0, 1]), 2, 1, **kwargs)


def test_split_episodes_disjoint_and_covering():
    for n, frac in [(50, 0.1), (3, 0.01), (7, 0.5)]:
        tr, va = split_episodes(n, frac, seed=3)
        assert len(va) >= 1 and len(tr) >= 1
        assert set(tr).isdisjoint(va) and sorted([*tr, *va]) == list(range(n))
    tr, va = split_episodes(5, 0.0, seed=0)
    assert tr.tolist() == [0, 1, 2, 3, 4] and len(va) == 0
    assert split_episodes(50, 0.1, 1)[1].tolist() == split_episodes(50, 0.1, 1)[1].tolist()
    with pytest.raises(ValueError, match="no training episode"):
        split_episodes(1, 0.5, 0)


def test_random_indices_are_seeded_per_step_and_rank():
    tr, *_ = toy_data()
    a = tr.random_indices(16, seed=1, step=5)
    assert np.array_equal(a, tr.random_indices(16, seed=1, step=5))
    assert not np.array_equal(a, tr.random_indices(16, seed=1, step=6))
    assert not np.array_equal(a, tr.random_indices(16, seed=1, step=5, rank=1))
    assert a.min() >= 0 and a.max() < len(tr)
    arrays, ends = hand_arrays()
    ep = ChunkDataset(arrays, ends, np.array([0, 1]), 2, 1, sampling="episode")
    idx = np.concatenate([ep.random_indices(256, 0, s) for s in range(8)])
    in_ep1 = (ep.frame_index[idx] >= 5).mean()
    assert 0.45 < in_ep1 < 0.55  # episode-uniform, though episode 1 has fewer frames
    assert idx.max() < len(ep)


def test_stats_over_training_episodes_only():
    arrays, ends = hand_arrays()
    stats = compute_stats(arrays, ends, np.array([1]))
    assert set(stats) == {"qpos", "env_state", "action"}
    assert stats["action"]["mean"] == pytest.approx([106.5] * 14)
    assert stats["qpos"]["std"][0] == pytest.approx(np.std([5, 6, 7, 8]))
    const = {**arrays, "env_state": np.ones((9, 3), np.float32)}
    assert compute_stats(const, ends, np.array([0, 1]))["env_state"]["std"] == [0.01] * 3
    assert episode_frames(ends, np.array([1, 0])).tolist() == [5, 6, 7, 8, 0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="missing array key 'qvel2'"):
        compute_stats(arrays, ends, np.array([0]), keys=("qvel2",))


# --------------------------------------------------------------------------- device


def test_cuda_without_gpu_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto").type == "cpu"
    with pytest.raises(RuntimeError, match="no CUDA GPU"):
        resolve_device("cuda")
    with pytest.raises(ValueError, match="device must be"):
        resolve_device("tpu")


def test_rng_state_round_trip():
    device_mod.seed_everything(3)
    state = device_mod.rng_state()
    a = (np.random.rand(), torch.rand(2), __import__("random").random())
    device_mod.set_rng_state(state)
    b = (np.random.rand(), torch.rand(2), __import__("random").random())
    assert a[0] == b[0] and torch.equal(a[1], b[1]) and a[2] == b[2]


# --------------------------------------------------------------------------- loop


def test_toy_policy_learns_and_logs(tmp_path):
    tr, va, *_ = toy_data()
    logged: list[tuple[int, dict]] = []
    res = run(
        toy_policy(),
        tr,
        va,
        tmp_path / "m.pt",
        steps=60,
        log_every=10,
        val_every=30,
        log_fn=lambda m, s: logged.append((s, m)),
    )
    train_logs = [m for _, m in logged if "train/loss" in m]
    val_logs = [(s, m) for s, m in logged if "val/loss" in m]
    assert len(train_logs) == 6 and [s for s, _ in val_logs] == [30, 60]
    assert train_logs[-1]["train/loss"] < 0.5 * train_logs[0]["train/loss"]
    assert {"train/grad_norm", "train/pad_frac", "train/steps_per_s"} <= set(train_logs[0])
    assert "val/pad_frac" in val_logs[0][1]
    assert res.step == 60 and res.start_step == 0 and res.val_loss == val_logs[-1][1]["val/loss"]
    untimed = [(s, {k: v for k, v in m.items() if k != "train/steps_per_s"}) for s, m in logged]
    assert res.history == untimed  # what goes into files: no timings


def test_learning_curves_have_the_same_keys_on_every_row_and_no_lag(tmp_path):
    """DVC plots need the same keys on every row: the training and the validation curve are
    two files. Each validation row is the pass of its own step (the last one included), never a
    value carried over from an earlier pass; codebook usage and revivals ride the training rows."""
    tr, va, *_ = toy_data()
    res = run(toy_policy(), tr, va, tmp_path / "m.pt", steps=60, log_every=10, val_every=30)
    curves = learning_curves(res.history)
    vals = {s: m["val/loss"] for s, m in res.history if "val/loss" in m}
    assert [r["step"] for r in curves["train"]] == [10, 20, 30, 40, 50, 60]
    assert curves["val"] == [{"step": 30, "val_loss": vals[30]}, {"step": 60, "val_loss": vals[60]}]
    for rows in curves.values():
        assert len({tuple(r) for r in rows}) == 1
    history = [
        (
            10,
            {
                "train/loss": 1.0,
                "train/subgoal/revived": 2.0,
                "train/subgoal/usage_frac": 0.5,
                "train/subgoal/perplexity": 3.0,
            },
        ),
        (10, {"val/loss": 0.7}),
        (20, {"train/loss": 0.9, "train/subgoal/usage_frac": 0.6}),
    ]
    assert learning_curves(history) == {
        "train": [
            {"step": 10, "train_loss": 1.0, "subgoal_usage_frac": 0.5},
            {"step": 20, "train_loss": 0.9, "subgoal_usage_frac": 0.6},
        ],
        "val": [{"step": 10, "val_loss": 0.7}],
    }


def test_keep_best_val_keeps_the_least_validation_loss(tmp_path):
    """train.keep=best_val: the model holds the weights of the best validation pass, also
    across a resume; keep=last the last step's."""
    tr, va, *_ = toy_data()
    kw = dict(steps=40, lr=0.3, val_every=5, ckpt_every=10)  # a large lr: the val loss wobbles
    ref = run(toy_policy(), tr, va, tmp_path / "best.pt", keep="best_val", **kw)
    vals = [(s, m["val/loss"]) for s, m in ref.history if "val/loss" in m]
    best_step, best_loss = min(vals, key=lambda sv: sv[1])
    ckpt = load_model(tmp_path / "best.pt")
    assert ckpt["kept"] == {"rule": "best_val", "step": best_step, "val_loss": best_loss}
    assert ref.kept["step"] == best_step
    # the kept weights really are that pass's: evaluated again, they give its loss
    held = toy_policy()
    held.load_state_dict(ckpt["model"])
    again = run(held, tr, va, tmp_path / "again.pt", steps=1, lr=1e-12, val_every=1)
    assert again.val_loss == pytest.approx(best_loss, rel=1e-3)

    def crash_at_25(metrics, step):
        if step == 25:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(
            toy_policy(), tr, va, tmp_path / "resumed.pt", keep="best_val", log_fn=crash_at_25, **kw
        )
    run(toy_policy(), tr, va, tmp_path / "resumed.pt", keep="best_val", **kw)
    assert (tmp_path / "resumed.pt").read_bytes() == (tmp_path / "best.pt").read_bytes()
    last = run(toy_policy(), tr, va, tmp_path / "last.pt", keep="last", **kw)
    assert load_model(tmp_path / "last.pt")["kept"]["step"] == 40 == last.kept["step"]
    with pytest.raises(ValueError, match="val_fraction"):
        TrainConfig(**(TRAIN | {"keep": "best_val", "val_fraction": 0.0}))


def test_plain_progress_lines_off_a_terminal(tmp_path, capsys):
    tr, va, *_ = toy_data()
    run(toy_policy(), tr, va, tmp_path / "m.pt", steps=10, progress=None)
    out = capsys.readouterr().out.splitlines()
    assert [line.split(" loss")[0] for line in out[:2]] == ["step 5/10", "step 10/10"]
    assert out[-1].startswith("train: 10 steps in ") and f"model {tmp_path / 'm.pt'}" in out[-1]
    with pytest.raises(ValueError, match="extra_ckpt must not set"):
        run(toy_policy(), tr, va, tmp_path / "x.pt", extra_ckpt={"step": 3})


def test_a_train_run_is_checked_when_made(tmp_path):
    """A bad setting is refused before any policy is trained; the run keeps its own copies."""
    cfg = TrainConfig(**TRAIN)
    with pytest.raises(ValueError, match="seed must be >= 0"):
        TrainRun(cfg, -1, tmp_path / "r.pt", tmp_path / "m.pt")
    with pytest.raises(ValueError, match=r"extra_ckpt must not set .*'model'"):
        TrainRun(cfg, 0, tmp_path / "r.pt", tmp_path / "m.pt", extra_ckpt={"model": 1})
    extra = {"settings": {"a": 1}}
    spec = TrainRun(cfg, 0, str(tmp_path / "r.pt"), str(tmp_path / "m.pt"), extra_ckpt=extra)
    extra["normalizer"] = {}
    assert spec.extra_ckpt == {"settings": {"a": 1}}
    assert spec.ckpt_path == tmp_path / "r.pt" and isinstance(spec.model_path, Path)


def test_model_file_round_trip(tmp_path):
    tr, va, arrays, ends, tr_eps = toy_data()
    stats = compute_stats(arrays, ends, tr_eps)
    policy = toy_policy()
    path = tmp_path / "sub" / "m.pt"
    extra = {"settings": {"train.lr": 0.01}, "normalizer": stats}
    run(policy, tr, va, path, steps=3, extra_ckpt=extra, ckpt_every=2)
    assert [p.name for p in path.parent.iterdir()] == ["m.pt"]  # no temp file, no checkpoint
    ckpt = torch.load(path, weights_only=True)  # plain containers and tensors only
    assert ckpt["kind"] == "model" and ckpt["finished"] is True
    assert {"optimizer", "rng", "git_commit"}.isdisjoint(ckpt)  # a model, not a checkpoint
    assert ckpt["step"] == 3 and ckpt["normalizer"] == stats
    assert ckpt["settings"] == {"train.lr": 0.01}
    assert ckpt["fingerprint"] == {"params": "p0", "data": "d0"}
    assert ckpt["spec"] == policy.spec() and "train/steps_per_s" not in ckpt["metrics"]
    fresh = toy_policy(seed=99)
    loaded = load_model(path, {"params": "p0"}, policy=fresh)
    assert loaded["step"] == 3
    for key, value in policy.state_dict().items():
        assert torch.equal(value, fresh.state_dict()[key])
    save_checkpoint(tmp_path / "copy.pt", loaded)
    assert load_checkpoint(tmp_path / "copy.pt")["step"] == 3
    with pytest.raises(CheckpointError, match="trained with other params") as err:
        load_model(path, {"params": "p1"})
    assert "\n" not in str(err.value)


def test_two_trainings_write_identical_model_files(tmp_path):
    tr, va, *_ = toy_data()
    run(toy_policy(), tr, va, tmp_path / "a.pt")
    run(toy_policy(), tr, va, tmp_path / "b.pt")
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "b.pt").read_bytes()


def test_bf16_training_repeats_itself_and_fp32_is_what_auto_gives_a_state_model(tmp_path):
    """bf16 autocast: the same seed gives the same losses and weights run to run; it does round
    (its losses differ from fp32's). A network without convolutions resolves auto to fp32, the
    very same run as fp32: no autocast context at all."""
    tr, va, *_ = toy_data()
    kw = {"steps": 6, "val_every": 3}
    runs = {
        name: run(toy_policy(), tr, va, tmp_path / f"{name}.pt", precision=prec, **kw)
        for name, prec in (
            ("bf16", "bf16"),
            ("bf16_again", "bf16"),
            ("fp32", "fp32"),
            ("auto", "auto"),
        )
    }
    assert runs["bf16"].history == runs["bf16_again"].history
    assert (tmp_path / "bf16.pt").read_bytes() == (tmp_path / "bf16_again.pt").read_bytes()
    assert runs["bf16"].history != runs["fp32"].history
    assert (tmp_path / "auto.pt").read_bytes() == (tmp_path / "fp32.pt").read_bytes()
    assert load_checkpoint(tmp_path / "bf16.pt", kind="model")["train"]["precision"] == "bf16"
    assert load_checkpoint(tmp_path / "auto.pt", kind="model")["train"]["precision"] == "fp32"


def test_auto_precision_is_bf16_for_a_cnn_on_a_bf16_cpu_only(monkeypatch):
    cpu = torch.device("cpu")
    monkeypatch.setattr(device_mod, "native_bf16", lambda device: True)
    assert device_mod.resolve_precision("auto", cpu, has_cnn=True) == "bf16"
    assert device_mod.resolve_precision("auto", cpu, has_cnn=False) == "fp32"
    assert device_mod.resolve_precision("fp32", cpu, has_cnn=True) == "fp32"
    monkeypatch.setattr(device_mod, "native_bf16", lambda device: False)
    assert device_mod.resolve_precision("auto", cpu, has_cnn=True) == "fp32"
    assert device_mod.resolve_precision("bf16", cpu, has_cnn=False) == "bf16"
    with pytest.raises(ValueError, match="precision must be"):
        device_mod.resolve_precision("fp16", cpu, has_cnn=True)  # type: ignore[arg-type]


def test_resume_after_interrupt_equals_uninterrupted_run(tmp_path):
    tr, va, *_ = toy_data()
    ref = toy_policy()
    run(ref, tr, va, tmp_path / "ref.pt", log_every=3)  # 20 steps, checkpoint at 10

    interrupted = toy_policy()
    interrupted.crash_at = 14  # killed at step 13: the log window 13..15 is cut in two
    with pytest.raises(KeyboardInterrupt):
        run(interrupted, tr, va, tmp_path / "b.pt", log_every=3)
    assert not (tmp_path / "b.pt").exists()  # no model until the run has finished
    ckpt = load_checkpoint(resume_path(tmp_path / "b.pt"))
    assert ckpt["kind"] == "checkpoint" and ckpt["finished"] is False and ckpt["step"] == 10
    with pytest.raises(CheckpointError, match="unfinished training checkpoint"):
        load_model(resume_path(tmp_path / "b.pt"))

    torch.manual_seed(12345)  # the process RNG is elsewhere now; resume must restore it
    res = run(toy_policy(seed=7), tr, va, tmp_path / "b.pt", log_every=3)  # fresh weights
    assert res.start_step == 10 and res.step == 20
    assert (tmp_path / "ref.pt").read_bytes() == (tmp_path / "b.pt").read_bytes()
    assert not resume_path(tmp_path / "b.pt").exists()  # finished: nothing left to resume


def test_cosine_schedule_decays_every_group_and_resumes_bit_identically(tmp_path):
    """lr_schedule=cosine: the half cosine from 1 to 0, the same factor on every group (a
    backbone keeps its ratio to the rest); a run cut at step 14 and resumed ends where the
    uninterrupted one does, and elsewhere than a constant lr."""
    cos = TrainConfig(**(TRAIN | {"lr_schedule": "cosine", "steps": 100}))
    assert [round(lr_scale(cos, s), 6) for s in (0, 50, 100)] == [1.0, 0.5, 0.0]
    assert lr_scale(TrainConfig(**TRAIN), 73) == 1.0
    tr, va, *_ = toy_data()
    run(toy_policy(), tr, va, tmp_path / "ref.pt", lr_schedule="cosine")
    interrupted = toy_policy()
    interrupted.crash_at = 14
    with pytest.raises(KeyboardInterrupt):
        run(interrupted, tr, va, tmp_path / "b.pt", lr_schedule="cosine")
    run(toy_policy(seed=7), tr, va, tmp_path / "b.pt", lr_schedule="cosine")
    assert (tmp_path / "ref.pt").read_bytes() == (tmp_path / "b.pt").read_bytes()
    assert load_model(tmp_path / "ref.pt")["train"]["lr_schedule"] == "cosine"
    run(toy_policy(), tr, va, tmp_path / "const.pt")
    ref, const = (load_model(tmp_path / f)["model"] for f in ("ref.pt", "const.pt"))
    assert any(not torch.equal(ref[k], const[k]) for k in ref)


def test_checkpoint_of_another_run_is_not_resumed(tmp_path, capsys):
    tr, va, *_ = toy_data()
    policy = toy_policy()
    policy.crash_at = 12
    with pytest.raises(KeyboardInterrupt):
        run(policy, tr, va, tmp_path / "m.pt")
    assert resume_path(tmp_path / "m.pt").exists()
    other = {"params": "p-other", "data": "d0"}  # e.g. train_gcact.steps was changed
    res = run(toy_policy(), tr, va, tmp_path / "m.pt", fingerprint=other)
    assert res.start_step == 0
    out = capsys.readouterr().out
    assert "written by another run" in out and "starting afresh" in out
    run(toy_policy(), tr, va, tmp_path / "ref.pt", fingerprint=other)
    assert (tmp_path / "ref.pt").read_bytes() == (tmp_path / "m.pt").read_bytes()

    # Another model layout (a spec mismatch) is not resumed either.
    policy = toy_policy()
    policy.crash_at = 12
    with pytest.raises(KeyboardInterrupt):
        run(policy, tr, va, tmp_path / "n.pt")
    tr6, va6, *_ = toy_data(chunk_size=6)
    assert run(toy_policy(chunk_size=6), tr6, va6, tmp_path / "n.pt").start_step == 0
    diff = spec_mismatch({"obs": {"type": "state"}}, {"obs": {"type": "image"}, "k": (1, 2)})
    assert diff == (
        "k: '<missing>' in checkpoint, [1, 2] expected; "
        "obs.type: 'state' in checkpoint, 'image' expected"
    )
    assert spec_mismatch({"k": (1, 2)}, {"k": [1, 2]}) is None


def test_backbone_param_group_gets_its_own_lr():
    policy = toy_policy()
    policy.param_groups = lambda: {"backbone": list(policy.backbone.parameters())}
    opt = build_optimizer(policy, lr=1e-3, weight_decay=0.0, backbone_lr=1e-5)
    groups = {g["name"]: g for g in opt.param_groups}
    assert groups["backbone"]["lr"] == 1e-5 and groups["default"]["lr"] == 1e-3
    assert len(groups["backbone"]["params"]) + len(groups["default"]["params"]) == 4
    assert len(build_optimizer(toy_policy(), lr=1e-3, weight_decay=0.0).param_groups) == 1


def test_non_finite_loss_stops_with_the_step(tmp_path):
    tr, va, *_ = toy_data()
    policy = toy_policy()
    with torch.no_grad():
        policy.head[1].bias.fill_(float("nan"))
    # a ValueError (a stage's one line, exit 2) that names no checkpoint when none exists
    with pytest.raises(TrainingDiverged, match=r"at step 0 .*; no checkpoint yet"):
        run(policy, tr, va, tmp_path / "m.pt")


def test_evaluate_loss_and_full_pass_in_order():
    _, va, *_ = toy_data()
    policy = toy_policy()
    policy.train()
    full = evaluate_loss(policy, va, batch_size=7)
    assert set(full) == {"loss", "pad_frac"} and policy.training  # mode restored
    all_pads = va.sample_batch(np.arange(len(va)))["action_is_pad"]
    assert full["pad_frac"] == pytest.approx(all_pads.float().mean().item())

    class Encoder(nn.Module):
        def encode(self, batch):
            assert not self.training
            return {"frame": batch["qpos"][:, 0], "pad": batch["action_is_pad"].sum(-1)}

    out = full_pass(Encoder().encode, va, batch_size=7)
    assert out["frame"].shape == (len(va),)
    assert np.array_equal(out["frame"], va.arrays["qpos"][va.frame_index, 0])
    assert out["pad"].sum() == va.n_episodes * (3 + 2 + 1)  # k = 4: 3 padded + 2 + 1 per episode


# --------------------------------------------------------------------------- DDP


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, ports: tuple[int, int], out: str) -> None:
    """Train to 6 steps, killed at step 5 on every rank, then resume from the step-3
    checkpoint (a fresh process group each time)."""
    tr, va, *_ = toy_data()
    for attempt, port in enumerate(ports):
        os.environ.update(
            MASTER_ADDR="127.0.0.1",
            MASTER_PORT=str(port),
            RANK=str(rank),
            LOCAL_RANK=str(rank),
            WORLD_SIZE=str(world),
        )
        policy = toy_policy()
        policy.crash_at = 5 if attempt == 0 else 0
        try:
            res = run(policy, tr, va, Path(out) / "ddp.pt", steps=6, ckpt_every=3, threads=1)
        except KeyboardInterrupt:
            if rank == 0:
                ckpt = load_checkpoint(resume_path(Path(out) / "ddp.pt"))
                torch.save({"rng": len(ckpt["rng"]), "step": ckpt["step"]}, Path(out) / "cut.pt")
            continue
        state = {"state": policy.state_dict(), "history": len(res.history), "start": res.start_step}
        torch.save(state, Path(out) / f"r{rank}.pt")


def test_ddp_two_processes_on_cpu(tmp_path):
    ports = (_free_port(), _free_port())
    mp.spawn(_ddp_worker, args=(2, ports, str(tmp_path)), nprocs=2, join=True)
    cut = torch.load(tmp_path / "cut.pt", weights_only=True)
    assert cut == {"rng": 2, "step": 3}  # one RNG state per rank in the checkpoint
    r0, r1 = (torch.load(tmp_path / f"r{r}.pt", weights_only=True) for r in (0, 1))
    for key, value in r0["state"].items():
        assert torch.equal(value, r1["state"][key]), key  # DDP keeps the replicas identical
    assert r0["history"] > 0 and r1["history"] == 0  # only rank 0 logs
    assert r0["start"] == r1["start"] == 3
    ckpt = load_model(tmp_path / "ddp.pt")
    assert ckpt["step"] == 6 and ckpt["train"]["world_size"] == 2
    assert not any(k.startswith("module.") for k in ckpt["model"])
    assert torch.equal(ckpt["model"]["head.1.weight"], r0["state"]["head.1.weight"])


# --------------------------------------------------------------------------- real models


_TINY = {  # a few thousand parameters, 3-D env_state, chunk 4
    "policy": {
        "chunk_size": 4,
        "subgoal_offset": 3,
        "d_model": 32,
        "n_heads": 2,
        "dim_feedforward": 64,
        "n_encoder_layers": 1,
        "n_decoder_layers": 1,
        "n_latent_encoder_layers": 1,
        "dropout": 0.1,
        "backbone": {"widths": [8, 8, 8, 8], "norm": "group", "dilation": False},
    },
    "high": {
        "d_model": 32,
        "n_heads": 2,
        "dim_feedforward": 64,
        "n_encoder_layers": 1,
        "n_decoder_layers": 1,
        "dropout": 0.1,
        "style_ce_weight": 1.0,
        "time_weight": 1.0,
    },
    "label_time": {"n_bins": 4, "bin_size": 10},
    "models": {
        "hact_vq": {
            "n_subgoal_codes": 8,
            "n_style_codes": 8,
            "subgoal_code_dim": 8,
            "style_code_dim": 8,
            "subgoal_weight": 1.0,
            "style_weight": 1.0,
        }
    },
}
_VQ = {"commitment_weight": 0.25, "revive_dead_codes": True, "dead_code_window": 3}


def _tiny(kind: str, overrides: dict | None = None):
    """HACT-Vq's GC-ACT ("hact_vq") or TO-Transformer ("to") of hactvq.models, seeded."""
    from hactvq.models import build_model
    from tests.model_utils import obs_spec, tiny_params

    p = tiny_params(_TINY, _VQ, overrides)
    torch.manual_seed(0)
    level = "low" if kind == "hact_vq" else "high"
    return build_model(p, "hact_vq", level, obs_spec(env_state_dim=3))


def test_real_gcact_then_codes_then_to_transformer(tmp_path):
    """train_gcact -> encode_codes -> train_to through this loop, with hactvq.models."""
    from hactvq.data.labels import time_bin, time_remaining

    tr, va, arrays, ends, tr_eps = toy_data()
    stats = compute_stats(arrays, ends, tr_eps)
    kw = dict(lr=1e-3, log_every=2, val_every=4, ckpt_every=4, extra_ckpt={"normalizer": stats})

    ref = _tiny("hact_vq")
    ref.set_normalizer_stats(stats)
    res = run(ref, tr, va, tmp_path / "ref.pt", steps=8, **kw)
    logged = {k for _, m in res.history for k in m}
    assert {"train/subgoal/perplexity", "train/style/dead_frac", "val/l1"} <= logged

    def crash_at_6(metrics, step):
        if step == 6:
            raise KeyboardInterrupt

    gcact = _tiny("hact_vq")
    gcact.set_normalizer_stats(stats)
    with pytest.raises(KeyboardInterrupt):
        run(gcact, tr, va, tmp_path / "gcact.pt", steps=8, log_fn=crash_at_6, **kw)
    gcact = _tiny("hact_vq")  # a fresh process would rebuild it; resume restores everything
    assert run(gcact, tr, va, tmp_path / "gcact.pt", steps=8, **kw).start_step == 4
    assert (tmp_path / "ref.pt").read_bytes() == (tmp_path / "gcact.pt").read_bytes()

    # Another latent layout cannot load this model.
    fewer = _tiny("hact_vq", {"models.hact_vq.n_style_codes": 4})
    with pytest.raises(ValueError, match="n_style_codes"):
        load_model(tmp_path / "gcact.pt", expected_spec=fewer.spec())

    # encode_codes: every frame of every episode, in order.
    everything = ChunkDataset(arrays, ends, np.arange(len(ends)), 4, 3, "state")
    codes = full_pass(gcact.encode, everything, batch_size=64)
    n = len(arrays["action"])
    assert codes["h_index"].shape == (n,) and codes["z_embed"].shape == (n, 8)
    assert (
        codes["h_index"].dtype == np.int64
        and 0 <= codes["z_index"].min() <= codes["z_index"].max() < 8
    )

    # train_to on the code store.
    t_rem = time_remaining(ends)
    code_arrays = {
        **arrays,
        **{k: codes[k] for k in ("h_index", "z_index")},
        "time_remaining": t_rem,
        "time_bin": time_bin(t_rem, 10, 4),
    }
    labels = ("h_index", "z_index", "time_bin")
    to_tr, to_va = (
        ChunkDataset(code_arrays, ends, e, 1, 1, "state", label_keys=labels)
        for e in split_episodes(len(ends), 0.34, 0)
    )
    to = _tiny("to")
    to.set_normalizer_stats(stats)
    res = run(to, to_tr, to_va, tmp_path / "high.pt", steps=6, lr=1e-3, ckpt_every=6)
    assert res.val_loss is not None and np.isfinite(res.val_loss)
    assert {"train/ce_h", "train/ce_z", "train/ce_time"} <= set(res.history[0][1])
    loaded = _tiny("to")
    load_model(tmp_path / "high.pt", policy=loaded)
    assert bool(loaded.normalizer.is_set)  # stats travel in the state_dict


def _ddp_vq_worker(rank: int, world: int, port: int, out: str) -> None:
    """The real hact_vq under DDP: codebook init and dead-code revival happen outside autograd."""
    os.environ.update(
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
        RANK=str(rank),
        LOCAL_RANK=str(rank),
        WORLD_SIZE=str(world),
    )
    tr, va, arrays, ends, tr_eps = toy_data()
    model = _tiny("hact_vq")  # dead_code_window=3: codes are revived within these steps
    model.set_normalizer_stats(compute_stats(arrays, ends, tr_eps))
    run(model, tr, va, Path(out) / "vq.pt", steps=8, ckpt_every=8, lr=1e-3)
    torch.save(model.state_dict(), Path(out) / f"vq-r{rank}.pt")


def test_ddp_keeps_vq_codebooks_identical(tmp_path):
    mp.spawn(_ddp_vq_worker, args=(2, _free_port(), str(tmp_path)), nprocs=2, join=True)
    r0, r1 = (torch.load(tmp_path / f"vq-r{r}.pt", weights_only=True) for r in (0, 1))
    assert int(r0["subgoal_vq.n_revived"]) > 0  # revival did run
    for key, value in r0.items():
        if key.endswith(".recent"):  # each rank's own recent encoder outputs: rank 0's are used
            continue
        assert torch.equal(value, r1[key]), key
