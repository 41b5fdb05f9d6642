"""The glue between validated params and the library: what each model stage does.

Stages stay thin: they name their matrix cell and call one function here. This module is the
only one that knows both `config.Params` and the models/data/training/evaluation APIs, so the
library below it takes plain arguments and never reads params itself.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hactvq.config import HIERARCHICAL_MODELS, Params, TrainConfig
from hactvq.data.dataset import ChunkDataset, split_episodes
from hactvq.data.stats import compute_stats
from hactvq.data.store import EpisodeStore
from hactvq.io import file_sha256
from hactvq.paths import Paths

ACTION_DIM = 14  # 6 joints + gripper, per arm
LogFn = Callable[[dict[str, float], int], None]

# The params each training stage reads, as dvc.yaml declares them ({model}: the matrix model;
# tests/test_dvc_pipeline.py keeps the two in step). A model file records their values and
# hash, so that no stage uses a model trained with other params.
_SHARED_READS = (
    "experiment.seed", "experiment.device", "experiment.torch_threads", "sim.obs_type",
    "sim.cameras", "sim.image_height", "sim.image_width", "policy", "models.{model}",
)  # fmt: skip
STAGE_READS = {
    "train_gcact": (*_SHARED_READS, "train_gcact"),
    "train_to": (*_SHARED_READS, "high", "label_time", "train_to"),
}


# ------------------------------------------------------------------------- provenance


def stage_settings(p: Params, stage: str, model: str) -> dict[str, Any]:
    """{"train_gcact": {...}, "experiment.seed": 0, ...}: the params `stage` reads."""
    dumped = p.model_dump(mode="json")
    out: dict[str, Any] = {}
    for dotted in STAGE_READS[stage]:
        key = dotted.format(model=model)
        node: Any = dumped
        for part in key.split("."):
            node = node[part]
        out[key] = node
    return out


def fingerprint(settings: dict[str, Any], data: Sequence[EpisodeStore] = ()) -> dict[str, str]:
    """{"params": sha256 of the settings, "data": sha256 of the input stores' manifests}."""
    out = {"params": _sha256_text(json.dumps(settings, sort_keys=True))}
    if data:
        digests = [d.digest for d in data]
        if any(d is None for d in digests):
            raise ValueError("fingerprint needs stores read from disk (with a manifest)")
        out["data"] = _sha256_text("+".join(str(d) for d in digests))
    return out


def _sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


# ------------------------------------------------------------------------- model parameters


def obs_params(p: Params, store: EpisodeStore) -> dict[str, Any]:
    """The observation layout of a dataset, in the models' parameter names."""
    image = p.sim.obs_type == "image"
    return {
        "obs_type": p.sim.obs_type,
        "state_dim": int(store.data["qpos"].shape[1]),
        "env_state_dim": int(store.data["env_state"].shape[1]),
        "cameras": list(p.sim.cameras) if image else [],
        "image_hw": [p.sim.image_height, p.sim.image_width] if image else None,
        "backbone_widths": list(p.policy.backbone_widths),
        "backbone_norm": p.policy.backbone_norm,
        "backbone_weights": p.policy.backbone_weights,
    }


def low_params(p: Params, model: str, store: EpisodeStore) -> dict[str, Any]:
    """Every keyword of `build_model(model, ...)` for a low-level model / flat baseline."""
    pol = p.policy
    shared = {
        **obs_params(p, store),
        "action_dim": ACTION_DIM,
        "d_model": pol.d_model,
        "n_heads": pol.n_heads,
        "dim_feedforward": pol.dim_feedforward,
        "n_encoder_layers": pol.n_encoder_layers,
        "n_decoder_layers": pol.n_decoder_layers,
        "dropout": pol.dropout,
        "n_latent_encoder_layers": pol.n_latent_encoder_layers,
        "chunk_size": pol.chunk_size,
    }
    return {**shared, **getattr(p.models, model).model_dump()}


def high_kind(model: str) -> str:
    return {"hact_vq": "to", "hact": "hact_high"}[model]


def high_params(p: Params, model: str, store: EpisodeStore) -> dict[str, Any]:
    """Every keyword of the high level of a hierarchical model (TO-Transformer or regressor)."""
    h = p.high
    shared = {
        **obs_params(p, store),
        "d_model": h.d_model,
        "n_heads": h.n_heads,
        "dim_feedforward": h.dim_feedforward,
        "n_encoder_layers": h.n_encoder_layers,
        "dropout": h.dropout,
    }
    if model == "hact":
        m = p.models.hact
        return {**shared, "subgoal_code_dim": m.subgoal_code_dim,
                "style_code_dim": m.style_code_dim}
    m = p.models.hact_vq
    return {
        **shared,
        "n_decoder_layers": h.n_decoder_layers,
        "n_subgoal_codes": m.n_subgoal_codes,
        "n_style_codes": m.n_style_codes,
        "n_time_bins": p.label_time.n_bins,
        "bin_size": p.label_time.bin_size,
        "style_ce_weight": h.style_ce_weight,
        "time_weight": h.time_weight,
        "n_samples": p.evaluate.n_samples,
    }


# ------------------------------------------------------------------------- data


def datasets(
    p: Params, store: EpisodeStore, cfg: TrainConfig, label_keys: tuple[str, ...] = ()
) -> tuple[ChunkDataset, ChunkDataset | None, np.ndarray]:
    """Train/val split by episode, seeded by experiment.seed. Returns (train, val, train_eps)."""
    train_eps, val_eps = split_episodes(store.n_episodes, cfg.val_fraction, p.experiment.seed)

    def make(episodes: np.ndarray) -> ChunkDataset:
        return ChunkDataset(
            store.data, store.episode_ends, episodes, p.policy.chunk_size,
            p.policy.subgoal_offset, p.sim.obs_type, p.sim.cameras, label_keys, cfg.sampling,
        )  # fmt: skip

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
    model: Any,
    store: EpisodeStore,
    cfg: TrainConfig,
    paths: tuple[Path, Path],
    identity: dict[str, str],
    log_fn: LogFn,
    label_keys: tuple[str, ...] = (),
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Train `model` on `store`; `paths` = (resumable checkpoint, finished model)."""
    from hactvq.training.loop import train

    train_ds, val_ds, train_eps = datasets(p, store, cfg, label_keys)
    stats = compute_stats(store.data, store.episode_ends, train_eps,
                          keys=tuple(model.normalizer.dims))
    model.set_normalizer_stats(stats)
    settings = extra.pop("settings") if extra else None
    result = train(
        model, train_ds, val_ds, steps=cfg.steps, batch_size=cfg.batch_size, lr=cfg.lr,
        weight_decay=cfg.weight_decay, seed=p.experiment.seed, ckpt_path=paths[0],
        model_path=paths[1], fingerprint=identity, grad_clip=cfg.grad_clip,
        backbone_lr=cfg.backbone_lr, log_every=cfg.log_every, val_every=cfg.val_every,
        val_batches=cfg.val_batches, ckpt_every=cfg.ckpt_every, device=p.experiment.device,
        threads=p.experiment.torch_threads, compile=cfg.compile, log_fn=log_fn,
        extra_ckpt={"settings": settings, "normalizer": stats, **(extra or {})},
    )  # fmt: skip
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
        **{k.replace("/", "_"): v for k, v in last.items() if k.startswith(("train/", "val/"))},
        "codebook_usage": codebooks,  # training counts per code, for the report
        "curve": learning_curve(result.history),
        "runtime": {"steps_per_s": round(result.steps_per_s, 3),
                    "resumed_from": result.start_step, "train_wall_s": round(result.wall_s, 2)},
    }


def learning_curve(history: list[tuple[int, dict[str, float]]]) -> list[dict[str, float]]:
    """One row per logged step: the training loss and the latest validation loss so far."""
    rows, val = [], None
    for step, m in history:
        val = m.get("val/loss", val)
        if "train/loss" in m:
            rows.append({"step": step, "train_loss": m["train/loss"],
                         **({"val_loss": val} if val is not None else {})})
    return rows


# ------------------------------------------------------------------------- stages


def train_low_level(p: Params, paths: Paths, log_fn: LogFn) -> dict[str, Any]:
    """train_gcact: GC-ACT (hact, hact_vq) or a flat baseline (act, act_vq)."""
    from hactvq.models.policy import build_model
    from hactvq.training.device import seed_everything

    model = str(paths.model)
    store = EpisodeStore.open(paths.labeled, required=("qpos", "action", "env_state"))
    _check_obs_type(p, store)
    settings = stage_settings(p, "train_gcact", model)
    seed_everything(p.experiment.seed)  # the initial weights are part of the result
    net = build_model(model, **low_params(p, model, store))
    return _train(p, net, store, p.train_gcact, (paths.gcact_resume, paths.gcact_ckpt),
                  fingerprint(settings, [store]), log_fn, extra={"settings": settings})


def load_low_level(p: Params, paths: Paths, store: EpisodeStore | None = None) -> dict[str, Any]:
    """The finished low-level model file, refused (one line) if trained with other params or,
    given its training `store`, on other data."""
    from hactvq.training.checkpoint import load_model

    settings = stage_settings(p, "train_gcact", str(paths.model))
    return load_model(paths.gcact_ckpt, fingerprint(settings, [store] if store else []),
                      settings)  # fmt: skip


def encode_codes(p: Params, paths: Paths) -> EpisodeStore:
    """encode_codes: the frozen encoders' codes of every frame, as a new episode store."""
    from hactvq.models.policy import build_model, expected_spec
    from hactvq.training.checkpoint import check_spec
    from hactvq.training.passes import full_pass

    model = str(paths.model)
    store = EpisodeStore.open(paths.labeled, required=("qpos", "action", "env_state"))
    hp = low_params(p, model, store)
    ckpt = load_low_level(p, paths, store)
    check_spec(ckpt, expected_spec(model, **hp), paths.gcact_ckpt)
    net = build_model(model, **hp)
    net.load_state_dict(ckpt["model"])
    every = ChunkDataset(
        store.data, store.episode_ends, np.arange(store.n_episodes), p.policy.chunk_size,
        p.policy.subgoal_offset, p.sim.obs_type, p.sim.cameras,
    )  # fmt: skip
    codes = full_pass(net.eval().encode, every, batch_size=p.encode_codes.batch_size)
    order = np.argsort(every.frame_index)  # rows come in frame_index order; store by frame
    data = {k: np.ascontiguousarray(v[order]) for k, v in codes.items()}
    return EpisodeStore(
        data, store.episode_ends.copy(), dict(store.meta),
        {**{k: v for k, v in store.attrs.items() if k != "schema_version"}, "model": model,
         "low_model": paths.gcact_ckpt.as_posix(),
         "low_model_sha256": file_sha256(paths.gcact_ckpt)},
    )  # fmt: skip


def code_usage(codes: EpisodeStore) -> dict[str, Any]:
    """Histogram and perplexity of each codebook's indices over the training frames."""
    from hactvq.evaluation.metrics import code_perplexity

    out: dict[str, Any] = {}
    for name, key in (("subgoal", "h_index"), ("style", "z_index")):
        if key in codes.data:
            counts = np.bincount(codes.data[key])
            out[f"{name}_codes_used"] = int((counts > 0).sum())
            out[f"{name}_perplexity"] = code_perplexity(dict(enumerate(counts.tolist())))
            out[f"{name}_histogram"] = counts.tolist()
    return out


def train_high_level(p: Params, paths: Paths, log_fn: LogFn) -> dict[str, Any]:
    """train_to: the TO-Transformer (hact_vq) or the regressor (hact) on frozen codes."""
    from hactvq.models.policy import build_model
    from hactvq.training.device import seed_everything

    model = str(paths.model)
    if model not in HIERARCHICAL_MODELS:
        raise ValueError(f"model {model!r} has no high level (see {HIERARCHICAL_MODELS})")
    store = EpisodeStore.open(paths.labeled,
                              required=("qpos", "action", "env_state", "time_bin"))  # fmt: skip
    keys = ("h_index", "z_index") if model == "hact_vq" else ("h_embed", "z_embed")
    code_store = EpisodeStore.open(paths.codes, required=keys, required_meta=())
    if not np.array_equal(code_store.episode_ends, store.episode_ends):
        raise ValueError(f"{paths.codes}: episodes differ from {paths.labeled}; rerun encode_codes")
    merged = store.with_data({k: code_store.data[k] for k in keys})
    label_keys = (*keys, "time_bin") if model == "hact_vq" else keys
    settings = stage_settings(p, "train_to", model)
    seed_everything(p.experiment.seed)
    net = build_model(high_kind(model), **high_params(p, model, store))
    # The low-level model whose codes these are: evaluate refuses to pair it with another.
    link = {"low_model_sha256": code_store.attrs["low_model_sha256"]}
    return _train(p, net, merged, p.train_to, (paths.high_resume, paths.high_ckpt),
                  fingerprint(settings, [store, code_store]), log_fn, label_keys,
                  extra={"settings": settings, **link})  # fmt: skip


def load_eval_policy(
    variant: str,
    low_ckpt: str,
    high_ckpt: str | None,
    n_action_steps: int,
    temporal_ensemble_coeff: float | None,
    n_samples: int,
) -> Any:
    """Rebuild a trained policy from its model files (picklable through functools.partial)."""
    from hactvq.models.policy import VARIANTS, build_model_from_spec, build_policy
    from hactvq.training.checkpoint import load_model

    def load(path: str, **extra: Any) -> Any:
        ckpt = load_model(path)
        net = build_model_from_spec(ckpt["spec"], **extra)
        net.load_state_dict(ckpt["model"])
        return net.eval()

    low = load(low_ckpt)
    high = None
    if VARIANTS[variant].high is not None:
        if high_ckpt is None:
            raise ValueError(f"variant {variant!r} needs a high-level model")
        extra = {"n_samples": n_samples} if VARIANTS[variant].high == "to" else {}
        high = load(high_ckpt, **extra)
    return build_policy(variant, low, high, n_action_steps, temporal_ensemble_coeff).eval()


def check_eval_models(p: Params, paths: Paths, hierarchical: bool) -> dict[str, Any]:
    """The low-level model file, after checking that both levels are finished, trained with
    these params, and that the high level was trained on this low level's codes."""
    from hactvq.training.checkpoint import CheckpointError, load_model

    low = load_low_level(p, paths)
    if hierarchical:
        settings = stage_settings(p, "train_to", str(paths.model))
        high = load_model(paths.high_ckpt, fingerprint(settings), settings)
        if high.get("low_model_sha256") != file_sha256(paths.gcact_ckpt):
            raise CheckpointError(
                f"{paths.high_ckpt}: trained on the codes of another {paths.gcact_ckpt}: "
                "rerun encode_codes and train_to"
            )
    return low


def evaluate(
    p: Params, paths: Paths, video_dir: Path
) -> tuple[dict[str, Any], dict[str, Any], list[Path]]:
    """evaluate: seeded rollouts of one variant.

    Returns the eval metrics (a function of the models, params and seeds alone), the runtime
    figures (latency, wall time) and the videos written to `video_dir`.
    """
    from hactvq.evaluation.metrics import runtime_summary, summarize
    from hactvq.evaluation.rollout import evaluate_policy
    from hactvq.models.policy import VARIANTS

    model, variant = str(paths.model), str(paths.variant)
    if variant not in VARIANTS or VARIANTS[variant].low != model:
        raise ValueError(f"variant {variant!r} is not an evaluation of model {model!r}")
    store = EpisodeStore.open(paths.demos, load_images=False)
    ev = p.evaluate
    longest = int(store.episode_lengths.max())
    if ev.max_steps < longest:
        raise ValueError(
            f"evaluate.max_steps={ev.max_steps} is shorter than the slowest demonstration "
            f"({longest} steps in {paths.demos})"
        )
    hierarchical = VARIANTS[variant].high is not None
    spec = check_eval_models(p, paths, hierarchical)["spec"]  # rollouts observe what it saw
    factory = functools.partial(
        load_eval_policy, variant, str(paths.gcact_ckpt),
        str(paths.high_ckpt) if hierarchical else None,
        ev.n_action_steps, ev.temporal_ensemble_coeff, ev.n_samples,
    )  # fmt: skip
    image_hw = spec["obs"]["image_hw"]
    results = evaluate_policy(
        factory, store.attrs["task"], list(range(ev.seed, ev.seed + ev.episodes)), ev.max_steps,
        spec["obs"]["obs_type"], spec["obs"]["cameras"], tuple(image_hw) if image_hw else None,
        store.attrs["render"], n_workers=ev.n_workers, n_videos=p.tracking.n_videos,
        video_camera=ev.video_camera, post_success_steps=ev.post_success_steps,
        video_dir=video_dir, fps=float(store.attrs["fps"]),
    )  # fmt: skip
    summary = summarize(
        results, store.attrs["task"], store.attrs["dist"], variant,
        demo_lengths=store.meta["success_step"], fps=float(store.attrs["fps"]),
    )  # fmt: skip
    videos = [Path(r.video) for r in results if r.video]
    return summary, runtime_summary(results), videos
