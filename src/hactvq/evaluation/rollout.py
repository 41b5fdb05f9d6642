"""Seeded closed-loop rollouts of a policy, batched: one policy forward per control step for
every episode still running.

::

    seeds ─> vector env reset(seeds) ─> obs (B, ...) ─> select_action ─> (B, 14) ─> step ...
             (each scene settled)                       (one forward)      every env
             live rows only: a finished episode leaves the batch; until all are over

The environments are the task's registered gymnasium env (envs/gym_env.py, the demos'
simulator behind gymnasium's API, made by ``gymnasium.make`` as a user makes it), one per
episode, each wrapped as one evaluation episode (:class:`~hactvq.evaluation.rollout_env.
RolloutEpisode`: the success bookkeeping and the end of the episode live beside the
simulator), stepped together through gymnasium's vector API: ``AsyncVectorEnv`` (one
subprocess each; ``evaluate.vector_env: async``) or ``SyncVectorEnv`` (this process; ``sync``).
``evaluate.batch_size`` episodes run together; 1 is one episode at a time.

Each episode is a function of its seed: the scene comes from ``env.reset(seed=seed)``, settled
for the demos' ``settle_steps`` (the store's attrs, envs/sim.py) before the first observation,
and the policy's random choices (the TO-Transformer's samples) come from a generator of the
episode's own seed (``policy.reset(seeds)``), not from one shared by the batch. The networks'
forward pass is batched, so an episode's actions can differ from its one-at-a-time actions in
the last bits of float32 (a batched matrix product sums in another order), and a closed loop
can grow that: tests/test_evaluation.py finds the same records for a small network; a trained
image ACT gave the same successes and a few time costs a few steps apart (docs/DESIGN.md).
Results are a function of the seeds and ``batch_size``; torch runs on ``torch_threads``
threads and results are returned sorted by seed.

Success is the paper's: the reward reaches the task's maximum (4) once; its step is the time
cost. A strict success holds it for ``success_hold`` consecutive steps
(:func:`~hactvq.reporting.episode.strict_success`). The rollout runs ``post_success_steps``
after the first success and, if no hold has been seen by then, on until one is or until
``max_steps``: the strict measure is decided on every episode. With ``post_success_steps >=
success_hold - 1`` (the defaults) a success that holds from its first step stops where it
always did; only fleeting ones run longer.

Observations follow docs/contracts.md: ``qpos (B, 14)``, ``env_state (B, S)`` and, in image
mode, ``images (B, n_cam, 3, H, W)`` float32 in [0, 1], in the order of ``cameras``.

Hierarchical policies expose ``last_codes`` (models/policy.py ``HierarchicalPolicy``): the
codes of their last query, e.g. ``{"h_index": (B,) int64, "z_index": (B,) int64,
"expected_time": (B,) float}``. It is read after every ``select_action``; its integer entries
``h_index``/``z_index`` are recorded per episode once per control step as ``codes["h"]``/
``codes["z"]`` (so a code's count is the number of steps it was in force). Float entries
(``hact``'s embeddings, the predicted time) are not recorded. A policy that keeps per-row state
narrows it to the episodes still running by ``policy.keep_rows(rows)``
(``models/policy.py``); a policy without it is called with the whole batch to the end.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import multiprocessing as mp
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from hactvq.evaluation.rollout_env import (
    DEFAULT_POST_SUCCESS_STEPS,
    RolloutSpec,
    make_env,
    make_rollout_env,
)
from hactvq.progress import progress_bar
from hactvq.reporting.episode import EpisodeResult
from hactvq.training.device import seed_everything

CODE_KEYS = {"h_index": "h", "z_index": "z", "h": "h", "z": "z"}
"""``policy.last_codes`` keys recorded as discrete codes, and their names in the results."""


class Policy(Protocol):
    def select_action(self, obs: dict[str, torch.Tensor]) -> torch.Tensor | np.ndarray: ...

    def reset(self) -> None: ...


def evaluate_policy(
    policy_factory: Callable[[], Policy],
    spec: RolloutSpec,
    seeds: Sequence[int],
    n_videos: int = 0,
) -> list[EpisodeResult]:
    """Roll ``policy_factory()`` out once per seed as ``spec`` says, ``spec.batch_size``
    episodes at a time; results sorted by seed.

    Args:
        policy_factory: builds the policy, once, in this process.
        spec: how every episode runs (:class:`~hactvq.evaluation.rollout_env.RolloutSpec`:
            task, horizon, observations, scene, success rule, batching, videos).
        seeds: episode seeds (distinct); the scene of seed s is ``AlohaSim.reset(seed=s)``.
        n_videos: record frames of the first ``n_videos`` seeds (in sorted order), from
            ``spec.video_camera``.
    """
    seeds = sorted(int(s) for s in seeds)
    if not seeds:
        raise ValueError("evaluate_policy: no seeds given")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"evaluate_policy: duplicate seeds in {seeds}")
    if n_videos < 0:
        raise ValueError(f"evaluate_policy: need n_videos >= 0, got {n_videos}")
    if n_videos and spec.video_camera is None:
        raise ValueError("evaluate_policy: n_videos > 0 needs video_camera (or cameras)")
    record = set(seeds[:n_videos])
    batch_size = spec.batch_size
    batches = [seeds[i : i + batch_size] for i in range(0, len(seeds), batch_size)]
    results: list[EpisodeResult] = []
    with _progress(spec.task, len(seeds)) as advance, _torch_threads(spec.torch_threads):
        policy = policy_factory()
        for batch in batches:
            results += run_batch(spec, policy, batch, [s in record for s in batch], advance)
    return sorted(results, key=lambda r: r.seed)


@contextlib.contextmanager
def _progress(task: str, total: int) -> Iterator[Callable[[int, int], None]]:
    """A rich bar over rollouts (plain when not a terminal): ``advance(ended, succeeded)``
    after episodes end; their successes are known when their batch is over."""
    with progress_bar(f"rollouts {task}", ["success {task.fields[ok]}"]) as bar:
        tid = bar.add_task("rollouts", total=total, ok=0)
        ok = 0

        def advance(ended: int, succeeded: int = 0) -> None:
            nonlocal ok
            ok += succeeded
            bar.update(tid, advance=ended, ok=ok)

        yield advance


# ---------------------------------------------------------------------------- one batch


@dataclass
class _StepLog:
    """What the policy side saw of one episode: latencies, codes in force, their probability."""

    latencies: list[float] = field(default_factory=list)
    codes: dict[str, list[int]] | None = None
    probs: list[float] = field(default_factory=list)
    wall_s: float = 0.0


def run_batch(
    spec: RolloutSpec,
    policy: Policy,
    seeds: Sequence[int],
    record: Sequence[bool],
    advance: Callable[[int, int], None] = lambda ended, succeeded: None,
) -> list[EpisodeResult]:
    """Episodes of ``seeds`` together, one environment each; ``record[i]``: keep the frames of
    episode i. A finished episode's row leaves the policy's batch (``policy.keep_rows``)."""
    envs = make_vector_env(spec, record)
    try:
        started = time.perf_counter()
        obs, _ = envs.reset(seed=[int(s) for s in seeds])
        seed_everything(int(seeds[0]))  # no policy draws from it (reset(seeds) below)
        _reset(policy, seeds)
        logs = [_StepLog() for _ in seeds]
        live = np.arange(len(seeds))  # env index of each row of the policy's batch
        actions = np.zeros((len(seeds), 14))  # a finished env's row is sent and ignored
        device, narrows = _policy_device(policy), hasattr(policy, "keep_rows")
        reported = 0  # episodes counted as ended on the progress bar
        for t in range(spec.max_steps):
            rows = live if narrows else np.arange(len(seeds))
            x = _obs_tensors(obs, rows, spec, device)
            tic = time.perf_counter()
            with torch.inference_mode():
                a = _action_array(policy.select_action(x), [seeds[i] for i in rows], t)
            dt = time.perf_counter() - tic
            actions[rows] = a
            _log_step(logs, rows, live, dt, getattr(policy, "last_codes", None) or {})
            obs, _, terminated, truncated, _ = envs.step(actions)
            over = (terminated | truncated)[live]
            for i in live[over]:
                logs[i].wall_s = time.perf_counter() - started
            live = live[~over]
            if not live.size:  # the last ones are counted with the batch's successes, below
                break
            advance(int(over.sum()), 0)
            reported += int(over.sum())
            if over.any() and narrows:
                policy.keep_rows(torch.as_tensor(np.flatnonzero(~over)))  # type: ignore[attr-defined]
        outcomes, frames = envs.call("record"), envs.call("frames")
    finally:
        envs.close()
    results = [
        _result(spec, s, o, log, f)
        for s, o, log, f in zip(seeds, outcomes, logs, frames, strict=True)
    ]
    # The bar's last line then holds the successes (they are known once the batch is over).
    advance(len(seeds) - reported, sum(r.success for r in results))
    return results


def make_vector_env(spec: RolloutSpec, record: Sequence[bool]) -> Any:
    """A gymnasium vector env of one :class:`RolloutEpisode` per episode (``spec.vector_env``),
    which never resets an env by itself (``AutoresetMode.DISABLED``)."""
    fns = [functools.partial(make_rollout_env, spec, bool(r)) for r in record]
    if spec.vector_env == "sync":
        return _StandStillSyncVectorEnv(fns, autoreset_mode=AutoresetMode.DISABLED)
    # forkserver: a child forks from a server that imported the simulator once (milliseconds
    # a child, not the seconds of a spawned interpreter), and never from this process, whose
    # torch thread pool and GL contexts are not safe to fork.
    mp.set_forkserver_preload(["hactvq.evaluation.rollout_env", "hactvq.envs.gym_env"])
    with _main_not_imported_by_children():
        return AsyncVectorEnv(fns, context="forkserver", autoreset_mode=AutoresetMode.DISABLED)


@contextlib.contextmanager
def _main_not_imported_by_children() -> Iterator[None]:
    """Processes started inside do not import the caller's ``__main__``.

    multiprocessing makes the forkserver (``"__main__"`` preloaded) or else every child import
    the calling script by path; a stage script's imports bring torch, and a forkserver with
    torch loaded forks a child in ~0.9 s instead of ~0.04 s (20 processes: 17.7 s against 0.8 s;
    50 image environments: 49 s to start). The environments need only the simulator's modules,
    which the forkserver preloads, so the script's path and module name are hidden from
    ``multiprocessing.spawn.get_preparation_data`` while the processes start."""
    main = sys.modules["__main__"]
    saved = {k: main.__dict__[k] for k in ("__file__", "__spec__") if k in main.__dict__}
    main.__dict__.pop("__file__", None)
    main.__spec__ = None  # read unconditionally there
    try:
        yield
    finally:
        main.__dict__.pop("__spec__", None)
        main.__dict__.update(saved)


class _StandStillSyncVectorEnv(SyncVectorEnv):
    """gymnasium's SyncVectorEnv, which lets a finished episode be stepped again.

    With autoreset off, gymnasium 1.4's SyncVectorEnv asserts that no env it steps has ended
    (its AsyncVectorEnv does not check): a batch whose episodes end at different steps, as
    successes do, stopped at the first end. A finished RolloutEpisode stands still when
    stepped (it returns its last transition), which is what the batch needs."""

    def step(self, actions: Any) -> Any:
        self._autoreset_envs[:] = False  # the flag that assert reads
        return super().step(actions)


def _reset(policy: Policy, seeds: Sequence[int]) -> None:
    if "seeds" in inspect.signature(policy.reset).parameters:
        policy.reset(seeds=list(seeds))  # type: ignore[call-arg]  # per-episode generators
    else:
        policy.reset()  # a policy of the plain interface (no per-row state)


def _obs_tensors(
    obs: Mapping[str, Any], rows: np.ndarray, spec: RolloutSpec, device: torch.device
) -> dict[str, torch.Tensor]:
    out = {
        "qpos": torch.as_tensor(obs["qpos"][rows], dtype=torch.float32),  # (B, 14)
        "env_state": torch.as_tensor(obs["env_state"][rows], dtype=torch.float32),  # (B, S)
    }
    if spec.obs_type == "image":
        imgs = np.stack([obs["images"][c][rows] for c in spec.cameras], 1)  # (B, n_cam, H, W, 3)
        x = torch.from_numpy(imgs).permute(0, 1, 4, 2, 3).float().div_(255.0)  # (B, n_cam, 3, H, W)
        out["images"] = x
    return {k: v.to(device) for k, v in out.items()} if device.type != "cpu" else out


def _log_step(
    logs: list[_StepLog], rows: np.ndarray, live: np.ndarray, dt: float, last: Mapping[str, Any]
) -> None:
    """This step's latency, codes and pair probability, for each episode still running."""
    codes = {CODE_KEYS[k]: _ints(v) for k, v in last.items() if k in CODE_KEYS}
    codes = {k: v for k, v in codes.items() if v is not None}
    prob = last.get("pair_prob")
    prob = None if prob is None else prob.detach().cpu().reshape(-1).tolist()
    row_of = {int(e): r for r, e in enumerate(rows)}
    for e in live:
        log, r = logs[e], row_of[int(e)]
        log.latencies.append(dt)
        for name, v in codes.items():
            log.codes = {} if log.codes is None else log.codes
            log.codes.setdefault(name, []).append(int(v[r]))
        if prob is not None:
            log.probs.append(float(prob[r]))


def _ints(value: Any) -> np.ndarray | None:
    """The integer codes of a ``last_codes`` entry, one per batch row; None for floats."""
    v = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
    return v.reshape(-1) if v.size and np.issubdtype(v.dtype, np.integer) else None


def _result(
    spec: RolloutSpec,
    seed: int,
    outcome: Mapping[str, Any],
    log: _StepLog,
    frames: np.ndarray | None,
) -> EpisodeResult:
    lat_ms = np.asarray(log.latencies) * 1e3
    result = EpisodeResult(
        seed=int(seed),
        **outcome,
        latency_ms_mean=float(lat_ms.mean()),
        latency_ms_max=float(lat_ms.max()),
        wall_s=log.wall_s,
        codes=log.codes,
        pair_prob_mean=round(float(np.mean(log.probs)), 6) if log.probs else None,
    )
    if frames is not None:
        if spec.video_dir is not None:
            from hactvq.evaluation.video import write_video

            path = Path(spec.video_dir) / f"seed{seed}.mp4"
            result.video = str(write_video(path, frames, spec.fps))
        else:
            result.frames = frames
    return result


def _policy_device(policy: Any) -> torch.device:
    dev = getattr(policy, "device", None)
    if dev is None and isinstance(policy, torch.nn.Module):
        p = next(policy.parameters(), None)
        dev = p.device if p is not None else None
    return torch.device(dev) if dev is not None else torch.device("cpu")


def _action_array(action: Any, seeds: Sequence[int], t: int) -> np.ndarray:
    """The policy's actions as ``(B, 14)`` float64, their shape checked (one line naming seed
    and step). A NaN or infinite row goes to its env, which ends that episode as a failure
    flagged ``nonfinite_action`` (envs/gym_env.py), counted in the eval JSON: one bad episode
    does not stop the evaluation of the others."""
    if isinstance(action, torch.Tensor):
        action = action.detach().to("cpu", torch.float64).numpy()
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (len(seeds), 14):
        raise ValueError(
            f"select_action returned shape {a.shape} (seeds {seeds[0]}.., step {t}); "
            f"expected ({len(seeds)}, 14)"
        )
    return a


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


# ---------------------------------------------------------------------------- expert policy


class ExpertPolicy:
    """The task's scripted IK expert behind the policy interface (a check of the harness).

    It sees only the observation: at the first call after ``reset()`` it rebuilds the expert's
    plan from ``env_state`` (the initial object poses, settled) and the observed arm joints,
    placed as given (``AlohaSim.reset(env_state=...)`` does not settle again); then at every
    step it writes the observed arm joints into a private, never-stepped simulator and solves
    the expert's IK there. It therefore acts as the demos' expert does, to float32 rounding of
    the obs. One private simulator per batch row.
    """

    def __init__(self, task: str, speed: float = 1.0, **expert_kwargs: float):
        self.task, self.speed, self.expert_kwargs = task, speed, expert_kwargs
        self._pool: list[Any] = []  # (sim, expert) pairs, reused from episode to episode
        self._active: list[int] = []  # the pool pair of each batch row
        self._t: int | None = None
        self.last_codes: dict[str, int] | None = None

    def reset(self, seeds: Sequence[int] | None = None) -> None:
        self._t = None

    def keep_rows(self, rows: torch.Tensor) -> None:
        self._active = [self._active[int(i)] for i in rows]

    def select_action(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        qpos = np.asarray(obs["qpos"].cpu(), dtype=np.float64)  # (B, 14)
        if self._t is None:
            env_state = np.asarray(obs["env_state"].cpu(), dtype=np.float64)  # (B, S)
            self._active = list(range(len(qpos)))
            for i, (q, e) in enumerate(zip(qpos, env_state, strict=True)):
                sim, expert = self._pair(i)
                sim.reset(env_state=e)
                _observe_arms(sim, q)  # the plan starts at the settled arms, as the demos' did
                expert.reset()
            self._t = 0
        actions = []
        for i, q in zip(self._active, qpos, strict=True):
            sim, expert = self._pool[i]
            _observe_arms(sim, q)
            actions.append(expert.act(self._t))  # (14,)
        self._t += 1
        return torch.as_tensor(np.stack(actions), dtype=torch.float32)  # (B, 14)

    def _pair(self, i: int) -> Any:
        from hactvq.envs.experts import ScriptedExpert
        from hactvq.envs.sim import AlohaSim

        while len(self._pool) <= i:
            # kinematics only, no cameras; never stepped, and reset(env_state=...) never settles
            sim = AlohaSim(self.task, settle_steps=0)
            self._pool.append((sim, ScriptedExpert(sim, self.speed, **self.expert_kwargs)))
        return self._pool[i]


def _observe_arms(sim: Any, qpos: np.ndarray) -> None:
    """Write the observed arm joints (14-dim ``qpos`` layout) into a private simulator."""
    q = sim.physics.data.qpos
    q[sim.arm_qpos_idx["left"]] = qpos[0:6]
    q[sim.arm_qpos_idx["right"]] = qpos[7:13]


def expert_policy(task: str, speed: float = 1.0) -> ExpertPolicy:
    """Picklable factory for :class:`ExpertPolicy` (use with ``functools.partial``)."""
    return ExpertPolicy(task, speed)


__all__ = [
    "DEFAULT_POST_SUCCESS_STEPS",
    "EpisodeResult",
    "ExpertPolicy",
    "Policy",
    "RolloutSpec",
    "evaluate_policy",
    "expert_policy",
    "make_env",
    "make_vector_env",
    "run_batch",
]
