"""evaluate: seeded rollouts of a trained variant, after checking both levels' model files."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

from hactvq.config import EvaluateConfig, Params
from hactvq.data.store import EpisodeStore
from hactvq.evaluation.metrics import runtime_summary, summarize
from hactvq.evaluation.rollout import evaluate_policy
from hactvq.experiment.common import fingerprint, load_low_level, stage_settings
from hactvq.io import file_sha256
from hactvq.models.policy import build_model_from_spec, build_policy
from hactvq.paths import Paths
from hactvq.registry import MODELS, VARIANTS
from hactvq.training.checkpoint import CheckpointError, load_model


def load_eval_policy(
    variant: str, low_ckpt: str, high_ckpt: str | None, ev: EvaluateConfig
) -> Any:
    """Rebuild a trained policy from its model files (picklable through functools.partial)."""

    def load(path: str) -> Any:
        ckpt = load_model(path)
        net = build_model_from_spec(ckpt["spec"])
        net.load_state_dict(ckpt["model"])
        return net.eval()

    has_high = MODELS[VARIANTS[variant].model].high is not None
    if has_high and high_ckpt is None:
        raise ValueError(f"variant {variant!r} needs a high-level model")
    high = load(high_ckpt) if has_high and high_ckpt else None
    return build_policy(variant, load(low_ckpt), high, ev).eval()


def check_eval_models(p: Params, paths: Paths, hierarchical: bool) -> dict[str, Any]:
    """The low-level model file, after checking that both levels are finished, trained with
    these params, and that the high level was trained on this low level's codes."""

    low = load_low_level(p, paths)
    if hierarchical:
        settings = stage_settings(p, "train_to", paths)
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

    model, variant = str(paths.model), str(paths.variant)
    if variant not in VARIANTS or VARIANTS[variant].model != model:
        raise ValueError(f"variant {variant!r} is not an evaluation of model {model!r}")
    store = EpisodeStore.open(paths.demos, load_images=False)
    ev = p.evaluate
    longest = int(store.episode_lengths.max())
    if ev.max_steps < longest:
        raise ValueError(
            f"evaluate.max_steps={ev.max_steps} is shorter than the slowest demonstration "
            f"({longest} steps in {paths.demos})"
        )
    if "settle_steps" not in store.attrs:
        raise ValueError(
            f"{paths.demos} predates sim.settle_steps (its demos start unsettled): rerun "
            "generate_demos"
        )
    hierarchical = MODELS[model].high is not None
    spec = check_eval_models(p, paths, hierarchical)["spec"]  # rollouts observe what it saw
    factory = functools.partial(
        load_eval_policy, variant, str(paths.gcact_ckpt),
        str(paths.high_ckpt) if hierarchical else None, ev,
    )  # fmt: skip
    rollout = functools.partial(
        evaluate_policy, factory, store.attrs["task"], max_steps=ev.max_steps,
        obs_type=spec["obs"]["obs_type"], cameras=spec["obs"]["cameras"],
        image_hw=tuple(spec["obs"]["image_hw"]) if spec["obs"]["image_hw"] else None,
        render=store.attrs["render"], n_workers=ev.n_workers, video_camera=ev.video_camera,
        post_success_steps=ev.post_success_steps, success_hold=ev.success_hold,
        settle_steps=int(store.attrs["settle_steps"]), video_dir=video_dir,
        fps=float(store.attrs["fps"]),
    )  # fmt: skip
    results = rollout(list(range(ev.seed, ev.seed + ev.episodes)), n_videos=p.tracking.n_videos)
    videos = [Path(r.video) for r in results if r.video]
    # Replays only make videos, and videos only go to MLflow: none without tracking.
    n_replays = p.tracking.n_failure_videos if p.tracking.enabled else 0
    failed = [r.seed for r in results if not r.success][:n_replays]
    if failed:  # a rollout is a function of its seed: the replay fails the same way
        replays = rollout(failed, n_videos=len(failed))
        videos += [Path(r.video) for r in replays if r.video]
    summary = summarize(
        results, store.attrs["task"], store.attrs["dist"], variant,
        demo_lengths=store.meta["success_step"], horizon=ev.max_steps,
        fps=float(store.attrs["fps"]),
    )  # fmt: skip
    return summary, runtime_summary(results), videos
