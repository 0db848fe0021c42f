"""The two transport modes of sort_cans, their average, and the contact events of a careful operator."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import uaf_mini
from uaf_mini.analysis import modes
from uaf_mini.dataset.metadata import episode_seed
from uaf_mini.rollout import rollout
from uaf_mini.sim import scene
from uaf_mini.teleop import operator
from uaf_mini.teleop.operator import EmulatedOperator, OperatorAgent, run_demonstration


@pytest.fixture(scope="module")
def comparison():
    carries, rims = modes.operator_carries([episode_seed(0, k) for k in range(8)], can_index=0, n_cans=2)
    return carries, rims, modes.transport_modes(carries, rims)


def test_clearance_of_a_can_against_a_wall_and_a_can():
    wall = np.array([[0.0, 0.0, 0.05, 0.003, 0.1, 0.05]])  # a wall 6 mm thick along y, 10 cm high
    r = scene.CAN_RADIUS
    h = scene.CAN_HALF_HEIGHT
    beside = np.array([[0.003 + r + 0.02, 0.0, 0.06]])  # 2 cm beside it, overlapping in height
    above = np.array([[0.0, 0.0, 0.1 + h + 0.03]])  # 3 cm above its top
    through = np.array([[0.0, 0.0, 0.06]])
    assert modes.clearance(beside, wall)[0] == pytest.approx(0.02)
    assert modes.clearance(above, wall)[0] == pytest.approx(0.03)
    assert modes.clearance(through, wall)[0] < 0
    standing = np.array([[0.0, 0.2, 0.0, 2 * h]])
    assert modes.clearance(np.array([[0.0, 0.2 - 2 * r - 0.01, h]]), np.zeros((0, 6)), standing)[
        0
    ] == pytest.approx(0.01)


def test_the_average_of_the_two_modes_hits_a_rim_that_each_mode_clears(comparison):
    carries, _, mc = comparison
    assert {c.box for c in carries} == {"box_red", "box_green"}
    assert mc.clearance["box_red"] > 0.005 and mc.clearance["box_green"] > 0.005
    assert mc.clearance["average"] < 0  # the mean runs down into the boxes' shared wall
    # and it leaves the envelope: farther from every demonstration than any carry from its mode
    assert mc.outside.max() > mc.spread
    # the mean ends between the boxes, where no demonstration goes
    assert abs(mc.average[-1, 1]) < 0.03
    assert all(abs(m[-1, 1]) > 0.05 for m in mc.mode_means.values())


def test_both_modes_need_both_boxes(comparison):
    carries, rims, _ = comparison
    with pytest.raises(ValueError, match="both boxes"):
        modes.transport_modes([c for c in carries if c.box == "box_red"], rims)


def test_grasping_an_object_where_it_stands_is_not_a_table_contact():
    env = uaf_mini.make_env("cube_in_box", render_cameras=False)
    events = [run_demonstration(env, s)["event_counts"] for s in (0, 1)]
    env.close()
    assert all(e["table_contact_while_holding"] == 0 for e in events), events


def test_the_hand_letting_go_of_its_can_is_not_a_placed_object_contact():
    """With one can there is no other placed can: every such event would be the release itself."""
    env = uaf_mini.make_env("sort_cans", render_cameras=False, n_cans=1)
    agent = OperatorAgent(env)
    touched_after_placed = []

    def watch(obs, action, info):
        p = env.task.progress[0]
        if p.scores["in_box"] >= 1.0:
            gid = env.task.obj_geom[p.name]
            touched_after_placed.append(
                any(
                    gid in (c.geom1, c.geom2) and ({c.geom1, c.geom2} - {gid}) & set(env.task.robot_geom_side)
                    for c in env.data.contact[: env.data.ncon]
                )
            )

    out = [rollout(env, agent, s, callback=watch).as_dict() for s in range(6)]
    env.close()
    assert all(o["success"] == 1.0 for o in out)
    assert any(touched_after_placed)  # the pads were still on the placed can: the rule matters
    assert all(o["event_counts"]["placed_object_contact"] == 0 for o in out)


def test_the_hand_turns_its_thumb_away_from_a_can_standing_behind():
    clear_yaw = EmulatedOperator._clear_yaw
    assert clear_yaw([0.40, 0.13], 0.3, []) == 0.3  # nothing near: the natural heading
    # A can in a box 12 cm behind and 2.5 cm to the right of the one to grasp:
    # the thumb (behind the can) must swing to the left, so the fingers turn right.
    yaw = clear_yaw([0.40, 0.13], 0.0, [[0.28, 0.105]])
    assert yaw < 0
    assert clear_yaw([0.40, -0.13], 0.0, [[0.28, -0.105]]) == pytest.approx(-yaw)  # mirrored
    thumb = np.array([0.40, 0.13]) + 0.105 * np.array([np.cos(yaw + np.pi), np.sin(yaw + np.pi)])
    assert np.linalg.norm(thumb - [0.28, 0.105]) > np.linalg.norm(np.array([0.295, 0.13]) - [0.28, 0.105])


def _grasp_contacts(
    monkeypatch, dodge: float, block_dy: float = 0.0, look_again: bool = True, scale: str | None = None
) -> int:
    """Placed-can contacts while the operator reaches for and grasps the cans (six cans, one trial).

    Args:
        dodge: How far the hand may turn (:data:`~uaf_mini.teleop.operator.MAX_DODGE`).
        block_dy: :data:`~uaf_mini.teleop.operator.BLOCK_DY` (0: the far slot is
            filled first, whatever stands behind it).
        look_again: Whether the operator re-plans the heading from where the cans
            stand as each reach begins (:meth:`EmulatedOperator._look_again`).
        scale: The scale of the scene (its timing and noise).
    """
    with monkeypatch.context() as mp:  # undone on return: one test may compare several settings
        mp.setattr(operator, "MAX_DODGE", dodge)
        mp.setattr(operator, "BLOCK_DY", block_dy)
        if not look_again:
            mp.setattr(EmulatedOperator, "_look_again", lambda self, seg: None)
        return _count_grasp_contacts(scale)


def _count_grasp_contacts(scale: str | None) -> int:
    env = uaf_mini.make_env("sort_cans", scale=scale, render_cameras=False, n_cans=6)
    agent = OperatorAgent(env)
    update, counted = env.task.update, []

    def watched(data):
        before = env.task.events["placed_object_contact"]
        out = update(data)
        if agent.phase in ("approach", "descend", "grasp"):
            counted.append(env.task.events["placed_object_contact"] - before)
        return out

    env.task.update = watched
    out = rollout(env, agent, episode_seed(0, 0)).as_dict()
    env.close()
    assert out["success"] == 1.0
    return sum(counted)


def test_turning_the_hand_keeps_the_thumb_off_the_cans_in_the_boxes(monkeypatch):
    dodge = operator.MAX_DODGE
    assert _grasp_contacts(monkeypatch, 0.0) > 0  # without turning, the thumb hits a placed can
    assert _grasp_contacts(monkeypatch, dodge) == 0


def _heading(rot) -> float:
    """The heading (rad) of the fingers of a hand with rotation ``rot``, seen from above."""
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def _reach_point(at, yaw, heading, radius) -> np.ndarray:
    """Where (x, y) a finger reaching ``radius`` at ``heading`` comes, the hand at ``at`` facing ``yaw``."""
    return np.array(at) + radius * np.array([np.cos(yaw + heading), np.sin(yaw + heading)])


def _thumb_clearance(at, yaw, cans, reach):
    """The smallest gap (m) between the closed hand's reaches at heading ``yaw`` and ``cans``."""
    return min(
        np.linalg.norm(_reach_point(at, yaw, h, r) - np.array(c)) - scene.CAN_RADIUS - operator.FINGER_RADIUS
        for h, r in reach
        for c in cans
    )


def test_looking_again_before_a_reach_keeps_the_thumb_off_a_can_that_stands_off_its_slot():
    """A can set down off its slot makes the heading planned from the slot wrong.

    The careful operator's cans land close enough to their slots that none of its 20
    six-can trials needs the second look (``scripts/can_contacts.py``); here a placed can is
    moved to where the thumb of the next reach comes down, and the operator looks again.
    """
    env = uaf_mini.make_env("sort_cans", scale="paper", render_cameras=False)
    agent = OperatorAgent(env)
    env.reset(seed=0)
    agent.reset(0)
    op, m = agent.operator, env.model
    reach = next(s for s in op.segments if s.name == "approach" and s.object_index == 1)
    follow = [s for s in op.segments if s.object_index == 1 and s.name in ("descend", "grasp", "lift")]
    objects = env.privileged_state().objects
    target = objects[1].position[:2]
    thumb = (operator.HAND_REACH[2],)  # the open hand's thumb, behind the can

    def thumb_gap(rot, can_xy) -> float:
        return _thumb_clearance(target, _heading(rot), [can_xy], thumb)

    # the first can, set down in a box, stands right where the planned heading puts the thumb
    off_slot = _reach_point(target, _heading(reach.rot), *thumb[0]) + np.array([0.0, 0.01])
    adr = m.jnt_qposadr[m.body_jntadr[env.task.obj_body[objects[0].name]]]
    env.data.qpos[adr : adr + 2] = off_slot
    env.data.qpos[adr + 2] = scene.TABLE_TOP + scene.BOX_FLOOR + scene.CAN_HALF_HEIGHT
    mujoco.mj_forward(m, env.data)
    assert thumb_gap(reach.rot, off_slot) < 0  # as planned, the thumb comes down on it

    while op.segments.pop(0) is not reach:  # the plan up to this reach has run
        pass
    op._look_again(reach)
    assert thumb_gap(reach.rot, off_slot) >= operator.FINGER_CLEARANCE
    assert all(s.rot is reach.rot for s in follow)  # the descent, grasp and lift turn with it
    env.close()


def test_the_far_slot_waits_while_a_row_can_stands_behind_it():
    centre = scene.SORT_BOXES["red"][0]
    far = max(scene.BOX_SLOTS)
    assert EmulatedOperator._pick_slot("box_red", centre, "left", set()) == far
    behind = [(scene.CAN_ROW_X, centre[1] + 0.02)]  # a can still to be picked, just behind the far slot
    slot = EmulatedOperator._pick_slot("box_red", centre, "left", set(), behind)
    assert slot != far and slot[0] < 0
    # with both near slots taken, the far slot is the only one left
    used = {s for s in scene.BOX_SLOTS if s != far}
    assert EmulatedOperator._pick_slot("box_red", centre, "left", used, behind) == far


def test_setting_a_can_down_the_hand_turns_only_as_far_as_the_arm_reaches():
    at, far_can = [0.215, -0.048], [0.28, -0.105]  # a near slot beside the green box's far can
    reach = operator.PLACE_REACH
    turned = EmulatedOperator._clear_yaw(
        at, 0.19, [far_can], operator.PLACE_DODGE, reach, reachable=lambda y: True
    )
    assert turned != 0.19
    tips = [np.array(at) + r * np.array([np.cos(turned + h), np.sin(turned + h)]) for h, r in reach]
    assert min(np.linalg.norm(t - far_can) for t in tips) > scene.CAN_RADIUS + operator.FINGER_RADIUS
    kept = EmulatedOperator._clear_yaw(
        at, 0.19, [far_can], operator.PLACE_DODGE, reach, reachable=lambda y: False
    )
    assert kept == 0.19


def test_setting_a_can_down_across_the_body_keeps_the_thumb_between_the_near_cans():
    # the left hand sets a can into the green box's far slot with both near slots taken
    centre = np.array(scene.SORT_BOXES["green"][0])
    far, *near = sorted(scene.BOX_SLOTS, key=lambda s: -s[0])
    at, cans = centre + far, [centre + s for s in near]
    turned = -0.49  # the heading turned toward the far box (about what the plan gives)
    assert _thumb_clearance(at, turned, cans, operator.PLACE_REACH) >= operator.FINGER_CLEARANCE
    # ... but the thumb, behind the can, comes down on a near can at that heading
    assert _thumb_clearance(at, turned, cans, operator.PLACE_REACH_ACROSS) < 0
    dodged = EmulatedOperator._clear_yaw(
        at, turned, cans, operator.MAX_DODGE, operator.PLACE_REACH_ACROSS, reachable=lambda y: True
    )
    assert _thumb_clearance(at, dodged, cans, operator.PLACE_REACH_ACROSS) >= operator.FINGER_CLEARANCE


def test_the_planned_cross_body_placements_keep_every_finger_off_the_placed_cans():
    # paper scale, seed 0: the left hand's third can goes into the far slot between two placed cans
    env = uaf_mini.make_env("sort_cans", scale="paper", render_cameras=False)
    agent = OperatorAgent(env)
    env.reset(seed=0)
    agent.reset(0)
    op = agent.operator
    drops = [s for s in op.segments if s.name == "lower"]
    placed, checked = [], 0
    for seg in drops:
        at = seg.target[:2]
        own_side = (at[1] > 0) == (seg.side == "left")
        box_cans = [c for c in placed if np.linalg.norm(c - at) < 0.15]
        if box_cans and not own_side:
            gap = _thumb_clearance(at, _heading(seg.rot), box_cans, operator.PLACE_REACH_ACROSS)
            assert gap >= operator.FINGER_CLEARANCE - 1e-9, (seg.object_index, gap)
            checked += 1
        placed.append(np.array(at))
    env.close()
    assert checked >= 2


def test_the_operator_closes_the_hand_on_the_axis_of_the_can():
    env = uaf_mini.make_env("sort_cans", scale="paper", render_cameras=False)
    agent = OperatorAgent(env)
    worst = 0.0
    for seed in (8, 13):
        env.reset(seed=seed)
        agent.reset(seed)
        objects = agent.operator.scene.objects
        for seg in agent.operator.segments:
            if seg.name == "grasp":
                off = seg.target[:2] - objects[seg.object_index].position[:2]
                worst = max(worst, float(np.linalg.norm(off)))
    env.close()
    assert 0.0 < worst <= operator.CAN_CENTRING + 1e-9


class _Lifted(Exception):
    pass


def _first_can_rise(centring: float, monkeypatch) -> tuple[float, float]:
    """How far (m) the first can of paper-scale seed 8 rises in the grip, and how far the hand does."""
    env = uaf_mini.make_env("sort_cans", scale="paper", render_cameras=False)
    agent = OperatorAgent(env)
    z = {}
    with monkeypatch.context() as mp:
        mp.setattr(operator, "CAN_CENTRING", centring)

        def watch(obs, action, info):
            op = agent.operator
            seg, name = op._current, op.scene.objects[0].name
            if seg is None or seg.object_index != 0:
                return
            can = float(env.data.xpos[env.task.obj_body[name]][2])
            if seg.name == "grasp":
                z["can"], z["hand"] = can, float(seg.target[2])
            elif seg.name == "transport":
                z["can_up"], z["hand_up"] = can, float(seg.start[2])
                raise _Lifted

        with pytest.raises(_Lifted):
            rollout(env, agent, episode_seed(0, 8), callback=watch)
    env.close()
    return z["can_up"] - z["can"], z["hand_up"] - z["hand"]


def test_a_can_grasped_off_its_axis_slips_and_one_grasped_on_it_does_not(monkeypatch):
    # seed 8's first can: the approach offsets put the grasp point 1.2 cm off its axis
    can, hand = _first_can_rise(1.0, monkeypatch)  # no centring
    assert can < hand - 0.02
    can, hand = _first_can_rise(operator.CAN_CENTRING, monkeypatch)
    assert can == pytest.approx(hand, abs=0.01)
