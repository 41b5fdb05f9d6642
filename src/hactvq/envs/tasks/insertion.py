"""ACT's ``sim_insertion``: the left arm grasps the socket, the right the peg; insert in mid-air.

Scene, reward and randomization follow ACT / gym-aloha (``bimanual_viperx_insertion.xml``).
Reward: 1 left finger touches the socket and right finger the peg, 2 ... and neither touches the
table, 3 peg touches the socket while both are off the table, 4 peg touches the ``pin`` (success).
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

PEG_GEOM = "red_peg"
SOCKET_GEOMS = ("socket-1", "socket-2", "socket-3", "socket-4")
PIN_GEOM = "pin"
PEG_X, PEG_Y = (0.1, 0.2), (0.4, 0.6)
SOCKET_X, SOCKET_Y = (-0.2, -0.1), (0.4, 0.6)
OBJ_Z = (0.05, 0.05)
LIFT_RIGHT = 0.012
"""Right gripper height above the left at the meeting point (ACT: 0.00715); the peg hangs
lower in its grasp than the socket.
"""
INSERT_X = 0.045
"""Final distance of each gripper from the meeting point (ACT: 0.05, which stops the peg about
2 mm short of the pin with the exact IK tracking here).
"""


class InsertionTask(Task):
    name = "insertion"
    scene_xml = "bimanual_viperx_insertion.xml"
    object_joints = ("red_peg_joint", "blue_socket_joint")
    base_episode_len = 400

    def sample_env_state(self, rng: np.random.Generator) -> np.ndarray:
        peg = upright_pose(uniform_position(rng, PEG_X, PEG_Y, OBJ_Z))
        socket = upright_pose(uniform_position(rng, SOCKET_X, SOCKET_Y, OBJ_Z))
        return np.concatenate([peg, socket])

    def reward(self, physics, contacts: Contacts) -> int:
        right = contacts.touch(PEG_GEOM, RIGHT_FINGER_GEOM)
        left = contacts.touch(SOCKET_GEOMS, LEFT_FINGER_GEOM)
        peg_table = contacts.touch(PEG_GEOM, TABLE_GEOM)
        socket_table = contacts.touch(SOCKET_GEOMS, TABLE_GEOM)
        peg_socket = contacts.touch(PEG_GEOM, SOCKET_GEOMS)
        pin = contacts.touch(PEG_GEOM, PIN_GEOM)
        reward = 0
        if left and right:
            reward = 1
        if left and right and not peg_table and not socket_table:
            reward = 2
        if peg_socket and not peg_table and not socket_table:
            reward = 3
        if pin:
            reward = 4
        return reward

    def plan(self, env_state: np.ndarray, start: dict[str, EEPose]) -> dict[str, list[Waypoint]]:
        # ACT's InsertionPolicy timings and offsets (end-effector frame, see base.py).
        peg = spawn_position(env_state[:3], OBJ_Z)
        socket = spawn_position(env_state[7:10], OBJ_Z)
        meet = np.array([0.0, 0.5, 0.15])
        right_q = quat_axis_angle([0.0, 1.0, 0.0], np.deg2rad(-60.0))
        left_q = quat_axis_angle([0.0, 1.0, 0.0], np.deg2rad(60.0))
        w = Waypoint.make
        sl, sr = start["left"], start["right"]
        left = [
            w(0, sl.xyz, sl.quat, 0.0),
            w(120, socket + vec(0.0, 0.0, 0.08), left_q, 1.0),
            w(170, socket + vec(0.0, 0.0, -0.03), left_q, 1.0),
            w(220, socket + vec(0.0, 0.0, -0.03), left_q, 0.0),
            w(285, meet + vec(-0.1, 0.0, 0.0), left_q, 0.0),
            w(340, meet + vec(-INSERT_X, 0.0, 0.0), left_q, 0.0),
            w(400, meet + vec(-INSERT_X, 0.0, 0.0), left_q, 0.0),
        ]
        right = [
            w(0, sr.xyz, sr.quat, 0.0),
            w(120, peg + vec(0.0, 0.0, 0.08), right_q, 1.0),
            w(170, peg + vec(0.0, 0.0, -0.03), right_q, 1.0),
            w(220, peg + vec(0.0, 0.0, -0.03), right_q, 0.0),
            w(285, meet + vec(0.1, 0.0, LIFT_RIGHT), right_q, 0.0),
            w(340, meet + vec(INSERT_X, 0.0, LIFT_RIGHT), right_q, 0.0),
            w(400, meet + vec(INSERT_X, 0.0, LIFT_RIGHT), right_q, 0.0),
        ]
        return {"left": left, "right": right}
