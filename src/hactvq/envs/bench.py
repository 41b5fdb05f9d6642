"""Throughput of scripted-expert episode generation vs the raw MuJoCo step(+render) loop.

``raw`` replays an expert episode's actions with nothing but ``ctrl`` writes, ``mj_step`` x 10
and (with a camera) one persistent-camera render per control step; ``expert`` is
:func:`run_expert_episode` (IK expert, observations, reward, recording). Both use the same task,
seeds, physics and render settings on this machine.

``env_step`` is what a rollout pays: milliseconds per control step of the gymnasium environment
without a camera and with one, the two environments stepped alternately with the same actions so
that both see the same load of a shared machine; their difference is the camera's frame.
``--preset image`` times the image preset's camera, size and render settings (conf/image.yaml).

Where a frame's time goes (headless EGL on Mesa's llvmpipe, issue 25): nearly all of it is
``mjr_render`` transforming and lighting the arms' ~60k mesh triangles, about 0.1 ms per 1000
triangles on a quiet core, whatever the image size (60x80 and 120x160 cost alike); the scene
update, the context switch to dm_control's render thread, the pixel read-back and the flip
together are under 0.2 ms. ``--mesh-detail F`` draws decimated copies of the meshes instead
(``RenderSettings.mesh_detail``, envs/meshes.py): at the image preset, the five settings' cameras
rendered in turn over a transfer_cube expert episode (840 frames, a loaded 2-core machine, two
runs), a frame cost 0.64-0.65 of the full meshes' at 0.5 (32k triangles drawn of 61k), 0.47-0.48
at 0.25 (23k), 0.41-0.43 at 0.1 (19k); below 0.25 little more goes, as the simplifier stops at
5400 of a gripper's 9000 triangles (a third of them slivers it will not collapse further).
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
from hactvq.envs.gym_env import AlohaGymEnv
from hactvq.envs.render import RenderSettings, render_backend_info
from hactvq.envs.sim import N_SUBSTEPS

DEFAULT_ENV_STEPS = 200
"""Control steps of the gym-environment figure: half a speed-1 transfer_cube episode."""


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


def env_step_ms(
    task: str,
    camera: str,
    image_hw: tuple[int, int],
    render: RenderSettings | dict | None = None,
    steps: int = DEFAULT_ENV_STEPS,
    speed: float = 1.0,
    seed: int = 0,
) -> dict[str, float]:
    """Milliseconds per ``AlohaGymEnv.step`` without a camera and with ``camera`` at ``image_hw``.

    Both environments replay the first ``steps`` actions of the scripted expert's episode
    ``seed`` (fewer if the episode is shorter), one step of each in turn: a load that comes and
    goes on a shared machine falls on both, so their difference, ``frame_ms``, is the camera's.
    """
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    settings = RenderSettings.from_dict(render)
    actions = run_expert_episode(task, seed, speed, [], None, render=settings)["action"]
    actions = actions[: int(steps)].astype(np.float64)
    envs = {
        "no_camera": AlohaGymEnv(task),
        "one_camera": AlohaGymEnv(
            task, cameras=[camera], image_hw=image_hw, render_settings=settings
        ),
    }
    spent = dict.fromkeys(envs, 0.0)
    try:
        for env in envs.values():
            env.reset(seed=seed)
        for a in actions:
            for name, env in envs.items():
                t0 = time.perf_counter()
                env.step(a)
                spent[name] += time.perf_counter() - t0
    finally:
        for env in envs.values():
            env.close()
    ms = {name: 1e3 * t / len(actions) for name, t in spent.items()}
    return {
        "steps": len(actions),
        "no_camera_ms": ms["no_camera"],
        "one_camera_ms": ms["one_camera"],
        "frame_ms": ms["one_camera"] - ms["no_camera"],
    }


def run_benchmark(
    task: str = "transfer_cube",
    episodes: int = 3,
    speed: float = 1.0,
    camera: str = "top",
    image_hw: tuple[int, int] = (120, 160),
    hold_steps: int = DEFAULT_HOLD_STEPS,
    render: RenderSettings | dict | None = None,
    env_steps: int = DEFAULT_ENV_STEPS,
) -> dict[str, Any]:
    """Steps/s of expert generation and of the raw loop, without and with one camera, and ms per
    gym-environment step without and with the camera (:func:`env_step_ms`)."""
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
    out["env_step"] = env_step_ms(task, camera, image_hw, settings, env_steps, speed)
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
    e = res["env_step"]
    lines.append(
        f"  gym env step ({e['steps']} steps, alternating)  no camera {e['no_camera_ms']:.2f} ms   "
        f"1 camera {e['one_camera_ms']:.2f} ms   frame {e['frame_ms']:.2f} ms"
    )
    return "\n".join(lines)


def preset_camera(preset: str, conf_dir: str = "conf") -> dict[str, Any]:
    """The first camera, image size and render settings of a conf/ preset's ``sim`` section."""
    from hactvq.config import compose_profile, validate

    # a ConfigError (a ValueError) is the tool's one-line error (cli._guarded)
    sim = validate(compose_profile(preset, conf_dir), source=f"conf/{preset}.yaml").sim
    if not sim.cameras:
        raise ValueError(f"conf/{preset}.yaml: sim.cameras is empty")
    return {
        "camera": sim.cameras[0],
        "image_hw": (sim.image_height, sim.image_width),
        "render": sim.render.model_dump(),
    }


def main_bench(argv: Sequence[str] | None = None) -> int:
    """``hactvq sim-bench [--task T] [--episodes N] [--speed V] [--camera C] [--preset NAME]
    [--mesh-detail F] [--env-steps N] [--json]``; ``--preset image``: the image preset's camera,
    size and render settings (default: top at 120x160, the default render settings);
    ``--mesh-detail``: those settings with ``mesh_detail`` F (decimated meshes drawn)."""
    p = argparse.ArgumentParser(prog="hactvq sim-bench", description=main_bench.__doc__)
    p.add_argument("--task", default="transfer_cube")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--speed", type=float, default=1.0)
    p.add_argument("--camera", help="default: the preset's first camera, else top")
    p.add_argument("--preset", help="a conf/ preset (run from the repository), e.g. image")
    p.add_argument(
        "--mesh-detail",
        type=float,
        help="fraction of their triangles the drawn meshes keep, in (0, 1]",
    )
    p.add_argument("--env-steps", type=int, default=DEFAULT_ENV_STEPS)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(list(argv) if argv is not None else None)
    cam: dict[str, Any] = {"camera": "top", "image_hw": (120, 160), "render": None}
    if args.preset:
        cam = preset_camera(args.preset)
    camera = args.camera or cam["camera"]
    if args.mesh_detail is not None:
        # RenderSettings checks the range: a bad value is the tool's one-line error
        cam["render"] = {**(cam["render"] or {}), "mesh_detail": args.mesh_detail}
    res = run_benchmark(
        args.task,
        args.episodes,
        args.speed,
        camera,
        cam["image_hw"],
        render=cam["render"],
        env_steps=args.env_steps,
    )
    if args.preset:
        res["preset"] = args.preset
    print(json.dumps(res, indent=2) if args.json else format_benchmark(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main_bench())
