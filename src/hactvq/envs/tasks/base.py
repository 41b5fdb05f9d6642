"""Task base class for the bimanual ViperX (ALOHA) simulations.

How to add a task (e.g. ``cube_stack``)
---------------------------------------
1. Write a scene MJCF in ``src/hactvq/envs/assets/<name>.xml``. It may ``<include>`` gym-aloha's
   files by bare name (``scene.xml``, ``vx300s_dependencies.xml``, ``vx300s_left.xml``,
   ``vx300s_right.xml``) and reference its meshes by bare name: scenes are loaded from a string
   with a virtual file system holding every file of gym-aloha's ``assets/`` folder plus every
   file of the scene's own folder (see :func:`scene_assets`). Keep the 16 position actuators in
   gym-aloha's order (copy the ``<actuator>`` block of ``bimanual_viperx_transfer_cube.xml``);
   give every movable object a free joint.
2. Write ``src/hactvq/envs/tasks/<name>.py`` with a subclass of :class:`Task` that sets the class
   attributes ``name``, ``scene_xml``, ``scene_dir`` (use ``HACTVQ_ASSETS_DIR``),
   ``object_joints`` and ``base_episode_len`` and implements the three abstract methods:
   :meth:`Task.sample_env_state` (initial object poses from an ``np.random.Generator``),
   :meth:`Task.reward` (staged 0..max_reward from the contacts, success == max_reward) and
   :meth:`Task.plan` (the scripted expert's end-effector waypoints at speed 1).
3. Check that the task's entry in ``hactvq.task_registry.TASK_REGISTRY`` names your module and
   class (``cube_stack`` -> ``CubeStackTask``, ``cube_drop`` -> ``CubeDropTask`` are there
   already, together with the gym ids ``hactvq/CubeStack-v0`` / ``hactvq/CubeDrop-v0``) and
   repeats your ``base_episode_len`` and the scene's camera names: the params checks read them
   there without building a simulator (``tests/test_envs.py`` checks that they agree).
   Nothing else needs registering: the simulator, the gym environment, the IK expert, the episode
   runner and the success table all work from the registry.

Conventions
-----------
* ``env_state`` is the concatenated ``qpos`` of the free joints in ``object_joints`` (7 numbers
  each: x, y, z, qw, qx, qy, qz), in that order. :meth:`Task.env_state_names` gives the labels.
* The expert controls, per arm, the *end-effector frame* of ACT's mocap scripts: the point
  ``EE_OFFSET`` (13.47 cm along the gripper's pointing axis, about the fingertips) of the
  ``vx300s_<arm>/gripper_link`` body. With the identity quaternion (w, x, y, z) = (1, 0, 0, 0)
  a gripper points horizontally at the other arm (left arm: +x, right arm: -x) with the fingers
  opening along world y; ``quat_mul(quat_axis_angle([0, 1, 0], -60deg), ...)`` tilts the right
  gripper down by 60 degrees (ACT's pick pose), ``+60deg`` does the same for the left one.
* A :class:`Waypoint` holds ``t`` (control step at speed 1, 50 Hz), ``xyz`` (m, world),
  ``quat`` (w, x, y, z, world) and ``gripper`` (normalized: 0 closed, 1 open). The expert
  interpolates linearly between consecutive waypoints of an arm (quaternions with normalized
  lerp) and holds the last one. Each arm's list starts with ``t=0`` at the ``start`` pose given
  to :meth:`Task.plan` and its last ``t`` should be ``base_episode_len``.
* Geom names in contacts are compared as unordered pairs (:class:`Contacts`).
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Iterable
from pathlib import Path
from typing import ClassVar

import gym_aloha
import mujoco
import numpy as np

GYM_ALOHA_ASSETS_DIR = Path(gym_aloha.__file__).resolve().parent / "assets"
"""gym-aloha's MJCF + meshes folder (read in place, never copied)."""

HACTVQ_ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets"
"""This package's own scene folder (``src/hactvq/envs/assets``)."""

ARMS = ("left", "right")
FREE_JOINT_QPOS = 7
EE_BODY = "vx300s_{arm}/gripper_link"
EE_OFFSET = np.array([0.134706, 0.0, -0.00205])
"""End-effector point in the gripper_link frame: where ACT's mocap body sits (its weld offset)."""

EE_FRAME_QUAT = {"left": np.array([1.0, 0.0, 0.0, 0.0]), "right": np.array([0.0, 0.0, 0.0, 1.0])}
"""Rotation (w, x, y, z) from the end-effector frame to the gripper_link frame, per arm."""

LEFT_FINGER_GEOM = "vx300s_left/10_left_gripper_finger"
RIGHT_FINGER_GEOM = "vx300s_right/10_right_gripper_finger"
TABLE_GEOM = "table"


@dataclasses.dataclass(frozen=True)
class Waypoint:
    """One end-effector key pose of an arm's scripted plan (see the module docstring)."""

    t: float
    xyz: np.ndarray
    quat: np.ndarray
    gripper: float

    @staticmethod
    def make(t: float, xyz, quat, gripper: float) -> Waypoint:
        return Waypoint(
            float(t),
            np.asarray(xyz, dtype=np.float64).copy(),
            np.asarray(quat, dtype=np.float64).copy(),
            float(gripper),
        )


@dataclasses.dataclass(frozen=True)
class EEPose:
    """An end-effector pose: position (m) and quaternion (w, x, y, z) in the world frame."""

    xyz: np.ndarray
    quat: np.ndarray


class Contacts:
    """The set of geom-name pairs in contact at one instant (unordered pairs)."""

    def __init__(self, pairs: Iterable[tuple[str, str]]):
        self._pairs = {frozenset(p) for p in pairs}

    @staticmethod
    def from_physics(physics, geom_names: list[str] | None = None) -> Contacts:
        data = physics.data
        names = geom_names if geom_names is not None else geom_name_list(physics)
        ncon = int(data.ncon)
        if ncon == 0:
            return Contacts(())
        geoms = np.asarray(data.contact.geom[:ncon])
        return Contacts((names[a], names[b]) for a, b in geoms)

    def touch(self, a: str | Iterable[str], b: str | Iterable[str]) -> bool:
        """True if any geom named in ``a`` touches any geom named in ``b``."""
        la = [a] if isinstance(a, str) else list(a)
        lb = [b] if isinstance(b, str) else list(b)
        return any(frozenset((x, y)) in self._pairs for x in la for y in lb)

    def __len__(self) -> int:
        return len(self._pairs)

    def __repr__(self) -> str:
        return f"Contacts({sorted(tuple(sorted(p)) for p in self._pairs)})"


def geom_name_list(physics) -> list[str]:
    model = physics.model
    return [
        mujoco.mj_id2name(model.ptr, mujoco.mjtObj.mjOBJ_GEOM, i) or "" for i in range(model.ngeom)
    ]


def scene_assets(scene_dir: Path) -> dict[str, bytes]:
    """Virtual file system for loading a scene: gym-aloha's assets, then ``scene_dir``'s files."""
    assets: dict[str, bytes] = {}
    for folder in (GYM_ALOHA_ASSETS_DIR, Path(scene_dir)):
        for p in sorted(folder.iterdir()):
            if p.is_file() and p.suffix.lower() in (".xml", ".stl", ".obj", ".png", ".msh"):
                assets[p.name] = p.read_bytes()
    return assets


class Task(abc.ABC):
    """A bimanual task: scene, object randomization, staged reward, expert plan.

    Subclasses set the class attributes below and implement :meth:`sample_env_state`,
    :meth:`reward` and :meth:`plan`. Tasks hold no per-episode state; one instance may serve
    many episodes and environments.
    """

    name: ClassVar[str]
    """Registry key, e.g. ``"transfer_cube"``."""
    scene_xml: ClassVar[str]
    """File name of the scene MJCF inside ``scene_dir``."""
    scene_dir: ClassVar[Path] = GYM_ALOHA_ASSETS_DIR
    """Folder of ``scene_xml`` (gym-aloha's for ACT's tasks, ``HACTVQ_ASSETS_DIR`` for ours)."""
    object_joints: ClassVar[tuple[str, ...]]
    """Free joints whose qpos (7 each) form ``env_state``, in this order."""
    base_episode_len: ClassVar[int]
    """Expert episode length in control steps at speed 1 (without the final hold)."""
    max_reward: ClassVar[int] = 4
    """Reward of a success."""

    # ----- to implement -------------------------------------------------------------------
    @abc.abstractmethod
    def sample_env_state(self, rng: np.random.Generator) -> np.ndarray:
        """Initial object poses, shape ``(env_state_dim,)``, drawn from ``rng`` only."""

    @abc.abstractmethod
    def reward(self, physics, contacts: Contacts) -> int:
        """Staged reward in ``0..max_reward`` for the current state."""

    @abc.abstractmethod
    def plan(self, env_state: np.ndarray, start: dict[str, EEPose]) -> dict[str, list[Waypoint]]:
        """The expert's waypoints per arm (``"left"``, ``"right"``) at speed 1.

        ``env_state`` is the initial object state, ``start`` the arms' initial end-effector
        poses; each list must begin with ``Waypoint(t=0, start[arm].xyz, start[arm].quat, g)``.
        """

    # ----- provided -----------------------------------------------------------------------
    @property
    def env_state_dim(self) -> int:
        return FREE_JOINT_QPOS * len(self.object_joints)

    def env_state_names(self) -> list[str]:
        comps = ("x", "y", "z", "qw", "qx", "qy", "qz")
        return [f"{j}.{c}" for j in self.object_joints for c in comps]

    def scene_xml_string(self) -> str:
        """The scene MJCF text (override to generate a scene programmatically)."""
        return (Path(self.scene_dir) / self.scene_xml).read_text()

    def scene_assets(self) -> dict[str, bytes]:
        return scene_assets(Path(self.scene_dir))

    def scene(self, mesh_detail: float = 1.0) -> tuple[str, dict[str, bytes]]:
        """The MJCF text and virtual file system to load: :meth:`scene_xml_string` and
        :meth:`scene_assets`, the drawn meshes decimated to ``mesh_detail`` of their triangles
        (``RenderSettings.mesh_detail``, envs/meshes.py; 1: as they are), the physics as it was."""
        xml, assets = self.scene_xml_string(), self.scene_assets()
        if mesh_detail == 1:
            return xml, assets
        from hactvq.envs.meshes import decimate_visual_meshes

        return decimate_visual_meshes(xml, assets, mesh_detail)

    def object_qpos_slices(self, physics) -> list[slice]:
        model = physics.model
        out = []
        for j in self.object_joints:
            jid = mujoco.mj_name2id(model.ptr, mujoco.mjtObj.mjOBJ_JOINT, j)
            if jid < 0:
                raise ValueError(f"task {self.name!r}: joint {j!r} not in the scene")
            adr = int(model.jnt_qposadr[jid])
            out.append(slice(adr, adr + FREE_JOINT_QPOS))
        return out

    def set_env_state(self, physics, env_state: np.ndarray) -> None:
        """Write object poses into ``physics.data.qpos`` (zero their velocities elsewhere)."""
        env_state = np.asarray(env_state, dtype=np.float64)
        for i, sl in enumerate(self.object_qpos_slices(physics)):
            physics.data.qpos[sl] = env_state[FREE_JOINT_QPOS * i : FREE_JOINT_QPOS * (i + 1)]

    def env_state(self, physics) -> np.ndarray:
        return np.concatenate([physics.data.qpos[sl] for sl in self.object_qpos_slices(physics)])

    def is_success(self, reward: int) -> bool:
        return int(reward) >= self.max_reward

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def uniform_position(rng: np.random.Generator, x, y, z) -> np.ndarray:
    """A position drawn uniformly in the box ``x=(lo, hi), y=(lo, hi), z=(lo, hi)``."""
    lo = np.array([x[0], y[0], z[0]], dtype=np.float64)
    hi = np.array([x[1], y[1], z[1]], dtype=np.float64)
    return rng.uniform(lo, hi)


def spawn_position(xyz, z_range) -> np.ndarray:
    """An object's position as drawn (``z`` of its ``z_range``, one value) from where it rests.

    ACT's plans (transfer_cube, insertion) offset their grasps from the objects as spawned, 3-4
    cm above the table; the settled start (envs/sim.py) lets them fall straight down (x, y
    unchanged), so the plans keep ACT's heights with or without settling.
    """
    if z_range[0] != z_range[1]:
        raise ValueError(f"spawn_position needs one spawn height, got z in {z_range}")
    return np.array([xyz[0], xyz[1], z_range[0]], dtype=np.float64)


def vec(x: float, y: float, z: float) -> np.ndarray:
    """A 3-vector (for waypoint offsets such as ``cube + vec(0, 0, 0.08)``)."""
    return np.array([x, y, z], dtype=np.float64)


def upright_pose(xyz) -> np.ndarray:
    """A free-joint qpos (7) at ``xyz`` with the identity orientation."""
    return np.concatenate([np.asarray(xyz, dtype=np.float64), [1.0, 0.0, 0.0, 0.0]])
