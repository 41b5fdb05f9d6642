"""Simulation framework, ACT tasks, IK experts, speed distributions (fast: well under a minute)."""

from __future__ import annotations

import math
import os
from typing import get_args

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

# after MUJOCO_GL is set: mujoco and dm_control pick the GL backend on import
import mujoco
from dm_control import mujoco as dm_mujoco

from hactvq import config
from hactvq.envs import (
    GYM_IDS,
    RenderSettings,
    get_task_class,
    make_task,
    meshes,
    sample_speeds,
    task_names,
)
from hactvq.envs.experts import (
    episode_length,
    get_sim,
    run_expert_episode,
    run_experts_table,
)
from hactvq.envs.sim import START_QPOS14, AlohaSim, camera_names, load_physics
from hactvq.envs.tasks import TASK_REGISTRY, TaskEntry

ACT_TASKS = ("transfer_cube", "insertion")
HW = (48, 64)


def first_at_least(reward: np.ndarray, stage: int) -> int:
    hit = np.flatnonzero(reward >= stage)
    return int(hit[0]) if hit.size else -1


# ----- simulator, observations, registry ---------------------------------------------------------
@pytest.mark.parametrize(("task", "state_dim"), [("transfer_cube", 7), ("insertion", 14)])
def test_observation_shapes(task, state_dim):
    sim = get_sim(task, ["top", "left_wrist"], HW)
    obs = sim.reset(seed=0)
    assert obs["qpos"].shape == (14,) and obs["qvel"].shape == (14,)
    assert obs["env_state"].shape == (state_dim,)
    assert set(obs["images"]) == {"top", "left_wrist"}
    for img in obs["images"].values():
        assert img.shape == (*HW, 3) and img.dtype == np.uint8
        assert img.std() > 0  # a real picture, not a blank buffer
    # the servos hold the start pose against gravity while the scene settles: < 0.01 rad off
    np.testing.assert_allclose(obs["qpos"], START_QPOS14, atol=0.01)
    assert make_task(task).env_state_names()[:3] == [
        f"{make_task(task).object_joints[0]}.{c}" for c in "xyz"
    ]
    obs2, reward = sim.step(START_QPOS14)
    assert isinstance(reward, int) and obs2["qpos"].shape == (14,)


def test_randomization_ranges():
    sim = get_sim("insertion", settle_steps=0)  # the draw itself: no fall onto the table
    for seed in range(20):
        es = sim.reset(seed=seed)["env_state"]
        assert 0.1 <= es[0] <= 0.2 and 0.4 <= es[1] <= 0.6 and es[2] == 0.05
        assert -0.2 <= es[7] <= -0.1 and 0.4 <= es[8] <= 0.6
        np.testing.assert_array_equal(es[3:7], [1, 0, 0, 0])
    sim = get_sim("transfer_cube", settle_steps=0)
    poses = np.array([sim.reset(seed=s)["env_state"][:2] for s in range(20)])
    assert poses[:, 0].min() >= 0.0 and poses[:, 0].max() <= 0.2
    assert poses[:, 1].min() >= 0.4 and poses[:, 1].max() <= 0.6
    assert len(np.unique(poses[:, 0])) == 20


def test_gym_reset_reproducible_and_matches_expert():
    import gymnasium as gym

    assert GYM_IDS["transfer_cube"] == "hactvq/TransferCube-v0"
    env = gym.make("hactvq/TransferCube-v0", cameras=["top"], image_hw=HW)
    o1, info = env.reset(seed=7)
    env.step(env.unwrapped.sim.qpos14())
    o2, _ = env.reset(seed=7)
    o3, _ = env.reset(seed=8)
    for k in ("qpos", "qvel", "env_state"):
        np.testing.assert_array_equal(o1[k], o2[k])
    np.testing.assert_array_equal(o1["images"]["top"], o2["images"]["top"])
    assert not np.array_equal(o1["env_state"], o3["env_state"])
    assert info["seed"] == 7 and env.observation_space.contains(o1)
    ep = run_expert_episode("transfer_cube", 7, 2.0)
    np.testing.assert_array_equal(ep["env_state"][0], o1["env_state"].astype(np.float32))
    _, r, term, trunc, info = env.step(env.unwrapped.sim.qpos14())
    assert r == 0.0 and not term and not trunc and info["is_success"] is False
    env.close()


def test_gym_ids_registered_for_all_tasks():
    import gymnasium as gym

    for name in task_names():
        assert TASK_REGISTRY[name].gym_id in gym.envs.registry
    env = gym.make("hactvq/Insertion-v0", max_episode_steps=3)
    env.reset(seed=0)
    a = env.unwrapped.sim.qpos14()
    assert [env.step(a)[3] for _ in range(3)] == [False, False, True]
    env.close()


@pytest.mark.parametrize("name", task_names())
def test_registry_static_facts_match_the_task(name):
    """config.py checks params against the registry's copy; it must be the simulation's truth."""
    task = make_task(name)
    entry = TASK_REGISTRY[name]
    assert entry.base_episode_len == task.base_episode_len
    assert entry.cameras == tuple(camera_names(load_physics(task)))


def test_config_task_names_are_the_registry():
    assert set(get_args(config.Task)) == set(TASK_REGISTRY)


def test_missing_task_module_is_a_clear_error(monkeypatch):
    ghost = TaskEntry("hactvq.envs.tasks.ghost", "G", "x", base_episode_len=1, cameras=())
    monkeypatch.setitem(TASK_REGISTRY, "ghost", ghost)
    get_task_class.cache_clear()
    with pytest.raises(ValueError, match=r"ghost.*cannot be imported"):
        make_task("ghost")
    get_task_class.cache_clear()


def test_unknown_task_and_camera():
    with pytest.raises(ValueError, match=r"unknown task 'nope'.*transfer_cube.*insertion"):
        run_expert_episode("nope", 0, 1.0)
    with pytest.raises(ValueError, match=r"unknown camera 'nocam'.*top"):
        run_expert_episode("transfer_cube", 0, 1.0, cameras=["nocam"], image_hw=HW)
    with pytest.raises(ValueError, match="speed"):
        run_expert_episode("transfer_cube", 0, 0.0)
    with pytest.raises(ValueError, match="hold_steps"):
        run_expert_episode("transfer_cube", 0, 1.0, hold_steps=-1)
    with pytest.raises(ValueError, match="unknown task"):
        run_experts_table(["transfer_cube", "nope"], [1.0], 1)


def test_render_settings_round_trip():
    rs = RenderSettings()
    assert rs.as_dict() == {"shadows": False, "multisamples": 0, "fovy": {}, "mesh_detail": 1.0}
    assert RenderSettings.from_dict(rs.as_dict()) == rs
    # a store written before mesh_detail existed renders as it did: the scene's meshes
    assert RenderSettings.from_dict({"shadows": False, "multisamples": 0, "fovy": {}}) == rs
    assert RenderSettings.from_dict({"shadows": True, "multisamples": 4}).shadows is True
    with pytest.raises(ValueError, match="shadow"):
        RenderSettings.from_dict({"shadow": True})
    sim = get_sim("transfer_cube", ["top"], HW)
    assert sim.physics.model.light_castshadow.sum() == 0
    assert sim.physics.model.vis.quality.offsamples == 0


def _red_pixels(image: np.ndarray) -> int:
    r, g, b = (image[..., i].astype(int) for i in range(3))
    return int(((r > 150) & (g < 80) & (b < 80)).sum())


def test_a_narrower_field_of_view_shows_the_cube_larger():
    """render.fovy zooms a camera: at 60x80 gym-aloha's top camera (78 degrees) shows the cube
    over 2-4 pixels, too few for a CNN to find (conf/image.yaml); 50 degrees over 12."""
    zoomed = RenderSettings.from_dict({"fovy": {"top": 50}})
    assert RenderSettings.from_dict(zoomed.as_dict()) == zoomed and hash(zoomed) == hash(
        RenderSettings.from_dict({"fovy": {"top": 50.0}})
    )
    red = []
    for render in (None, zoomed):
        sim = get_sim("transfer_cube", ["top"], (60, 80), render)
        sim.reset(seed=0)
        red.append(_red_pixels(sim.render_images()["top"]))
    assert 0 < red[0] <= 4 and red[1] >= 3 * red[0], red
    with pytest.raises(ValueError, match="no camera 'nope'"):
        AlohaSim("transfer_cube", cameras=["top"], image_hw=(60, 80), render={"fovy": {"nope": 40}})
    with pytest.raises(ValueError, match=r"fovy.top must be in \(0, 180\)"):
        RenderSettings.from_dict({"fovy": {"top": 180}})


# ----- decimated visual meshes (render.mesh_detail, envs/meshes.py) -----------------------------
IMAGE_RENDER = {"fovy": {"top": 50}}  # the image preset's camera (conf/image.yaml)
COLLIDER_FIELDS = (
    "type",
    "contype",
    "conaffinity",
    "size",
    "pos",
    "quat",
    "friction",
    "solref",
    "solimp",
    "margin",
    "condim",
    "bodyid",
)


def _drawn_triangles(model) -> int:
    """Triangles of the mesh geoms the cameras draw (groups 0-2)."""
    return sum(
        int(model.mesh_facenum[model.geom_dataid[g]])
        for g in range(model.ngeom)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and model.geom_group[g] < 3
    )


def test_mesh_detail_one_renders_the_plain_scene():
    task = make_task("transfer_cube")
    xml, assets = task.scene(1.0)
    assert xml == task.scene_xml_string() and assets == task.scene_assets()
    sim = AlohaSim("transfer_cube", ["top"], (60, 80), {**IMAGE_RENDER, "mesh_detail": 1.0})
    sim.reset(seed=0)
    plain = dm_mujoco.Physics.from_xml_string(task.scene_xml_string(), task.scene_assets())
    RenderSettings.from_dict(IMAGE_RENDER).apply(plain)
    plain.data.qpos[:] = sim.physics.data.qpos
    plain.forward()
    frame = plain.render(60, 80, camera_id="top")
    np.testing.assert_array_equal(sim.render_images()["top"], frame)
    sim.close()


def test_decimated_meshes_draw_fewer_triangles_and_collide_as_before(tmp_path, monkeypatch):
    monkeypatch.setenv("HACTVQ_MESH_CACHE", str(tmp_path))  # decimated here, not read back
    meshes._rewrite.cache_clear()
    meshes.decimated_stl.cache_clear()
    full = load_physics(make_task("transfer_cube")).model
    low = load_physics(make_task("transfer_cube"), 0.25).model
    assert _drawn_triangles(low) < 0.5 * _drawn_triangles(full)
    names = [full.geom(g).name for g in range(full.ngeom)]
    for g, name in enumerate(names):  # each colliding geom: the same collider, the same mesh
        h = low.geom(name).id
        if not (full.geom_contype[g] or full.geom_conaffinity[g]):  # drawn only (1_base)
            assert low.geom_contype[h] == low.geom_conaffinity[h] == 0, name
            continue
        for field in COLLIDER_FIELDS:
            a, b = getattr(full, f"geom_{field}")[g], getattr(low, f"geom_{field}")[h]
            assert np.array_equal(a, b), (name, field)
        if full.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            m, n = full.geom_dataid[g], low.geom_dataid[h]
            assert full.mesh(m).name == low.mesh(n).name
            vert = [
                x.mesh_vert[x.mesh_vertadr[k] : x.mesh_vertadr[k] + x.mesh_vertnum[k]]
                for x, k in ((full, m), (low, n))
            ]
            assert np.array_equal(*vert), name
    twins = [low.geom(g) for g in range(low.ngeom) if low.geom(g).name.endswith("__visual")]
    assert twins and all(t.contype == 0 and t.conaffinity == 0 for t in twins)
    for field in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "dof_armature"):
        assert np.array_equal(getattr(full, field), getattr(low, field)), field
    # deterministic: decimated again from scratch (another empty disk cache), the same scene
    task = make_task("transfer_cube")
    first = task.scene(0.25)
    monkeypatch.setenv("HACTVQ_MESH_CACHE", str(tmp_path / "again"))
    meshes._rewrite.cache_clear()
    meshes.decimated_stl.cache_clear()
    assert task.scene(0.25) == first
    assert len(list(tmp_path.glob("*.stl"))) == len(list((tmp_path / "again").glob("*.stl"))) > 0


def test_decimated_meshes_are_read_back_from_disk_and_a_bad_file_is_made_again(
    tmp_path, monkeypatch
):
    monkeypatch.setenv("HACTVQ_MESH_CACHE", str(tmp_path))
    meshes.decimated_stl.cache_clear()
    stl = min(
        (
            b
            for k, b in make_task("transfer_cube").scene_assets().items()
            if k.endswith(".stl") and len(b) > 100 * meshes._STL_RECORD.itemsize
        ),
        key=len,
    )
    made = meshes.decimated_stl(stl, 0.5)
    [file] = tmp_path.glob("*.stl")
    assert file.read_bytes() == made and not list(tmp_path.glob("*.tmp"))
    # another process (an empty in-process cache) reads the file: the simplifier is not called
    meshes.decimated_stl.cache_clear()
    monkeypatch.setattr(meshes, "_decimate", lambda *a: pytest.fail("decimated again"))
    assert meshes.decimated_stl(stl, 0.5) == made
    meshes.decimated_stl.cache_clear()
    monkeypatch.undo()
    monkeypatch.setenv("HACTVQ_MESH_CACHE", str(tmp_path))
    file.write_bytes(made[:-7])  # truncated (a killed writer of an older version)
    assert meshes.decimated_stl(stl, 0.5) == made and file.read_bytes() == made
    meshes.decimated_stl.cache_clear()


def test_decimated_meshes_keep_the_physics_and_change_frames_a_little():
    kw = {"cameras": ["top"], "image_hw": (60, 80), "hold_steps": 0}
    ref = run_expert_episode("transfer_cube", 0, 2.0, **kw, render=IMAGE_RENDER)
    low = run_expert_episode(
        "transfer_cube", 0, 2.0, **kw, render={**IMAGE_RENDER, "mesh_detail": 0.25}
    )
    for k in ("qpos", "qvel", "action", "env_state", "reward"):
        assert ref[k].tobytes() == low[k].tobytes(), k
    assert low["render"]["mesh_detail"] == 0.25  # recorded with the episode (the store's attrs)
    diff = np.abs(ref["images"]["top"].astype(int) - low["images"]["top"].astype(int))
    changed = (diff.max(axis=-1) > 0).mean()
    assert 0 < diff.mean() / 255 < 0.02 and 0 < changed < 0.25, (diff.mean(), changed)


@pytest.mark.parametrize("bad", [0, 1.5, -0.1, True])
def test_mesh_detail_must_be_a_fraction(bad):
    with pytest.raises(ValueError, match=r"render.mesh_detail must be in \(0, 1\]"):
        RenderSettings.from_dict({"mesh_detail": bad})


# ----- settled start (envs/sim.py) --------------------------------------------------------------
ALL_TASKS = ("transfer_cube", "insertion", "cube_stack", "cube_drop")


def object_speeds(sim: AlohaSim) -> tuple[float, float]:
    """The largest linear (m/s) and angular (rad/s) speed of the task's free objects."""
    m, v = sim.physics.model, sim.physics.data.qvel
    lin = ang = 0.0
    for joint in sim.task.object_joints:
        adr = int(m.jnt_dofadr[m.name2id(joint, "joint")])
        lin = max(lin, float(np.linalg.norm(v[adr : adr + 3])))
        ang = max(ang, float(np.linalg.norm(v[adr + 3 : adr + 6])))
    return lin, ang


@pytest.mark.parametrize("task", ALL_TASKS)
def test_reset_leaves_the_objects_at_rest(task, params_raw):
    """With the params' settle_steps, the first observation sees objects that no longer move."""
    sim = get_sim(task, settle_steps=params_raw["sim"]["settle_steps"])
    for seed in range(4):
        obs = sim.reset(seed=seed)
        lin, ang = object_speeds(sim)
        assert lin < 1e-5 and ang < 1e-4, (seed, lin, ang)
        assert np.abs(obs["qvel"]).max() < 1e-3 and sim.reward() == 0
        np.testing.assert_array_equal(obs["env_state"], sim.initial_env_state)
        for _ in range(10):  # held at the start pose, a scene at rest stays where it is
            _, reward = sim.step(START_QPOS14)
            assert reward == 0
        assert np.abs(sim.env_state() - obs["env_state"]).max() < 1e-5, seed


def test_settling_off_is_the_unsettled_reset():
    """settle_steps=0: the objects as drawn, the arms at the start pose, no time elapsed."""
    sim = AlohaSim("transfer_cube", settle_steps=0)
    obs = sim.reset(seed=4)
    drawn = sim.task.sample_env_state(np.random.default_rng(4))
    np.testing.assert_array_equal(obs["env_state"], drawn)
    np.testing.assert_array_equal(sim.initial_env_state, drawn)
    np.testing.assert_allclose(obs["qpos"], START_QPOS14, rtol=0, atol=1e-12)
    assert sim.physics.data.time == 0 and not np.any(sim.physics.data.qvel)
    settled = AlohaSim("transfer_cube", settle_steps=20).reset(seed=4)["env_state"]
    np.testing.assert_array_equal(settled[:2], drawn[:2])  # straight down...
    assert settled[2] == pytest.approx(drawn[2] - 0.03, abs=1e-4)  # ...3 cm, onto the table


def test_reset_is_a_function_of_the_seed():
    fresh, used = AlohaSim("insertion"), get_sim("insertion")
    used.reset(seed=3)
    used.step(START_QPOS14 + 0.1)  # another episode first
    a, b = fresh.reset(seed=9), used.reset(seed=9)
    for k in ("qpos", "qvel", "env_state"):
        np.testing.assert_array_equal(a[k], b[k])
    np.testing.assert_array_equal(fresh.physics.data.qpos, used.physics.data.qpos)
    np.testing.assert_array_equal(fresh.physics.data.qvel, used.physics.data.qvel)
    assert not np.array_equal(fresh.reset(seed=10)["env_state"], a["env_state"])
    fresh.close()


@pytest.mark.parametrize("task", ALL_TASKS)
def test_reset_from_env_state_rebuilds_the_settled_scene(task):
    """ExpertPolicy's path: a recorded scene is placed exactly and is already at rest."""
    sim = get_sim(task)
    sim.reset(seed=2)
    scene = sim.initial_env_state.copy()
    sim.step(START_QPOS14 + 0.2)  # disturb the sim first
    obs = sim.reset(env_state=scene)
    np.testing.assert_array_equal(obs["env_state"], scene)
    np.testing.assert_array_equal(sim.initial_env_state, scene)
    assert sim.reward() == 0
    sim.settle()  # a settled scene settles to itself
    assert np.abs(sim.env_state() - scene).max() < 1e-7


def test_settle_steps_is_checked_and_reaches_every_sim():
    import gymnasium as gym

    with pytest.raises(ValueError, match="settle_steps"):
        AlohaSim("transfer_cube", settle_steps=-1)
    other = AlohaSim("transfer_cube", settle_steps=5)
    with pytest.raises(ValueError, match="settle_steps"):  # a sim that would start otherwise
        run_expert_episode("transfer_cube", 0, 2.0, sim=other)
    other.close()
    env = gym.make("hactvq/TransferCube-v0", settle_steps=0)
    unsettled, _ = env.reset(seed=7)
    assert env.unwrapped.sim.settle_steps == 0 and unsettled["env_state"][2] == 0.05
    env.close()
    env = gym.make("hactvq/TransferCube-v0")
    settled, _ = env.reset(seed=7)
    assert settled["env_state"][2] < 0.021  # the default: resting on the table
    env.close()


# ----- experts -----------------------------------------------------------------------------------
def test_episode_length():
    assert episode_length(400, 1.0, 20) == 420
    assert episode_length(400, 2.0, 0) == 200
    assert episode_length(400, 1.5, 10) == math.ceil(400 / 1.5) + 10
    assert episode_length(400, 0.75, 5) == 539


@pytest.mark.parametrize("task", ACT_TASKS)
@pytest.mark.parametrize("speed", [0.5, 2.0])
def test_expert_succeeds(task, speed):
    for seed in (0, 1):
        ep = run_expert_episode(task, seed, speed, hold_steps=10)
        assert ep["success"], (task, speed, seed, ep["max_reward"])
        assert len(ep["reward"]) == episode_length(400, speed, 10)


@pytest.mark.parametrize("task", ACT_TASKS)
def test_reward_staging_on_scripted_success(task):
    ep = run_expert_episode(task, 3, 2.0, hold_steps=10)
    r = ep["reward"]
    assert ep["max_reward"] == 4 and ep["success"] and set(np.unique(r)) <= set(range(5))
    assert r[0] == 0  # the episode starts untouched
    firsts = [first_at_least(r, s) for s in range(1, 5)]
    assert all(f >= 0 for f in firsts)
    assert firsts == sorted(firsts)
    assert firsts[0] < firsts[1]  # grasped before lifted
    assert ep["first_success_step"] == firsts[3]
    assert r[-1] == 4  # still successful at the end of the hold


def test_recorded_actions_replay_exactly():
    """Row t is the obs before action t; replaying the actions reproduces the episode."""
    ep = run_expert_episode("transfer_cube", 5, 2.0, hold_steps=5)
    sim = AlohaSim("transfer_cube")
    obs = sim.reset(seed=5)
    for t, a in enumerate(ep["action"].astype(np.float64)):
        np.testing.assert_array_equal(obs["qpos"].astype(np.float32), ep["qpos"][t])
        np.testing.assert_array_equal(obs["env_state"].astype(np.float32), ep["env_state"][t])
        obs, reward = sim.step(a)
        assert reward == ep["reward"][t]
    sim.close()


def test_expert_episode_deterministic():
    kw = {"cameras": ["top"], "image_hw": HW, "hold_steps": 5}
    a = run_expert_episode("insertion", 11, 2.0, **kw)
    fresh = AlohaSim("insertion", ["top"], HW)
    b = run_expert_episode("insertion", 11, 2.0, **kw, sim=fresh)
    c = run_expert_episode("insertion", 11, 2.0, **kw)  # cached sim, after other episodes
    for other in (b, c):
        for k in ("qpos", "qvel", "action", "env_state", "reward"):
            assert a[k].dtype == other[k].dtype
            np.testing.assert_array_equal(a[k], other[k])
        np.testing.assert_array_equal(a["images"]["top"], other["images"]["top"])
    assert a["qpos"].dtype == np.float32 and a["images"]["top"].shape == (len(a["reward"]), *HW, 3)
    assert a["render"] == {"shadows": False, "multisamples": 0, "fovy": {}, "mesh_detail": 1.0}
    d = run_expert_episode("insertion", 12, 2.0, **kw)
    assert not np.array_equal(a["env_state"][0], d["env_state"][0])
    fresh.close()


def test_experts_table():
    rows = run_experts_table(["transfer_cube"], [2.0], 2, seed0=0, hold_steps=5)
    assert rows == [{"task": "transfer_cube", "speed": 2.0, "episodes": 2, "successes": 2}]


# ----- speed distributions -----------------------------------------------------------------------
def test_sample_speeds_kinds():
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(sample_speeds({"kind": "const", "speed": 1.5}, 4, rng), [1.5] * 4)
    u = sample_speeds({"kind": "uniform", "low": 0.5, "high": 2.0}, 2000, rng)
    assert u.min() >= 0.5 and u.max() <= 2.0 and abs(u.mean() - 1.25) < 0.05
    spec = {"kind": "normal", "mean": 1.0, "std": 0.5, "low": 0.75, "high": 1.5}
    n = sample_speeds(spec, 2000, rng)
    assert n.min() >= 0.75 and n.max() <= 1.5
    bi = {
        "kind": "bimodal",
        "fast": {"mean": 1.8, "std": 0.1},
        "slow": {"mean": 0.6, "std": 0.1},
        "weights": [0.25, 0.75],
        "low": 0.5,
        "high": 2.0,
    }
    b = sample_speeds(bi, 4000, rng)
    assert b.min() >= 0.5 and b.max() <= 2.0
    assert abs((b > 1.2).mean() - 0.25) < 0.03
    again = sample_speeds(bi, 50, np.random.default_rng(3))
    np.testing.assert_array_equal(again, sample_speeds(bi, 50, np.random.default_rng(3)))
    assert sample_speeds({"kind": "uniform", "low": 1.0, "high": 1.0}, 3, rng).tolist() == [1.0] * 3


@pytest.mark.parametrize(
    ("spec", "field"),
    [
        ({"kind": "uniform", "low": 2.0, "high": 1.0}, "low"),
        ({"kind": "const", "speed": 0.0}, "speed"),
        ({"kind": "const", "speed": -1.0}, "speed"),
        ({"kind": "uniform", "low": -0.5, "high": 1.0}, "low"),
        ({"kind": "normal", "mean": 1.0, "std": 0.0, "low": 0.5, "high": 2.0}, "std"),
        ({"kind": "normal", "mean": 1.0, "std": -1.0, "low": 0.5, "high": 2.0}, "std"),
        (
            {
                "kind": "bimodal",
                "fast": {"mean": 1.8, "std": 0.1},
                "slow": {"mean": 0.6, "std": 0.1},
                "weights": [0.5, 0.6],
                "low": 0.5,
                "high": 2.0,
            },
            "weights",
        ),
        (
            {
                "kind": "bimodal",
                "fast": {"mean": 1.8, "std": 0.0},
                "slow": {"mean": 0.6, "std": 0.1},
                "weights": [0.5, 0.5],
                "low": 0.5,
                "high": 2.0,
            },
            "fast.std",
        ),
        ({"kind": "gauss", "mean": 1.0}, "kind"),
        ({"kind": "const", "speed": 1.0, "low": 0.5}, "low"),
    ],
)
def test_bad_speed_distributions(spec, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        sample_speeds(spec, 3, np.random.default_rng(0))
