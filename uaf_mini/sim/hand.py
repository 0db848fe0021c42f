"""Hand retargeting for the emulated operator: Dex3-1 grasp shapes.

The real operator's hand is retargeted to the Dex3-1 by a DexPilot-style
optimiser that places the robot's fingertips where the human's are. The
emulated operator does the same for a handful of shapes: it asks for fingertip
pad positions in the hand frame and solves the 7 hand joints for them by
damped least squares on the pad Jacobians. Two grasps are used:

* ``can``: a three-point grasp, the thumb pad on one side of the can, the
  middle and index pads on the other;
* ``cube``: a precision pinch between the thumb pad and the index pad (the
  15 mm cube fits between the middle and index fingers, so the thumb must
  rotate toward the index finger with ``thumb_0``).

Shapes are cached per model, side and width, so solving costs nothing after
the first call.
"""

from __future__ import annotations

import mujoco
import numpy as np

from uaf_mini import layout
from uaf_mini.sim import robot
from uaf_mini.sim.robot import joint_dof_addr, joint_qpos_addr

#: Pinch points in the left hand's wrist_yaw frame (x forward, palm faces -y).
#: The model's ``<side>_grasp`` and ``<side>_pinch`` sites sit at these points.
GRASP_POINT = np.array(robot.GRASP_POINT)  # three-point can grasp
PINCH_POINT = np.array(robot.PINCH_POINT)  # thumb-index pinch (index plane)


def _mirror(v: np.ndarray, side: str) -> np.ndarray:
    return v if side == "left" else v * np.array([1.0, -1.0, 1.0])


def pad_targets(side: str, grasp: str, width: float) -> dict[str, np.ndarray]:
    """Pad-centre targets in the hand frame for a grasp of a given opening.

    Args:
        side: ``left`` or ``right``.
        grasp: ``can`` or ``cube``.
        width: Opening between the pad surfaces along the hand's x axis, in
            metres. The object's own width grasps it lightly; smaller values
            squeeze.
    """
    r = robot.FINGER_RADIUS
    if grasp == "can":
        p = GRASP_POINT
        half = width / 2
        # Fingers sit 28.5 mm to either side of the can axis: their pads touch
        # the cylinder closer to its axis along x than the thumb does.
        lateral = abs(robot.HAND_CHAIN["index_0"].pos[2])
        radius = half + r
        fx = np.sqrt(max(radius**2 - lateral**2, 1e-6))
        t = {
            "thumb": p + np.array([-(half + r), 0.0, 0.0]),
            "middle": p + np.array([fx, 0.0, -lateral]),
            "index": p + np.array([fx, 0.0, lateral]),
        }
    elif grasp == "cube":
        p = PINCH_POINT
        half = width / 2 + r
        t = {
            "thumb": p + np.array([-half, 0.0, 0.0]),
            "index": p + np.array([half, 0.0, 0.0]),
            # The middle finger follows the index, beside the cube.
            "middle": p + np.array([half, 0.0, -2 * p[2]]),
        }
    else:
        raise ValueError(f"unknown grasp '{grasp}'; use 'can' or 'cube'")
    return {k: _mirror(v, side) for k, v in t.items()}


class HandShaper:
    """Solves Dex3-1 joint targets that put the pads at hand-frame points.

    Args:
        model: The compiled model (any task; only the hand chain is used).
    """

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self.data = mujoco.MjData(model)
        self._cache: dict = {}

    def shape(self, side: str, grasp: str, width: float) -> np.ndarray:
        """Joint targets (7, Unitree motor order) for a grasp opening."""
        key = (side, grasp, round(float(width), 4))
        if key not in self._cache:
            self._cache[key] = self._solve(side, pad_targets(side, grasp, width), grasp)
        return self._cache[key].copy()

    def _solve(self, side: str, targets: dict[str, np.ndarray], grasp: str) -> np.ndarray:
        m, d = self.model, self.data
        joints = layout.PART_JOINTS[f"{side}_hand"]
        qadr = joint_qpos_addr(m, joints)
        dadr = joint_dof_addr(m, joints)
        jid = [m.joint(j).id for j in joints]
        lo, hi = m.jnt_range[jid, 0], m.jnt_range[jid, 1]
        d.qpos[:] = 0.0
        q = np.clip(open_pose(side), lo, hi)
        if grasp == "cube":
            q[0] = -0.5  # start the thumb rotated toward the index finger
        wrist = m.body(f"{side}_wrist_yaw_link").id
        pads = {f: m.geom(f"{side}_{f}_pad").id for f in robot.PAD_FINGERS}
        jacp = np.zeros((3, m.nv))
        for _ in range(200):
            d.qpos[qadr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            R = d.xmat[wrist].reshape(3, 3)
            p0 = d.xpos[wrist]
            rows, errs = [], []
            for f, gid in pads.items():
                world_target = p0 + R @ targets[f]
                e = world_target - d.geom_xpos[gid]
                mujoco.mj_jac(m, d, jacp, None, d.geom_xpos[gid], m.geom_bodyid[gid])
                rows.append(jacp[:, dadr].copy())
                errs.append(e)
            J = np.vstack(rows)
            e = np.concatenate(errs)
            if np.linalg.norm(e) < 1e-4:
                break
            dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(J.shape[0]), e)
            q = np.clip(q + np.clip(dq, -0.2, 0.2), lo, hi)
        return q


def open_pose(side: str) -> np.ndarray:
    """A relaxed open hand: fingers slightly flexed, thumb swung back."""
    left = np.array([0.0, -0.35, 0.35, -0.25, -0.25, -0.25, -0.25])
    if side == "left":
        return left
    return left * np.array([1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0])
