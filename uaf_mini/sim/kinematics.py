"""Kinematics of the G1 arms and Dex3-1 hands, shared by the environment and the operator.

* :class:`~uaf_mini.sim.ik.ArmIK`: damped least-squares arm IK on a grasp site;
* :class:`~uaf_mini.sim.hand.HandShaper` and :func:`~uaf_mini.sim.hand.open_pose`:
  hand shapes;
* :func:`palm_down_rotation`: the hand orientation of every grasp;
* :func:`home_action`: the 30-D home pose of a task.

The environment uses the home pose for its resets and the operator uses all of
it to plan; neither imports the other.
"""

from __future__ import annotations

import mujoco
import numpy as np

from uaf_mini import layout
from uaf_mini.sim.hand import HandShaper, open_pose
from uaf_mini.sim.ik import ArmIK, IKResult
from uaf_mini.sim.robot import joint_qpos_addr
from uaf_mini.sim.tasks import HOME_SITE

#: Pan-tilt angles of the active camera at home: pitch (down) and yaw, rad.
HOME_CAMERA = np.array([0.80, 0.0])
#: Arm posture the home-pose IK starts from and is pulled toward (left arm; mirrored for the right).
HOME_ARM_REST = np.array([-0.3, 0.25, 0.0, 0.9, 1.5, 0.0, 0.0])
#: Joints of the rest posture whose sign flips for the right arm.
_MIRRORED = np.array([1.0, -1.0, 1.0, 1.0, -1.0, 1.0, 1.0])

__all__ = [
    "ArmIK",
    "HandShaper",
    "IKResult",
    "HOME_CAMERA",
    "home_action",
    "open_pose",
    "palm_down_rotation",
    "grasp_site",
]


def palm_down_rotation(side: str, pitch: float = 0.15, yaw: float = 0.0) -> np.ndarray:
    """Rotation of a hand with the palm facing the table and fingers forward.

    Args:
        side: ``left`` or ``right``.
        pitch: Downward tilt of the fingers (rad).
        yaw: Heading of the fingers about the vertical (rad).
    """
    s = 1.0 if side == "left" else -1.0
    x = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)])
    y = np.array([0.0, 0.0, s])
    y = y - x * np.dot(x, y)
    y /= np.linalg.norm(y)
    return np.stack([x, y, np.cross(x, y)], axis=1)


def grasp_site(task: str) -> str:
    """The site the IK places for a task: ``grasp`` (cans) or ``pinch`` (the cube)."""
    return "grasp" if task == "sort_cans" else "pinch"


def rest_posture(side: str) -> np.ndarray:
    """The arm rest posture of one side (7 joint angles, rad)."""
    return HOME_ARM_REST * (1.0 if side == "left" else _MIRRORED)


def home_action(model: mujoco.MjModel, task: str) -> np.ndarray:
    """The 30-D home action of a task: both hands above the table, palm down, open.

    Args:
        model: The compiled scene model.
        task: ``sort_cans`` or ``cube_in_box``.
    """
    action = np.zeros(layout.ACTION_DIM)
    q = np.zeros(model.nq)
    site = grasp_site(task)
    for side in layout.SIDES:
        ik = ArmIK(model, side, site=f"{side}_{site}")
        rest = rest_posture(side)
        q[joint_qpos_addr(model, layout.PART_JOINTS[f"{side}_arm"])] = rest
        res = ik.solve(q, HOME_SITE[side], palm_down_rotation(side), q_rest=rest, iterations=300)
        action[layout.action_slice(f"{side}_arm")] = res.q
        action[layout.action_slice(f"{side}_hand")] = open_pose(side)
    action[layout.action_slice("camera")] = HOME_CAMERA
    return action.astype(np.float32)
