"""ACT's ``sim_transfer_cube``: the right arm picks up the red cube and hands it to the left arm.

Scene, reward and randomization follow ACT / gym-aloha (``bimanual_viperx_transfer_cube.xml``).
Reward: 1 right finger touches the cube, 2 ... and the cube is off the table, 3 left finger touches
the cube, 4 ... and the cube is off the table (success).
"""

from __future__ import annotations

import numpy as np

from hactvq.envs.rotations import quat_axis_angle
from hactvq.envs.tasks.base import (
    LEFT_FINGER_GEOM,
    RIGHT_FINGER_GEOM,
    TABLE_GEOM,
    Contacts,
    EEPose,
    Task,
    Waypoint,
    spawn_position,
    uniform_position,
    upright_pose,
    vec,
)

CUBE_GEOM = "red_box"
CUBE_X = (0.0, 0.2)
CUBE_Y = (0.4, 0.6)
CUBE_Z = (0.05, 0.05)


class TransferCubeTask(Task):
    name = "transfer_cube"
    scene_xml = "bimanual_viperx_transfer_cube.xml"
    object_joints = ("red_box_joint",)
    base_episode_len = 400

    def sample_env_state(self, rng: np.random.Generator) -> np.ndarray:
        return upright_pose(uniform_position(rng, CUBE_X, CUBE_Y, CUBE_Z))

    def reward(self, physics, contacts: Contacts) -> int:
        right = contacts.touch(CUBE_GEOM, RIGHT_FINGER_GEOM)
        left = contacts.touch(CUBE_GEOM, LEFT_FINGER_GEOM)
        on_table = contacts.touch(CUBE_GEOM, TABLE_GEOM)
        reward = 0
        if right:
            reward = 1
        if right and not on_table:
            reward = 2
        if left:
            reward = 3
        if left and not on_table:
            reward = 4
        return reward

    def plan(self, env_state: np.ndarray, start: dict[str, EEPose]) -> dict[str, list[Waypoint]]:
        # ACT's PickAndTransferPolicy timings and offsets (end-effector frame, see base.py).
        cube = spawn_position(env_state[:3], CUBE_Z)
        meet = np.array([0.0, 0.5, 0.25])
        pick_q = quat_axis_angle([0.0, 1.0, 0.0], np.deg2rad(-60.0))
        left_meet_q = quat_axis_angle([1.0, 0.0, 0.0], np.deg2rad(90.0))
        ident = np.array([1.0, 0.0, 0.0, 0.0])
        w = Waypoint.make
        sl, sr = start["left"], start["right"]
        left = [
            w(0, sl.xyz, sl.quat, 0.0),
            w(100, meet + vec(-0.1, 0.0, -0.02), left_meet_q, 1.0),
            w(260, meet + vec(0.02, 0.0, -0.02), left_meet_q, 1.0),
            w(310, meet + vec(0.02, 0.0, -0.02), left_meet_q, 0.0),
            w(360, meet + vec(-0.1, 0.0, -0.02), ident, 0.0),
            w(400, meet + vec(-0.1, 0.0, -0.02), ident, 0.0),
        ]
        right = [
            w(0, sr.xyz, sr.quat, 0.0),
            w(90, cube + vec(0.0, 0.0, 0.08), pick_q, 1.0),
            w(130, cube + vec(0.0, 0.0, -0.015), pick_q, 1.0),
            w(170, cube + vec(0.0, 0.0, -0.015), pick_q, 0.0),
            w(200, meet + vec(0.05, 0.0, 0.0), pick_q, 0.0),
            w(220, meet, pick_q, 0.0),
            w(310, meet, pick_q, 1.0),
            w(360, meet + vec(0.1, 0.0, 0.0), pick_q, 1.0),
            w(400, meet + vec(0.1, 0.0, 0.0), pick_q, 1.0),
        ]
        return {"left": left, "right": right}
