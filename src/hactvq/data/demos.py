"""Demonstration datasets: seeded scripted-expert episodes at speeds drawn from a distribution.

Attempt a has seed `seed + a` and speed `speeds[a]` (all drawn up front from `seed`), so the
data do not depend on the number of worker processes. Failed attempts are rejected and
counted; successful ones are kept in attempt order until `n_episodes` are collected. Every
episode starts from its scene settled for `settle_steps` control steps (envs/sim.py), recorded
in the store's attrs so that the evaluation rolls out from the same start.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from hactvq.data.store import EpisodeStore
from hactvq.progress import progress_bar

FPS = 50  # ALOHA's control rate (DT = 0.02 s)


@dataclass(frozen=True)
class EpisodeJob:
    task: str
    seed: int
    speed: float
    cameras: tuple[str, ...]
    image_hw: tuple[int, int] | None
    hold_steps: int
    render: dict[str, Any]
    settle_steps: int


def _run(job: EpisodeJob) -> dict[str, Any]:
    from hactvq.envs.experts import run_expert_episode

    return run_expert_episode(
        job.task,
        seed=job.seed,
        speed=job.speed,
        cameras=list(job.cameras),
        image_hw=job.image_hw,
        hold_steps=job.hold_steps,
        render=job.render,
        settle_steps=job.settle_steps,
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


def generate(
    task: str,
    dist_name: str,
    dist: dict[str, Any],
    n_episodes: int,
    seed: int,
    max_attempts: int,
    cameras: list[str],
    image_hw: tuple[int, int] | None,
    hold_steps: int,
    render: dict[str, Any],
    n_workers: int,
    settle_steps: int,
) -> tuple[EpisodeStore, dict[str, Any]]:
    """Run the expert until `n_episodes` succeed; returns the store and a summary."""
    from hactvq.envs.speed import sample_speeds

    if n_episodes <= 0:
        raise ValueError(f"generate_demos.n_episodes must be positive, got {n_episodes}")
    speeds = sample_speeds(dist, max_attempts, np.random.default_rng(seed))
    jobs = [
        EpisodeJob(
            task,
            seed + a,
            float(speeds[a]),
            tuple(cameras),
            image_hw,
            hold_steps,
            render,
            settle_steps,
        )
        for a in range(max_attempts)
    ]
    kept, kept_jobs, rejects = _collect(jobs, n_episodes, n_workers, f"{task}-{dist_name}")
    if len(kept) < n_episodes:
        raise ValueError(
            f"{task}: only {len(kept)} of {n_episodes} episodes succeeded in {max_attempts} "
            f"attempts (generate_demos.max_attempts_factor); the expert fails too often"
        )
    episodes = [_frames(ep, cameras) for ep in kept]
    store = EpisodeStore.from_episodes(
        episodes,
        meta={
            "speed": [j.speed for j in kept_jobs],
            "seed": [j.seed for j in kept_jobs],
            # Steps until the reward first reached its maximum: the demos' own time cost, what
            # an evaluated policy's time cost is compared with (the episode also holds after).
            "success_step": [int(ep["first_success_step"]) + 1 for ep in kept],
        },
        attrs={
            "fps": FPS,
            "task": task,
            "dist": dist_name,
            "speed_dist": dist,
            "cameras": list(cameras),
            "image_hw": list(image_hw) if image_hw else None,
            "hold_steps": hold_steps,
            "settle_steps": settle_steps,
            "render": render,
            **sim_versions(),
        },
    )
    summary = {
        "episodes": len(kept),
        "attempts": len(kept) + len(rejects),
        "rejected": len(rejects),
        "frames": store.n_frames,
        "rejects": rejects,
    }
    return store, summary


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


def _frames(ep: dict[str, Any], cameras: list[str]) -> dict[str, np.ndarray]:
    out = {k: ep[k] for k in ("qpos", "qvel", "action", "env_state")}
    for cam in cameras:
        out[f"images/{cam}"] = ep["images"][cam]
    return out
