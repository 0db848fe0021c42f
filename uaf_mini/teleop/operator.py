"""The emulated VR operator.

In the paper a person wearing a VR headset teleoperated the G1: the headset's
pose drove the active pan-tilt camera, the operator's hands were retargeted to
the Dex3-1, and the 0.5-1.0 s motion-to-photon latency produced pauses in the
demonstrations. The operator emulated here is meant to leave the same traces
in the data, not to be an optimal planner:

* a task plan per object (approach, pre-grasp, grasp, lift, transport, release,
  retreat) and a return to the home pose, each segment timed by a
  minimum-jerk profile;
* arm inverse kinematics (damped least squares, :mod:`uaf_mini.teleop.ik`) and
  hand shapes (:mod:`uaf_mini.teleop.hand`);
* human-like variability: a per-episode speed and approach offset, per-segment
  timing jitter, a small tremor, and occasional hesitation pauses;
* gaze: the active camera follows the operator's head, which turns to the
  current object of interest (the object to grasp, then the target box) in
  quick shifts after a reaction time, holds nearly still in between, and
  moves on to the next point shortly before the hand does
  (:mod:`uaf_mini.teleop.gaze`); for the cube, a short visual search comes
  first;
* in ``sort_cans`` each can goes to the red or the green box by colour, so
  every hand has two transport modes with distinct paths: to the box on its
  own side in one diagonal sweep, or across the body along an arc that backs
  out of the can row and crests over the boxes' shared wall. The dataset is
  bimodal, and the pointwise mean of the two modes runs into that wall
  (:mod:`uaf_mini.analysis.modes` measures it);
* care with the cans, as a person takes it: a carried can clears the cans
  already in the boxes by :data:`CAN_CARRY_CLEARANCE`, it is set down
  :data:`CAN_RELEASE_HEIGHT` above the box floor instead of dropped, the
  hand opens just past the can and leaves the box that narrow, and, reaching
  for a can of the row, it turns so that the thumb stays off the cans already
  standing in the boxes behind it (:meth:`EmulatedOperator._clear_yaw`),
  looking again as each reach begins to see where the placed cans actually
  stand (:meth:`EmulatedOperator._look_again`), and it lifts a grasped can
  :data:`CAN_LIFT_CLEAR` straight up before backing out of the row.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from uaf_mini import layout
from uaf_mini.sim import robot, scene
from uaf_mini.sim.kinematics import ArmIK, HandShaper, open_pose, palm_down_rotation
from uaf_mini.sim.tasks import HOME_SITE
from uaf_mini.teleop.gaze import GazeStyle, HeadGaze

if TYPE_CHECKING:  # the operator acts in an environment but does not import it
    from uaf_mini.env import G1TaskEnv


#: Clearance (m) of a carried can's bottom above the tops of the placed cans: the
#: default of :attr:`OperatorStyle.carry_clearance`.
CAN_CARRY_CLEARANCE = 0.04


@dataclass(frozen=True)
class OperatorStyle:
    """How the emulated operator moves.

    Attributes:
        speed: Range of the per-episode speed factor (1 = nominal timing).
        segment_jitter: Relative standard deviation of each segment's duration.
        approach_offset: Standard deviation (m) of the per-episode and
            per-object approach offsets.
        tremor: Amplitude (m) of the hand tremor.
        pause_prob: Probability of a hesitation pause before a segment.
        pause_range: Duration range (s) of a pause.
        gaze: How the head steers the active camera
            (:class:`~uaf_mini.teleop.gaze.GazeStyle`).
        carry_clearance: Clearance (m) of a carried can's bottom above the
            tops of the cans standing in the boxes (``sort_cans``; default
            :data:`CAN_CARRY_CLEARANCE`). A larger one carries every can higher
            over the rims and the placed cans: the paper's fourth guideline,
            demonstrations with clearance (``uaf record --carry-clearance``).
    """

    speed: tuple[float, float] = (0.85, 1.2)
    segment_jitter: float = 0.10
    approach_offset: float = 0.003
    tremor: float = 0.0015
    pause_prob: float = 0.12
    pause_range: tuple[float, float] = (0.4, 1.0)
    gaze: GazeStyle = field(default_factory=GazeStyle)
    carry_clearance: float = CAN_CARRY_CLEARANCE


#: The operator grasps a can this far (m) above its centre ...
CAN_GRASP_ABOVE_CENTRE = 0.02
#: ... so its bottom hangs this far below the grasp point (it sags 2 mm in the grip).
CAN_BELOW_GRASP = scene.CAN_HALF_HEIGHT + CAN_GRASP_ABOVE_CENTRE + 0.002
#: Height of a can's bottom above the box floor when it is let go (m): low
#: enough that the can lands upright (let go from 3.5 cm or more, cans tip over).
CAN_RELEASE_HEIGHT = 0.01
#: Pad opening (m) the hand closes to around a can (6.6 cm across): the
#: squeeze sets the grip force.
CAN_GRIP_WIDTH = 0.046
#: Pad opening (m) at which the hand lets a can go: a few millimetres wider than the can.
CAN_RELEASE_WIDTH = 0.072
#: A grasped can first goes this far (m) straight up, clear of the cans beside
#: it in the row, before the hand backs out of the row toward the carry height.
CAN_LIFT_CLEAR = 0.08
#: Across the body, the arc first backs out of the can row to this x (m) ...
CROSS_BACK_X = 0.31
#: ... and crests this much (m) above the carry height over the boxes' shared wall.
CROSS_CREST = 0.04
#: A careful operator lines the open hand up on a can before closing it: seen
#: from above, the grasp point stays within this distance (m) of the can's
#: axis, whatever the approach offsets of the episode and the can. From about
#: 1.1 cm off, the closing pads push the can outward, and it slips some 4 cm
#: down in the grip as it is lifted and scrapes the rim of the box behind the row.
CAN_CENTRING = 0.006
#: Pause over the slot before opening the hand (s).
CAN_SETTLE = 0.3
#: Where the Dex3 hand reaches around the axis of a can it holds, seen from
#: above: (heading of the reach relative to the fingers' heading (rad), radius
#: (m)) of the index and middle tips and of the thumb. Measured on the open
#: hand as it comes down around a can (its widest), from the bounding boxes of
#: the finger geoms (``scripts/can_contacts.py`` names the links that touch).
HAND_REACH = ((0.62, 0.072), (-0.62, 0.072), (np.pi, 0.105))
#: Radius (m) of a finger link around those points.
FINGER_RADIUS = 0.01
#: Clearance (m) the operator keeps between the fingers and a neighbouring can.
FINGER_CLEARANCE = 0.012
#: How far (rad) the operator turns the hand from its natural heading to keep
#: the fingers off a neighbouring can.
MAX_DODGE = 0.8
#: A box's far slot is left for later while a can still to be picked stands
#: within this lateral distance (m) of it: the thumb passes there as the hand
#: closes around that can.
BLOCK_DY = 0.04
#: How far (rad) the operator turns the hand, setting a can down on its own
#: side (across the body, up to MAX_DODGE), so that no finger points at a can
#: already in the box ...
PLACE_DODGE = 0.4
#: ... with the fingertips of the closed hand where they reach (see HAND_REACH) ...
PLACE_REACH = ((0.62, 0.065), (-0.62, 0.065))
#: ... and, across the body, its thumb as well (heading, radius as in HAND_REACH;
#: measured on the closed hand as it lowers a can, from the corners of the thumb
#: geoms' bounding boxes). On its own side the hand sets a can down facing
#: forward and the thumb passes between the cans of the near row; turned toward
#: the far box, the thumb swings toward one of them.
PLACE_REACH_ACROSS = PLACE_REACH + ((np.pi, 0.095),)
#: ... and only where the arm can hold that pose to within this many metres.
REACH_TOL = 0.004
GRASP_LIFT = 0.002  # pinch 2 mm above the cube's centre
SQUEEZE = 0.06  # close the pads this far past the cube's faces


def min_jerk(a: float) -> float:
    """Minimum-jerk profile s(a) on [0, 1]."""
    a = min(max(a, 0.0), 1.0)
    return a * a * a * (10.0 - 15.0 * a + 6.0 * a * a)


def _mat_to_quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, dtype=float).ravel())
    return q


def _slerp_rot(R0: np.ndarray, R1: np.ndarray, a: float) -> np.ndarray:
    """Rotation a fraction ``a`` of the way from ``R0`` to ``R1``."""
    q0, q1 = _mat_to_quat(R0), _mat_to_quat(R1)
    if np.dot(q0, q1) < 0:
        q1 = -q1
    dot = float(np.clip(np.dot(q0, q1), -1.0, 1.0))
    theta = np.arccos(dot)
    if theta < 1e-6:
        q = q1
    else:
        q = (np.sin((1 - a) * theta) * q0 + np.sin(a * theta) * q1) / np.sin(theta)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q / np.linalg.norm(q))
    return R.reshape(3, 3)


@dataclass
class Segment:
    """One straight-line, minimum-jerk piece of the plan."""

    name: str
    duration: float
    target: np.ndarray | None  # grasp-site target at the end (None: hold)
    hand: np.ndarray  # hand joint targets at the end
    gaze: np.ndarray  # world point the operator looks at
    side: str
    rot: np.ndarray | None = None
    object_index: int | None = None
    t: float = 0.0
    start: np.ndarray | None = None
    hand_start: np.ndarray | None = None
    rot_start: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    #: Called with the segment as it begins (the operator looks again before moving on).
    on_start: Callable[[Segment], None] | None = None


class EmulatedOperator:
    """Produces the 30-D action of a teleoperated demonstration, tick by tick.

    Args:
        env: The task environment (its ground-truth scene is the operator's
            view of the world).
        seed: Seed of the operator's variability.
        style: Movement parameters.
    """

    def __init__(self, env: G1TaskEnv, seed: int | None = None, style: OperatorStyle | None = None):
        self.env = env
        self.style = style or OperatorStyle()
        self.rng = np.random.default_rng(seed)
        # the head's own stream, so that its movements leave the hands' untouched
        self.gaze_rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
        m = env.model
        self.site = "grasp" if env.task_name == "sort_cans" else "pinch"
        self.ik = {s: ArmIK(m, s, site=f"{s}_{self.site}") for s in layout.SIDES}
        self.shaper = HandShaper(m)
        self.dt = 1.0 / env.fps
        self.segments: list[Segment] = []
        self.done = False
        self.phase = "idle"
        self.object_index: int | None = None

    # -------------------------------------------------------------- planning
    def reset(self) -> None:
        """Plan the demonstration for the environment's current trial."""
        st, rng, env = self.style, self.rng, self.env
        self.speed = float(rng.uniform(*st.speed))
        self.offset = rng.normal(0.0, st.approach_offset, 3) * np.array([1, 1, 0.3])
        self.command = env.home_action.astype(float).copy()
        self.head = HeadGaze(self.command[layout.action_slice("camera")], self.dt, self.gaze_rng, st.gaze)
        self.tremor = np.zeros(3)
        self.segments = []
        self.done = False
        self.scene = env.privileged_state()  # the operator's only view of the world
        self.site_pos = {s: self.ik[s].site_pose(self._qpos_from_command())[0] for s in layout.SIDES}
        self.site_rot = {s: palm_down_rotation(s) for s in layout.SIDES}
        if env.task_name == "sort_cans":
            self._plan_cans()
        else:
            self._plan_cube()
        self._current: Segment | None = None

    def _dur(self, nominal: float) -> float:
        return max(nominal * self.speed * (1.0 + self.rng.normal(0.0, self.style.segment_jitter)), 0.25)

    def _add(self, seg: Segment) -> None:
        if self.rng.random() < self.style.pause_prob:
            lo, hi = self.style.pause_range
            self.segments.append(
                Segment(
                    "pause",
                    float(self.rng.uniform(lo, hi)),
                    None,
                    None,
                    seg.gaze,
                    seg.side,
                    extra={"pause": True},
                )
            )
        self.segments.append(seg)

    def _plan_cans(self) -> None:
        used_slots = {b: set() for b in ("box_red", "box_green")}
        objects = self.scene.objects
        # A careful operator carries a can high enough to clear every can
        # already standing in a box, and lets go just above the box floor.
        placed_top = scene.TABLE_TOP + scene.BOX_FLOOR + 2 * scene.CAN_HALF_HEIGHT
        carry_z = placed_top + self.style.carry_clearance + CAN_BELOW_GRASP
        placed: list[np.ndarray] = []  # where the cans set down so far stand (x, y)
        for i, p in enumerate(objects):
            side = p.side
            s = 1.0 if side == "left" else -1.0
            can = p.position.copy()
            # A careful person turns the hand so that the thumb and fingers,
            # closing around the can, stay off the cans beside it: those still
            # in the row and those already standing in a box.
            standing = placed + [q.position[:2] for q in objects[i + 1 :]]
            rot = palm_down_rotation(side, yaw=self._clear_yaw(can[:2], 0.0, standing))
            off = self.offset + self.rng.normal(0.0, self.style.approach_offset, 3) * np.array([1, 1, 0.3])
            off[:2] *= min(1.0, CAN_CENTRING / max(float(np.linalg.norm(off[:2])), 1e-9))
            grasp = can + np.array([0.0, 0.0, CAN_GRASP_ABOVE_CENTRE]) + off
            pre = grasp + np.array([-0.01, 0.0, 0.09])
            wide = self.shaper.shape(side, "can", 0.094)
            closed = self.shaper.shape(side, "can", CAN_GRIP_WIDTH)
            centre = np.array(scene.SORT_BOXES[p.colour][0])
            row = [q.position[:2] for q in objects[i + 1 :]]  # the cans still standing in the row
            slot = self._pick_slot(p.box, centre, side, used_slots[p.box], row)
            drop_xy = centre + np.array(slot)
            drop = np.array(
                [
                    drop_xy[0],
                    drop_xy[1],
                    scene.TABLE_TOP + scene.BOX_FLOOR + CAN_RELEASE_HEIGHT + CAN_BELOW_GRASP,
                ]
            )
            above = np.array([drop[0], drop[1], carry_z])
            box_gaze = np.array([centre[0], centre[1], scene.TABLE_TOP + 0.03])
            # Reaching across the body, a person turns the hand toward the target.
            shoulder_y = s * robot.SHOULDER_OFFSET[1]
            yaw = float(np.clip(np.arctan2(drop[1] - shoulder_y, drop[0]) * 0.8, -0.7, 0.7))
            own_side = (drop[1] > 0) == (side == "left")
            if PLACE_DODGE > 0:
                # Beside a can already in the box, a person turns the hand so
                # that no finger points at it.
                box_cans = [c for c in placed if np.linalg.norm(c - drop[:2]) < 0.15]
                yaw = self._clear_yaw(
                    drop[:2],
                    yaw,
                    box_cans,
                    PLACE_DODGE if own_side else MAX_DODGE,
                    PLACE_REACH if own_side else PLACE_REACH_ACROSS,
                    reachable=lambda y, side=side, drop=drop: self._reachable(
                        side, drop, palm_down_rotation(side, yaw=y)
                    ),
                )
            rot_box = palm_down_rotation(side, yaw=yaw)
            placed.append(drop[:2].copy())
            can_gaze = can - np.array([0, 0, 0.02])
            lift = np.array([grasp[0] - 0.03, grasp[1], carry_z])
            clear = grasp + np.array([0.0, 0.0, min(CAN_LIFT_CLEAR, carry_z - grasp[2])])
            # As each reach begins, the operator looks again and turns the hand
            # from where the cans stand now (a can set down stands a centimetre
            # or two from its slot).
            self._add(
                Segment(
                    "approach", self._dur(1.4), pre, wide, can_gaze, side, rot, i, on_start=self._look_again
                )
            )
            self._add(Segment("descend", self._dur(0.8), grasp, wide, can_gaze, side, rot, i))
            self._add(Segment("grasp", self._dur(0.6), grasp, closed, can_gaze, side, rot, i))
            # straight up out of the row first, then back toward the carry height
            self._add(Segment("lift", self._dur(0.3), clear, closed, can_gaze, side, rot, i))
            self._add(Segment("lift", self._dur(0.5), lift, closed, can_gaze, side, rot, i))
            # The two boxes give each hand two transport modes with distinct
            # paths (see the module docstring): to the box on the hand's own
            # side in one diagonal sweep, or across the body along an arc
            # that first backs out of the row and crests over the boxes'
            # shared wall.
            if own_side:
                self._add(Segment("transport", self._dur(1.3), above, closed, box_gaze, side, rot_box, i))
            else:
                back = np.array([CROSS_BACK_X, grasp[1], carry_z])
                crest = np.array(
                    [0.5 * (CROSS_BACK_X + drop[0]), 0.5 * (grasp[1] + drop[1]), carry_z + CROSS_CREST]
                )
                self._add(Segment("transport", self._dur(0.6), back, closed, box_gaze, side, rot, i))
                self._add(Segment("transport", self._dur(0.6), crest, closed, box_gaze, side, rot_box, i))
                self._add(Segment("transport", self._dur(0.6), above, closed, box_gaze, side, rot_box, i))
            self._add(Segment("lower", self._dur(0.8), drop, closed, box_gaze, side, rot_box, i))
            if CAN_SETTLE > 0:  # hold still over the slot before letting go
                self.segments.append(Segment("settle", CAN_SETTLE, drop, closed, box_gaze, side, rot_box, i))
            # Open just enough to let go, and keep that opening straight up
            # out of the box: the pads stay clear of the cans beside the slot.
            loose = self.shaper.shape(side, "can", CAN_RELEASE_WIDTH)
            self._add(Segment("release", self._dur(0.6), drop, loose, box_gaze, side, rot_box, i))
            self._add(Segment("retreat", self._dur(0.7), above, loose, box_gaze, side, rot_box, i))
            nxt = objects[i + 1] if i + 1 < len(objects) else None
            if nxt is None or nxt.side != side:
                self._add(
                    Segment(
                        "home",
                        self._dur(1.1),
                        HOME_SITE[side],
                        open_pose(side),
                        self._next_gaze(i),
                        side,
                        rot,
                        None,
                    )
                )
        # End: everything home, gaze back to the table centre.
        self._add(
            Segment(
                "return_home",
                self._dur(0.8),
                None,
                None,
                np.array([0.40, 0.0, scene.TABLE_TOP]),
                "left",
                None,
                None,
            )
        )

    def _next_gaze(self, i: int) -> np.ndarray:
        prog = self.scene.objects
        if i + 1 < len(prog):
            return prog[i + 1].start - np.array([0, 0, 0.02])
        return np.array([0.40, 0.0, scene.TABLE_TOP])

    def _reachable(self, side: str, pos, rot) -> bool:
        """Whether the arm of ``side`` can hold the grasp site at ``pos`` with ``rot``."""
        q0 = self.env.privileged_state().qpos
        res = self.ik[side].solve(q0, pos, rot, q_rest=self._rest(side), iterations=80)
        return res.pos_error < REACH_TOL and res.rot_error < 0.05

    def _look_again(self, seg: Segment) -> None:
        """Re-plan the hand's heading for the reach that ``seg`` begins, from where the cans stand now.

        The plan turned the hand from the slots the placed cans were meant
        for; a can set down stands a centimetre or two from its slot, and a
        heading planned from the slot can put the thumb on it. Like a person
        who glances over the boxes before reaching into the row, the operator
        reads where every other can stands (:meth:`G1TaskEnv.privileged_state`)
        and turns the hand for this reach, its descent, the grasp and the
        lift (:meth:`_clear_yaw`).
        """
        i = seg.object_index
        objects = self.env.privileged_state().objects
        others = [q.position[:2] for j, q in enumerate(objects) if j != i]
        rot = palm_down_rotation(seg.side, yaw=self._clear_yaw(objects[i].position[:2], 0.0, others))
        seg.rot = rot
        for nxt in self.segments:
            if nxt.extra.get("pause"):
                continue
            if nxt.object_index != i or nxt.name not in ("descend", "grasp", "lift"):
                break
            nxt.rot = rot

    @staticmethod
    def _clear_yaw(at, nominal: float, cans, limit: float = None, reach=None, reachable=None) -> float:
        """The hand heading nearest ``nominal`` that keeps the fingers off ``cans``.

        Args:
            at: Axis (x, y) of the can in the hand.
            nominal: The heading (rad) the hand would take with nothing near.
            cans: Axes (x, y) of the neighbouring cans.

        Returns:
            A heading within :data:`MAX_DODGE` of ``nominal`` at which every
            reach of :data:`HAND_REACH` clears every neighbour by
            :data:`FINGER_CLEARANCE`; where none does, the one that clears them
            most.
        """
        at = np.asarray(at, float)
        near = [np.asarray(c, float) - at for c in cans]
        near = [c for c in near if np.linalg.norm(c) < 0.2]
        if not near:
            return nominal
        limit = MAX_DODGE if limit is None else limit
        yaws = nominal + np.linspace(-limit, limit, 65)
        clear = np.full(len(yaws), np.inf)
        for heading, radius in HAND_REACH if reach is None else reach:
            tips = radius * np.stack([np.cos(yaws + heading), np.sin(yaws + heading)], axis=1)
            for c in near:
                gap = np.linalg.norm(tips - c, axis=1) - scene.CAN_RADIUS - FINGER_RADIUS
                clear = np.minimum(clear, gap)
        ok = np.flatnonzero(clear >= FINGER_CLEARANCE)
        if reachable is not None:  # only as far as the arm can turn the hand there
            ok = ok[np.argsort(np.abs(yaws[ok] - nominal))]
            for j in ok:
                if reachable(float(yaws[j])):
                    return float(yaws[j])
            return nominal
        if ok.size:
            return float(yaws[ok[np.argmin(np.abs(yaws[ok] - nominal))]])
        return float(yaws[np.argmax(clear)])

    @staticmethod
    def _pick_slot(box: str, centre, side: str, used: set, row=()) -> tuple[float, float]:
        s = 1.0 if side == "left" else -1.0

        # The far slot first, then the near row on the hand's own side first
        # (less reach across the body). Filled the other way round, the hand
        # that places the far can last comes down between the two near cans,
        # and more cans end up leaning on a wall.
        def key(slot):
            y = centre[1] + slot[1]
            # a slot right in front of a can still to be picked would stand
            # where the thumb passes as the hand closes around that can
            blocked = any(abs(c[1] - y) < BLOCK_DY for c in row) and slot[0] > 0
            return (blocked, -slot[0], -s * y)

        for slot in sorted(scene.BOX_SLOTS, key=key):
            if slot not in used:
                used.add(slot)
                return slot
        raise ValueError(f"{box} has no free slot left ({len(scene.BOX_SLOTS)} slots)")

    def _plan_cube(self) -> None:
        for spec in self._cube_specs():
            self._add_spec(spec)

    def _add_spec(self, spec: tuple) -> None:
        """Add one segment of a plan's ``(name, nominal duration, target, hand, gaze, rot, object)``."""
        name, nominal, target, hand, gaze, rot, obj = spec
        self._add(Segment(name, self._dur(nominal), target, hand, gaze, self.scene.objects[0].side, rot, obj))

    def _cube_specs(self, yaw: float | None = None) -> list[tuple]:
        """The cube's plan from the scene's cube, one ``(name, nominal duration, target, hand, gaze,
        rot, object)`` per segment; ``yaw``: the cube's yaw now (default: its start yaw)."""
        p = self.scene.objects[0]
        side = p.side
        cube = p.position.copy()
        yaw = float(self.scene.cube_yaw or 0.0) if yaw is None else float(yaw)
        yaw = (yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4  # the nearest pair of faces
        # Like a person, turn the hand only part of the way: the pads rotate
        # the cube the rest of the way as they close.
        rot = palm_down_rotation(side, yaw=float(np.clip(yaw, -0.3, 0.3)))
        off = self.offset
        grasp = cube + np.array([0.0, 0.0, GRASP_LIFT]) + off
        pre = grasp + np.array([-0.01, 0.0, 0.07])
        wide = self.shaper.shape(side, "cube", 2 * scene.CUBE_HALF + 0.025)
        closed = self.shaper.shape(side, "cube", 2 * scene.CUBE_HALF - SQUEEZE)
        centre = np.array(scene.CUBE_BOX[0]) + self.rng.normal(0.0, 0.008, 2)
        drop = np.array([centre[0], centre[1], scene.TABLE_TOP + scene.CUBE_BOX_HEIGHT + 0.035])
        carry_z = scene.TABLE_TOP + 0.13
        box_gaze = np.array([centre[0], centre[1], scene.TABLE_TOP + 0.02])
        # Visual search: look toward the other side of the table first, then
        # sweep to the cube.
        far = np.array([0.38, -np.sign(cube[1]) * 0.15 + self.rng.normal(0, 0.04), scene.TABLE_TOP])
        table = np.array([0.40, 0.0, scene.TABLE_TOP])
        lift = np.array([grasp[0] - 0.02, grasp[1], carry_z])
        return [
            ("search", 0.8, None, None, far, None, 0),
            ("search", 0.7, None, None, cube.copy(), None, 0),
            ("approach", 1.5, pre, wide, cube, rot, 0),
            ("descend", 0.8, grasp, wide, cube, rot, 0),
            ("grasp", 0.6, grasp, closed, cube, rot, 0),
            ("lift", 0.6, lift, closed, box_gaze, rot, 0),
            ("transport", 1.5, np.array([drop[0], drop[1], carry_z]), closed, box_gaze, rot, 0),
            ("lower", 0.4, drop, closed, box_gaze, rot, 0),
            ("release", 0.5, drop, open_pose(side), box_gaze, rot, 0),
            ("retreat", 0.4, drop + np.array([0, 0, 0.06]), open_pose(side), box_gaze, rot, 0),
            ("home", 1.1, HOME_SITE[side], open_pose(side), table, palm_down_rotation(side), None),
            ("return_home", 0.5, None, None, table, None, None),
        ]

    # ------------------------------------------------------------- execution
    def _qpos_from_command(self) -> np.ndarray:
        q = self.env.privileged_state().qpos
        for part in ("left_arm", "right_arm"):
            q[self.env.qadr[part]] = self.command[layout.action_slice(part)]
        return q

    def _gaze_angles(self, point: np.ndarray) -> np.ndarray:
        base = self.env.privileged_state().neck_base
        v = np.asarray(point) - base
        yaw = np.arctan2(v[1], v[0])
        pitch = np.arctan2(-v[2], np.hypot(v[0], v[1]))
        lo, hi = (
            self.env.ctrl_lo[layout.action_slice("camera")],
            self.env.ctrl_hi[layout.action_slice("camera")],
        )
        return np.clip(np.array([pitch, yaw]), lo, hi)

    def act(self) -> np.ndarray:
        """The action for the next control tick (30 float32 values)."""
        st = self.style
        if self._current is None or self._current.t >= self._current.duration - 1e-9:
            if self._current is not None and self._current.name == "return_home":
                self.done = True
            if self.segments:
                self._current = self.segments.pop(0)
                self._start_segment(self._current)
            else:
                self.done = True
        seg = self._current
        if seg is not None and not self.done:
            seg.t += self.dt
            a = min_jerk(seg.t / seg.duration)
            self.phase = seg.name
            self.object_index = seg.object_index
            if seg.target is not None:
                side = seg.side
                self.tremor = 0.8 * self.tremor + self.rng.normal(0.0, st.tremor * 0.6, 3)
                goal = seg.start + a * (seg.target - seg.start)
                rot = seg.rot if seg.rot_start is None else _slerp_rot(seg.rot_start, seg.rot, a)
                res = self.ik[side].solve(
                    self._qpos_from_command(), goal + self.tremor, rot, q_rest=self._rest(side), iterations=6
                )
                self.command[layout.action_slice(f"{side}_arm")] = res.q
                self.site_pos[side] = goal
            if seg.hand is not None and seg.hand_start is not None:
                self.command[layout.action_slice(f"{seg.side}_hand")] = seg.hand_start + a * (
                    seg.hand - seg.hand_start
                )
            if seg.name == "return_home":
                for side in layout.SIDES:
                    home = self.env.home_action
                    sl = layout.action_slice(f"{side}_arm")
                    self.command[sl] = seg.extra["arm_start"][side] + a * (
                        home[sl] - seg.extra["arm_start"][side]
                    )
        # Gaze: the head shifts to the current point of interest, and to the
        # next segment's shortly before this one ends (the gaze leads the hand).
        if seg is not None:
            point = seg.gaze
            if self.segments and seg.duration - seg.t < st.gaze.lead:
                point = self.segments[0].gaze
            self.command[layout.action_slice("camera")] = self.head.step(self._gaze_angles(point))
        out = np.clip(self.command, self.env.ctrl_lo, self.env.ctrl_hi)
        return out.astype(np.float32)

    def _start_segment(self, seg: Segment) -> None:
        if seg.on_start is not None:
            seg.on_start(seg)
        if seg.target is not None:
            seg.start = self.site_pos[seg.side].copy()
            seg.rot_start = self.site_rot[seg.side].copy()
            self.site_rot[seg.side] = seg.rot.copy()
        if seg.hand is not None:
            seg.hand_start = self.command[layout.action_slice(f"{seg.side}_hand")].copy()
        if seg.name == "return_home":
            seg.extra["arm_start"] = {
                s: self.command[layout.action_slice(f"{s}_arm")].copy() for s in layout.SIDES
            }

    def _rest(self, side: str) -> np.ndarray:
        return self.env.home_action[layout.action_slice(f"{side}_arm")].astype(float)


class OperatorAgent:
    """The emulated operator as an agent of :func:`uaf_mini.rollout.rollout`.

    The operator reads the scene's ground truth, not pixels, so by default no
    camera needs rendering (``cameras = ()``); a recorder passes
    ``cameras=None`` to render all six for the dataset.

    Args:
        env: The environment the operator acts in.
        style: Movement parameters.
        operator_seed: Seed of the operator's variability (default: the
            trial seed given to :meth:`reset`).
        cameras: Cameras to render during the trial (``None``: all six).
    """

    def __init__(
        self,
        env: G1TaskEnv,
        style: OperatorStyle | None = None,
        operator_seed: int | None = None,
        cameras: tuple[str, ...] | None = (),
    ):
        self.env = env
        self.style = style
        self.operator_seed = operator_seed
        self.cameras = cameras
        self.operator: EmulatedOperator | None = None

    def reset(self, seed: int | None = None) -> None:
        """Plan the demonstration of the trial the environment was just reset to."""
        s = seed if self.operator_seed is None else self.operator_seed
        self.operator = EmulatedOperator(self.env, seed=s, style=self.style)
        self.operator.reset()

    def act(self, observation=None) -> np.ndarray:
        """The next action (the operator ignores the observation)."""
        return self.operator.act()

    @property
    def done(self) -> bool:
        """The plan has ended (the rollout then lets the scene settle)."""
        return self.operator is not None and self.operator.done

    @property
    def phase(self) -> str:
        return "idle" if self.operator is None else self.operator.phase


def run_demonstration(
    env: G1TaskEnv,
    seed: int,
    operator_seed: int | None = None,
    callback=None,
    style: OperatorStyle | None = None,
    cameras: tuple[str, ...] | None = None,
) -> dict:
    """Reset ``env`` with ``seed`` and let the operator perform one trial.

    A thin wrapper over :func:`uaf_mini.rollout.rollout` with an
    :class:`OperatorAgent`: after the plan ends, the scene settles for
    :data:`uaf_mini.rollout.SETTLE_S` seconds unless the task finishes first.

    Args:
        env: The environment.
        seed: Trial seed (object layout and sensor noise).
        operator_seed: Seed of the operator's variability (default: ``seed``).
        callback: Called as ``callback(obs, action, info)`` for every control
            tick *before* the action is applied, with the observation the
            action was chosen from; this is what a recorder stores.
        style: Operator style.
        cameras: Cameras to render (``None``: all six, as a recorder needs).

    Returns:
        The final ``info`` dict plus ``steps``, ``terminated``, ``truncated``
        and ``metadata``.
    """
    from uaf_mini.rollout import rollout

    agent = OperatorAgent(env, style=style, operator_seed=operator_seed, cameras=cameras)
    return rollout(env, agent, seed, callback=callback).as_dict()
