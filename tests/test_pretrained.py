"""Policy directories (models/pretrained.py): safetensors + JSON per level, one loader for the
pipeline and users, and every bad file refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

import hactvq
from hactvq.config import dump_params
from hactvq.models.policy import ACTPolicy, ChunkPolicy, HierarchicalPolicy, load_policy
from hactvq.models.pretrained import (
    PretrainedError,
    config_path,
    load_level,
    save_level,
    weights_path,
)
from hactvq.paths import Paths
from tests.test_models import eval_config, make, make_batch, make_policy, obs_of, tiny_params


def _actions(policy: ChunkPolicy, steps: int = 3) -> torch.Tensor:
    """A few actions from a fixed observation, the generators seeded (TO samples codes)."""
    obs = obs_of(make_batch(b=1, seed=3))
    policy.reset()
    torch.manual_seed(0)
    return torch.stack([policy.select_action(obs) for _ in range(steps)])


@pytest.mark.parametrize("variant", ["act", "act_vq", "hact", "hact_vq", "hact_vq_argmax"])
def test_a_saved_policy_loads_back_in_one_call(tmp_path: Path, variant: str) -> None:
    policy = make_policy(variant, n_action_steps=1, temporal_ensemble_coeff=0.01)
    written = policy.save_pretrained(tmp_path)
    assert {p.name for p in written} >= {"gcact.safetensors", "gcact.json", "policy.json"}
    loaded = hactvq.load_policy(tmp_path)
    assert type(loaded) is type(policy) and not loaded.training
    assert loaded.config == policy.config and loaded.config.variant == variant
    assert loaded.config.evaluate.temporal_ensemble_coeff == 0.01  # from policy.json
    assert torch.equal(loaded.normalizer.stats_by_key["qpos"].std,
                       policy.normalizer.stats_by_key["qpos"].std)  # fmt: skip
    assert torch.equal(_actions(loaded), _actions(policy))
    assert hactvq.Policy.from_pretrained(tmp_path).config == policy.config


def test_from_pretrained_checks_the_class(tmp_path: Path) -> None:
    make_policy("act").save_pretrained(tmp_path)
    assert isinstance(ACTPolicy.from_pretrained(tmp_path), ACTPolicy)
    with pytest.raises(ValueError, match="holds a ACTPolicy, not a HierarchicalPolicy"):
        HierarchicalPolicy.from_pretrained(tmp_path)


def test_writes_are_byte_stable(tmp_path: Path) -> None:
    """The same network gives the same bytes (a DVC output must)."""
    net = make("hact_vq")
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        save_level(d, net, {"source": "gcact.pt"})
    for name in ("gcact.safetensors", "gcact.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes()


def test_paths_name_the_files_the_loader_reads() -> None:
    paths = Paths("transfer_cube", "uniform", "hact_vq", "hact_vq", 0)
    assert paths.gcact_weights == weights_path(paths.model_dir, "low")
    assert paths.gcact_config == config_path(paths.model_dir, "low")
    assert paths.high_weights == weights_path(paths.model_dir, "high")
    assert paths.high_config == config_path(paths.model_dir, "high")


def test_inference_settings_argument_then_policy_json_then_params(tmp_path: Path) -> None:
    params = tmp_path / "params.yaml"
    raw = tiny_params().model_dump(mode="json")
    raw["evaluate"]["n_samples"] = 7
    dump_params(raw, params)
    d = tmp_path / "policy"
    make_policy("hact_vq", n_samples=3).save_pretrained(d)
    assert load_policy(d, evaluate=eval_config(n_samples=5)).config.evaluate.n_samples == 5
    assert load_policy(d, params=params).config.evaluate.n_samples == 3  # policy.json's
    (d / "policy.json").unlink()
    assert load_policy(d, params=params).config.evaluate.n_samples == 7  # params'
    assert load_policy(d, variant="hact_vq_argmax", params=params).config.variant == \
        "hact_vq_argmax"  # fmt: skip
    with pytest.raises(PretrainedError, match=r"has no policy\.json.*nowhere\.yaml: no such"):
        load_policy(d, params=tmp_path / "nowhere.yaml")


def _damage(d: Path, what: str) -> None:
    if what == "weights":
        blob = bytearray((d / "gcact.safetensors").read_bytes())
        blob[-1] ^= 0xFF
        (d / "gcact.safetensors").write_bytes(bytes(blob))
    elif what == "truncated":
        (d / "gcact.safetensors").write_bytes((d / "gcact.safetensors").read_bytes()[:100])
    elif what == "json":
        (d / "gcact.json").write_text("{not json")
    elif what == "version":
        cfg = json.loads((d / "gcact.json").read_text())
        (d / "gcact.json").write_text(json.dumps({**cfg, "format_version": 99}))
    elif what == "spec":
        cfg = json.loads((d / "gcact.json").read_text())
        cfg["spec"]["config"]["policy"]["d_model"] = 64  # another architecture
        (d / "gcact.json").write_text(json.dumps(cfg))
    elif what == "no_high":
        (d / "high.json").unlink()


@pytest.mark.parametrize(("what", "needle"), [
    ("weights", r"gcact\.safetensors: sha256 differs from .*gcact\.json"),
    ("truncated", r"gcact\.safetensors: sha256 differs"),
    ("json", r"gcact\.json: not valid JSON"),
    ("version", r"gcact\.json: format_version 99, this code reads 1"),
    ("spec", r"gcact\.json: weights do not fit its spec"),
    ("no_high", r"model 'hact_vq' needs its high level \(high\.json\): run train_to"),
])  # fmt: skip
def test_a_bad_directory_is_one_line_naming_the_file(tmp_path: Path, what: str, needle: str):
    make_policy("hact_vq").save_pretrained(tmp_path)
    _damage(tmp_path, what)
    with pytest.raises(PretrainedError, match=needle) as err:
        load_policy(tmp_path)
    assert "\n" not in str(err.value)


def test_missing_or_foreign_directories(tmp_path: Path) -> None:
    with pytest.raises(PretrainedError, match=r"nope: no such policy directory"):
        load_policy(tmp_path / "nope")
    with pytest.raises(PretrainedError, match=r"not a policy directory \(no gcact\.json\)"):
        load_policy(tmp_path)
    make_policy("act").save_pretrained(tmp_path)
    with pytest.raises(ValueError, match="variant 'hact_vq' needs a 'hact_vq' low level"):
        load_policy(tmp_path, variant="hact_vq")


def test_provenance_refuses_a_stale_export_and_a_foreign_pair(tmp_path: Path) -> None:
    """An export beside a different training file, or a high level trained on the codes of
    another low level, is refused; a copy without the training file loads."""
    (tmp_path / "gcact.pt").write_bytes(b"model file")
    (tmp_path / "high.pt").write_bytes(b"high file")
    from hactvq.io import file_sha256

    low_sha = file_sha256(tmp_path / "gcact.pt")
    save_level(tmp_path, make("hact_vq"), {"source": "gcact.pt", "source_sha256": low_sha})
    save_level(tmp_path, make("to"), {"source": "high.pt",
                                      "source_sha256": file_sha256(tmp_path / "high.pt"),
                                      "low_model_sha256": low_sha})  # fmt: skip
    ev = eval_config()
    assert isinstance(load_policy(tmp_path, evaluate=ev), HierarchicalPolicy)
    (tmp_path / "gcact.pt").write_bytes(b"retrained")
    with pytest.raises(PretrainedError, match=r"gcact\.json: exported from another .*gcact\.pt"):
        load_policy(tmp_path, evaluate=ev)
    (tmp_path / "gcact.pt").unlink()  # a downloaded copy: no training file, nothing to compare
    assert isinstance(load_policy(tmp_path, evaluate=ev), HierarchicalPolicy)
    save_level(tmp_path, make("to"), {"low_model_sha256": "0" * 64})
    with pytest.raises(PretrainedError, match="trained on the codes of another low level"):
        load_policy(tmp_path, evaluate=ev)


def test_export_model_writes_what_the_model_file_holds(tmp_path: Path) -> None:
    """train_gcact's export (experiment/common.py): the model file's network and provenance."""
    from hactvq.experiment.common import export_model
    from hactvq.io import file_sha256
    from hactvq.training.checkpoint import FORMAT_VERSION, save_checkpoint

    net = make("hact_vq")
    model_file = tmp_path / "gcact.pt"
    save_checkpoint(model_file, {
        "format_version": FORMAT_VERSION, "kind": "model", "finished": True,
        "fingerprint": {"params": "p", "data": "d"}, "settings": {"train_seed": 0},
        "model": net.state_dict(), "spec": net.spec(), "normalizer": None,
        "train": {"steps": 3}, "step": 3, "metrics": {"train/loss": 0.5}, "history": [],
    })  # fmt: skip
    written = export_model(model_file)
    assert [p.name for p in written] == ["gcact.safetensors", "gcact.json"]
    loaded, cfg = load_level(tmp_path, "low")
    assert cfg["source_sha256"] == file_sha256(model_file) and cfg["step"] == 3
    assert cfg["fingerprint"] == {"params": "p", "data": "d"} and "history" not in cfg
    for key, value in net.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key


def test_encode_codes_encodes_with_the_exported_low_level(tmp_path: Path) -> None:
    """encode_codes checks the model file, then encodes with its export (the loader users
    get): the codes are the network's; an export of another model file is refused."""
    import numpy as np

    from hactvq.data.store import EpisodeStore
    from hactvq.experiment.common import export_model, fingerprint, obs_spec, stage_settings
    from hactvq.experiment.encode import encode_codes
    from hactvq.models.policy import build_model
    from hactvq.training.checkpoint import FORMAT_VERSION, save_checkpoint
    from tests.test_models import STATS

    p = tiny_params()
    paths = Paths("transfer_cube", "uniform", "act", "act", 0, root=tmp_path)
    rng = np.random.default_rng(0)
    eps = [{"qpos": rng.normal(size=(20, 14)), "qvel": rng.normal(size=(20, 14)),
            "action": rng.normal(size=(20, 14)), "env_state": rng.normal(size=(20, 7))}
           for _ in range(2)]  # fmt: skip
    eps = [{k: v.astype(np.float32) for k, v in e.items()} for e in eps]
    meta = {"speed": [1.0, 1.5], "seed": [0, 1], "success_step": [15, 12]}
    EpisodeStore.from_episodes(eps, meta, {"fps": 50, "task": "transfer_cube",
                                           "dist": "uniform", "render": {}}).write(paths.labeled)
    store = EpisodeStore.open(paths.labeled, required=("qpos", "action", "env_state"))
    net = build_model(p, "act", "low", obs_spec(p, store))
    net.set_normalizer_stats(STATS)
    settings = stage_settings(p, "train_gcact", paths)
    save_checkpoint(paths.gcact_ckpt, {
        "format_version": FORMAT_VERSION, "kind": "model", "finished": True,
        "fingerprint": fingerprint(settings, [store]), "settings": settings,
        "model": net.state_dict(), "spec": net.spec(), "normalizer": None, "train": {},
        "step": 0, "metrics": {}, "history": [],
    })  # fmt: skip
    export_model(paths.gcact_ckpt)
    codes = encode_codes(p, paths)
    assert codes.n_frames == 40 and codes.data["z_embed"].shape[0] == 40
    first = {k: torch.as_tensor(v[:1]) for k, v in store.data.items() if k != "qvel"}
    chunk = torch.as_tensor(store.data["action"][None, :8])  # frame 0's chunk
    with torch.no_grad():
        ref = net.eval().encode({**first, "action": chunk,
                                 "action_is_pad": torch.zeros(1, 8, dtype=torch.bool)})
    assert np.allclose(codes.data["z_embed"][0], ref["z_embed"][0].numpy(), atol=1e-5)
    save_level(paths.model_dir, make("act"), {"source": "gcact.pt", "source_sha256": "0" * 64})
    with pytest.raises(PretrainedError, match="exported from another"):
        encode_codes(p, paths)
