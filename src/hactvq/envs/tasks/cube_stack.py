"""Cube Stack (the HACT-Vq paper's own sim): red cube to the table centre, green cube on top.

Scene ``assets/bimanual_viperx_cube_stack.xml``: gym-aloha's table and arms plus two 4 cm, 50 g
cubes with free joints ``red_box_joint`` and ``green_box_joint`` (``env_state`` = red pose (7),
green pose (7)). The right arm picks the red cube and places it at ``CENTRE``; the left arm picks
the green cube, waits until the right arm is clear, and places it on the red cube.

Reward (the highest stage whose condition holds now):

1. a right finger touches the red cube (red grasped);
2. the red cube rests on the table within ``CENTRE_TOL`` of ``CENTRE`` (red placed);
3. red placed, and a left finger holds the green cube off the table and ``LIFT_MIN`` up (green
   lifted), or the green cube already sits on the red one;
4. red placed, the green cube sits on the red one (they touch, the green one is off the table,
   centred within ``STACK_XY_TOL`` and one cube height above), no arm geom touches either cube,
   and both cubes are still (success).
"""

from __future__ import annotations

import numpy as np

from hactvq.envs.rotations import quat_axis_angle, quat_mul
from hactvq.envs.tasks.base import (
    HACTVQ_ASSETS_DIR,
    TABLE_GEOM,
    Contacts,
    EEPose,
    Task,
    Waypoint,
    uniform_position,
    upright_pose,
)

RED_GEOM = "red_box"
GREEN_GEOM = "green_box"
CUBE_HALF = 0.02
RED_X, RED_Y = (0.1, 0.2), (0.4, 0.6)
GREEN_X, GREEN_Y = (-0.2, -0.1), (0.4, 0.6)
CUBE_Z = (CUBE_HALF, CUBE_HALF)
"""Cubes start resting on the table (table top at z = 0), upright, unrotated."""

CENTRE = np.array([0.0, 0.5])
"""Where the red cube goes: the middle between the two arm bases."""
CENTRE_TOL = 0.04
STACK_XY_TOL = 0.02
STACK_DZ = (1.5 * CUBE_HALF, 2.5 * CUBE_HALF)
LIFT_MIN = 0.01
"""A cube counts as lifted once it is off the table and at least this high (m)."""
STILL_LIN = 0.05
"""Max cube speed (m/s) for a stable stack."""
STILL_ANG = 0.5
"""Max cube angular speed (rad/s) for a stable stack."""

PICK_PITCH_DEG = 60.0
GRASP_DZ = 0.0
"""End-effector height above the cube centre when grasping."""
PLACE_DZ = 0.003
"""Release a cube this much above its resting height."""
LEFT_WAIT = np.array([-0.10, 0.5, 0.16])
LEFT_REST = np.array([-0.22, 0.5, 0.22])
RIGHT_REST = np.array([0.22, 0.5, 0.22])

ARM_LINK_GEOMS = (
    "1_base",
    "2_shoulder",
    "3_upper_arm",
    "4_upper_forearm",
    "5_lower_forearm",
    "6_wrist",
    "7_gripper",
    "8_gripper_prop",
    "9_gripper_bar",
    "10_left_gripper_finger",
    "10_right_gripper_finger",
)
ROBOT_GEOMS = tuple(f"vx300s_{arm}/{g}" for arm in ("left", "right") for g in ARM_LINK_GEOMS)


def fingers(arm: str) -> tuple[str, str]:
    """The two finger geoms of ``arm``."""
    return (f"vx300s_{arm}/10_left_gripper_finger", f"vx300s_{arm}/10_right_gripper_finger")


def held_by(contacts: Contacts, arm: str, geoms) -> bool:
    """A finger (either) of ``arm`` touches one of ``geoms``: ACT's contact test for a grasp."""
    return contacts.touch(geoms, fingers(arm))


# ----- expert helpers (shared with cube_drop) ------------------------------------------------
ARM_BASE_XY = {"left": np.array([-0.469, 0.5]), "right": np.array([0.469, 0.5])}
"""Arm base positions (gym-aloha's vx300s_left.xml / vx300s_right.xml)."""


def gripper_quat(arm: str, pitch_deg: float, yaw_to=None) -> np.ndarray:
    """End-effector quaternion pointing ``pitch_deg`` down, turned toward the point ``yaw_to``.

    ``yaw_to=None`` keeps the gripper heading straight at the other arm (ACT's pick pose); with
    a point the waist turns the gripper to face it from the arm's base, as a person would.
    """
    yaw = 0.0
    if yaw_to is not None:
        d = np.asarray(yaw_to, dtype=np.float64)[:2] - ARM_BASE_XY[arm]
        yaw = np.arctan2(d[1], d[0]) if arm == "left" else np.arctan2(-d[1], -d[0])
    sign = 1.0 if arm == "left" else -1.0
    pitch = quat_axis_angle([0.0, 1.0, 0.0], sign * np.deg2rad(pitch_deg))
    return quat_mul(quat_axis_angle([0.0, 0.0, 1.0], yaw), pitch)


class CubeStackTask(Task):
    name = "cube_stack"
    scene_xml = "bimanual_viperx_cube_stack.xml"
    scene_dir = HACTVQ_ASSETS_DIR
    object_joints = ("red_box_joint", "green_box_joint")
    base_episode_len = 450

    def sample_env_state(self, rng: np.random.Generator) -> np.ndarray:
        red = upright_pose(uniform_position(rng, RED_X, RED_Y, CUBE_Z))
        green = upright_pose(uniform_position(rng, GREEN_X, GREEN_Y, CUBE_Z))
        return np.concatenate([red, green])

    # ----- reward -----------------------------------------------------------------------------
    def stage_flags(self, physics, contacts: Contacts) -> dict[str, bool]:
        """The conditions the reward is built from (for tests and failure diagnosis)."""
        red_pos = np.asarray(physics.named.data.xpos["red_box"])
        green_pos = np.asarray(physics.named.data.xpos["green_box"])
        red_on_table = contacts.touch(RED_GEOM, TABLE_GEOM)
        green_on_table = contacts.touch(GREEN_GEOM, TABLE_GEOM)
        dz = green_pos[2] - red_pos[2]
        stacked = (
            contacts.touch(GREEN_GEOM, RED_GEOM)
            and not green_on_table
            and float(np.linalg.norm(green_pos[:2] - red_pos[:2])) < STACK_XY_TOL
            and STACK_DZ[0] < dz < STACK_DZ[1]
        )
        still = True
        for sl in self._dof_slices(physics):
            vel = physics.data.qvel[sl]
            still = still and np.linalg.norm(vel[:3]) < STILL_LIN
            still = still and np.linalg.norm(vel[3:]) < STILL_ANG
        return {
            "red_grasped": held_by(contacts, "right", RED_GEOM),
            "red_placed": red_on_table and float(np.linalg.norm(red_pos[:2] - CENTRE)) < CENTRE_TOL,
            "green_lifted": held_by(contacts, "left", GREEN_GEOM)
            and not green_on_table
            and float(green_pos[2]) > CUBE_HALF + LIFT_MIN,
            "stacked": bool(stacked),
            "released": not contacts.touch((RED_GEOM, GREEN_GEOM), ROBOT_GEOMS),
            "still": bool(still),
        }

    def reward(self, physics, contacts: Contacts) -> int:
        f = self.stage_flags(physics, contacts)
        reward = 0
        if f["red_grasped"]:
            reward = 1
        if f["red_placed"]:
            reward = 2
        if f["red_placed"] and (f["green_lifted"] or f["stacked"]):
            reward = 3
        if f["red_placed"] and f["stacked"] and f["released"] and f["still"]:
            reward = 4
        return reward

    def _dof_slices(self, physics) -> list[slice]:
        m = physics.model
        out = []
        for j in self.object_joints:
            adr = int(m.jnt_dofadr[m.name2id(j, "joint")])
            out.append(slice(adr, adr + 6))
        return out

    # ----- expert -----------------------------------------------------------------------------
    def plan(self, env_state: np.ndarray, start: dict[str, EEPose]) -> dict[str, list[Waypoint]]:
        # End-effector point (between the fingertips) on the cube centre, gripper 60 deg down and
        # turned toward the cube. The right arm places red at CENTRE and is clear by t=310; the
        # left arm lifts green meanwhile, waits aside, then stacks it (t=310..380) and leaves.
        red = np.asarray(env_state[0:3], dtype=np.float64)
        green = np.asarray(env_state[7:10], dtype=np.float64)
        centre = np.array([CENTRE[0], CENTRE[1], CUBE_HALF])
        up = np.array([0.0, 0.0, 1.0])
        on_red = centre + 2.0 * CUBE_HALF * up
        pitch = PICK_PITCH_DEG
        qr_pick = gripper_quat("right", pitch, red)
        qr_place = gripper_quat("right", pitch, centre)
        ql_pick = gripper_quat("left", pitch, green)
        ql_place = gripper_quat("left", pitch, centre)
        w = Waypoint.make
        sl, sr = start["left"], start["right"]
        right = [
            w(0, sr.xyz, sr.quat, 0.0),
            w(90, red + 0.08 * up, qr_pick, 1.0),
            w(130, red + GRASP_DZ * up, qr_pick, 1.0),
            w(160, red + GRASP_DZ * up, qr_pick, 0.0),
            w(190, red + 0.07 * up, qr_pick, 0.0),
            w(240, centre + 0.07 * up, qr_place, 0.0),
            w(270, centre + (GRASP_DZ + PLACE_DZ) * up, qr_place, 0.0),
            w(290, centre + (GRASP_DZ + PLACE_DZ) * up, qr_place, 1.0),
            w(310, centre + np.array([0.06, 0.0, 0.09]), qr_place, 1.0),
            w(350, RIGHT_REST, qr_place, 1.0),
            w(450, RIGHT_REST, qr_place, 1.0),
        ]
        left = [
            w(0, sl.xyz, sl.quat, 0.0),
            w(90, green + 0.08 * up, ql_pick, 1.0),
            w(130, green + GRASP_DZ * up, ql_pick, 1.0),
            w(160, green + GRASP_DZ * up, ql_pick, 0.0),
            w(200, green + 0.10 * up, ql_pick, 0.0),
            w(260, LEFT_WAIT, ql_place, 0.0),
            w(310, LEFT_WAIT, ql_place, 0.0),
            w(340, on_red + 0.07 * up, ql_place, 0.0),
            w(365, on_red + (GRASP_DZ + PLACE_DZ) * up, ql_place, 0.0),
            w(380, on_red + (GRASP_DZ + PLACE_DZ) * up, ql_place, 1.0),
            w(405, on_red + 0.10 * up, ql_place, 1.0),
            w(435, LEFT_REST, ql_place, 1.0),
            w(450, LEFT_REST, ql_place, 1.0),
        ]
        return {"left": left, "right": right}
