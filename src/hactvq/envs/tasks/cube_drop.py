"""Cube Drop (the HACT-Vq paper's own sim): one arm lifts a basket, the other drops a cube in it.

Scene ``assets/bimanual_viperx_cube_drop.xml``: gym-aloha's table and arms, an open basket (floor,
four walls and a handle tab on the front wall, 60 g, free joint ``basket_joint``) and a 4 cm,
50 g cube (``cube_joint``); ``env_state`` = basket pose (7, origin at the centre of its
underside), cube pose (7). The left arm grasps the handle, lifts the basket and holds it near the
table centre; the right arm picks the cube, carries it above the basket and opens.

Reward (the highest stage whose condition holds now):

1. a left finger touches the basket (basket grasped);
2. ... and the basket is off the table, at least ``LIFT_MIN`` up and not touched by the right arm
   (basket lifted);
3. basket lifted, and a right finger holds the cube off the table and ``LIFT_MIN`` up (cube
   lifted);
4. the cube is inside the basket (centre within the inner walls, above the floor and below the
   rim, touching the basket), no arm touches the cube, and the basket is upright and either held
   by the left arm or resting on the table (success).
"""

from __future__ import annotations

import numpy as np

from hactvq.envs.rotations import quat_to_mat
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
from hactvq.envs.tasks.cube_stack import (
    PICK_PITCH_DEG,
    ROBOT_GEOMS,
    fingers,
    gripper_quat,
    held_by,
)

CUBE_GEOM = "cube"
CUBE_HALF = 0.02
BASKET_GEOMS = (
    "basket_floor",
    "basket_wall_front",
    "basket_wall_back",
    "basket_wall_left",
    "basket_wall_right",
    "basket_handle",
)
BASKET_INNER_HALF = 0.062
"""Half the inside width (x and y) of the basket, in its own frame."""
BASKET_FLOOR_TOP = 0.008
BASKET_RIM = 0.06
HANDLE_POS = np.array([-0.035, -0.066, 0.0725])
"""Centre of the handle tab in the basket frame."""
LIFT_MIN = 0.01
"""An object counts as lifted once it is off the table and at least this high (m)."""
UPRIGHT_COS = np.cos(np.deg2rad(30.0))
"""The basket counts as upright while its axis is within 30 deg of vertical."""

BASKET_X, BASKET_Y, BASKET_Z = (-0.2, -0.1), (0.45, 0.55), (0.0, 0.0)
CUBE_X, CUBE_Y, CUBE_Z = (0.1, 0.2), (0.4, 0.6), (CUBE_HALF, CUBE_HALF)
"""Both objects start resting on the table, upright and unrotated."""

HOLD_BASKET = np.array([-0.04, 0.5, 0.06])
"""Where the expert holds the basket (position of its origin)."""
DROP_OFFSET = np.array([0.015, 0.015, BASKET_RIM + 0.06])
"""Cube centre at release, relative to the held basket's origin (away from the handle)."""
HANDLE_DZ = 0.0
"""End-effector height above the handle centre when grasping it."""
RIGHT_REST = np.array([0.22, 0.5, 0.25])


class CubeDropTask(Task):
    name = "cube_drop"
    scene_xml = "bimanual_viperx_cube_drop.xml"
    scene_dir = HACTVQ_ASSETS_DIR
    object_joints = ("basket_joint", "cube_joint")
    base_episode_len = 400

    def sample_env_state(self, rng: np.random.Generator) -> np.ndarray:
        basket = upright_pose(uniform_position(rng, BASKET_X, BASKET_Y, BASKET_Z))
        cube = upright_pose(uniform_position(rng, CUBE_X, CUBE_Y, CUBE_Z))
        return np.concatenate([basket, cube])

    # ----- reward -----------------------------------------------------------------------------
    def stage_flags(self, physics, contacts: Contacts) -> dict[str, bool]:
        """The conditions the reward is built from (for tests and failure diagnosis)."""
        basket_pos = np.asarray(physics.named.data.xpos["basket"])
        basket_rot = np.asarray(physics.named.data.xmat["basket"]).reshape(3, 3)
        cube_pos = np.asarray(physics.named.data.xpos["cube"])
        rel = basket_rot.T @ (cube_pos - basket_pos)
        inside = (
            abs(rel[0]) < BASKET_INNER_HALF
            and abs(rel[1]) < BASKET_INNER_HALF
            and BASKET_FLOOR_TOP < rel[2] < BASKET_RIM
        )
        basket_on_table = contacts.touch(BASKET_GEOMS, TABLE_GEOM)
        left_geoms = tuple(g for g in ROBOT_GEOMS if g.startswith("vx300s_left/"))
        right_geoms = tuple(g for g in ROBOT_GEOMS if g.startswith("vx300s_right/"))
        return {
            "basket_grasped": held_by(contacts, "left", BASKET_GEOMS),
            "basket_on_table": basket_on_table,
            "basket_high": float(basket_pos[2]) > LIFT_MIN,
            "basket_held": contacts.touch(BASKET_GEOMS, left_geoms),
            "basket_pushed": contacts.touch(BASKET_GEOMS, right_geoms),
            "basket_upright": float(basket_rot[2, 2]) > UPRIGHT_COS,
            "cube_lifted": contacts.touch(CUBE_GEOM, fingers("right"))
            and not contacts.touch(CUBE_GEOM, TABLE_GEOM)
            and float(cube_pos[2]) > CUBE_HALF + LIFT_MIN,
            "cube_inside": bool(inside) and contacts.touch(CUBE_GEOM, BASKET_GEOMS),
            "cube_released": not contacts.touch(CUBE_GEOM, ROBOT_GEOMS),
        }

    def reward(self, physics, contacts: Contacts) -> int:
        f = self.stage_flags(physics, contacts)
        lifted = (
            f["basket_grasped"]
            and f["basket_high"]
            and not f["basket_on_table"]
            and not f["basket_pushed"]
        )
        reward = 0
        if f["basket_grasped"]:
            reward = 1
        if lifted:
            reward = 2
        if lifted and f["cube_lifted"]:
            reward = 3
        if (
            f["cube_inside"]
            and f["cube_released"]
            and f["basket_upright"]
            and (f["basket_held"] or f["basket_on_table"])
        ):
            reward = 4
        return reward

    # ----- expert -----------------------------------------------------------------------------
    def plan(self, env_state: np.ndarray, start: dict[str, EEPose]) -> dict[str, list[Waypoint]]:
        # Left: end-effector point on the handle tab, gripper 60 deg down and heading along +x
        # so the fingers close across the tab; lift, carry the basket to HOLD_BASKET, hold.
        # Right: pick the cube (gripper turned toward it), lift high, carry it above the held
        # basket, open at t=280..300 and leave.
        basket = np.asarray(env_state[0:3], dtype=np.float64)
        basket_rot = quat_to_mat(env_state[3:7])
        cube = np.asarray(env_state[7:10], dtype=np.float64)
        handle = basket + basket_rot @ HANDLE_POS
        held_handle = HOLD_BASKET + HANDLE_POS
        drop = HOLD_BASKET + DROP_OFFSET
        up = np.array([0.0, 0.0, 1.0])
        pitch = PICK_PITCH_DEG
        ql = gripper_quat("left", pitch)
        qr_pick = gripper_quat("right", pitch, cube)
        qr_drop = gripper_quat("right", pitch, drop)
        w = Waypoint.make
        sl, sr = start["left"], start["right"]
        left = [
            w(0, sl.xyz, sl.quat, 0.0),
            w(90, handle + 0.08 * up, ql, 1.0),
            w(130, handle + HANDLE_DZ * up, ql, 1.0),
            w(160, handle + HANDLE_DZ * up, ql, 0.0),
            w(200, handle + 0.05 * up, ql, 0.0),
            w(250, held_handle + HANDLE_DZ * up, ql, 0.0),
            w(400, held_handle + HANDLE_DZ * up, ql, 0.0),
        ]
        right = [
            w(0, sr.xyz, sr.quat, 0.0),
            w(90, cube + 0.08 * up, qr_pick, 1.0),
            w(130, cube, qr_pick, 1.0),
            w(160, cube, qr_pick, 0.0),
            w(210, cube + 0.16 * up, qr_pick, 0.0),
            w(260, drop, qr_drop, 0.0),
            w(280, drop, qr_drop, 0.0),
            w(300, drop, qr_drop, 1.0),
            w(330, drop + np.array([0.05, 0.0, 0.05]), qr_drop, 1.0),
            w(370, RIGHT_REST, qr_drop, 1.0),
            w(400, RIGHT_REST, qr_drop, 1.0),
        ]
        return {"left": left, "right": right}
