"""The master-dataset layout: cameras, state vector and action vector.

This module is the single source of truth for the names, order and sizes of
every stream the simulated G1 produces. The environment, the recorder and the
masking loader all import it, so a change here changes all of them at once.

The layout follows the newest converter of the paper's code
(``convert_unitree_json_to_lerobot.py``): six cameras, a 110-D state grouped per
body part and a 30-D action of absolute joint-position targets.

State (110 values)::

    left_arm   qpos(7) qvel(7) torque(7)                      0 .. 20
    right_arm  qpos(7) qvel(7) torque(7)                     21 .. 41
    left_hand  qpos(7) qvel(7) torque(7) pressure(12)        42 .. 74
    right_hand qpos(7) qvel(7) torque(7) pressure(12)        75 .. 107
    camera     qpos(2)  (pitch, yaw of the active pan-tilt)  108 .. 109

Action (30 values)::

    left_arm(7) right_arm(7) left_hand(7) right_hand(7) camera(2)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROBOT_TYPE = "Unitree_G1_Dex3"

#: The six dataset cameras, in the order of the paper's ``constants.py``.
CAMERAS: tuple[str, ...] = (
    "cam_left_high",
    "cam_right_high",
    "cam_left_wrist",
    "cam_right_wrist",
    "cam_left_active",
    "cam_right_active",
)
#: Camera groups of the policy-naming grammar (A, S, W).
STATIC_CAMERAS = ("cam_left_high", "cam_right_high")
WRIST_CAMERAS = ("cam_left_wrist", "cam_right_wrist")
ACTIVE_CAMERAS = ("cam_left_active", "cam_right_active")
#: Extra camera for figures and videos; never part of the dataset.
OVERVIEW_CAMERA = "overview"

IMAGE_KEY_PREFIX = "observation.images."
STATE_KEY = "observation.state"
ACTION_KEY = "action"
#: The simulator's true object state, recorded beside the sensors (lerobot's name for it). No
#: configuration of the paper sees it; only the privileged diagnostic does.
ENV_STATE_KEY = "observation.environment_state"
#: Per task, the entries of :data:`ENV_STATE_KEY`: the object's current position, its yaw as the sine
#: and cosine of four times the angle (the cube looks the same every quarter turn, so this is
#: continuous where the angle itself would jump), and, per hand, the vector from the hand's grasp point
#: (where thumb and index meet) to the object. A task absent here records no environment state.
ENV_STATE_NAMES: dict[str, tuple[str, ...]] = {
    "cube_in_box": (
        "cube_x",
        "cube_y",
        "cube_z",
        "cube_yaw_sin4",
        "cube_yaw_cos4",
        *(f"{side}_grasp_to_cube_{a}" for side in ("left", "right") for a in "xyz"),
    ),
}

SIDES = ("left", "right")
#: Arm joints in robot order (G1_29_JointArmIndex, per side).
ARM_JOINTS: tuple[str, ...] = (
    "shoulder_pitch",
    "shoulder_roll",
    "shoulder_yaw",
    "elbow",
    "wrist_roll",
    "wrist_pitch",
    "wrist_yaw",
)
#: Dex3-1 joints in Unitree IDL motor order.
HAND_JOINTS: tuple[str, ...] = (
    "thumb_0",
    "thumb_1",
    "thumb_2",
    "middle_0",
    "middle_1",
    "index_0",
    "index_1",
)
#: Active pan-tilt joints, in the paper's order (pitch id 1, yaw id 2).
CAMERA_JOINTS: tuple[str, ...] = ("pitch", "yaw")

N_ARM = len(ARM_JOINTS)
N_HAND = len(HAND_JOINTS)
N_PRESSURE = 12  # the paper's code reads 12 pressure values per hand
N_CAMERA_JOINTS = len(CAMERA_JOINTS)

#: Body parts of the state vector, in order.
PARTS: tuple[str, ...] = ("left_arm", "right_arm", "left_hand", "right_hand", "camera")
#: Quantities recorded per part, in order.
PART_QUANTITIES: dict[str, tuple[str, ...]] = {
    "left_arm": ("qpos", "qvel", "torque"),
    "right_arm": ("qpos", "qvel", "torque"),
    "left_hand": ("qpos", "qvel", "torque", "pressure"),
    "right_hand": ("qpos", "qvel", "torque", "pressure"),
    "camera": ("qpos",),
}


def _part_size(part: str, quantity: str) -> int:
    if quantity == "pressure":
        return N_PRESSURE
    if part == "camera":
        return N_CAMERA_JOINTS
    return N_ARM if part.endswith("arm") else N_HAND


def _build_state_names() -> tuple[str, ...]:
    names = []
    for part in PARTS:
        for quantity in PART_QUANTITIES[part]:
            names += [f"{part}_{quantity}_{i}" for i in range(_part_size(part, quantity))]
    return tuple(names)


def _build_action_names() -> tuple[str, ...]:
    names = []
    for part in PARTS:
        n = _part_size(part, "qpos")
        names += [f"{part}_target_{i}" for i in range(n)]
    return tuple(names)


STATE_NAMES: tuple[str, ...] = _build_state_names()
ACTION_NAMES: tuple[str, ...] = _build_action_names()
STATE_DIM = len(STATE_NAMES)
ACTION_DIM = len(ACTION_NAMES)
assert STATE_DIM == 110 and ACTION_DIM == 30

#: Simulator joint names per part, in state/action order. The simulator names
#: its joints ``left_shoulder_pitch``, ``left_hand_thumb_0``, ``camera_pitch`` ...
PART_JOINTS: dict[str, tuple[str, ...]] = {
    "left_arm": tuple(f"left_{j}" for j in ARM_JOINTS),
    "right_arm": tuple(f"right_{j}" for j in ARM_JOINTS),
    "left_hand": tuple(f"left_hand_{j}" for j in HAND_JOINTS),
    "right_hand": tuple(f"right_hand_{j}" for j in HAND_JOINTS),
    "camera": tuple(f"camera_{j}" for j in CAMERA_JOINTS),
}
#: All 30 actuated joints in action order.
ACTUATED_JOINTS: tuple[str, ...] = tuple(j for p in PARTS for j in PART_JOINTS[p])


def state_slice(part: str, quantity: str) -> slice:
    """Return the slice of the 110-D state that holds one quantity of one part.

    Args:
        part: One of :data:`PARTS`.
        quantity: One of ``qpos``, ``qvel``, ``torque``, ``pressure``.

    Raises:
        KeyError: If the part does not record that quantity.
    """
    prefix = f"{part}_{quantity}_"
    idx = [i for i, n in enumerate(STATE_NAMES) if n.startswith(prefix)]
    if not idx:
        raise KeyError(f"the state has no '{quantity}' for part '{part}'")
    return slice(idx[0], idx[-1] + 1)


def action_slice(part: str) -> slice:
    """Return the slice of the 30-D action that commands one part."""
    idx = [i for i, n in enumerate(ACTION_NAMES) if n.startswith(f"{part}_target_")]
    if not idx:
        raise KeyError(f"unknown part '{part}'; expected one of {PARTS}")
    return slice(idx[0], idx[-1] + 1)


def image_key(camera: str) -> str:
    """Return the dataset key of a camera, e.g. ``observation.images.cam_left_active``."""
    return IMAGE_KEY_PREFIX + camera


@dataclass(frozen=True)
class StateParts:
    """The pieces of one 110-D state, as the simulator produces them.

    Each array is float32 and has the size given in the module docstring.
    """

    arm_qpos: dict[str, np.ndarray]
    arm_qvel: dict[str, np.ndarray]
    arm_torque: dict[str, np.ndarray]
    hand_qpos: dict[str, np.ndarray]
    hand_qvel: dict[str, np.ndarray]
    hand_torque: dict[str, np.ndarray]
    hand_pressure: dict[str, np.ndarray]
    camera_qpos: np.ndarray

    def to_vector(self) -> np.ndarray:
        """Concatenate the parts in master-dataset order (110 float32 values)."""
        chunks = []
        for side in SIDES:
            chunks += [self.arm_qpos[side], self.arm_qvel[side], self.arm_torque[side]]
        for side in SIDES:
            chunks += [
                self.hand_qpos[side],
                self.hand_qvel[side],
                self.hand_torque[side],
                self.hand_pressure[side],
            ]
        chunks.append(self.camera_qpos)
        vec = np.concatenate([np.asarray(c, dtype=np.float32).ravel() for c in chunks])
        if vec.shape != (STATE_DIM,):
            raise ValueError(f"state has {vec.shape[0]} values, expected {STATE_DIM}")
        return vec


def dataset_features(image_size: tuple[int, int], use_videos: bool = False, task: str | None = None) -> dict:
    """Return the LeRobotDataset ``features`` dict of the master dataset.

    Args:
        image_size: ``(height, width)`` of every camera image.
        use_videos: Store cameras as ``video`` (AV1 mp4) instead of ``image``
            (PNG inside the parquet files).
        task: The recorded task; a task in :data:`ENV_STATE_NAMES` adds its
            :data:`ENV_STATE_KEY` (``None``: none).
    """
    h, w = image_size
    dtype = "video" if use_videos else "image"
    feats: dict = {}
    for cam in CAMERAS:
        feats[image_key(cam)] = {
            "dtype": dtype,
            "shape": (h, w, 3),
            "names": ["height", "width", "channels"],
        }
    feats[STATE_KEY] = {"dtype": "float32", "shape": (STATE_DIM,), "names": list(STATE_NAMES)}
    feats[ACTION_KEY] = {"dtype": "float32", "shape": (ACTION_DIM,), "names": list(ACTION_NAMES)}
    names = ENV_STATE_NAMES.get(task or "")
    if names:
        feats[ENV_STATE_KEY] = {"dtype": "float32", "shape": (len(names),), "names": list(names)}
    return feats
