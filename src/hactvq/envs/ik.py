"""Damped-least-squares inverse kinematics of one ViperX arm on MuJoCo's Jacobians.

The IK runs on a scratch ``MjData`` (kinematics only), so it never touches the simulation state.
"""

from __future__ import annotations

import mujoco
import numpy as np

from hactvq.envs.rotations import quat_conj
from hactvq.envs.tasks.base import EE_BODY, EE_FRAME_QUAT, EE_OFFSET, EEPose


class ArmIK:
    """Position + orientation IK of one arm's end-effector frame (see ``tasks/base.py``).

    Args:
        model: the ``mujoco.MjModel``.
        arm: ``"left"`` or ``"right"``.
        qpos_idx, dof_idx: the arm's 6 joint qpos / dof addresses.
        damping: DLS damping lambda (m-equivalent).
        rot_weight: weight of the orientation error (rad) against the position error (m).
        max_iters: iterations per solve; stops early below ``tol``.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        arm: str,
        qpos_idx: np.ndarray,
        dof_idx: np.ndarray,
        damping: float = 1e-3,
        rot_weight: float = 0.3,
        max_iters: int = 8,
        tol: float = 1e-4,
        max_step: float = 0.3,
    ):
        self.model = model
        self.data = mujoco.MjData(model)
        self.arm = arm
        self.body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, EE_BODY.format(arm=arm))
        self.qpos_idx = np.asarray(qpos_idx)
        self.dof_idx = np.asarray(dof_idx)
        jnt = [int(np.flatnonzero(model.jnt_qposadr == a)[0]) for a in self.qpos_idx]
        self.lo = model.jnt_range[jnt, 0].copy()
        self.hi = model.jnt_range[jnt, 1].copy()
        self.rel = np.asarray(EE_FRAME_QUAT[arm], dtype=np.float64)
        self.rel_conj = quat_conj(self.rel)
        self.damping = damping
        self.rot_weight = rot_weight
        self.max_iters = max_iters
        self.tol = tol
        self.max_step = max_step
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._jac = np.zeros((6, 6))
        self._damp_eye = damping**2 * np.eye(6)

    def _fk(self) -> tuple[np.ndarray, np.ndarray]:
        """Kinematics of the scratch data; end-effector point and gripper_link quaternion."""
        d = self.data
        mujoco.mj_kinematics(self.model, d)
        pos = d.xpos[self.body] + d.xmat[self.body].reshape(3, 3) @ EE_OFFSET
        return pos, d.xquat[self.body]

    def ee_pose(self, qpos: np.ndarray) -> EEPose:
        """End-effector pose for a full ``qpos`` vector."""
        self.data.qpos[:] = qpos
        pos, gquat = self._fk()
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, gquat, self.rel_conj)
        return EEPose(pos.copy(), quat)

    def solve(self, qpos: np.ndarray, target: EEPose) -> tuple[np.ndarray, float]:
        """Joint angles (6) reaching ``target`` starting from the full ``qpos``; also the error.

        The error is the weighted pose error norm (m) before the last update.
        """
        d = self.data
        d.qpos[:] = qpos
        q = np.asarray(qpos, dtype=np.float64)[self.qpos_idx].copy()
        # target expressed for the gripper_link body: q_gripper = q_ee * rel
        gq_target = np.empty(4)
        mujoco.mju_mulQuat(gq_target, np.asarray(target.quat, dtype=np.float64), self.rel)
        mujoco.mju_normalize4(gq_target)
        e = np.empty(6)
        rvec = np.empty(3)
        w = self.rot_weight
        err_norm = np.inf
        for _ in range(self.max_iters):
            pos, gquat = self._fk()
            e[:3] = target.xyz - pos
            mujoco.mju_subQuat(rvec, gq_target, gquat)  # in the gripper frame
            e[3:] = w * (d.xmat[self.body].reshape(3, 3) @ rvec)
            err_norm = float(np.sqrt(e @ e))
            if err_norm < self.tol:
                break
            mujoco.mj_comPos(self.model, d)
            mujoco.mj_jac(self.model, d, self._jacp, self._jacr, pos, self.body)
            jac = self._jac
            jac[:3] = self._jacp[:, self.dof_idx]
            jac[3:] = self._jacr[:, self.dof_idx]
            jac[3:] *= w
            dq = jac.T @ np.linalg.solve(jac @ jac.T + self._damp_eye, e)
            n = np.abs(dq).max()
            if n > self.max_step:
                dq *= self.max_step / n
            q = np.clip(q + dq, self.lo, self.hi)
            d.qpos[self.qpos_idx] = q
        return q, err_norm
