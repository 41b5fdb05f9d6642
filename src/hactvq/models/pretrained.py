"""Trained policies as plain files: each level's network, and a policy directory's checks.

A policy directory follows Hugging Face's convention (weights in safetensors, a JSON config
beside them), one pair per level, since the two levels are trained by different stages::

    models/<run>/
      gcact.safetensors  gcact.json   low level: GC-ACT, or the flat ACT / ACT-Vq (train_gcact)
      high.safetensors   high.json    high level: TO-Transformer or regressor (train_to)
      policy.json                     optional: variant, inference settings and scene
                                      (save_pretrained; download_model's from MLflow)

``<level>.json``::

    {"fingerprint": {...},              # params and data hashes: encode_codes, evaluate check
     "format": "hactvq-level", "format_version": 2, "kept": {...}, "level": "low",
     "low_model_sha256": "...",         # high level only: model_sha256 of its codes' low level
     "metrics": {...}, "model": "hact_vq", "settings": {...},
     "spec": {...},                     # network.spec(): rebuilds the network (policy.py)
     "step": N, "train": {...}, "weights": "gcact.safetensors", "weights_sha256": "..."}

This pair is the one finished-model format: the training stages write it and nothing else
(the training's resumable checkpoints are `.pt` files apart, in `models/.checkpoints/`). Its
keys are sorted and it holds no time or path, so a rerun of a training writes the same bytes.
A model's identity (:func:`model_sha256`) is the sha256 of its JSON, which names its weights'
sha256. A directory of the earlier format (`gcact.pt`, `high.pt` without their safetensors +
JSON) is refused in one line that says to retrain (:func:`old_format_error`).

The normalizer's statistics are buffers of each network, so they travel in the safetensors
file. Inference settings (``evaluate.*``: ensembling, TO's samples, code period) are not the
training's, so the training stages do not write them: ``hactvq.load_policy`` (policy.py, which
puts a policy together from :func:`load_levels`) takes them as an argument, else from the
directory's ``policy.json``, else from the ``evaluate`` section of the repository's params
file (:func:`inference_settings`). ``train_gcact`` logs a ``policy.json`` beside its model in
MLflow (its params' ``evaluate`` section and its demos' scene: render settings, settle steps),
so a downloaded directory runs without the repository (LeRobot's ``config.json``). Writes are
atomic and byte-stable (the same network gives the same bytes); reads are checked, and every
problem is one ``PretrainedError`` line naming the file. This module knows networks
(networks.py), not policies: policy.py's ``save_pretrained`` and ``load_policy`` call it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from hactvq.config import ConfigError, EvaluateConfig, load_params
from hactvq.io import atomic_path, file_sha256, one_line, write_json
from hactvq.models.base import HACTModule, Level
from hactvq.models.networks import build_model_from_spec
from hactvq.registry import MODELS

# 2: the configs name no `.pt` source, and `low_model_sha256` is the low level's model_sha256
LEVEL_FORMAT_VERSION = 2
POLICY_FORMAT_VERSION = 1
_VERSIONS = {"hactvq-level": LEVEL_FORMAT_VERSION, "hactvq-policy": POLICY_FORMAT_VERSION}
LEVEL_FILES: dict[Level, str] = {"low": "gcact", "high": "high"}
"""File stem of each level: `gcact.safetensors` / `gcact.json` (train_gcact's, for the flat
baselines too), `high.*`."""
POLICY_FILE = "policy.json"
OLD_SUFFIX = ".pt"  # the finished models before the one format: `gcact.pt`, `high.pt`


class PretrainedError(ValueError):
    """A missing, damaged, stale or mismatched policy file; the message is one line."""


def weights_path(directory: str | Path, level: Level) -> Path:
    return Path(directory) / f"{LEVEL_FILES[level]}.safetensors"


def config_path(directory: str | Path, level: Level) -> Path:
    return Path(directory) / f"{LEVEL_FILES[level]}.json"


def model_sha256(directory: str | Path, level: Level) -> str:
    """A finished model's identity: the sha256 of its JSON config, which names the sha256 of
    its weights (what a high level's `low_model_sha256` and the codes' store record)."""
    return file_sha256(config_path(directory, level))


def old_format_error(old: Path) -> PretrainedError:
    """The one line for a finished model of the `.pt` format, which nothing reads any more."""
    stem = old.stem if old.stem in LEVEL_FILES.values() else LEVEL_FILES["low"]
    return PretrainedError(
        f"{old}: a model in the old .pt format; retrain it (dvc repro) to get "
        f"{stem}.safetensors + {stem}.json"
    )


def _refuse_old_format(directory: Path, level: Level) -> None:
    """A level whose config is missing beside its old `.pt` model: say so, and to retrain."""
    old = directory / f"{LEVEL_FILES[level]}{OLD_SUFFIX}"
    if not config_path(directory, level).is_file() and old.is_file():
        raise old_format_error(old)


def policy_directory(path: str | Path) -> Path:
    """`path` as a policy directory, refusing in one line a finished model of the `.pt`
    format: the file itself (callers passed `models/<run>/gcact.pt`), or a directory that
    holds one and not its config."""
    path = Path(path)
    if path.suffix == OLD_SUFFIX and path.is_file():
        raise old_format_error(path)
    if path.is_dir():
        _refuse_old_format(path, "low")
    return path


# ---------------------------------------------------------------------------- writing


def save_level(
    directory: str | Path, net: HACTModule, meta: Mapping[str, Any] | None = None
) -> list[Path]:
    """Write `net` as `<dir>/<level>.safetensors` and `<level>.json`; returns both paths.

    `meta` (provenance: fingerprint, settings, source file, ...) goes into the JSON. The
    weights are written first and the config, which names their sha256, last: a reader never
    pairs a config with weights it was not written for.
    """
    from safetensors.torch import save

    # Clones: safetensors refuses tensors that share storage; on the CPU for any device.
    state = {k: v.detach().to("cpu").clone().contiguous() for k, v in net.state_dict().items()}
    blob = save(state, metadata={"format": "pt"})  # in memory: no temporary name in the bytes
    weights, config = weights_path(directory, net.level), config_path(directory, net.level)
    with atomic_path(weights) as tmp:
        tmp.write_bytes(blob)
    record = {
        "format": "hactvq-level",
        "format_version": LEVEL_FORMAT_VERSION,
        "level": net.level,
        "model": net.name,
        "spec": net.spec(),
        "weights": weights.name,
        "weights_sha256": hashlib.sha256(blob).hexdigest(),
        **dict(meta or {}),
    }
    write_json(config, record, sort_keys=True)  # a key order that no caller's dict decides
    return [weights, config]


def policy_record(
    variant: str, evaluate: EvaluateConfig, scene: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The content of a `policy.json`: what is evaluated, its inference settings and, if known,
    the scene it was trained in (`render`, `settle_steps`, `fps` of its demos)."""
    record = {
        "format": "hactvq-policy",
        "format_version": POLICY_FORMAT_VERSION,
        "variant": variant,
        "evaluate": evaluate.model_dump(mode="json"),
    }
    return record | ({"scene": dict(scene)} if scene else {})


def save_policy_dir(
    directory: str | Path,
    networks: Iterable[HACTModule],
    variant: str,
    evaluate: EvaluateConfig,
    scene: Mapping[str, Any] | None = None,
) -> list[Path]:
    """Every level of a policy and its `policy.json` (variant, inference settings, scene):
    what ``policy.save_pretrained(directory)`` writes."""
    written: list[Path] = []
    for net in networks:
        written += save_level(directory, net)
    path = Path(directory) / POLICY_FILE
    write_json(path, policy_record(variant, evaluate, scene))
    return [*written, path]


# ---------------------------------------------------------------------------- reading


def read_config(path: Path, kind: str) -> dict[str, Any]:
    """A JSON config of `kind` ("hactvq-level", "hactvq-policy"), checked."""
    if not path.is_file():
        raise PretrainedError(f"{path}: no such file")
    try:
        record = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise PretrainedError(f"{path}: not valid JSON ({one_line(e)})") from None
    if not isinstance(record, dict) or record.get("format") != kind:
        raise PretrainedError(f"{path}: not a {kind} config (format {_get(record, 'format')!r})")
    if record.get("format_version") != _VERSIONS[kind]:
        raise PretrainedError(
            f"{path}: format_version {record.get('format_version')!r}, this "
            f"code reads {_VERSIONS[kind]}: rerun its training stage"
        )
    return record


def _get(record: Any, key: str) -> Any:
    return record.get(key) if isinstance(record, dict) else None


def load_level(
    directory: str | Path, level: Level, device: str | torch.device = "cpu"
) -> tuple[HACTModule, dict[str, Any]]:
    """The trained network of `level` in `directory` (in eval mode) and its JSON config: the
    one reader of a finished model (load_levels, and the stages that check its provenance)."""
    _refuse_old_format(Path(directory), level)
    cfg_path = config_path(directory, level)
    cfg = read_config(cfg_path, "hactvq-level")
    if cfg.get("level") != level:
        raise PretrainedError(f"{cfg_path}: holds level {cfg.get('level')!r}, expected {level!r}")
    state = _read_weights(Path(directory) / str(cfg.get("weights")), cfg_path, cfg)
    try:
        net = build_model_from_spec(cfg["spec"])
    except (KeyError, TypeError, ValueError) as e:  # pydantic's ValidationError included
        raise PretrainedError(f"{cfg_path}: its spec builds no network ({one_line(e)})") from None
    missing, unexpected = _key_diff(net.state_dict(), state)
    if missing or unexpected:
        raise PretrainedError(
            f"{cfg_path}: weights do not fit its spec (missing {missing[:3]}, "
            f"unexpected {unexpected[:3]})"
        )
    try:
        net.load_state_dict(state)
    except RuntimeError as e:  # a shape that differs
        raise PretrainedError(
            f"{cfg_path}: weights do not fit its spec ({one_line(e)[:200]})"
        ) from None
    return net.to(device).eval(), cfg


def _read_weights(path: Path, cfg_path: Path, cfg: Mapping[str, Any]) -> dict[str, Tensor]:
    from safetensors import SafetensorError
    from safetensors.torch import load

    if not path.is_file():
        raise PretrainedError(f"{path}: no such file (named by {cfg_path})")
    blob = path.read_bytes()
    if hashlib.sha256(blob).hexdigest() != cfg.get("weights_sha256"):
        raise PretrainedError(
            f"{path}: sha256 differs from {cfg_path} (a partial copy, or the "
            "weights of another training)"
        )
    try:
        return load(blob)
    except (SafetensorError, ValueError) as e:
        raise PretrainedError(f"{path}: not a readable safetensors file ({one_line(e)})") from None


def _key_diff(expected: Mapping[str, Any], found: Mapping[str, Any]) -> tuple[list, list]:
    return sorted(set(expected) - set(found)), sorted(set(found) - set(expected))


def load_levels(
    path: str | Path, device: str | torch.device = "cpu"
) -> tuple[HACTModule, HACTModule | None, dict[str, Any]]:
    """The networks of a policy directory (the high level None for a flat model), checked to
    be a pair, and its `policy.json` record ({} without one)."""
    directory = policy_directory(path)
    if not directory.is_dir():
        raise PretrainedError(f"{directory}: no such policy directory")
    if not config_path(directory, "low").is_file():
        raise PretrainedError(
            f"{directory}: not a policy directory (no {config_path(directory, 'low').name})"
        )
    saved = _saved_policy(directory)
    low, _ = load_level(directory, "low", device)
    high = None
    if MODELS[low.name].high is not None:
        _refuse_old_format(directory, "high")
        if not config_path(directory, "high").is_file():
            raise PretrainedError(
                f"{directory}: model {low.name!r} needs its high level "
                f"({config_path(directory, 'high').name}): run train_to"
            )
        high, high_cfg = load_level(directory, "high", device)
        check_pair(directory, high_cfg)
    return low, high, saved


def _saved_policy(directory: Path) -> dict[str, Any]:
    path = directory / POLICY_FILE
    return read_config(path, "hactvq-policy") if path.is_file() else {}


def check_pair(directory: str | Path, high: Mapping[str, Any]) -> None:
    """The high level (its config `high`) was trained on the codes of `directory`'s low level,
    when it says whose (a training's does; `save_pretrained`'s records no link)."""
    link = high.get("low_model_sha256")
    if link and link != model_sha256(directory, "low"):
        raise PretrainedError(
            f"{config_path(directory, 'high')}: trained on the codes of another "
            f"low level than {config_path(directory, 'low')}: rerun "
            "encode_codes and train_to"
        )


# A policy.json written before `evaluate.selection` (format 1 without it) chose its pair by
# `min_pair_prob` alone: the floor rule, the other rules' settings unused.
_BEFORE_SELECTION = {"selection": "floor", "relative_floor": 0.0, "risk_weight": 0.0}


def saved_evaluate(saved: Mapping[str, Any]) -> dict[str, Any]:
    """The `evaluate` settings of a policy.json record, read in today's fields."""
    ev = dict(saved["evaluate"])
    return ev if "selection" in ev else {**ev, **_BEFORE_SELECTION}


def inference_settings(
    directory: Path, saved: Mapping[str, Any], params: str | Path
) -> EvaluateConfig:
    """The `evaluate` settings of a policy directory: its `policy.json` record's (`saved`),
    else those of the params file `params`."""
    if "evaluate" in saved:
        try:
            return EvaluateConfig.model_validate(saved_evaluate(saved))
        except ValueError as e:
            raise PretrainedError(f"{directory / POLICY_FILE}: evaluate: {one_line(e)}") from None
    try:
        return load_params(params).evaluate
    except ConfigError as e:
        raise PretrainedError(
            f"{directory}: has no {POLICY_FILE}, and the inference settings "
            f"of params could not be read: {e}"
        ) from None
