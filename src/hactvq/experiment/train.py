"""train_gcact and train_to: build the model, split and normalize the data, run the loop."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import numpy as np

from hactvq.config import Params, TrainConfig
from hactvq.data.dataset import ChunkDataset, ObsType, split_episodes
from hactvq.data.stats import compute_stats
from hactvq.data.store import EpisodeStore
from hactvq.experiment.common import (
    LogFn,
    fingerprint,
    high_reads_image_features,
    obs_spec,
    save_model,
    stage_settings,
)
from hactvq.models.base import HACTModule, Level
from hactvq.models.policy import build_model
from hactvq.paths import Paths
from hactvq.registry import HIERARCHICAL_MODELS
from hactvq.training.device import seed_everything
from hactvq.training.loop import TrainRun, train


def datasets(
    p: Params,
    store: EpisodeStore,
    cfg: TrainConfig,
    seed: int,
    label_keys: tuple[str, ...] = (),
    obs_type: ObsType | None = None,
) -> tuple[ChunkDataset, ChunkDataset | None, np.ndarray]:
    """Train/val split by episode, seeded by the train seed. Returns (train, val, train_eps).
    `obs_type`: what the samples observe, `sim.obs_type` unless given ("image_features")."""
    train_eps, val_eps = split_episodes(store.n_episodes, cfg.val_fraction, seed)
    seen = p.sim.obs_type if obs_type is None else obs_type

    def make(episodes: np.ndarray) -> ChunkDataset:
        return ChunkDataset(
            store.data,
            store.episode_ends,
            episodes,
            p.policy.chunk_size,
            p.policy.subgoal_offset,
            seen,
            p.sim.cameras,
            label_keys,
            cfg.sampling,
        )

    val = make(val_eps) if len(val_eps) else None
    return make(train_eps), val, train_eps


def _check_obs_type(p: Params, store: EpisodeStore) -> None:
    if p.sim.obs_type == "image":
        missing = [c for c in p.sim.cameras if f"images/{c}" not in store.data]
        if missing:
            raise ValueError(
                f"sim.obs_type=image but {store.path} has no images for cameras {missing}: "
                f"regenerate the demos (generate_demos) with these cameras"
            )


def _train(
    p: Params,
    model: HACTModule,
    store: EpisodeStore,
    run: TrainRun,
    log_fn: LogFn,
    label_keys: tuple[str, ...] = (),
    obs_type: ObsType | None = None,
) -> dict[str, Any]:
    """Train `model` on `store` as the level's `run` says (its train section, seed, files,
    fingerprint and the params it read under extra_ckpt's "settings"); `label_keys` and
    `obs_type` as `datasets`. What every stage shares is filled in here: params' device and
    threads, the normalizer stats of the train split, and the safetensors + JSON writer
    (`save_model`) beside `run.model_path`, the finished model's config."""
    train_ds, val_ds, train_eps = datasets(p, store, run.cfg, run.seed, label_keys, obs_type)
    stats = compute_stats(
        store.data, store.episode_ends, train_eps, keys=tuple(model.normalizer.dims)
    )
    model.set_normalizer_stats(stats)
    stage_run = dataclasses.replace(
        run,
        device=p.experiment.device,
        threads=p.experiment.torch_threads,
        extra_ckpt={"normalizer": stats, **run.extra_ckpt},
        # written before the checkpoint goes
        save_model=functools.partial(save_model, run.model_path.parent),
    )
    result = train(model, train_ds, val_ds, stage_run, log_fn)
    last = {k: v for _, m in result.history for k, v in m.items()}  # latest of each key
    codebooks = {
        name.removesuffix("_vq"): module.usage_histogram().tolist()
        for name, module in model.named_modules()
        if hasattr(module, "usage_histogram")
    }
    return {
        "steps": result.step,
        "train_loss": result.train_loss,
        "val_loss": result.val_loss,
        "train_episodes": len(train_eps),
        "kept_step": result.kept.get("step"),  # train.keep: the step of the weights kept
        "kept_val_loss": result.kept.get("val_loss"),
        **{k.replace("/", "_"): v for k, v in last.items() if k.startswith(("train/", "val/"))},
        "codebook_usage": codebooks,  # training counts per code, for the report
        "curves": learning_curves(result.history),  # DVC plots
        "scene": scene_of(store.attrs),  # what a downloaded policy is rolled out in
        "runtime": {
            "steps_per_s": round(result.steps_per_s, 3),
            "resumed_from": result.start_step,
            "train_wall_s": round(result.wall_s, 2),
        },
    }


def scene_of(attrs: dict[str, Any]) -> dict[str, Any]:
    """The rollout scene of a demo store's attrs (render settings, settle steps, control rate):
    what `evaluate` rolls out in, and what a policy directory carries in its policy.json."""
    return {k: attrs[k] for k in ("render", "settle_steps", "fps") if k in attrs}


def learning_curves(
    history: list[tuple[int, dict[str, float]]],
) -> dict[str, list[dict[str, float]]]:
    """The learning curves of a run, each row with the same keys (DVC plots drop a file whose
    rows differ):

    * ``train``: one row per logged training step, the training loss and, for a VQ model, each
      codebook's usage and revivals so far (late revivals are codes the decoder had little time
      to learn);
    * ``val``: one row per validation pass, at the step it ran.

    The validation loss is not carried over to the training rows in between: plotted there, a
    pass's value held until the next pass drew a staircase that lagged the true curve by up to a
    validation period.
    """
    train: list[dict[str, float]] = []
    val: list[dict[str, float]] = []
    for step, m in history:
        if "val/loss" in m:
            val.append({"step": step, "val_loss": m["val/loss"]})
        if "train/loss" in m:
            codebooks = {
                k.removeprefix("train/").replace("/", "_"): v
                for k, v in m.items()
                if k.startswith("train/") and k.endswith(("/usage_frac", "/revived"))
            }
            train.append({"step": step, "train_loss": m["train/loss"], **codebooks})
    shared = set.intersection(*(set(r) for r in train)) if train else set()
    return {"train": [{k: v for k, v in r.items() if k in shared} for r in train], "val": val}


def _init_model(
    p: Params, model: str, level: Level, store: EpisodeStore, cfg: TrainConfig, seed: int
) -> HACTModule:
    """The seeded initial network (the initial weights are part of the result), its image
    backbone from `cfg.backbone_weights` if given."""
    seed_everything(seed)
    net = build_model(p, model, level, obs_spec(p, store))
    if cfg.backbone_weights is not None:
        net.obs_encoder.load_backbone_weights(cfg.backbone_weights)
    return net


def train_low_level(p: Params, paths: Paths, log_fn: LogFn) -> dict[str, Any]:
    """train_gcact: GC-ACT (hact, hact_vq) or a flat baseline (act, act_vq)."""

    model = str(paths.model)
    store = EpisodeStore.open(paths.labeled, required=("qpos", "action", "env_state"))
    _check_obs_type(p, store)
    settings = stage_settings(p, "train_gcact", paths)
    seed = paths.seed
    cfg = p.train_gcact.for_task(paths.task)  # the task's budget
    net = _init_model(p, model, "low", store, cfg, seed)
    run = TrainRun(
        cfg,
        seed,
        paths.gcact_resume,
        paths.gcact_config,
        fingerprint=fingerprint(settings, [store]),
        extra_ckpt={"settings": settings},
    )
    return _train(p, net, store, run, log_fn)


def train_high_level(p: Params, paths: Paths, log_fn: LogFn) -> dict[str, Any]:
    """train_to: the TO-Transformer (hact_vq) or the regressor (hact) on frozen codes."""

    model = str(paths.model)
    if model not in HIERARCHICAL_MODELS:
        raise ValueError(f"model {model!r} has no high level (see {HIERARCHICAL_MODELS})")
    # With shared image features the high level never sees an image: none is loaded.
    shared = high_reads_image_features(p, model)
    store = EpisodeStore.open(
        paths.labeled, required=("qpos", "action", "env_state", "time_bin"), load_images=not shared
    )
    keys = ("h_index", "z_index") if model == "hact_vq" else ("h_embed", "z_embed")
    features = ("image_features",) if shared else ()
    code_store = EpisodeStore.open(paths.codes, required=(*keys, *features), required_meta=())
    if not np.array_equal(code_store.episode_ends, store.episode_ends):
        raise ValueError(f"{paths.codes}: episodes differ from {paths.labeled}; rerun encode_codes")
    merged = store.with_data({k: code_store.data[k] for k in (*keys, *features)})
    label_keys = (*keys, "time_bin") if model == "hact_vq" else keys
    settings = stage_settings(p, "train_to", paths)
    seed = paths.seed
    net = _init_model(p, model, "high", store, p.train_to, seed)
    # The low-level model whose codes these are: evaluate refuses to pair it with another.
    link = {"low_model_sha256": code_store.attrs["low_model_sha256"]}
    run = TrainRun(
        p.train_to,
        seed,
        paths.high_resume,
        paths.high_config,
        fingerprint=fingerprint(settings, [store, code_store]),
        extra_ckpt={"settings": settings, **link},
    )
    obs_type: ObsType | None = "image_features" if shared else None
    return _train(p, net, merged, run, log_fn, label_keys, obs_type)
