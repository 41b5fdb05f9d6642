"""Demonstration datasets: seeded scripted-expert episodes at speeds drawn from a distribution.

Attempt a has seed `seed + a` and speed `speeds[a]` (all drawn up front from `seed`), so the
data do not depend on the number of worker processes. Failed attempts are rejected and
counted; successful ones are kept in attempt order until `n_episodes` are collected. Every
episode starts from its scene settled for `settle_steps` control steps (envs/sim.py), recorded
in the store's attrs so that the evaluation rolls out from the same start.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hactvq.data.store import EpisodeStore
from hactvq.progress import progress_bar

if TYPE_CHECKING:
    from hactvq.config import Params

FPS = 50  # ALOHA's control rate (DT = 0.02 s)


@dataclass(frozen=True)
class DemoSpec:
    """One demonstration dataset: which task, which speeds, how many episodes and what each
    records. One object, so that the stage reads its params once (`from_params`) and a test
    or script states only what it changes; `n_episodes` is checked when it is made.

    Fields:
        task: the registered task.
        dist_name, dist: the speed distribution's name in params and its settings
            (envs/speed.py's sample_speeds); both are recorded in the store's attrs.
        n_episodes: successful episodes to keep (> 0).
        seed: attempt a has seed `seed + a`; the speeds are drawn up front from `seed`.
        max_attempts: attempts before giving up on an expert that fails too often.
        cameras, image_hw: the frames each episode records (none in state mode).
        hold_steps: steps the expert holds still after its plan ends.
        render: the renderer settings (envs/render.py).
        settle_steps: control steps each scene settles before the first frame.
        n_workers: simulation processes; the data do not depend on it.
    """

    task: str
    dist_name: str
    dist: dict[str, Any]
    n_episodes: int
    seed: int
    max_attempts: int
    cameras: tuple[str, ...]
    image_hw: tuple[int, int] | None
    hold_steps: int
    render: dict[str, Any]
    settle_steps: int
    n_workers: int = 1

    def __post_init__(self) -> None:
        if self.n_episodes <= 0:
            raise ValueError(f"generate_demos.n_episodes must be positive, got {self.n_episodes}")
        object.__setattr__(self, "cameras", tuple(self.cameras))

    @classmethod
    def from_params(cls, p: Params, task: str, dist: str) -> DemoSpec:
        """The dataset generate_demos@{task}-{dist} writes: `generate_demos.*` for the counts
        and seed, `sim.*` for what is recorded. State-mode demos store no frames (about 20x
        smaller and faster to make)."""
        cfg = p.generate_demos
        n_episodes = cfg.n_episodes[task]  # type: ignore[index]  # keyed by the Task literal
        images = p.sim.obs_type == "image"
        return cls(
            task=task,
            dist_name=dist,
            dist=p.speed_dists[dist].model_dump(),
            n_episodes=n_episodes,
            seed=cfg.seed,
            max_attempts=math.ceil(cfg.max_attempts_factor * n_episodes),
            cameras=tuple(p.sim.cameras) if images else (),
            image_hw=(p.sim.image_height, p.sim.image_width) if images else None,
            hold_steps=p.sim.hold_steps,
            render=p.sim.render.model_dump(),
            settle_steps=p.sim.settle_steps,
            n_workers=cfg.n_workers,
        )


@dataclass(frozen=True)
class EpisodeJob:
    """One attempt of `spec`: what a worker process runs (picklable)."""

    spec: DemoSpec
    seed: int
    speed: float


def _run(job: EpisodeJob) -> dict[str, Any]:
    from hactvq.envs.experts import run_expert_episode

    spec = job.spec
    return run_expert_episode(
        spec.task,
        seed=job.seed,
        speed=job.speed,
        cameras=list(spec.cameras),
        image_hw=spec.image_hw,
        hold_steps=spec.hold_steps,
        render=spec.render,
        settle_steps=spec.settle_steps,
    )


def _init_worker() -> None:
    # One rendering thread per process: llvmpipe threads of several workers only contend.
    os.environ["LP_NUM_THREADS"] = "1"


def _results(jobs: list[EpisodeJob], n_workers: int) -> Iterator[dict[str, Any]]:
    if n_workers == 1:
        yield from map(_run, jobs)
        return
    # spawn, not fork: a forked GL context or zarr event loop is not safe to reuse.
    with mp.get_context("spawn").Pool(n_workers, initializer=_init_worker) as pool:
        yield from pool.imap(_run, jobs)


def generate(spec: DemoSpec) -> tuple[EpisodeStore, dict[str, Any]]:
    """Run the expert until `spec.n_episodes` succeed; returns the store and a summary."""
    from hactvq.envs.speed import sample_speeds

    speeds = sample_speeds(spec.dist, spec.max_attempts, np.random.default_rng(spec.seed))
    jobs = [EpisodeJob(spec, spec.seed + a, float(speeds[a])) for a in range(spec.max_attempts)]
    label = f"{spec.task}-{spec.dist_name}"
    kept, kept_jobs, rejects = _collect(jobs, spec.n_episodes, spec.n_workers, label)
    if len(kept) < spec.n_episodes:
        raise ValueError(
            f"{spec.task}: only {len(kept)} of {spec.n_episodes} episodes succeeded in "
            f"{spec.max_attempts} attempts (generate_demos.max_attempts_factor); the expert "
            "fails too often"
        )
    store = _store(spec, kept, kept_jobs)
    summary = {
        "episodes": len(kept),
        "attempts": len(kept) + len(rejects),
        "rejected": len(rejects),
        "frames": store.n_frames,
        "rejects": rejects,
    }
    return store, summary


def _store(spec: DemoSpec, kept: list[dict[str, Any]], kept_jobs: list[EpisodeJob]) -> EpisodeStore:
    """The kept episodes as a store, with what made them in its meta and attrs."""
    return EpisodeStore.from_episodes(
        [_frames(ep, spec.cameras) for ep in kept],
        meta={
            "speed": [j.speed for j in kept_jobs],
            "seed": [j.seed for j in kept_jobs],
            # Steps until the reward first reached its maximum: the demos' own time cost, what
            # an evaluated policy's time cost is compared with (the episode also holds after).
            "success_step": [int(ep["first_success_step"]) + 1 for ep in kept],
        },
        attrs={
            "fps": FPS,
            "task": spec.task,
            "dist": spec.dist_name,
            "speed_dist": spec.dist,
            "cameras": list(spec.cameras),
            "image_hw": list(spec.image_hw) if spec.image_hw else None,
            "hold_steps": spec.hold_steps,
            "settle_steps": spec.settle_steps,
            "render": spec.render,
            **sim_versions(),
        },
    )


def _collect(
    jobs: list[EpisodeJob], n_episodes: int, n_workers: int, label: str
) -> tuple[list[dict[str, Any]], list[EpisodeJob], list[dict[str, Any]]]:
    """Run attempts in order until `n_episodes` succeed: (kept episodes, their jobs, rejects)."""
    kept: list[dict[str, Any]] = []
    kept_jobs: list[EpisodeJob] = []
    rejects: list[dict[str, Any]] = []
    with progress_bar(label, ["rejected {task.fields[rejected]}"]) as bar:
        tid = bar.add_task("episodes", total=n_episodes, rejected=0)
        # Attempts are submitted in rounds of what is still missing, so a reliable expert
        # runs exactly n_episodes episodes and a flaky one is retried without waste.
        next_job = 0
        while len(kept) < n_episodes and next_job < len(jobs):
            batch = jobs[next_job : next_job + max(n_workers, n_episodes - len(kept))]
            next_job += len(batch)
            for job, ep in zip(batch, _results(batch, min(n_workers, len(batch))), strict=True):
                if ep["success"] and len(kept) < n_episodes:
                    kept.append(ep)
                    kept_jobs.append(job)
                    bar.advance(tid)
                elif not ep["success"]:
                    rejects.append(
                        {"seed": job.seed, "speed": job.speed, "max_reward": int(ep["max_reward"])}
                    )
                    bar.update(tid, rejected=len(rejects))
    return kept, kept_jobs, rejects


def sim_versions() -> dict[str, str]:
    """Recorded in every store: expert success and contacts differ across MuJoCo releases."""
    from importlib.metadata import version

    return {
        "mujoco_version": version("mujoco"),
        "dm_control_version": version("dm-control"),
        "gym_aloha_version": version("gym-aloha"),
    }


def _frames(ep: dict[str, Any], cameras: tuple[str, ...]) -> dict[str, np.ndarray]:
    out = {k: ep[k] for k in ("qpos", "qvel", "action", "env_state")}
    for cam in cameras:
        out[f"images/{cam}"] = ep["images"][cam]
    return out
