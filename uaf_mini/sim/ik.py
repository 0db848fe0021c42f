"""Damped least-squares inverse kinematics for one G1 arm.

The operator emulation solves, at every control tick, for the 7 arm joints
that put the hand's grasp site at a target position and orientation. It uses
``mj_jacSite`` on a private copy of the model data, so the simulation state is
never touched.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from uaf_mini import layout
from uaf_mini.sim.robot import joint_dof_addr, joint_qpos_addr


@dataclass
class IKResult:
    """Outcome of one IK solve."""

    q: np.ndarray
    pos_error: float
    rot_error: float
    iterations: int


class ArmIK:
    """Damped least-squares IK for one arm's grasp site.

    Args:
        model: The compiled model.
        side: ``left`` or ``right``.
        site: Site to place; default ``<side>_grasp``.
        damping: Damping factor lambda of the least-squares solve.
        rot_weight: Weight of the orientation error against the position
            error (metres per radian).
        posture_gain: Gain of the null-space pull toward ``q_rest``.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        side: str,
        site: str | None = None,
        damping: float = 0.02,
        rot_weight: float = 0.25,
        posture_gain: float = 0.05,
    ):
        self.model = model
        self.data = mujoco.MjData(model)
        self.side = side
        self.site_id = model.site(site or f"{side}_grasp").id
        joints = layout.PART_JOINTS[f"{side}_arm"]
        self.qadr = joint_qpos_addr(model, joints)
        self.dadr = joint_dof_addr(model, joints)
        jid = [model.joint(j).id for j in joints]
        self.lo = model.jnt_range[jid, 0].copy()
        self.hi = model.jnt_range[jid, 1].copy()
        self.damping = damping
        self.rot_weight = rot_weight
        self.posture_gain = posture_gain
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    def site_pose(self, qpos_full: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: site position and rotation matrix for a full qpos."""
        self.data.qpos[:] = qpos_full
        mujoco.mj_kinematics(self.model, self.data)
        return self.data.site_xpos[self.site_id].copy(), self.data.site_xmat[self.site_id].reshape(
            3, 3
        ).copy()

    def solve(
        self,
        qpos_full: np.ndarray,
        target_pos: np.ndarray,
        target_rot: np.ndarray | None,
        q_rest: np.ndarray | None = None,
        iterations: int = 8,
        tol: float = 5e-4,
    ) -> IKResult:
        """Solve for the arm joints, starting from ``qpos_full``.

        Args:
            qpos_full: The full model qpos to start from (not modified).
            target_pos: World position of the site (3,).
            target_rot: World rotation matrix of the site (3, 3), or ``None``
                for a position-only solve.
            q_rest: Preferred arm posture for the null space (7,).
            iterations: Maximum Gauss-Newton iterations.
            tol: Position tolerance in metres.
        """
        m, d = self.model, self.data
        d.qpos[:] = qpos_full
        q = d.qpos[self.qadr].copy()
        err_p = np.inf
        err_r = 0.0
        it = 0
        for it in range(1, iterations + 1):
            d.qpos[self.qadr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            xp = d.site_xpos[self.site_id]
            e_p = np.asarray(target_pos) - xp
            mujoco.mj_jacSite(m, d, self._jacp, self._jacr, self.site_id)
            jp = self._jacp[:, self.dadr]
            if target_rot is not None:
                cur = np.zeros(4)
                mujoco.mju_mat2Quat(cur, d.site_xmat[self.site_id])
                tq = np.zeros(4)
                mujoco.mju_mat2Quat(tq, np.asarray(target_rot, dtype=float).ravel())
                conj = np.zeros(4)
                mujoco.mju_negQuat(conj, cur)
                dq_ = np.zeros(4)
                mujoco.mju_mulQuat(dq_, tq, conj)
                e_r = np.zeros(3)
                mujoco.mju_quat2Vel(e_r, dq_, 1.0)
                jr = self._jacr[:, self.dadr]
                J = np.vstack([jp, self.rot_weight * jr])
                e = np.concatenate([e_p, self.rot_weight * e_r])
                err_r = float(np.linalg.norm(e_r))
            else:
                J, e = jp, e_p
            err_p = float(np.linalg.norm(e_p))
            if err_p < tol and (target_rot is None or err_r < 0.02):
                break
            JJt = J @ J.T + (self.damping**2) * np.eye(J.shape[0])
            dq = J.T @ np.linalg.solve(JJt, e)
            if q_rest is not None and self.posture_gain > 0:
                # Null-space pull toward the rest posture.
                Jpinv = J.T @ np.linalg.inv(JJt)
                N = np.eye(len(q)) - Jpinv @ J
                dq += N @ (self.posture_gain * (q_rest - q))
            q = np.clip(q + dq, self.lo, self.hi)
        return IKResult(q=q, pos_error=err_p, rot_error=err_r, iterations=it)
