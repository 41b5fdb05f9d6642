"""The bimanual ViperX simulator: MuJoCo through dm_control, 50 Hz joint-position control.

Action (14): [left 6 joint targets (rad), left gripper (normalized, 0 closed .. 1 open),
right 6 joint targets, right gripper], gym-aloha's layout and gripper normalization. Each
control step holds the action for ``N_SUBSTEPS`` = 10 physics steps of 2 ms.

Observation: ``qpos`` (14, same layout, grippers normalized), ``qvel`` (14, gripper velocities
divided by the gripper range), ``env_state`` (object free-joint poses, see the task) and
``images`` ({camera: (H, W, 3) uint8}) rendered by persistent cameras with fixed
:class:`~hactvq.envs.render.RenderSettings`.

Settled start: a reset from a seed places the objects where the task draws them (ACT's objects
3-4 cm above the table), then runs ``settle_steps`` control steps with the arms held at the start
pose, so that ``initial_env_state``, the first observation and the first control step see the
objects at rest; without it a policy could "succeed" by touching a cube still falling. Demos
(envs/experts.py) and rollouts (evaluation/rollout.py) start alike through :meth:`AlohaSim.reset`.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco
from gym_aloha.constants import (
    START_ARM_POSE,
    normalize_puppet_gripper_position,
    normalize_puppet_gripper_velocity,
    unnormalize_puppet_gripper_position,
)

from hactvq.envs.render import DEFAULT_IMAGE_HW, RenderSettings
from hactvq.envs.tasks import make_task
from hactvq.envs.tasks.base import ARMS, Contacts, Task, geom_name_list

CONTROL_DT = 0.02
PHYSICS_DT = 0.002
N_SUBSTEPS = 10
DEFAULT_SETTLE_STEPS = 20
"""Control steps a drawn scene settles for (params: ``sim.settle_steps``). The objects of
transfer_cube and insertion spawn 3-4 cm above the table and fall for 4-5 steps; every task's
objects are below 1e-4 m/s after 14 steps, below 1e-6 m/s after 20 (measured over 20 seeds)."""
ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
FINGER_JOINTS = ("left_finger", "right_finger")
ACTION_DIM = 14
START_QPOS14 = np.array(
    [
        *START_ARM_POSE[:6],
        normalize_puppet_gripper_position(START_ARM_POSE[6]),
        *START_ARM_POSE[8:14],
        normalize_puppet_gripper_position(START_ARM_POSE[14]),
    ]
)
"""The 14-dim qpos of the start pose."""


def load_physics(task: Task, mesh_detail: float = 1.0) -> dm_mujoco.Physics:
    """The task's scene, its drawn meshes at ``mesh_detail`` (:meth:`Task.scene`)."""
    xml, assets = task.scene(mesh_detail)
    physics = dm_mujoco.Physics.from_xml_string(xml, assets=assets)
    if abs(physics.model.opt.timestep - PHYSICS_DT) > 1e-12:
        raise ValueError(
            f"scene of {task.name!r} has timestep {physics.model.opt.timestep} != 2 ms"
        )
    return physics


def camera_names(physics) -> list[str]:
    m = physics.model
    return [mujoco.mj_id2name(m.ptr, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(m.ncam)]


class AlohaSim:
    """One task's physics + cameras. Not thread-safe; one per process/thread.

    Args:
        task: registered task name or a :class:`Task` instance.
        cameras: camera names to render each observation (``[]``: no images).
        image_hw: (height, width) of every camera image; ``None`` -> ``DEFAULT_IMAGE_HW``.
        render: render settings (default: fast, no shadows, no MSAA).
        settle_steps: control steps (``N_SUBSTEPS`` physics steps each) the objects of a drawn
            scene fall and come to rest before the episode starts; 0: none.
    """

    def __init__(
        self,
        task: str | Task,
        cameras: Sequence[str] = (),
        image_hw: tuple[int, int] | None = None,
        render: RenderSettings | dict | None = None,
        settle_steps: int = DEFAULT_SETTLE_STEPS,
    ):
        self.task = make_task(task) if isinstance(task, str) else task
        if isinstance(settle_steps, bool) or int(settle_steps) != settle_steps or settle_steps < 0:
            raise ValueError(f"settle_steps must be an int >= 0, got {settle_steps!r}")
        self.settle_steps = int(settle_steps)
        self.render_settings = RenderSettings.from_dict(render)
        self.physics = load_physics(self.task, self.render_settings.mesh_detail)
        self.render_settings.apply(self.physics)
        m = self.physics.model
        self._mjm, self._mjd = m.ptr, self.physics.data.ptr

        def jid(name: str) -> int:
            i = mujoco.mj_name2id(m.ptr, mujoco.mjtObj.mjOBJ_JOINT, name)
            if i < 0:
                raise ValueError(f"scene of {self.task.name!r} lacks joint {name!r}")
            return i

        self.arm_qpos_idx: dict[str, np.ndarray] = {}
        self.arm_dof_idx: dict[str, np.ndarray] = {}
        self.finger_qpos_idx: dict[str, np.ndarray] = {}
        self.finger_dof_idx: dict[str, np.ndarray] = {}
        for arm in ARMS:
            js = [jid(f"vx300s_{arm}/{j}") for j in ARM_JOINTS]
            fs = [jid(f"vx300s_{arm}/{j}") for j in FINGER_JOINTS]
            self.arm_qpos_idx[arm] = np.array([m.jnt_qposadr[j] for j in js])
            self.arm_dof_idx[arm] = np.array([m.jnt_dofadr[j] for j in js])
            self.finger_qpos_idx[arm] = np.array([m.jnt_qposadr[j] for j in fs])
            self.finger_dof_idx[arm] = np.array([m.jnt_dofadr[j] for j in fs])
        self.robot_qpos_idx = np.concatenate(
            [np.concatenate([self.arm_qpos_idx[a], self.finger_qpos_idx[a]]) for a in ARMS]
        )
        # actuator for each of the 16 robot joints (6 arm + 2 fingers per arm)
        jnt_to_act = {int(m.actuator_trnid[a, 0]): a for a in range(m.nu)}
        robot_jnts = [
            jid(f"vx300s_{arm}/{j}") for arm in ARMS for j in (*ARM_JOINTS, *FINGER_JOINTS)
        ]
        missing = [m.joint(j).name for j in robot_jnts if j not in jnt_to_act]
        if missing:
            raise ValueError(f"scene of {self.task.name!r}: no actuator for {missing}")
        self.ctrl_idx = np.array([jnt_to_act[j] for j in robot_jnts])
        self._obj_slices = self.task.object_qpos_slices(self.physics)
        self.initial_env_state: np.ndarray | None = None
        """Object state the last :meth:`reset` started from (after settling)."""
        self._geom_names = geom_name_list(self.physics)

        self.camera_names = list(cameras)
        valid = camera_names(self.physics)
        for c in self.camera_names:
            if c not in valid:
                raise ValueError(f"unknown camera {c!r}; valid cameras: {', '.join(valid)}")
        self.image_hw = tuple(image_hw) if image_hw is not None else DEFAULT_IMAGE_HW
        h, w = (int(v) for v in self.image_hw)
        if h <= 0 or w <= 0:
            raise ValueError(f"image_hw must be positive, got {image_hw!r}")
        self._cameras: dict[str, dm_mujoco.Camera] = {}
        if self.camera_names:
            # At least the scene's 640x480, not the image's size: a frame costs per triangle,
            # not per pixel (envs/bench.py), so a buffer of exactly 60x80 measured only 1-3%
            # faster (frames byte-identical); and MuJoCo sizes the buffer once, with the GL
            # context, so a larger camera made later on this physics would render wrongly.
            m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), w)
            m.vis.global_.offheight = max(int(m.vis.global_.offheight), h)
            for c in self.camera_names:
                self._cameras[c] = dm_mujoco.Camera(self.physics, height=h, width=w, camera_id=c)

    # ----- episode control -------------------------------------------------------------------
    def reset(self, seed: int | None = None, env_state: np.ndarray | None = None) -> dict:
        """Start pose + objects drawn from ``np.random.default_rng(seed)``, settled; or
        ``env_state`` placed as given.

        A drawn scene settles (:meth:`settle`), so ``initial_env_state`` and the observation
        returned are the objects at rest: a pure function of the seed. A given ``env_state``
        is a recorded scene (``initial_env_state``, an observation's ``env_state``, a test's
        pose) and is placed exactly, without settling: a settled scene settles to itself
        (within 4e-9 m, measured), so settling again would only cost time and make the placed
        scene differ from the recorded one in its last bits. ``ExpertPolicy``
        (evaluation/rollout.py) rebuilds the expert's plan from such a scene.
        """
        drawn = env_state is None
        if drawn:
            env_state = self.task.sample_env_state(np.random.default_rng(seed))
        env_state = np.asarray(env_state, dtype=np.float64)
        if env_state.shape != (self.task.env_state_dim,):
            raise ValueError(
                f"env_state must have shape ({self.task.env_state_dim},), got {env_state.shape}"
            )
        mujoco.mj_resetData(self._mjm, self._mjd)
        d = self.physics.data
        d.qpos[self.robot_qpos_idx] = START_ARM_POSE
        d.ctrl[self.ctrl_idx] = START_ARM_POSE
        self.task.set_env_state(self.physics, env_state)
        mujoco.mj_forward(self._mjm, self._mjd)
        if drawn:
            self.settle()
        self.initial_env_state = self.env_state()
        return self.observe()

    def settle(self) -> None:
        """Run ``settle_steps`` control steps with the current ctrl (the start pose after
        :meth:`reset`): spawned objects fall onto the table and stop, the arms' servos take
        up gravity. Deterministic: the same physics from the same state."""
        if self.settle_steps:
            mujoco.mj_step(self._mjm, self._mjd, nstep=N_SUBSTEPS * self.settle_steps)

    def set_action(self, action: np.ndarray) -> None:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape (14,), got {a.shape}")
        gl = unnormalize_puppet_gripper_position(a[6])
        gr = unnormalize_puppet_gripper_position(a[13])
        ctrl16 = np.concatenate([a[0:6], [gl, -gl], a[7:13], [gr, -gr]])
        self.physics.data.ctrl[self.ctrl_idx] = ctrl16

    def step(self, action: np.ndarray) -> tuple[dict, int]:
        """Apply ``action`` for one 20 ms control step; return (observation, reward) after it."""
        self.set_action(action)
        self.step_physics()
        return self.observe(), self.reward()

    def step_physics(self) -> None:
        """Advance one control step (``N_SUBSTEPS`` physics steps) with the current ctrl."""
        mujoco.mj_step(self._mjm, self._mjd, nstep=N_SUBSTEPS)

    # ----- observations -----------------------------------------------------------------------
    def qpos14(self) -> np.ndarray:
        q = self.physics.data.qpos
        out = np.empty(14)
        for k, arm in enumerate(ARMS):
            out[7 * k : 7 * k + 6] = q[self.arm_qpos_idx[arm]]
            out[7 * k + 6] = normalize_puppet_gripper_position(q[self.finger_qpos_idx[arm][0]])
        return out

    def qvel14(self) -> np.ndarray:
        v = self.physics.data.qvel
        out = np.empty(14)
        for k, arm in enumerate(ARMS):
            out[7 * k : 7 * k + 6] = v[self.arm_dof_idx[arm]]
            out[7 * k + 6] = normalize_puppet_gripper_velocity(v[self.finger_dof_idx[arm][0]])
        return out

    def env_state(self) -> np.ndarray:
        q = self.physics.data.qpos
        return np.concatenate([q[sl] for sl in self._obj_slices])

    def render_images(self) -> dict[str, np.ndarray]:
        return {c: cam.render().copy() for c, cam in self._cameras.items()}

    def render_into(self, out: dict[str, np.ndarray], t: int) -> None:
        """Render every camera into ``out[cam][t]`` (preallocated (T, H, W, 3) uint8)."""
        for c, cam in self._cameras.items():
            out[c][t] = cam.render()

    def observe(self, images: bool = True) -> dict:
        obs = {"qpos": self.qpos14(), "qvel": self.qvel14(), "env_state": self.env_state()}
        obs["images"] = self.render_images() if images else {}
        return obs

    def contacts(self) -> Contacts:
        return Contacts.from_physics(self.physics, self._geom_names)

    def reward(self) -> int:
        return int(self.task.reward(self.physics, self.contacts()))

    def close(self) -> None:
        self._cameras.clear()
        self.physics.free()
