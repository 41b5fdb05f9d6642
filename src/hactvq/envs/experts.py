"""Scripted experts: ACT's end-effector waypoint plans, time-scaled, tracked with joint IK.

The expert runs in the joint-control simulator itself (no mocap pass): at control step ``k`` of an
episode at speed ``v`` it reads the current physics state, evaluates each arm's waypoint plan at
the scaled time ``tau = v * (k + lead)``, solves damped-least-squares IK for the arm's 6 joints
from the current joint angles, and outputs those joint targets (+ the interpolated gripper). The
actions recorded are therefore exactly the ones the joint environment executed.
"""

from __future__ import annotations

import argparse
import itertools
import json
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from hactvq.envs.ik import ArmIK
from hactvq.envs.render import RenderSettings
from hactvq.envs.rotations import quat_nlerp
from hactvq.envs.sim import DEFAULT_SETTLE_STEPS, AlohaSim
from hactvq.envs.tasks.base import ARMS, EEPose, Waypoint
from hactvq.task_registry import episode_length

DEFAULT_HOLD_STEPS = 20


def interpolate(waypoints: list[Waypoint], tau: float) -> tuple[EEPose, float]:
    """Pose and gripper of a plan at base time ``tau`` (linear; holds beyond the ends)."""
    if tau <= waypoints[0].t:
        w = waypoints[0]
        return EEPose(w.xyz, w.quat), w.gripper
    for a, b in itertools.pairwise(waypoints):
        if tau <= b.t:
            f = (tau - a.t) / (b.t - a.t) if b.t > a.t else 1.0
            xyz = (1.0 - f) * a.xyz + f * b.xyz
            quat = quat_nlerp(a.quat, b.quat, f)
            return EEPose(xyz, quat), (1.0 - f) * a.gripper + f * b.gripper
    w = waypoints[-1]
    return EEPose(w.xyz, w.quat), w.gripper


class ScriptedExpert:
    """Closed-loop IK expert of ``sim``'s task at ``speed`` (call :meth:`reset` after sim.reset).

    Args:
        sim: the joint-control simulator (already reset).
        speed: plan clock factor v (2.0 = twice as fast).
        lead: how many control steps ahead of the current one the arm targets are taken
            (compensates the position servos' lag).
        gripper_lead: same for the gripper command.
    """

    def __init__(self, sim: AlohaSim, speed: float, lead: float = 1.0, gripper_lead: float = 0.0):
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed!r}")
        self.sim = sim
        self.speed = float(speed)
        self.lead = float(lead)
        self.gripper_lead = float(gripper_lead)
        m = sim.physics.model.ptr
        self.ik = {arm: ArmIK(m, arm, sim.arm_qpos_idx[arm], sim.arm_dof_idx[arm]) for arm in ARMS}
        self.plan: dict[str, list[Waypoint]] | None = None
        self.last_ik_error = {arm: 0.0 for arm in ARMS}

    def reset(self) -> None:
        """Build the episode's plan from the sim's initial object state and arm poses."""
        if self.sim.initial_env_state is None:
            raise RuntimeError("reset the sim before the expert")
        qpos = self.sim.physics.data.qpos.copy()
        start = {arm: self.ik[arm].ee_pose(qpos) for arm in ARMS}
        self.plan = self.sim.task.plan(self.sim.initial_env_state.copy(), start)
        for arm in ARMS:
            wps = self.plan[arm]
            if not wps or wps[0].t != 0:
                raise ValueError(f"{self.sim.task.name}: plan[{arm!r}] must start at t=0")

    def targets(self, step: int) -> dict[str, tuple[EEPose, float]]:
        tau = self.speed * (step + self.lead)
        tau_g = self.speed * (step + self.gripper_lead)
        out = {}
        for arm in ARMS:
            pose, g = interpolate(self.plan[arm], tau)
            if tau_g != tau:
                _, g = interpolate(self.plan[arm], tau_g)
            out[arm] = (pose, g)
        return out

    def act(self, step: int) -> np.ndarray:
        """The 14-dim action for control step ``step`` from the current physics state."""
        if self.plan is None:
            raise RuntimeError("call reset() first")
        qpos = self.sim.physics.data.qpos.copy()
        action = np.empty(14)
        for k, (arm, (pose, g)) in enumerate(self.targets(step).items()):
            q, err = self.ik[arm].solve(qpos, pose)
            self.last_ik_error[arm] = err
            action[7 * k : 7 * k + 6] = q
            action[7 * k + 6] = g
        return action


# ----- episode runner ---------------------------------------------------------------------------
_SIM_CACHE: dict[tuple, AlohaSim] = {}
_SIM_CACHE_MAX = 4


def get_sim(
    task: str,
    cameras: Sequence[str] = (),
    image_hw: tuple[int, int] | None = None,
    render: RenderSettings | dict | None = None,
    settle_steps: int = DEFAULT_SETTLE_STEPS,
) -> AlohaSim:
    """A simulator for these settings, reused across calls in this process (small cache).

    Reuse is safe: every episode starts with ``mj_resetData``, and a reused simulator gives
    bit-identical episodes to a fresh one (tested).
    """
    settings = RenderSettings.from_dict(render)
    hw = tuple(int(v) for v in image_hw) if image_hw is not None else None
    key = (task, tuple(cameras), hw, settings, settle_steps)  # settings are hashable
    sim = _SIM_CACHE.get(key)
    if sim is None:
        sim = AlohaSim(
            task, cameras=list(cameras), image_hw=hw, render=settings, settle_steps=settle_steps
        )
        if len(_SIM_CACHE) >= _SIM_CACHE_MAX:  # drop the oldest (freed once unreferenced)
            _SIM_CACHE.pop(next(iter(_SIM_CACHE)))
        _SIM_CACHE[key] = sim
    return sim


def run_expert_episode(
    task: str,
    seed: int,
    speed: float,
    cameras: Sequence[str] = (),
    image_hw: tuple[int, int] | None = None,
    hold_steps: int = DEFAULT_HOLD_STEPS,
    render: RenderSettings | dict | None = None,
    *,
    settle_steps: int = DEFAULT_SETTLE_STEPS,
    sim: AlohaSim | None = None,
) -> dict[str, Any]:
    """Roll out the scripted expert of ``task`` for one seeded episode at speed ``speed``.

    The scene is ``AlohaSim.reset(seed)``'s, settled for ``settle_steps`` control steps before
    row 0 (envs/sim.py): the expert plans from the objects at rest. The episode has ``T =
    ceil(base_episode_len / speed) + hold_steps`` steps. Row ``t`` of the observation arrays is
    the observation *before* action ``t`` (ACT convention) and ``reward[t]`` the reward right
    after action ``t``.

    Returns a dict with ``qpos``, ``qvel``, ``action`` (T, 14) float32, ``env_state`` (T, S)
    float32, ``images`` {cam: (T, H, W, 3) uint8}, ``reward`` (T,) int64, ``success`` (bool:
    max reward == task max), ``max_reward`` (int), ``first_success_step`` (int, -1 if none), and
    the settings ``task, seed, speed, hold_steps, settle_steps, base_episode_len, cameras,
    image_hw, render``.
    Unknown task / camera names raise ValueError listing the valid names.
    """
    if not np.isfinite(speed) or not speed > 0:
        raise ValueError(f"speed must be a positive number, got {speed!r}")
    if int(hold_steps) != hold_steps or hold_steps < 0:
        raise ValueError(f"hold_steps must be an int >= 0, got {hold_steps!r}")
    if sim is None:
        sim = get_sim(task, cameras, image_hw, render, settle_steps)
    elif (sim.task.name, list(sim.camera_names), sim.settle_steps) != (
        task,
        list(cameras),
        settle_steps,
    ):
        raise ValueError("the given sim does not match task/cameras/settle_steps")
    t_len = episode_length(sim.task.base_episode_len, speed, int(hold_steps))
    sim.reset(seed=int(seed))
    expert = ScriptedExpert(sim, speed)
    expert.reset()

    arrays = _record(sim, expert, t_len)
    reward = arrays["reward"]
    max_reward = int(reward.max()) if t_len else 0
    hit = np.flatnonzero(reward >= sim.task.max_reward)
    return {
        **arrays,
        "success": bool(max_reward >= sim.task.max_reward),
        "max_reward": max_reward,
        "first_success_step": int(hit[0]) if hit.size else -1,
        "task": sim.task.name,
        "seed": int(seed),
        "speed": float(speed),
        "hold_steps": int(hold_steps),
        "settle_steps": sim.settle_steps,
        "base_episode_len": int(sim.task.base_episode_len),
        "cameras": list(sim.camera_names),
        "image_hw": tuple(sim.image_hw) if sim.camera_names else None,
        "render": sim.render_settings.as_dict(),
    }


def _record(sim: AlohaSim, expert: ScriptedExpert, t_len: int) -> dict[str, Any]:
    """Step the expert `t_len` times: the observation before each action, the action, and the
    reward after it (qpos, qvel, action, env_state, images, reward)."""
    qpos = np.empty((t_len, 14), np.float32)
    qvel = np.empty((t_len, 14), np.float32)
    action = np.empty((t_len, 14), np.float32)
    env_state = np.empty((t_len, sim.task.env_state_dim), np.float32)
    reward = np.empty(t_len, np.int64)
    h, w = sim.image_hw
    images = {c: np.empty((t_len, h, w, 3), np.uint8) for c in sim.camera_names}
    for t in range(t_len):
        qpos[t] = sim.qpos14()
        qvel[t] = sim.qvel14()
        env_state[t] = sim.env_state()
        sim.render_into(images, t)
        action[t] = expert.act(t)
        sim.set_action(action[t].astype(np.float64))  # execute exactly what is recorded
        sim.step_physics()
        reward[t] = sim.reward()
    return {
        "qpos": qpos,
        "qvel": qvel,
        "action": action,
        "env_state": env_state,
        "images": images,
        "reward": reward,
    }


def run_experts_table(
    tasks: Sequence[str],
    speeds: Sequence[float],
    episodes: int,
    seed0: int = 0,
    hold_steps: int = DEFAULT_HOLD_STEPS,
    details: bool = False,
    progress: Callable[[dict[str, Any]], None] | None = None,
    settle_steps: int = DEFAULT_SETTLE_STEPS,
) -> list[dict[str, Any]]:
    """Scripted-expert success per (task, speed) over seeds ``seed0 .. seed0 + episodes - 1``.

    Returns rows ``{"task", "speed", "episodes", "successes"}`` (no cameras are rendered). With
    ``details`` each row also has ``max_reward_counts`` (episodes per max reward 0..4) and
    ``failed_seeds``. ``progress`` is called with each finished row.
    """
    if int(episodes) != episodes or episodes < 0:
        raise ValueError(f"episodes must be an int >= 0, got {episodes!r}")
    for v in speeds:
        if not np.isfinite(v) or not v > 0:
            raise ValueError(f"speeds must be positive, got {v!r}")
    # validates every task name before any work
    sims = {t: get_sim(t, settle_steps=settle_steps) for t in tasks}
    rows = []
    for task in tasks:
        for v in speeds:
            counts = [0] * (sims[task].task.max_reward + 1)
            failed = []
            for i in range(int(episodes)):
                ep = run_expert_episode(
                    task,
                    seed0 + i,
                    v,
                    hold_steps=hold_steps,
                    settle_steps=settle_steps,
                    sim=sims[task],
                )
                counts[ep["max_reward"]] += 1
                if not ep["success"]:
                    failed.append(seed0 + i)
            row: dict[str, Any] = {
                "task": task,
                "speed": float(v),
                "episodes": int(episodes),
                "successes": int(episodes) - len(failed),
            }
            if details:
                row["max_reward_counts"] = counts
                row["failed_seeds"] = failed
            rows.append(row)
            if progress is not None:
                progress(row)
    return rows


def _csv(kind: Callable[[str], Any], text: str) -> list:
    try:
        return [kind(x) for x in text.split(",") if x.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc


def main_experts(argv: Sequence[str] | None = None) -> int:
    """``hactvq experts --tasks t1,t2 --speeds 0.5,2.0 --episodes N [--seed0 S]
    [--settle-steps K] [--json]``."""
    p = argparse.ArgumentParser(prog="hactvq experts", description=main_experts.__doc__)
    p.add_argument("--tasks", type=lambda s: _csv(str, s), default=["transfer_cube", "insertion"])
    p.add_argument("--speeds", type=lambda s: _csv(float, s), default=[0.5, 1.0, 2.0])
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed0", type=int, default=0)
    p.add_argument("--hold-steps", type=int, default=DEFAULT_HOLD_STEPS)
    p.add_argument(
        "--settle-steps",
        type=int,
        default=DEFAULT_SETTLE_STEPS,
        help="control steps the objects settle before each episode (sim.settle_steps)",
    )
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = p.parse_args(list(argv) if argv is not None else None)

    def show(row: dict[str, Any]) -> None:
        if not args.json:
            n, s = row["episodes"], row["successes"]
            rate = s / n if n else float("nan")
            stages = " ".join(f"{r}:{c}" for r, c in enumerate(row["max_reward_counts"]))
            print(
                f"{row['task']:<14} v={row['speed']:<5g} {s:>4}/{n:<4} ({rate:6.1%})  "
                f"max-reward counts {stages}  failed seeds {row['failed_seeds'][:10]}",
                flush=True,
            )

    rows = run_experts_table(
        args.tasks,
        args.speeds,
        args.episodes,
        args.seed0,
        args.hold_steps,
        True,
        show,
        settle_steps=args.settle_steps,
    )
    if args.json:
        print(json.dumps(rows, indent=2))
    return 0 if all(r["successes"] == r["episodes"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main_experts())
