"""Seeded closed-loop rollouts of a policy in the registered gymnasium env of the task.

::

    seed ─> env.reset(seed) ─> obs ─> select_action ─> env.step ─> reward ... until success
            (settled)                 (timed: latency)              + post_success_steps
                                                                    and a strict hold,
                                                                    or truncation at max_steps

The environment is ``gymnasium.make(<the task's id>, max_episode_steps=max_steps, ...)``
(envs/gym_env.py, the demos' simulator behind gymnasium's API), the one a user makes.
Each episode is a function of its seed alone: the scene comes from ``env.reset(seed=seed)``,
settled for the demos' ``settle_steps`` (the store's attrs, envs/sim.py) before the first
observation,
the global torch / numpy / random generators are seeded with the seed before ``policy.reset()``,
and torch runs on one thread (CPU float reductions depend on the thread count). Results are
therefore the same for any number of worker processes, and are returned sorted by seed.

Success is the paper's: the reward reaches the task's maximum (4) once; its step is the time
cost. A strict success holds it for ``success_hold`` consecutive steps
(:func:`~hactvq.evaluation.episode.strict_success`). The rollout runs ``post_success_steps``
after the first success and, if no hold has been seen by then, on until one is or until
``max_steps``: the strict measure is decided on every episode. With ``post_success_steps >=
success_hold - 1`` (the defaults) a success that holds from its first step stops where it
always did; only fleeting ones run longer.

Observations follow docs/contracts.md: ``qpos (1, 14)``, ``env_state (1, S)`` and, in image
mode, ``images (1, n_cam, 3, H, W)`` float32 in [0, 1], in the order of ``cameras``.

Hierarchical policies expose ``last_codes`` (models/policy.py ``HierarchicalPolicy``): the
codes of their last query, e.g. ``{"h_index": (B,) int64, "z_index": (B,) int64,
"expected_time": (B,) float}``. It is read after every ``select_action``; its integer entries
``h_index``/``z_index`` are recorded once per control step as ``codes["h"]``/``codes["z"]``
(so a code's count is the number of steps it was in force). Float entries (``hact``'s
embeddings, the predicted time) are not recorded.
"""

from __future__ import annotations

import contextlib
import itertools
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import torch

from hactvq.evaluation.episode import EpisodeResult, success_run
from hactvq.progress import progress_bar
from hactvq.training.device import seed_everything

DEFAULT_POST_SUCCESS_STEPS = 10  # 0.2 s at 50 Hz: the video shows the success settle
DEFAULT_SUCCESS_HOLD = 10  # 0.2 s at 50 Hz; every scripted expert's episode holds longer
CODE_KEYS = {"h_index": "h", "z_index": "z", "h": "h", "z": "z"}
"""``policy.last_codes`` keys recorded as discrete codes, and their names in the results."""


class Policy(Protocol):
    def select_action(self, obs: dict[str, torch.Tensor]) -> torch.Tensor | np.ndarray: ...

    def reset(self) -> None: ...


@dataclass(frozen=True)
class RolloutSpec:
    """Everything a worker needs besides the policy (picklable)."""

    task: str
    max_steps: int
    obs_type: Literal["state", "image"]
    cameras: tuple[str, ...]
    image_hw: tuple[int, int] | None
    render: dict[str, Any]
    video_camera: str | None
    settle_steps: int
    post_success_steps: int = DEFAULT_POST_SUCCESS_STEPS
    success_hold: int = DEFAULT_SUCCESS_HOLD
    video_dir: str | None = None
    fps: float = 50.0


def evaluate_policy(
    policy_factory: Callable[[], Policy],
    task: str,
    seeds: Sequence[int],
    max_steps: int,
    obs_type: Literal["state", "image"],
    cameras: Sequence[str],
    image_hw: tuple[int, int] | None,
    render: Mapping[str, Any] | None,
    n_workers: int = 1,
    n_videos: int = 0,
    video_camera: str | None = None,
    *,
    settle_steps: int,
    post_success_steps: int = DEFAULT_POST_SUCCESS_STEPS,
    success_hold: int = DEFAULT_SUCCESS_HOLD,
    video_dir: str | Path | None = None,
    fps: float = 50.0,
) -> list[EpisodeResult]:
    """Roll ``policy_factory()`` out once per seed; results sorted by seed.

    Args:
        policy_factory: builds the policy; called once per worker process, so it must be
            picklable when ``n_workers > 1`` (a module-level function or a
            ``functools.partial`` of one).
        seeds: episode seeds (distinct); the scene of seed s is ``AlohaSim.reset(seed=s)``.
        max_steps: control steps before an episode counts as failed.
        obs_type, cameras, image_hw, render: the demos' settings (their store's attrs).
            ``cameras`` are rendered into the observation in image mode only.
        n_videos: record frames of the first ``n_videos`` seeds (in sorted order).
        video_camera: camera of the videos, rendered at ``image_hw`` in either mode
            (default: the first of ``cameras``).
        settle_steps: control steps each scene settles before the first observation: the
            demos' (their store's attrs), so that rollouts start as the demos did.
        post_success_steps: steps still run after the first success (more until a hold).
        success_hold: consecutive steps at the task's max reward of a strict success
            (``strict_success``); the rollout runs on until it is seen or ``max_steps``.
        video_dir: if given, each recorded episode is written to ``<video_dir>/seed<s>.mp4``
            (``EpisodeResult.video``) instead of being returned in ``EpisodeResult.frames``.
    """
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("evaluate_policy: no seeds given")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"evaluate_policy: duplicate seeds in {seeds}")
    spec = _rollout_spec(
        task, max_steps, obs_type, cameras, image_hw, render, n_workers, n_videos, video_camera,
        post_success_steps, success_hold, settle_steps, video_dir, fps,
    )  # fmt: skip
    record = set(sorted(seeds)[:n_videos])
    jobs = [(s, s in record) for s in seeds]
    n_workers = min(n_workers, len(jobs))
    with _progress(task, len(jobs)) as advance:
        if n_workers == 1:
            with _one_torch_thread():
                runner = EpisodeRunner(spec, policy_factory)
                try:
                    results = []
                    for s, rec in jobs:
                        results.append(runner.run(s, rec))
                        advance(results[-1])
                finally:
                    runner.close()
        else:
            results = _run_pool(spec, policy_factory, jobs, n_workers, advance)
    return sorted(results, key=lambda r: r.seed)


def _rollout_spec(
    task: str, max_steps: int, obs_type: Literal["state", "image"], cameras: Sequence[str],
    image_hw: tuple[int, int] | None, render: Mapping[str, Any] | None, n_workers: int,
    n_videos: int, video_camera: str | None, post_success_steps: int, success_hold: int,
    settle_steps: int, video_dir: str | Path | None, fps: float,
) -> RolloutSpec:  # fmt: skip
    """Check `evaluate_policy`'s settings (one line naming the bad one) and bundle them."""
    if max_steps <= 0:
        raise ValueError(f"evaluate_policy: max_steps must be > 0, got {max_steps}")
    if obs_type not in ("state", "image"):
        raise ValueError(f"evaluate_policy: obs_type must be 'state' or 'image', got {obs_type!r}")
    if obs_type == "image" and not cameras:
        raise ValueError("evaluate_policy: obs_type='image' needs at least one camera")
    if n_workers < 1 or n_videos < 0 or post_success_steps < 0:
        raise ValueError(
            f"evaluate_policy: need n_workers >= 1, n_videos >= 0, post_success_steps >= 0; got "
            f"{n_workers}, {n_videos}, {post_success_steps}"
        )
    if settle_steps < 0:
        raise ValueError(f"evaluate_policy: need settle_steps >= 0, got {settle_steps}")
    if success_hold < 1:
        raise ValueError(f"evaluate_policy: need success_hold >= 1, got {success_hold}")
    if n_videos and video_camera is None:
        if not cameras:
            raise ValueError("evaluate_policy: n_videos > 0 needs video_camera (or cameras)")
        video_camera = cameras[0]
    return RolloutSpec(
        task=task,
        max_steps=int(max_steps),
        obs_type=obs_type,
        cameras=tuple(cameras),
        image_hw=(int(image_hw[0]), int(image_hw[1])) if image_hw is not None else None,
        render=dict(render or {}),
        video_camera=video_camera if n_videos else None,
        post_success_steps=int(post_success_steps),
        success_hold=int(success_hold),
        settle_steps=int(settle_steps),
        video_dir=str(video_dir) if video_dir is not None else None,
        fps=float(fps),
    )


@contextlib.contextmanager
def _progress(task: str, total: int) -> Iterator[Callable[[EpisodeResult], None]]:
    """A rich bar over rollouts with the running success count (plain when not a terminal)."""
    with progress_bar(f"rollouts {task}", ["success {task.fields[ok]}"]) as bar:
        tid = bar.add_task("rollouts", total=total, ok=0)
        ok = 0

        def advance(result: EpisodeResult) -> None:
            nonlocal ok
            ok += int(result.success)
            bar.update(tid, advance=1, ok=ok)

        yield advance


# ---------------------------------------------------------------------------- one episode


class EpisodeRunner:
    """One simulator and one policy, reused across episodes (one per process)."""

    def __init__(self, spec: RolloutSpec, policy_factory: Callable[[], Policy]):
        self.spec = spec
        self.env = make_env(spec)
        self.sim = self.env.unwrapped.sim  # type: ignore[attr-defined]  # for the video camera
        self.max_reward = int(self.sim.task.max_reward)
        self.policy = policy_factory()
        self._video_cam: Any = None  # made on first use (a GL context costs ~0.3 s)

    def run(self, seed: int, record: bool = False) -> EpisodeResult:
        spec, env, policy = self.spec, self.env, self.policy
        started = time.perf_counter()
        obs, _ = env.reset(seed=seed)
        seed_everything(seed)
        policy.reset()
        frames = [self._video_frame(obs)] if record else None
        device = _policy_device(policy)
        latencies: list[float] = []
        run, held = 0, False  # steps at the max reward in a row; a strict hold seen
        codes: dict[str, list[int]] | None = None
        probs: list[float] = []  # p(h|s) p(z|s,h) of the codes in use, per step (TO)
        stage_steps: dict[str, int | None] = {str(s): None for s in range(1, self.max_reward + 1)}
        best, time_cost, steps = 0, None, 0
        for t in itertools.count():
            x = self._obs_tensors(obs, device)
            tic = time.perf_counter()
            with torch.inference_mode():
                action = _action_array(policy.select_action(x), seed, t)
            latencies.append(time.perf_counter() - tic)
            last = getattr(policy, "last_codes", None) or {}
            codes = _record_codes(codes, last)
            if "pair_prob" in last:
                probs.append(float(last["pair_prob"].reshape(-1)[0]))
            obs, reward, _, truncated, _ = env.step(action)  # truncated: at max_steps
            reward = int(reward)
            steps = t + 1
            run = success_run(run, int(reward), self.max_reward)
            held = held or run >= spec.success_hold
            if frames is not None:
                frames.append(self._video_frame(obs))
            for s in range(best + 1, min(int(reward), self.max_reward) + 1):
                stage_steps[str(s)] = steps
            best = max(best, int(reward))
            if time_cost is None and reward >= self.max_reward:
                time_cost = steps
            # a fleeting success runs on: the strict measure is decided on every episode
            done = held and time_cost is not None and steps >= time_cost + spec.post_success_steps
            if done or truncated:
                break
        lat_ms = np.asarray(latencies) * 1e3
        result = EpisodeResult(
            seed=int(seed),
            success=time_cost is not None,
            strict_success=held,
            time_cost=time_cost,
            max_reward=min(best, self.max_reward),
            steps=steps,
            stage_steps=stage_steps,
            latency_ms_mean=float(lat_ms.mean()),
            latency_ms_max=float(lat_ms.max()),
            wall_s=time.perf_counter() - started,
            codes=codes,
            pair_prob_mean=round(float(np.mean(probs)), 6) if probs else None,
        )
        if frames is not None:
            video = np.stack(frames)
            if spec.video_dir is not None:
                from hactvq.evaluation.video import write_video

                path = Path(spec.video_dir) / f"seed{seed}.mp4"
                result.video = str(write_video(path, video, spec.fps))
            else:
                result.frames = video
        return result

    def _obs_tensors(self, obs: Mapping[str, Any], device: torch.device) -> dict[str, torch.Tensor]:
        out = {
            "qpos": torch.as_tensor(obs["qpos"], dtype=torch.float32).unsqueeze(0),  # (1, 14)
            "env_state": torch.as_tensor(obs["env_state"], dtype=torch.float32).unsqueeze(0),
        }
        if self.spec.obs_type == "image":
            imgs = np.stack([obs["images"][c] for c in self.spec.cameras])  # (n_cam, H, W, 3)
            x = torch.from_numpy(imgs).permute(0, 3, 1, 2).float().div_(255.0)  # (n_cam, 3, H, W)
            out["images"] = x.unsqueeze(0)  # (1, n_cam, 3, H, W)
        return {k: v.to(device) for k, v in out.items()} if device.type != "cpu" else out

    def _video_frame(self, obs: Mapping[str, Any]) -> np.ndarray:
        cam = self.spec.video_camera
        if cam in obs.get("images", {}):
            return np.array(obs["images"][cam])  # already rendered for the policy
        if self._video_cam is None:
            self._video_cam = self._make_video_camera(cam)
        return self._video_cam.render().copy()

    def _make_video_camera(self, name: str | None) -> Any:
        # A camera of our own on the sim's physics (same model, same render settings) renders
        # only when a video is recorded; asking AlohaSim for it would render it every step.
        # TODO(envs): use an AlohaSim helper for extra cameras once there is one.
        from dm_control import mujoco as dm_mujoco

        from hactvq.envs.sim import camera_names

        valid = camera_names(self.sim.physics)
        if name not in valid:
            raise ValueError(f"unknown video camera {name!r}; valid cameras: {', '.join(valid)}")
        h, w = (int(v) for v in self.sim.image_hw)
        vis = self.sim.physics.model.vis.global_
        vis.offwidth, vis.offheight = max(int(vis.offwidth), w), max(int(vis.offheight), h)
        return dm_mujoco.Camera(self.sim.physics, height=h, width=w, camera_id=name)

    def close(self) -> None:
        self._video_cam = None
        self.env.close()


def make_env(spec: RolloutSpec) -> Any:
    """The task's registered gymnasium env with the rollout's horizon, cameras and settling."""
    import gymnasium as gym

    from hactvq.envs import GYM_IDS  # importing it registers the ids

    return gym.make(
        GYM_IDS[spec.task], max_episode_steps=spec.max_steps,
        cameras=list(spec.cameras) if spec.obs_type == "image" else [],
        image_hw=spec.image_hw, render_settings=spec.render, settle_steps=spec.settle_steps,
    )  # fmt: skip


def _policy_device(policy: Any) -> torch.device:
    dev = getattr(policy, "device", None)
    if dev is None and isinstance(policy, torch.nn.Module):
        p = next(policy.parameters(), None)
        dev = p.device if p is not None else None
    return torch.device(dev) if dev is not None else torch.device("cpu")


def _action_array(action: Any, seed: int, t: int) -> np.ndarray:
    if isinstance(action, torch.Tensor):
        action = action.detach().to("cpu", torch.float64).numpy()
    a = np.asarray(action, dtype=np.float64)
    if a.ndim == 2 and a.shape[0] == 1:
        a = a[0]
    if a.shape != (14,):
        raise ValueError(f"select_action returned shape {a.shape} (seed {seed}, step {t}); "
                         "expected (1, 14)")  # fmt: skip
    if not np.all(np.isfinite(a)):
        raise ValueError(f"select_action returned a non-finite action (seed {seed}, step {t})")
    return a


def _record_codes(
    codes: dict[str, list[int]] | None, last: Mapping[str, Any] | None
) -> dict[str, list[int]] | None:
    """Append this step's discrete codes; float entries (embeddings, expected time) are skipped."""
    for key, value in (last or {}).items():
        name = CODE_KEYS.get(str(key))
        if name is None:
            continue
        v = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
        if v.size == 0 or not np.issubdtype(v.dtype, np.integer):
            continue
        codes = {} if codes is None else codes
        codes.setdefault(name, []).append(int(v.reshape(-1)[0]))  # batch row 0 (B = 1)
    return codes


@contextlib.contextmanager
def _one_torch_thread() -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


# ---------------------------------------------------------------------------- worker pool

_worker_spec: RolloutSpec | None = None
_worker_factory: Callable[[], Policy] | None = None
_worker_runner: EpisodeRunner | None = None


def _init_worker(spec: RolloutSpec, factory: Callable[[], Policy]) -> None:
    global _worker_spec, _worker_factory
    # One rendering thread and one torch thread per process: several workers only contend.
    os.environ["LP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)
    _worker_spec, _worker_factory = spec, factory


def _worker_episode(seed: int, record: bool) -> EpisodeResult:
    global _worker_runner
    if _worker_runner is None:  # built here, not in the initializer, so errors propagate
        assert _worker_spec is not None and _worker_factory is not None
        _worker_runner = EpisodeRunner(_worker_spec, _worker_factory)
    return _worker_runner.run(seed, record)


def _run_pool(
    spec: RolloutSpec,
    factory: Callable[[], Policy],
    jobs: list[tuple[int, bool]],
    n_workers: int,
    advance: Callable[[EpisodeResult], None],
) -> list[EpisodeResult]:
    # spawn, not fork: a forked GL context (or torch's thread pool) is not safe to reuse.
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_init_worker,
                             initargs=(spec, factory)) as pool:  # fmt: skip
        # Video episodes first: they are the slowest, so the pool ends more evenly.
        ordered = sorted(jobs, key=lambda j: (not j[1], j[0]))
        futures = {pool.submit(_worker_episode, s, rec): s for s, rec in ordered}
        for fut in as_completed(futures):
            exc = fut.exception()
            if exc is not None:
                for other in futures:
                    other.cancel()
                # Bad input (ValueError) stays a ValueError: stages report it in one line.
                kind = ValueError if isinstance(exc, ValueError) else RuntimeError
                raise kind(f"rollout of seed {futures[fut]} failed: {exc}") from exc
            advance(fut.result())
        return [f.result() for f in futures]


# ---------------------------------------------------------------------------- expert policy


class ExpertPolicy:
    """The task's scripted IK expert behind the policy interface (a check of the harness).

    It sees only the observation: at the first call after ``reset()`` it rebuilds the expert's
    plan from ``env_state`` (the initial object poses, settled) and the observed arm joints,
    placed as given (``AlohaSim.reset(env_state=...)`` does not settle again); then at every
    step it writes the observed arm joints into a private, never-stepped simulator and solves
    the expert's IK there. It therefore acts as the demos' expert does, to float32 rounding of
    the obs.
    """

    def __init__(self, task: str, speed: float = 1.0, **expert_kwargs: float):
        from hactvq.envs.experts import ScriptedExpert
        from hactvq.envs.sim import AlohaSim

        # kinematics only, no cameras; never stepped, and reset(env_state=...) never settles
        self.sim = AlohaSim(task, settle_steps=0)
        self.expert = ScriptedExpert(self.sim, speed, **expert_kwargs)
        self._t: int | None = None
        self.last_codes: dict[str, int] | None = None

    def reset(self) -> None:
        self._t = None

    def select_action(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        qpos = np.asarray(obs["qpos"].cpu(), dtype=np.float64)[0]  # (14,)
        if self._t is None:
            env_state = np.asarray(obs["env_state"].cpu(), dtype=np.float64)[0]
            self.sim.reset(env_state=env_state)
            self._observe_arms(qpos)  # the plan starts at the settled arms, as the demos' did
            self.expert.reset()
            self._t = 0
        self._observe_arms(qpos)
        action = self.expert.act(self._t)  # (14,)
        self._t += 1
        return torch.as_tensor(action, dtype=torch.float32).unsqueeze(0)  # (1, 14)

    def _observe_arms(self, qpos: np.ndarray) -> None:
        """Write the observed arm joints (14-dim ``qpos`` layout) into the private simulator."""
        q = self.sim.physics.data.qpos
        q[self.sim.arm_qpos_idx["left"]] = qpos[0:6]
        q[self.sim.arm_qpos_idx["right"]] = qpos[7:13]


def expert_policy(task: str, speed: float = 1.0) -> ExpertPolicy:
    """Picklable factory for :class:`ExpertPolicy` (use with ``functools.partial``)."""
    return ExpertPolicy(task, speed)


__all__ = [
    "DEFAULT_POST_SUCCESS_STEPS",
    "EpisodeResult",
    "EpisodeRunner",
    "ExpertPolicy",
    "Policy",
    "RolloutSpec",
    "evaluate_policy",
    "expert_policy",
    "make_env",
]
