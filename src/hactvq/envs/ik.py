"""Damped-least-squares inverse kinematics of one ViperX arm on MuJoCo's Jacobians.

The IK runs on a scratch ``MjData`` (kinematics only), so it never touches the simulation state.
"""

from __future__ import annotations

import mujoco
import numpy as np

from hactvq.envs.rotations import quat_conj, quat_error, quat_mul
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
        tol: float = 1e-5,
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
        self.rel_conj = quat_conj(EE_FRAME_QUAT[arm])
        self.damping = damping
        self.rot_weight = rot_weight
        self.max_iters = max_iters
        self.tol = tol
        self.max_step = max_step
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))
        self._xquat = np.zeros(4)

    def _fk(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        mujoco.mj_kinematics(self.model, d)
        xmat = d.xmat[self.body].reshape(3, 3)
        pos = d.xpos[self.body] + xmat @ EE_OFFSET
        quat = quat_mul(d.xquat[self.body], self.rel_conj)
        return pos, quat

    def ee_pose(self, qpos: np.ndarray) -> EEPose:
        """End-effector pose for a full ``qpos`` vector."""
        self.data.qpos[:] = qpos
        pos, quat = self._fk()
        return EEPose(pos.copy(), quat)

    def solve(self, qpos: np.ndarray, target: EEPose) -> tuple[np.ndarray, float]:
        """Joint angles (6) reaching ``target`` starting from the full ``qpos``; also the error."""
        d = self.data
        d.qpos[:] = qpos
        q = np.asarray(qpos, dtype=np.float64)[self.qpos_idx].copy()
        lam2 = self.damping**2
        w = self.rot_weight
        err_norm = np.inf
        for _ in range(self.max_iters):
            pos, quat = self._fk()
            e = np.concatenate([target.xyz - pos, w * quat_error(target.quat, quat)])
            err_norm = float(np.linalg.norm(e))
            if err_norm < self.tol:
                break
            mujoco.mj_comPos(self.model, d)
            mujoco.mj_jac(self.model, d, self._jacp, self._jacr, pos, self.body)
            jac = np.vstack([self._jacp[:, self.dof_idx], w * self._jacr[:, self.dof_idx]])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + lam2 * np.eye(6), e)
            n = np.abs(dq).max()
            if n > self.max_step:
                dq *= self.max_step / n
            q = np.clip(q + dq, self.lo, self.hi)
            d.qpos[self.qpos_idx] = q
        return q, err_norm
