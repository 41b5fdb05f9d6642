"""Throughput of scripted-expert episode generation vs the raw MuJoCo step(+render) loop.

``raw`` replays an expert episode's actions with nothing but ``ctrl`` writes, ``mj_step`` x 10
and (with a camera) one persistent-camera render per control step; ``expert`` is
:func:`run_expert_episode` (IK expert, observations, reward, recording). Both use the same task,
seeds, physics and render settings on this machine.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from hactvq.envs.experts import DEFAULT_HOLD_STEPS, get_sim, run_expert_episode
from hactvq.envs.render import RenderSettings, render_backend_info
from hactvq.envs.sim import N_SUBSTEPS


def _raw_loop(sim, actions: np.ndarray, seed: int, render: bool) -> float:
    sim.reset(seed=seed)
    m, d = sim.physics.model.ptr, sim.physics.data.ptr
    cams = list(sim._cameras.values()) if render else []
    t0 = time.perf_counter()
    for a in actions:
        sim.set_action(a)
        mujoco.mj_step(m, d, nstep=N_SUBSTEPS)
        for cam in cams:
            cam.render()
    return time.perf_counter() - t0


def run_benchmark(
    task: str = "transfer_cube",
    episodes: int = 3,
    speed: float = 1.0,
    camera: str = "top",
    image_hw: tuple[int, int] = (120, 160),
    hold_steps: int = DEFAULT_HOLD_STEPS,
    render: RenderSettings | dict | None = None,
) -> dict[str, Any]:
    """Steps/s of expert generation and of the raw loop, without and with one camera."""
    settings = RenderSettings.from_dict(render)
    out: dict[str, Any] = {
        "task": task,
        "episodes": episodes,
        "speed": speed,
        "camera": camera,
        "image_hw": list(image_hw),
        "render": settings.as_dict(),
        **render_backend_info(),
    }
    for label, cams in (("no_camera", []), ("one_camera", [camera])):
        sim = get_sim(task, cams, image_hw, settings)
        run_expert_episode(task, 10_000, speed, cams, image_hw, hold_steps, settings, sim=sim)
        steps, t_exp, t_raw = 0, 0.0, 0.0
        for i in range(episodes):
            t0 = time.perf_counter()
            ep = run_expert_episode(task, i, speed, cams, image_hw, hold_steps, settings, sim=sim)
            t_exp += time.perf_counter() - t0
            t_raw += _raw_loop(sim, ep["action"].astype(np.float64), i, render=bool(cams))
            steps += len(ep["action"])
        out[label] = {
            "steps": steps,
            "expert_steps_per_s": steps / t_exp,
            "raw_steps_per_s": steps / t_raw,
            "ratio": t_raw / t_exp,
        }
    return out


def format_benchmark(res: dict[str, Any]) -> str:
    h, w = res["image_hw"]
    lines = [
        f"expert generation benchmark: task={res['task']} speed={res['speed']} "
        f"episodes={res['episodes']} render={res['render']} MUJOCO_GL={res['mujoco_gl']!r}"
    ]
    for label, name in (
        ("no_camera", "no camera"),
        ("one_camera", f"1 camera {res['camera']} {h}x{w}"),
    ):
        r = res[label]
        lines.append(
            f"  {name:<24} expert {r['expert_steps_per_s']:8.1f} steps/s   raw loop "
            f"{r['raw_steps_per_s']:8.1f} steps/s   ratio {r['ratio']:.2f}"
        )
    return "\n".join(lines)


def main_bench(argv: Sequence[str] | None = None) -> int:
    """``hactvq sim-bench [--task T] [--episodes N] [--speed V] [--camera C] [--json]``."""
    p = argparse.ArgumentParser(prog="hactvq sim-bench", description=main_bench.__doc__)
    p.add_argument("--task", default="transfer_cube")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--camera", default="top")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(list(argv) if argv is not None else None)
    res = run_benchmark(args.task, args.episodes, args.speed, args.camera)
    print(json.dumps(res, indent=2) if args.json else format_benchmark(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main_bench())
