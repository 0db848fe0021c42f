"""An original MuJoCo model of the Unitree G1 upper body with Dex3-1 hands.

The model is built in code with :class:`mujoco.MjSpec`. It is not a copy of any
published model: plain capsules and boxes stand in for the meshes, while the
frame offsets, joint axes, joint limits, link masses and torque limits follow
the public G1 29-DoF (rev 1.0) and Dex3-1 figures.

What is simulated:

* a standing robot whose pelvis, legs and waist are fixed (not actuated);
* two 7-DoF arms (shoulder pitch, roll, yaw, elbow, wrist roll, pitch, yaw)
  with position actuators, torque limits and gravity compensation;
* two 7-DoF Dex3-1 hands in Unitree motor order (thumb_0..2, middle_0..1,
  index_0..1); each fingertip carries a sensing pad (see
  :mod:`uaf_mini.sim.sensors`);
* a 2-DoF pan-tilt (pitch, yaw) on the head carrying the active stereo pair
  ``cam_left_active``/``cam_right_active`` (75 mm baseline), a static
  wide-angle stereo pair ``cam_left_high``/``cam_right_high`` fixed to the head,
  and one camera on each wrist; plus an ``overview`` camera for figures.

Collision groups: robot geoms collide with the world (table, boxes, objects)
but not with each other, which keeps the model fast and avoids self-contact
artefacts between the simple shapes.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from uaf_mini import layout

# Collision bits: robot geoms (2) touch world geoms (1); world touches world.
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 0
WORLD_CONTYPE, WORLD_CONAFFINITY = 1, 3
VISUAL_ONLY = dict(contype=0, conaffinity=0)

PELVIS_HEIGHT = 0.793
TORSO_OFFSET = (-0.0039635, 0.0, 0.044)

ROBOT_RGBA = (0.78, 0.80, 0.83, 1.0)
DARK_RGBA = (0.20, 0.21, 0.24, 1.0)
FINGER_RGBA = (0.30, 0.31, 0.34, 1.0)
PAD_RGBA = (0.10, 0.10, 0.10, 1.0)


@dataclass(frozen=True)
class JointSpec:
    """One arm or hand joint: frame offset, axis, range (left side), limits."""

    name: str
    pos: tuple[float, float, float]
    axis: tuple[float, float, float]
    range_left: tuple[float, float]
    range_right: tuple[float, float]
    torque: float
    mass: float
    kp: float
    kv: float


# Arm chain (left side; the right side mirrors y). Offsets in the parent frame.
ARM_CHAIN: tuple[JointSpec, ...] = (
    JointSpec(
        "shoulder_pitch",
        (0.0, 0.0, 0.0),
        (0, 1, 0),
        (-3.0892, 2.6704),
        (-3.0892, 2.6704),
        25.0,
        0.718,
        300.0,
        12.0,
    ),
    JointSpec(
        "shoulder_roll",
        (0.0, 0.038, -0.013831),
        (1, 0, 0),
        (-1.5882, 2.2515),
        (-2.2515, 1.5882),
        25.0,
        0.643,
        300.0,
        12.0,
    ),
    JointSpec(
        "shoulder_yaw",
        (0.0, 0.00624, -0.1032),
        (0, 0, 1),
        (-2.618, 2.618),
        (-2.618, 2.618),
        25.0,
        0.734,
        200.0,
        8.0,
    ),
    JointSpec(
        "elbow",
        (0.015783, 0.0, -0.080518),
        (0, 1, 0),
        (-1.0472, 2.0944),
        (-1.0472, 2.0944),
        25.0,
        0.600,
        200.0,
        8.0,
    ),
    JointSpec(
        "wrist_roll",
        (0.1, 0.00188791, -0.01),
        (1, 0, 0),
        (-1.97222, 1.97222),
        (-1.97222, 1.97222),
        25.0,
        0.0854,
        60.0,
        2.0,
    ),
    JointSpec(
        "wrist_pitch",
        (0.038, 0.0, 0.0),
        (0, 1, 0),
        (-1.61443, 1.61443),
        (-1.61443, 1.61443),
        5.0,
        0.484,
        40.0,
        1.2,
    ),
    JointSpec(
        "wrist_yaw",
        (0.046, 0.0, 0.0),
        (0, 0, 1),
        (-1.61443, 1.61443),
        (-1.61443, 1.61443),
        5.0,
        0.457,
        40.0,
        1.2,
    ),
)
SHOULDER_OFFSET = (0.0039563, 0.10022, 0.24778)
SHOULDER_ROLL_TILT = 0.27931  # the shoulder frame is rolled 16 degrees about x

# Dex3-1 joints (left hand; offsets in the parent frame, wrist_yaw_link first).
HAND_KP, HAND_KV = 4.0, 0.10
HAND_CHAIN: dict[str, JointSpec] = {
    "thumb_0": JointSpec(
        "thumb_0",
        (0.067, 0.003, 0.0),
        (0, 1, 0),
        (-1.0472, 1.0472),
        (-1.0472, 1.0472),
        2.45,
        0.0862,
        4.0,
        0.08,
    ),
    "thumb_1": JointSpec(
        "thumb_1",
        (-0.0025, -0.0193, 0.0),
        (0, 0, 1),
        (-0.724, 1.0472),
        (-1.0472, 0.724),
        1.4,
        0.0589,
        HAND_KP,
        HAND_KV,
    ),
    "thumb_2": JointSpec(
        "thumb_2", (0.0, -0.0458, 0.0), (0, 0, 1), (0.0, 1.745), (-1.745, 0.0), 1.4, 0.0203, HAND_KP, HAND_KV
    ),
    "middle_0": JointSpec(
        "middle_0",
        (0.1192, 0.0046, -0.0285),
        (0, 0, 1),
        (-1.5708, 0.0),
        (0.0, 1.5708),
        1.4,
        0.0589,
        HAND_KP,
        HAND_KV,
    ),
    "middle_1": JointSpec(
        "middle_1", (0.0458, 0.0, 0.0), (0, 0, 1), (-1.745, 0.0), (0.0, 1.745), 1.4, 0.0203, HAND_KP, HAND_KV
    ),
    "index_0": JointSpec(
        "index_0",
        (0.1192, 0.0046, 0.0285),
        (0, 0, 1),
        (-1.5708, 0.0),
        (0.0, 1.5708),
        1.4,
        0.0589,
        HAND_KP,
        HAND_KV,
    ),
    "index_1": JointSpec(
        "index_1", (0.0458, 0.0, 0.0), (0, 0, 1), (-1.745, 0.0), (0.0, 1.745), 1.4, 0.0203, HAND_KP, HAND_KV
    ),
}
PROXIMAL_LEN = 0.0458
DISTAL_LEN = 0.056
FINGER_RADIUS = 0.0095
#: Where the pads meet for the three-point can grasp and for the thumb-index
#: pinch, in the left wrist_yaw frame (x forward, the palm faces -y).
GRASP_POINT = (0.128, -0.072, 0.0)
PINCH_POINT = (0.140, -0.070, 0.0285)
#: The fingertip pad bodies that carry the pressure taxels, per hand.
PAD_FINGERS = ("thumb", "middle", "index")

# Active pan-tilt (Dynamixel-like servos).
CAMERA_RANGE = {"pitch": (-0.35, 1.30), "yaw": (-1.20, 1.20)}
CAMERA_KP, CAMERA_KV = 8.0, 0.4
PAN_TILT_BASE = (0.035, 0.0, 0.50)  # on top of the head, torso frame
ACTIVE_BASELINE = 0.075
ACTIVE_FOVY = 58.0
STATIC_FOVY = 92.0
WRIST_FOVY = 78.0
STATIC_CAM_POS = (0.0576, 0.0, 0.43)  # the head's D435 mount, torso frame
STATIC_CAM_PITCH = 0.83078  # rad, pitched down 47.6 degrees
STATIC_BASELINE = 0.06


def _mirror(v, side: str):
    return (v[0], v[1] if side == "left" else -v[1], v[2])


def _quat_axis_angle(axis, angle: float) -> list[float]:
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.asarray(axis, dtype=float), angle)
    return q.tolist()


def _camera_looking_x() -> list[float]:
    """xyaxes of a camera looking along the body's +x with +z up."""
    return [0, -1, 0, 0, 0, 1]


def _robot_geom(body, **kw):
    kw.setdefault("contype", ROBOT_CONTYPE)
    kw.setdefault("conaffinity", ROBOT_CONAFFINITY)
    kw.setdefault("rgba", ROBOT_RGBA)
    return body.add_geom(**kw)


def _add_joint(
    body, name: str, js: JointSpec, side: str, armature: float, damping: float, frictionloss: float
):
    rng = js.range_left if side == "left" else js.range_right
    body.add_joint(
        name=name,
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=list(js.axis),
        range=list(rng),
        armature=armature,
        damping=damping,
        frictionloss=frictionloss,
        actgravcomp=True,
    )


def _add_position_actuator(spec, joint: str, js_range, kp: float, kv: float, torque: float):
    act = spec.add_actuator(name=joint, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    act.set_to_position(kp=kp, kv=kv)
    act.ctrlrange = list(js_range)
    act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.forcerange = [-torque, torque]
    act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    return act


def _add_finger(
    parent,
    spec,
    side: str,
    finger: str,
    base: JointSpec,
    tip: JointSpec,
    direction: tuple[float, float, float],
):
    """Add a two-link finger whose links extend along ``direction``."""
    d = np.asarray(direction, dtype=float)
    j0 = f"{side}_hand_{base.name}"
    b0 = parent.add_body(name=f"{side}_hand_{finger}_proximal", pos=list(_mirror(base.pos, side)))
    b0.gravcomp = 1.0
    _add_joint(b0, j0, base, side, armature=0.0005, damping=0.02, frictionloss=0.005)
    _robot_geom(
        b0,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[FINGER_RADIUS, 0, 0],
        fromto=[0, 0, 0, *(_mirror(d * PROXIMAL_LEN, side))],
        mass=base.mass,
        rgba=FINGER_RGBA,
        friction=[2.0, 0.05, 0.003],
    )
    j1 = f"{side}_hand_{tip.name}"
    b1 = b0.add_body(name=f"{side}_hand_{finger}_distal", pos=list(_mirror(d * PROXIMAL_LEN, side)))
    b1.gravcomp = 1.0
    _add_joint(b1, j1, tip, side, armature=0.0005, damping=0.02, frictionloss=0.005)
    _robot_geom(
        b1,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[FINGER_RADIUS * 0.9, 0, 0],
        fromto=[0, 0, 0, *(_mirror(d * (DISTAL_LEN - 0.012), side))],
        mass=tip.mass * 0.6,
        rgba=FINGER_RGBA,
        friction=[2.0, 0.05, 0.003],
    )
    # The sensing pad: the fingertip sphere (pressure taxels are synthesised on it).
    _robot_geom(
        b1,
        name=f"{side}_{finger}_pad",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[FINGER_RADIUS, 0, 0],
        pos=list(_mirror(d * (DISTAL_LEN - 0.010), side)),
        mass=tip.mass * 0.4,
        rgba=PAD_RGBA,
        friction=[2.0, 0.05, 0.003],
        condim=4,
    )
    b1.add_site(
        name=f"{side}_{finger}_tip",
        pos=list(_mirror(d * DISTAL_LEN, side)),
        size=[0.004, 0, 0],
        rgba=[1, 0.3, 0.2, 0.0],
    )
    for js, jn in ((base, j0), (tip, j1)):
        rng = js.range_left if side == "left" else js.range_right
        _add_position_actuator(spec, jn, rng, js.kp, js.kv, js.torque)


def _add_hand(wrist_yaw_body, spec, side: str):
    """Add the Dex3-1 palm, thumb and two fingers to the wrist_yaw link."""
    s = 1.0 if side == "left" else -1.0
    _robot_geom(
        wrist_yaw_body,
        name=f"{side}_palm",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.047, 0.022, 0.042],
        pos=[0.065, 0.002 * s, 0.0],
        mass=0.30,
        rgba=DARK_RGBA,
        friction=[1.0, 0.02, 0.002],
    )
    # Sites where the pads meet: the IK targets of the two grasps.
    for name, (x, y, z) in (("grasp", GRASP_POINT), ("pinch", PINCH_POINT)):
        wrist_yaw_body.add_site(
            name=f"{side}_{name}", pos=[x, y * s, z], size=[0.006, 0, 0], rgba=[0.1, 0.8, 0.1, 0.0]
        )
    wrist_yaw_body.add_site(
        name=f"{side}_palm_site", pos=[0.08, -0.024 * s, 0.0], size=[0.005, 0, 0], rgba=[0.1, 0.1, 0.8, 0.0]
    )
    # Thumb: thumb_0 rotates the thumb about its own long axis, thumb_1/2 flex it.
    t0 = HAND_CHAIN["thumb_0"]
    b = wrist_yaw_body.add_body(name=f"{side}_hand_thumb_base", pos=list(_mirror(t0.pos, side)))
    b.gravcomp = 1.0
    _add_joint(b, f"{side}_hand_thumb_0", t0, side, armature=0.0005, damping=0.03, frictionloss=0.005)
    _robot_geom(
        b,
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.011, 0.008, 0],
        quat=_quat_axis_angle([1, 0, 0], np.pi / 2),
        pos=[0, -0.008 * s, 0],
        mass=t0.mass,
        rgba=FINGER_RGBA,
    )
    rng = t0.range_left if side == "left" else t0.range_right
    _add_position_actuator(spec, f"{side}_hand_thumb_0", rng, t0.kp, t0.kv, t0.torque)
    _add_finger(b, spec, side, "thumb", HAND_CHAIN["thumb_1"], HAND_CHAIN["thumb_2"], (0.0, -1.0, 0.0))
    # Middle and index fingers extend forward (+x) and flex toward the palm side.
    _add_finger(
        wrist_yaw_body, spec, side, "middle", HAND_CHAIN["middle_0"], HAND_CHAIN["middle_1"], (1.0, 0.0, 0.0)
    )
    _add_finger(
        wrist_yaw_body, spec, side, "index", HAND_CHAIN["index_0"], HAND_CHAIN["index_1"], (1.0, 0.0, 0.0)
    )


def _add_arm(torso, spec, side: str):
    s = 1.0 if side == "left" else -1.0
    parent = torso.add_body(
        name=f"{side}_shoulder_mount",
        pos=list(_mirror(SHOULDER_OFFSET, side)),
        quat=_quat_axis_angle([1, 0, 0], s * SHOULDER_ROLL_TILT),
    )
    geoms = {
        "shoulder_pitch": dict(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.045, 0, 0], pos=[0, 0.02 * s, 0]),
        "shoulder_roll": dict(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.038, 0, 0], fromto=[0, 0, 0, 0, 0.006 * s, -0.09]
        ),
        "shoulder_yaw": dict(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.035, 0, 0], fromto=[0, 0, 0, 0.012, 0, -0.07]
        ),
        "elbow": dict(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.032, 0, 0], fromto=[0, 0, 0, 0.09, 0, -0.008]
        ),
        "wrist_roll": dict(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.03, 0, 0], fromto=[0, 0, 0, 0.03, 0, 0]
        ),
        "wrist_pitch": dict(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.028, 0, 0], fromto=[0, 0, 0, 0.04, 0, 0]
        ),
        "wrist_yaw": dict(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.026, 0.012, 0], quat=_quat_axis_angle([0, 0, 1], 0.0)
        ),
    }
    for k, js in enumerate(ARM_CHAIN):
        pos = list(_mirror(js.pos, side))
        quat = [1, 0, 0, 0]
        if js.name == "shoulder_roll":
            quat = _quat_axis_angle([1, 0, 0], -s * SHOULDER_ROLL_TILT)
        body = parent.add_body(name=f"{side}_{js.name}_link", pos=pos, quat=quat)
        body.gravcomp = 1.0
        joint = f"{side}_{js.name}"
        _add_joint(body, joint, js, side, armature=0.01, damping=0.5, frictionloss=0.05)
        g = dict(geoms[js.name])
        if js.name == "wrist_yaw":
            g["mass"] = js.mass - 0.30
        else:
            g["mass"] = js.mass
        if "fromto" in g:
            g["fromto"] = [*(_mirror(g["fromto"][:3], side)), *(_mirror(g["fromto"][3:], side))]
        if "pos" in g:
            g["pos"] = list(_mirror(g["pos"], side))
        _robot_geom(body, **g)
        rng = js.range_left if side == "left" else js.range_right
        _add_position_actuator(spec, joint, rng, js.kp, js.kv, js.torque)
        parent = body
    wrist = parent
    # Wrist camera under the wrist on the palm side, beside the thumb's plane,
    # aimed at the grasp point with image-up toward the back of the hand (up
    # in the world when the palm faces the table).
    cam_pos = np.array([0.0, -0.035 * s, 0.035])
    target = np.array([GRASP_POINT[0], GRASP_POINT[1] * s, GRASP_POINT[2]])
    view = target - cam_pos
    view /= np.linalg.norm(view)
    up = np.array([0.0, s, 0.0])
    up = up - view * np.dot(up, view)
    up /= np.linalg.norm(up)
    right = np.cross(view, up)
    wrist.add_camera(name=f"cam_{side}_wrist", pos=cam_pos.tolist(), xyaxes=[*right, *up], fovy=WRIST_FOVY)
    _robot_geom(
        wrist,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.01, 0.008, 0.012],
        pos=(cam_pos - 0.012 * view).tolist(),
        mass=0.01,
        rgba=DARK_RGBA,
        **VISUAL_ONLY,
    )
    _add_hand(wrist, spec, side)


def _add_head(torso, spec):
    # Head shell (fixed to the torso on the real robot).
    _robot_geom(
        torso,
        name="head",
        type=mujoco.mjtGeom.mjGEOM_ELLIPSOID,
        size=[0.07, 0.078, 0.095],
        pos=[0.004, 0, 0.38],
        mass=1.036,
        rgba=ROBOT_RGBA,
    )
    # Static wide-angle stereo pair at the head's camera mount.
    mount = torso.add_body(
        name="static_cam_mount", pos=list(STATIC_CAM_POS), quat=_quat_axis_angle([0, 1, 0], STATIC_CAM_PITCH)
    )
    for side, y in (("left", STATIC_BASELINE / 2), ("right", -STATIC_BASELINE / 2)):
        mount.add_camera(
            name=f"cam_{side}_high", pos=[0.03, y, 0], xyaxes=_camera_looking_x(), fovy=STATIC_FOVY
        )
    _robot_geom(
        mount,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.012, 0.045, 0.012],
        pos=[0.015, 0, 0],
        rgba=DARK_RGBA,
        mass=0.05,
        **VISUAL_ONLY,
    )
    # Active pan-tilt: yaw then pitch, the stereo pair on the pitch link.
    yaw = torso.add_body(name="camera_yaw_link", pos=list(PAN_TILT_BASE))
    yaw.gravcomp = 1.0
    yaw.add_joint(
        name="camera_yaw",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 0, 1],
        range=list(CAMERA_RANGE["yaw"]),
        armature=0.002,
        damping=0.05,
        actgravcomp=True,
    )
    _robot_geom(
        yaw,
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.02, 0.015, 0],
        pos=[0, 0, 0.015],
        mass=0.08,
        rgba=DARK_RGBA,
        **VISUAL_ONLY,
    )
    pitch = yaw.add_body(name="camera_pitch_link", pos=[0, 0, 0.045])
    pitch.gravcomp = 1.0
    pitch.add_joint(
        name="camera_pitch",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 1, 0],
        range=list(CAMERA_RANGE["pitch"]),
        armature=0.002,
        damping=0.05,
        actgravcomp=True,
    )
    _robot_geom(
        pitch,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.014, 0.055, 0.013],
        pos=[0.0, 0, 0],
        mass=0.1,
        rgba=DARK_RGBA,
        **VISUAL_ONLY,
    )
    for side, y in (("left", ACTIVE_BASELINE / 2), ("right", -ACTIVE_BASELINE / 2)):
        pitch.add_camera(
            name=f"cam_{side}_active", pos=[0.016, y, 0], xyaxes=_camera_looking_x(), fovy=ACTIVE_FOVY
        )
    for j in layout.CAMERA_JOINTS:
        _add_position_actuator(spec, f"camera_{j}", CAMERA_RANGE[j], CAMERA_KP, CAMERA_KV, 2.5)


def add_g1(spec: mujoco.MjSpec) -> None:
    """Add the G1 upper body, hands and cameras to ``spec``'s world body."""
    wb = spec.worldbody
    pelvis = wb.add_body(name="pelvis", pos=[0, 0, PELVIS_HEIGHT])
    _robot_geom(
        pelvis,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.07, 0.11, 0.06],
        pos=[0, 0, -0.02],
        mass=3.813,
        rgba=DARK_RGBA,
    )
    for s in (1, -1):  # legs: fixed, visual and collision with nothing
        _robot_geom(
            pelvis,
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[0.045, 0, 0],
            fromto=[0, 0.075 * s, -0.06, 0.01, 0.08 * s, -0.42],
            mass=4.0,
            **VISUAL_ONLY,
        )
        _robot_geom(
            pelvis,
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[0.04, 0, 0],
            fromto=[0.01, 0.08 * s, -0.42, -0.01, 0.08 * s, -0.74],
            mass=3.0,
            **VISUAL_ONLY,
        )
        _robot_geom(
            pelvis,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.09, 0.04, 0.02],
            pos=[0.04, 0.08 * s, -0.77],
            mass=0.2,
            rgba=DARK_RGBA,
            **VISUAL_ONLY,
        )
    torso = pelvis.add_body(name="torso_link", pos=list(TORSO_OFFSET))
    _robot_geom(
        torso,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.065, 0.105, 0.13],
        pos=[0, 0, 0.17],
        mass=6.78,
        rgba=ROBOT_RGBA,
    )
    _robot_geom(
        torso,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[0.03, 0, 0],
        fromto=[0, 0, 0.29, 0, 0, 0.33],
        mass=0.1,
        rgba=DARK_RGBA,
    )
    _add_head(torso, spec)
    for side in layout.SIDES:
        _add_arm(torso, spec, side)


def actuator_order(model: mujoco.MjModel) -> np.ndarray:
    """Return actuator ids in the 30-D action order of :mod:`uaf_mini.layout`."""
    return np.array([model.actuator(j).id for j in layout.ACTUATED_JOINTS], dtype=int)


def joint_qpos_addr(model: mujoco.MjModel, joints) -> np.ndarray:
    """qpos addresses of hinge joints, in the given order."""
    return np.array([model.jnt_qposadr[model.joint(j).id] for j in joints], dtype=int)


def joint_dof_addr(model: mujoco.MjModel, joints) -> np.ndarray:
    """dof addresses of hinge joints, in the given order."""
    return np.array([model.jnt_dofadr[model.joint(j).id] for j in joints], dtype=int)
