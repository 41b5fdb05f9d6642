"""Policy directories (models/pretrained.py): safetensors + JSON per level, one loader for the
pipeline and users, and every bad file refused in one line."""

from __future__ import annotations

import json
import re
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
    model_sha256,
    save_level,
    weights_path,
)
from hactvq.paths import Paths
from tests.model_utils import save_trained, trained_record
from tests.test_models import eval_config, make, make_batch, make_policy, obs_of, tiny_params


def _actions(policy: ChunkPolicy, steps: int = 3) -> torch.Tensor:
    """A few actions from a fixed observation, the generators seeded (TO samples codes)."""
    obs = obs_of(make_batch(b=1, seed=3))
    policy.reset()
    torch.manual_seed(0)
    return torch.stack([policy.select_action(obs) for _ in range(steps)])


@pytest.mark.parametrize(
    "variant", ["act", "act_vq", "hact", "hact_vq", "hact_vq_argmax", "hact_vq_paper"]
)
def test_a_saved_policy_loads_back_in_one_call(tmp_path: Path, variant: str) -> None:
    policy = make_policy(variant, n_action_steps=1, temporal_ensemble_coeff=0.01)
    written = policy.save_pretrained(tmp_path)
    assert {p.name for p in written} >= {"gcact.safetensors", "gcact.json", "policy.json"}
    loaded = hactvq.load_policy(tmp_path)
    assert type(loaded) is type(policy) and not loaded.training
    assert loaded.config == policy.config and loaded.config.variant == variant
    assert loaded.config.evaluate.temporal_ensemble_coeff == 0.01  # from policy.json
    assert torch.equal(
        loaded.normalizer.stats_by_key["qpos"].std, policy.normalizer.stats_by_key["qpos"].std
    )
    assert torch.equal(_actions(loaded), _actions(policy))
    assert hactvq.Policy.from_pretrained(tmp_path).config == policy.config


def test_from_pretrained_checks_the_class(tmp_path: Path) -> None:
    make_policy("act").save_pretrained(tmp_path)
    assert isinstance(ACTPolicy.from_pretrained(tmp_path), ACTPolicy)
    with pytest.raises(ValueError, match="holds a ACTPolicy, not a HierarchicalPolicy"):
        HierarchicalPolicy.from_pretrained(tmp_path)


def test_writes_are_byte_stable(tmp_path: Path) -> None:
    """The same training record gives the same bytes (a DVC output must), the config's keys
    sorted whatever order the record's came in."""
    from hactvq.experiment.common import save_model

    net = make("hact_vq")
    record = trained_record(net, step=3, metrics={"val/loss": 0.5, "train/loss": 0.25})
    a, b = tmp_path / "a", tmp_path / "b"
    save_model(a, record)
    save_model(b, dict(reversed(list(record.items()))))
    for name in ("gcact.safetensors", "gcact.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes()
    cfg = json.loads((a / "gcact.json").read_text())
    assert list(cfg) == sorted(cfg) and list(cfg["metrics"]) == ["train/loss", "val/loss"]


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
    assert (
        load_policy(d, variant="hact_vq_argmax", params=params).config.variant == "hact_vq_argmax"
    )
    with pytest.raises(PretrainedError, match=r"has no policy\.json.*nowhere\.yaml: no such"):
        load_policy(d, params=tmp_path / "nowhere.yaml")


def test_a_policy_json_from_before_the_selection_rules_reads_as_the_floor(tmp_path: Path) -> None:
    """policy.json written before evaluate.selection chose by min_pair_prob alone."""
    d = tmp_path / "policy"
    make_policy("hact_vq", min_pair_prob=0.3).save_pretrained(d)
    record = json.loads((d / "policy.json").read_text())
    for key in ("selection", "relative_floor", "risk_weight"):
        del record["evaluate"][key]
    (d / "policy.json").write_text(json.dumps(record))
    ev = load_policy(d).config.evaluate
    assert (ev.selection, ev.min_pair_prob, ev.relative_floor, ev.risk_weight) == (
        "floor",
        0.3,
        0.0,
        0.0,
    )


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


@pytest.mark.parametrize(
    ("what", "needle"),
    [
        ("weights", r"gcact\.safetensors: sha256 differs from .*gcact\.json"),
        ("truncated", r"gcact\.safetensors: sha256 differs"),
        ("json", r"gcact\.json: not valid JSON"),
        ("version", r"gcact\.json: format_version 99, this code reads 2"),
        ("spec", r"gcact\.json: weights do not fit its spec"),
        ("no_high", r"model 'hact_vq' needs its high level \(high\.json\): run train_to"),
    ],
)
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


def test_a_high_level_of_another_low_level_is_refused(tmp_path: Path) -> None:
    """A training's high level names the model_sha256 of its codes' low level: beside another
    low level it is refused; a pair without the link (save_pretrained's) loads."""
    ev = eval_config()
    save_trained(tmp_path, make("hact_vq"), make("to"))
    cfg = json.loads((tmp_path / "high.json").read_text())
    assert cfg["low_model_sha256"] == model_sha256(tmp_path, "low") and "source" not in cfg
    assert isinstance(load_policy(tmp_path, evaluate=ev), HierarchicalPolicy)
    save_trained(tmp_path, make("hact_vq"))  # retrained: another low level (other weights)
    with pytest.raises(
        PretrainedError,
        match=r"high\.json: trained on the codes of another low "
        r"level than .*gcact\.json",
    ):
        load_policy(tmp_path, evaluate=ev)
    save_level(tmp_path, make("to"))
    assert isinstance(load_policy(tmp_path, evaluate=ev), HierarchicalPolicy)


def _old_format(run: str, stem: str = "gcact") -> str:
    return (
        f"{run}/{stem}.pt: a model in the old .pt format; retrain it (dvc repro) to get "
        f"{stem}.safetensors + {stem}.json"
    )


def test_a_model_of_the_old_pt_format_is_one_line_saying_to_retrain(tmp_path: Path) -> None:
    """A model directory of the format before (gcact.pt, high.pt without their safetensors +
    JSON), or a `.pt` model file given for a directory: one line naming the file."""
    run = tmp_path / "models" / "x"
    run.mkdir(parents=True)
    (run / "gcact.pt").write_bytes(b"a finished model of the old format")
    for path in (run, run / "gcact.pt"):
        with pytest.raises(PretrainedError) as err:
            load_policy(path, evaluate=eval_config())
        assert str(err.value) == _old_format(str(run))
    with pytest.raises(PretrainedError, match=re.escape(_old_format(str(run)))):
        load_level(run, "low")
    save_trained(run, make("hact_vq"))  # retrained low level; the high level still the old
    (run / "high.pt").write_bytes(b"old")
    with pytest.raises(PretrainedError) as err:
        load_policy(run, evaluate=eval_config())
    assert str(err.value) == _old_format(str(run), "high")
    save_trained(run, make("to"))
    assert isinstance(load_policy(run, evaluate=eval_config()), HierarchicalPolicy)


def test_eval_of_an_old_pt_model_is_one_line_exit_2(tmp_path: Path, capsys, monkeypatch) -> None:
    from hactvq.cli import main

    monkeypatch.chdir(tmp_path)
    Path("models/x").mkdir(parents=True)
    Path("models/x/gcact.pt").write_bytes(b"old")
    for policy in ("models/x", "models/x/gcact.pt"):
        argv = [
            "eval",
            "--policy",
            policy,
            "--task",
            "transfer_cube",
            "--episodes",
            "1",
            "-o",
            "e.json",
        ]
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err == f"error: {_old_format('models/x')}\n"
        assert not Path("e.json").exists()


def test_save_model_writes_what_the_training_record_holds(tmp_path: Path) -> None:
    """The stages' writer of a finished model (experiment/common.py): the record's network and
    provenance, no history, no optimizer."""
    from hactvq.experiment.common import save_model

    net = make("hact_vq")
    record = trained_record(
        net,
        fingerprint={"params": "p", "data": "d"},
        step=3,
        train={"steps": 3},
        metrics={"train/loss": 0.5},
        history=[],
        kept={"rule": "last", "step": 3, "val_loss": None},
    )
    written = save_model(tmp_path, record)
    assert [p.name for p in written] == ["gcact.safetensors", "gcact.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gcact.json", "gcact.safetensors"]
    loaded, cfg = load_level(tmp_path, "low")
    assert cfg["step"] == 3 and cfg["kept"]["rule"] == "last"
    assert cfg["fingerprint"] == {"params": "p", "data": "d"} and "history" not in cfg
    for key, value in net.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key


def test_encode_codes_encodes_with_the_finished_low_level(tmp_path: Path) -> None:
    """encode_codes reads the low level through the one loader and checks its fingerprint:
    the codes are the network's, and record its model_sha256; a model trained with other
    params is refused in one line."""
    import numpy as np

    from hactvq.data.store import EpisodeStore
    from hactvq.experiment.common import fingerprint, obs_spec, save_model, stage_settings
    from hactvq.experiment.encode import encode_codes
    from hactvq.models.policy import build_model
    from tests.test_models import STATS

    p = tiny_params()
    paths = Paths("transfer_cube", "uniform", "act", "act", 0, root=tmp_path)
    rng = np.random.default_rng(0)
    eps = [
        {
            "qpos": rng.normal(size=(20, 14)),
            "qvel": rng.normal(size=(20, 14)),
            "action": rng.normal(size=(20, 14)),
            "env_state": rng.normal(size=(20, 7)),
        }
        for _ in range(2)
    ]
    eps = [{k: v.astype(np.float32) for k, v in e.items()} for e in eps]
    meta = {"speed": [1.0, 1.5], "seed": [0, 1], "success_step": [15, 12]}
    EpisodeStore.from_episodes(
        eps, meta, {"fps": 50, "task": "transfer_cube", "dist": "uniform", "render": {}}
    ).write(paths.labeled)
    store = EpisodeStore.open(paths.labeled, required=("qpos", "action", "env_state"))
    net = build_model(p, "act", "low", obs_spec(p, store))
    net.set_normalizer_stats(STATS)
    settings = stage_settings(p, "train_gcact", paths)
    save_model(
        paths.model_dir,
        trained_record(net, fingerprint=fingerprint(settings, [store]), settings=settings),
    )
    codes = encode_codes(p, paths)
    assert codes.n_frames == 40 and codes.data["z_embed"].shape[0] == 40
    assert codes.attrs["low_model_sha256"] == model_sha256(paths.model_dir, "low")
    first = {k: torch.as_tensor(v[:1]) for k, v in store.data.items() if k != "qvel"}
    chunk = torch.as_tensor(store.data["action"][None, :8])  # frame 0's chunk
    with torch.no_grad():
        ref = net.eval().encode(
            {**first, "action": chunk, "action_is_pad": torch.zeros(1, 8, dtype=torch.bool)}
        )
    assert np.allclose(codes.data["z_embed"][0], ref["z_embed"][0].numpy(), atol=1e-5)
    save_model(
        paths.model_dir, trained_record(net, fingerprint={"params": "0" * 64}, settings=settings)
    )
    with pytest.raises(ValueError, match=r"gcact\.json: trained with other data and params"):
        encode_codes(p, paths)
