"""The paper's own sim tasks: cube_stack and cube_drop (scenes, randomization, reward, experts)."""

from __future__ import annotations

import itertools
import os

import mujoco
import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from hactvq.envs import GYM_IDS, make_task
from hactvq.envs.experts import ScriptedExpert, get_sim, run_expert_episode
from hactvq.envs.sim import START_QPOS14
from hactvq.envs.tasks import cube_drop, cube_stack
from hactvq.envs.tasks.base import GYM_ALOHA_ASSETS_DIR, upright_pose

NEW_TASKS = ("cube_stack", "cube_drop")
SCENE_OBJECTS = {
    "cube_stack": {
        "joints": ("red_box_joint", "green_box_joint"),
        "bodies": ("red_box", "green_box"),
        "geoms": ("red_box", "green_box"),
    },
    "cube_drop": {
        "joints": ("basket_joint", "cube_joint"),
        "bodies": ("basket", "cube"),
        "geoms": (*cube_drop.BASKET_GEOMS, "cube"),
    },
}


def settle(sim, env_state, steps: int = 25, qvel: dict[str, np.ndarray] | None = None) -> int:
    """Place the objects, hold the arms at the start pose for ``steps`` steps; the last reward."""
    sim.reset(env_state=np.asarray(env_state, dtype=np.float64))
    for joint, v in (qvel or {}).items():
        m = sim.physics.model
        adr = int(m.jnt_dofadr[m.name2id(joint, "joint")])
        sim.physics.data.qvel[adr : adr + 6] = v
    reward = 0
    for _ in range(steps):
        _, reward = sim.step(START_QPOS14)
    return reward


def pose(xyz, quat=(1.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    return np.concatenate([np.asarray(xyz, dtype=np.float64), quat])


# ----- scenes -----------------------------------------------------------------------------------
@pytest.mark.parametrize("task", NEW_TASKS)
def test_scene_loads_with_expected_objects(task):
    sim = get_sim(task)
    m = sim.physics.model
    spec = SCENE_OBJECTS[task]
    assert m.nq == 16 + 14 and m.nv == 16 + 12 and m.nu == 16
    assert make_task(task).object_joints == spec["joints"]
    for j in spec["joints"]:
        assert m.jnt_type[m.name2id(j, "joint")] == mujoco.mjtJoint.mjJNT_FREE
    for name in (*spec["bodies"], "table", "vx300s_left/gripper_link", "vx300s_right/gripper_link"):
        assert m.name2id(name, "body") >= 0
    for g in spec["geoms"]:
        assert m.name2id(g, "geom") >= 0
    # the robot free-joint layout: the objects' qpos follow the 16 robot joints
    slices = make_task(task).object_qpos_slices(sim.physics)
    assert [s.start for s in slices] == [16, 23]
    names = make_task(task).env_state_names()
    assert len(names) == 14 and names[0] == f"{spec['joints'][0]}.x"
    assert names[7] == f"{spec['joints'][1]}.x"


@pytest.mark.parametrize("task", NEW_TASKS)
def test_actuators_are_transfer_cubes(task):
    """Same 16 joint-position actuators (joints, gains, ranges) as gym-aloha's reference scene."""
    ref = mujoco.MjModel.from_xml_path(
        str(GYM_ALOHA_ASSETS_DIR / "bimanual_viperx_transfer_cube.xml")
    )
    m = get_sim(task).physics.model.ptr

    def table(model):
        rows = []
        for a in range(model.nu):
            joint = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, model.actuator_trnid[a, 0])
            rows.append(
                (
                    joint,
                    *np.round(model.actuator_gainprm[a, :3], 6),
                    *np.round(model.actuator_biasprm[a, :3], 6),
                    *np.round(model.actuator_ctrlrange[a], 6),
                    *np.round(model.actuator_forcerange[a], 6),
                    int(model.actuator_forcelimited[a]),
                )
            )
        return rows

    assert table(m) == table(ref)
    assert m.opt.timestep == pytest.approx(0.002)


def test_gym_ids():
    import gymnasium as gym

    assert GYM_IDS["cube_stack"] == "hactvq/CubeStack-v0"
    assert GYM_IDS["cube_drop"] == "hactvq/CubeDrop-v0"
    for task in NEW_TASKS:
        env = gym.make(GYM_IDS[task])
        obs, info = env.reset(seed=3)
        assert obs["env_state"].shape == (14,)
        # drawn resting on the table: settling moves them by contact penetration only
        np.testing.assert_allclose(
            obs["env_state"],
            make_task(task).sample_env_state(np.random.default_rng(3)),
            atol=1e-6,
        )
        obs, reward, terminated, truncated, info = env.step(START_QPOS14)
        assert reward == 0 and not terminated and not truncated and not info["is_success"]
        env.close()


# ----- randomization ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("task", "ranges"),
    [
        (
            "cube_stack",
            [
                (cube_stack.RED_X, cube_stack.RED_Y, cube_stack.CUBE_Z),
                (cube_stack.GREEN_X, cube_stack.GREEN_Y, cube_stack.CUBE_Z),
            ],
        ),
        (
            "cube_drop",
            [
                (cube_drop.BASKET_X, cube_drop.BASKET_Y, cube_drop.BASKET_Z),
                (cube_drop.CUBE_X, cube_drop.CUBE_Y, cube_drop.CUBE_Z),
            ],
        ),
    ],
)
def test_randomization_reproducible_and_in_range(task, ranges):
    t = make_task(task)
    states = np.stack([t.sample_env_state(np.random.default_rng(s)) for s in range(300)])
    again = np.stack([t.sample_env_state(np.random.default_rng(s)) for s in range(300)])
    np.testing.assert_array_equal(states, again)
    assert len({tuple(s) for s in states}) == 300  # seeds differ
    for k, (xr, yr, zr) in enumerate(ranges):
        xyz = states[:, 7 * k : 7 * k + 3]
        for axis, (lo, hi) in enumerate((xr, yr, zr)):
            assert np.all(xyz[:, axis] >= lo - 1e-12) and np.all(xyz[:, axis] <= hi + 1e-12)
            if hi > lo:  # actually spread over the range
                assert xyz[:, axis].max() - xyz[:, axis].min() > 0.8 * (hi - lo)
        np.testing.assert_array_equal(
            states[:, 7 * k + 3 : 7 * k + 7], [[1.0, 0.0, 0.0, 0.0]] * 300
        )
    # the objects start at rest where they were put: the sampled state is the settled one
    sim = get_sim(task)
    settle(sim, states[0], steps=10)
    np.testing.assert_allclose(sim.env_state(), states[0], atol=2e-3)


# ----- reward staging on hand-posed states ------------------------------------------------------
def test_cube_stack_reward_on_posed_states():
    sim = get_sim("cube_stack")
    c = cube_stack.CENTRE
    h = cube_stack.CUBE_HALF
    red_centre = pose([c[0], c[1], h])
    green_on_red = pose([c[0] + 0.005, c[1] - 0.004, 3 * h + 1e-4])
    # start state: nothing done
    assert settle(sim, [*pose([0.15, 0.5, h]), *pose([-0.15, 0.5, h])]) == 0
    # green resting on red at the centre, nothing touching them, still: success
    assert settle(sim, [*red_centre, *green_on_red]) == 4
    assert make_task("cube_stack").is_success(4)
    # green beside red on the table: red placed only
    assert settle(sim, [*red_centre, *pose([c[0] - 0.06, c[1], h])]) == 2
    # the stack away from the centre: not placed, so no stage
    assert settle(sim, [*pose([0.15, 0.45, h]), *pose([0.15, 0.45, 3 * h + 1e-4])]) == 0
    # green on red but still moving: stacked (3), not yet stable
    r = settle(
        sim, [*red_centre, *green_on_red], steps=1, qvel={"green_box_joint": [0, 0.3, 0, 0, 0, 0]}
    )
    assert r == 3
    # green on red but shifted off its middle beyond STACK_XY_TOL (still supported): not 4
    shifted = pose([c[0] + cube_stack.STACK_XY_TOL + 0.003, c[1], 3 * h + 1e-4])
    assert settle(sim, [*red_centre, *shifted], steps=5) < 4
    # red upside down at the centre with green on it is still a stack (a cube is a cube)
    flipped = pose([c[0], c[1], h], (0.0, 1.0, 0.0, 0.0))
    assert settle(sim, [*flipped, *green_on_red]) == 4


def test_cube_stack_flags_gripper_contact():
    """A gripper touching the stack means not released: the flag and reward follow contacts."""
    sim = get_sim("cube_stack")
    t = make_task("cube_stack")
    c, h = cube_stack.CENTRE, cube_stack.CUBE_HALF
    settle(sim, [*pose([c[0], c[1], h]), *pose([c[0], c[1], 3 * h + 1e-4])])
    flags = t.stage_flags(sim.physics, sim.contacts())
    assert flags["stacked"] and flags["released"] and flags["still"] and flags["red_placed"]

    class Fake:  # the same state with a left finger touching the green cube
        def touch(self, a, b):
            la = {a} if isinstance(a, str) else set(a)
            lb = {b} if isinstance(b, str) else set(b)
            pairs = {
                frozenset(("green_box", "red_box")),
                frozenset(("red_box", "table")),
                frozenset(("green_box", "vx300s_left/10_left_gripper_finger")),
            }
            return any(frozenset((x, y)) in pairs for x in la for y in lb)

    assert not t.stage_flags(sim.physics, Fake())["released"]
    assert t.reward(sim.physics, Fake()) == 3


def test_cube_drop_reward_on_posed_states():
    sim = get_sim("cube_drop")
    basket = pose([-0.05, 0.5, 0.0])
    h = cube_drop.CUBE_HALF
    floor = cube_drop.BASKET_FLOOR_TOP
    assert settle(sim, [*pose([-0.15, 0.5, 0.0]), *pose([0.15, 0.5, h])]) == 0
    # cube resting inside the basket, basket resting on the table: success
    assert settle(sim, [*basket, *pose([-0.04, 0.51, floor + h + 1e-4])]) == 4
    # cube on the table beside the basket: not inside
    assert settle(sim, [*basket, *pose([0.06, 0.5, h])]) == 0
    # rotated basket (yaw 90 deg): the inside test works in the basket's frame
    yaw = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])
    assert settle(sim, [*pose([-0.05, 0.5, 0.0], yaw), *pose([-0.03, 0.47, floor + h + 1e-4])]) == 4
    # basket lying on its side with the cube "inside" its walls: not upright, no success
    side = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])
    side_state = [*pose([-0.05, 0.5, 0.07], side), *pose([-0.05, 0.53, 0.05])]
    sim.reset(env_state=np.asarray(side_state))
    assert not make_task("cube_drop").stage_flags(sim.physics, sim.contacts())["basket_upright"]
    assert sim.reward() < 4


# ----- experts ----------------------------------------------------------------------------------
@pytest.mark.parametrize("task", NEW_TASKS)
@pytest.mark.parametrize("speed", [0.5, 2.0])
def test_expert_succeeds_with_ordered_stages(task, speed):
    base = make_task(task).base_episode_len
    for seed in (0, 1):
        ep = run_expert_episode(task, seed, speed)
        assert ep["success"], (task, speed, seed, np.bincount(ep["reward"], minlength=5))
        assert len(ep["reward"]) == int(np.ceil(base / speed)) + ep["hold_steps"]
        firsts = [int(np.flatnonzero(ep["reward"] >= r)[0]) for r in range(1, 5)]
        assert firsts == sorted(firsts)
        assert ep["reward"][-1] == 4  # the result still stands at the end of the episode
        assert ep["first_success_step"] == firsts[-1]


def test_expert_time_scales_with_speed():
    slow = run_expert_episode("cube_drop", 5, 0.5)["first_success_step"]
    fast = run_expert_episode("cube_drop", 5, 2.0)["first_success_step"]
    assert fast > 0 and slow > 0
    assert slow / fast == pytest.approx(4.0, rel=0.05)


@pytest.mark.parametrize("task", NEW_TASKS)
def test_plan_follows_env_state(task):
    """The plan spans t = 0 .. base_episode_len and grasps the objects where env_state puts them."""
    t = make_task(task)
    if task == "cube_stack":
        es = np.concatenate([upright_pose([0.12, 0.57, 0.02]), upright_pose([-0.18, 0.42, 0.02])])
        grasp = {"right": es[0:3], "left": es[7:10]}
    else:
        es = np.concatenate([upright_pose([-0.12, 0.52, 0.0]), upright_pose([0.17, 0.43, 0.02])])
        grasp = {"left": es[0:3] + cube_drop.HANDLE_POS, "right": es[7:10]}
    sim = get_sim(task)
    sim.reset(env_state=es)
    for k, body in enumerate(SCENE_OBJECTS[task]["bodies"]):
        np.testing.assert_allclose(sim.physics.named.data.xpos[body], es[7 * k : 7 * k + 3])
    expert = ScriptedExpert(sim, 1.0)
    expert.reset()
    for arm, wps in expert.plan.items():
        assert wps[0].t == 0 and wps[-1].t == t.base_episode_len
        assert all(b.t >= a.t for a, b in itertools.pairwise(wps))
        closing = next(i for i, w in enumerate(wps) if i > 1 and w.gripper == 0.0)
        np.testing.assert_allclose(wps[closing].xyz, grasp[arm], atol=1e-9)
