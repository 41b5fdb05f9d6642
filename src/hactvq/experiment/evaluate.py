"""evaluate: seeded rollouts of a trained variant, after checking both levels' models.

The policy is built by `hactvq.load_policy` from the model directory, as a user builds it, and
rolled out by `rollouts`, which `hactvq eval --policy` and `hactvq.rollout` share.
"""

from __future__ import annotations

import functools
import os
import sys
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf
from pydantic import ValidationError

from hactvq.config import (
    ConfigError,
    EvaluateConfig,
    ObsSpec,
    Params,
    format_validation_error,
    load_params,
)
from hactvq.data.store import EpisodeStore
from hactvq.evaluation.rollout import Policy, RolloutSpec, evaluate_policy
from hactvq.experiment.common import load_trained
from hactvq.models.policy import ChunkPolicy, load_policy, variant_settings
from hactvq.models.pretrained import (
    POLICY_FILE,
    check_pair,
    policy_directory,
    read_config,
    saved_evaluate,
)
from hactvq.paths import Paths
from hactvq.registry import MODELS, VARIANTS
from hactvq.reporting.episode import EpisodeResult
from hactvq.reporting.metrics import runtime_summary, summarize


def rollouts(
    factory: Callable[[], Policy],
    task: str,
    seeds: Sequence[int],
    ev: EvaluateConfig,
    obs: ObsSpec,
    scene: Mapping[str, Any],
    n_videos: int = 0,
    video_dir: Path | None = None,
) -> list[EpisodeResult]:
    """Seeded rollouts of `factory()`'s policy on `task` under the `evaluate.*` settings `ev`,
    observing what `obs` says. `scene`: `render`, `settle_steps`, `fps` (a demo store's attrs,
    or params' `sim` section for a task without demos)."""
    spec = RolloutSpec.from_params(task, ev, obs, scene, video_dir)
    return evaluate_policy(factory, spec, list(seeds), n_videos)


def sim_scene(p: Params) -> dict[str, Any]:
    """The rollout scene of params (`sim.render`, `sim.settle_steps`) at the simulator's rate."""
    from hactvq.envs.sim import CONTROL_DT

    return {
        "render": p.sim.render.model_dump(),
        "settle_steps": p.sim.settle_steps,
        "fps": round(1.0 / CONTROL_DT, 6),
    }


def keep_video(result: EpisodeResult, out: Path) -> Path:
    """Move a rollout's video from its temporary folder to `out` (one rename)."""
    if result.video is None:
        raise ValueError(f"seed {result.seed}: no video was recorded")
    out.parent.mkdir(parents=True, exist_ok=True)
    os.replace(result.video, out)
    result.video = str(out)
    return out


def rollout(
    policy: ChunkPolicy,
    task: str,
    seed: int,
    video: str | Path | None = None,
    params: str | Path | None = None,
) -> EpisodeResult:
    """One seeded episode of a loaded policy on `task`, rolled out as the pipeline does: its
    own inference settings (`policy.config.evaluate`: horizon, strict hold, video camera),
    the scene of `params` (`sim.render`, `sim.settle_steps`); `params` None: the policy's own
    scene (its policy.json's), else ./params.yaml's. `video`: an mp4 to write."""
    ev = policy.config.evaluate.model_copy(update={"vector_env": "sync"})  # one episode
    own = policy.config.scene if params is None else None
    scene = own or sim_scene(load_params(params or "params.yaml"))
    obs = policy.config.obs
    if video is None:
        [result] = rollouts(lambda: policy, task, [seed], ev, obs, scene)
        return result
    out = Path(video)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:  # the same disk: one rename
        [result] = rollouts(lambda: policy, task, [seed], ev, obs, scene, 1, Path(tmp))
        keep_video(result, out)
    return result


def pretrained_settings(
    directory: Path, overrides: Sequence[str]
) -> tuple[EvaluateConfig, dict[str, Any]]:
    """The inference settings and scene a policy directory carries (its policy.json), with
    `evaluate.k=v` overrides: what `hactvq eval --policy` runs without a params file."""
    directory = policy_directory(directory)  # an old `.pt` model: one line, to retrain
    saved = (
        read_config(directory / POLICY_FILE, "hactvq-policy")
        if (directory / POLICY_FILE).is_file()
        else {}
    )
    if "evaluate" not in saved or "scene" not in saved:
        raise ValueError(
            f"{directory}: no {POLICY_FILE} with inference settings and scene "
            "(a download_model folder has one), and no ./params.yaml: give --params"
        )
    stray = [o for o in overrides if not o.startswith("evaluate.")]
    if stray:
        raise ValueError(f"{stray}: without a params file only evaluate.* settings may change")
    merged = OmegaConf.merge({"evaluate": saved_evaluate(saved)}, OmegaConf.from_dotlist(overrides))
    raw = OmegaConf.to_container(merged)["evaluate"]  # type: ignore[index]
    try:
        ev = EvaluateConfig.model_validate(raw)
    except ValidationError as e:
        raise ConfigError(
            f"{directory / POLICY_FILE}: evaluate.{format_validation_error(e)}"
        ) from None
    return ev, dict(saved["scene"])


def evaluate_pretrained(
    directory: Path,
    task: str,
    ev: EvaluateConfig,
    scene: Mapping[str, Any],
    variant: str | None = None,
    video: Path | None = None,
    first_seed: int | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """`hactvq eval --policy`: the pipeline's seeded rollouts (`ev`: episodes, horizon,
    inference settings) of a policy directory on any task, in `scene` (`sim_scene` of params,
    or the directory's own: `pretrained_settings`); the eval JSON's figures (no demos: `demo_*`
    are None) and the runtime ones. `video`: the first seed's episode as an mp4 there.
    `first_seed`: of the rollouts (None: `evaluate.seed`, the report seeds). Bad input is one
    ValueError line."""
    from hactvq.envs.tasks import make_task, task_names

    if task not in task_names():
        raise ValueError(f"unknown task {task!r}; choose one of {', '.join(task_names())}")
    policy = load_policy(directory, variant, ev)  # refuses a bad directory in one line
    cfg, need = policy.config, make_task(task).env_state_dim
    if cfg.obs.env_state_dim != need:
        raise ValueError(
            f"{directory}: observes {cfg.obs.env_state_dim} object coordinates, "
            f"task {task!r} has {need}: a policy of another task's objects"
        )
    factory = functools.partial(load_policy, str(directory), cfg.variant, ev)
    seeds = rollout_seeds(ev, first_seed)
    with tempfile.TemporaryDirectory(dir=_made(video.parent) if video else None) as tmp:
        results = rollouts(
            factory, task, seeds, ev, cfg.obs, scene, int(video is not None), Path(tmp)
        )
        if video is not None:
            keep_video(results[0], video)
    summary = summarize(
        results, task, None, cfg.variant, demo_lengths=None, horizon=ev.max_steps, fps=scene["fps"]
    )
    return summary | {"evaluate": recorded_settings(cfg.evaluate)}, runtime_summary(results)


def _made(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def replay_failures(
    rollout: Callable[..., list[EpisodeResult]], seeds: list[int], video_dir: Path
) -> list[Path]:
    """Replay failed `seeds` for their videos, `seed<s>_failure.mp4` in `video_dir`: never the
    name of a first rollout's video (`seed<s>.mp4`), which the replay would overwrite."""
    print(
        f"replaying {len(seeds)} failed rollouts for their videos (seeds "
        f"{', '.join(map(str, seeds))})",
        file=sys.stderr,
        flush=True,
    )
    with tempfile.TemporaryDirectory(dir=_made(video_dir)) as tmp:
        replays = rollout(seeds, n_videos=len(seeds), video_dir=Path(tmp))
        return [keep_video(r, video_dir / f"seed{r.seed}_failure.mp4") for r in replays]


def check_eval_models(p: Params, paths: Paths, hierarchical: bool) -> dict[str, Any]:
    """The low level's JSON config, after checking that both levels are finished, trained with
    these params, and that the high level was trained on this low level's codes."""
    _, low = load_trained(p, paths, "low")
    if hierarchical:
        _, high = load_trained(p, paths, "high")
        check_pair(paths.model_dir, high)
    return low


def rollout_seeds(ev: EvaluateConfig, first_seed: int | None = None) -> range:
    """The rollout seeds of an evaluation: `evaluate.episodes` of them from `first_seed`, by
    default `evaluate.seed` (the report seeds, which the pipeline's stages roll out)."""
    first = ev.seed if first_seed is None else first_seed
    return range(first, first + ev.episodes)


def evaluate(
    p: Params, paths: Paths, video_dir: Path, first_seed: int | None = None
) -> tuple[dict[str, Any], dict[str, Any], list[Path]]:
    """evaluate: seeded rollouts of one variant, on `rollout_seeds(p.evaluate, first_seed)`.

    Returns the eval metrics (a function of the models, params and seeds alone; `evaluate`:
    the inference settings the variant ran under, `p.evaluate` or, for a paper-rule variant,
    with the paper's selection rule), the runtime figures (latency, wall time) and the videos
    written to `video_dir`.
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
    # the policy a user gets from hactvq.load_policy(models/<run>)
    factory = functools.partial(load_policy, str(paths.model_dir), variant, ev)
    rollout = functools.partial(
        rollouts,
        factory,
        store.attrs["task"],
        ev=ev,
        obs=ObsSpec.model_validate(spec["obs"]),
        scene=store.attrs,
        video_dir=video_dir,
    )
    results = rollout(list(rollout_seeds(ev, first_seed)), n_videos=p.tracking.n_videos)
    videos = [Path(r.video) for r in results if r.video]
    # Replays only make videos, and videos only go to MLflow: none without tracking.
    n_replays = p.tracking.n_failure_videos if p.tracking.enabled else 0
    failed = [r.seed for r in results if not (r.success or r.video)][:n_replays]
    if failed:  # a rollout is a function of its seed: the replay fails the same way
        videos += replay_failures(rollout, failed, video_dir)
    summary = summarize(
        results,
        store.attrs["task"],
        store.attrs["dist"],
        variant,
        demo_lengths=store.meta["success_step"],
        horizon=ev.max_steps,
        fps=float(store.attrs["fps"]),
    )
    used = recorded_settings(variant_settings(variant, ev))
    return summary | {"evaluate": used}, runtime_summary(results), videos


# How the rollouts run, not what they give: a batch of episodes rolls out what each would
# alone (evaluation/rollout.py), so the eval JSON stays the same bytes whatever these are.
_SPEED_ONLY = ("batch_size", "vector_env", "torch_threads")


def recorded_settings(ev: EvaluateConfig) -> dict[str, Any]:
    """The `evaluate` settings an eval JSON records: those its figures depend on."""
    return {k: v for k, v in ev.model_dump(mode="json").items() if k not in _SPEED_ONLY}
