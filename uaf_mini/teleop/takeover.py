"""The expert of a DAgger round: the emulated operator re-planning from a state a policy left.

DAgger (Ross et al., 2011) separates two reasons an imitation policy fails: *covariate shift*
(its own small errors lead it into states no demonstration visited, where it has learned
nothing) and *capacity* (it cannot fit the demonstrations even where they are). It lets the
policy visit states, has the expert label them, and trains on the union.

The expert has to label any state the policy visits, so it has to plan from there.
:class:`ReplanningOperator` does that for the cube. From the cube's pose *now* and the
measured grasp point, it decides which of the operator's segments are still to do
(:func:`cube_phase`): all of them from the approach on (a new approach, after opening the hand
and rising above the cube), those from the transport on (the cube is held and lifted), or those
from the release on (the cube rests in the box). Then it plans them as
:meth:`EmulatedOperator._plan_cube` does.

An action chunk's first action of a re-planned minimum-jerk segment barely moves, so labelling
each visited state with the expert's *next* action would teach the policy to stand still. A
round therefore records *takeovers* (:class:`TakeoverAgent`): the policy acts from the start of
a take up to a switch time drawn from the take's seed, and the re-planning operator then
finishes the take. The frames from the switch on are a demonstration that starts in a state of
the policy's making, which is what an intervention-based DAgger (HG-DAgger, Kelly et al., 2019)
records.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from uaf_mini import layout
from uaf_mini.sim import scene
from uaf_mini.sim.tasks import LIFT_HEIGHT
from uaf_mini.teleop.gaze import HeadGaze
from uaf_mini.teleop.operator import EmulatedOperator, OperatorStyle

if TYPE_CHECKING:  # the operator acts in an environment but does not import it
    from uaf_mini.env import G1TaskEnv

#: The phases a takeover can start in, and the first segment of the operator's plan it resumes.
PHASES = {"on_table": "approach", "held": "transport", "placed": "release"}
#: A cube counts as held when the task hand's grasp point is this close (m) to it and it is lifted.
HELD_DISTANCE = 0.04
#: Seconds into a take between which the switch from the policy to the operator is drawn.
SWITCH_WINDOW_S = (1.0, 12.0)
#: How long (s, nominal) the lead-in segment takes that opens the hand and rises above the cube.
LEAD_IN_S = 0.6


def cube_yaw(env: G1TaskEnv) -> float:
    """The cube's yaw now (rad), from its body quaternion."""
    w, x, y, z = env.data.xquat[env.task.obj_body[env.task.progress[0].name]]
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def cube_phase(env: G1TaskEnv) -> str:
    """Where the cube task stands now: ``placed``, ``held`` or ``on_table`` (see :data:`PHASES`).

    ``held``: the cube is lifted :data:`~uaf_mini.sim.tasks.LIFT_HEIGHT` above its start and the
    task hand's grasp point is within :data:`HELD_DISTANCE` of it. ``placed``: it rests in its box
    (its ``in_box`` score), or lies inside the box's walls while it settles or while the hand
    still closes on it. Anything else, a cube nudged, tipped or dropped outside the box included,
    is ``on_table``: the operator approaches it anew.
    """
    if env.task_name != "cube_in_box":
        raise ValueError(f"the re-planning operator plans the cube only, not {env.task_name}")
    task, p = env.task, env.task.progress[0]
    if p.scores["in_box"] >= 1.0:
        return "placed"
    pos = env.data.xpos[task.obj_body[p.name]]
    site = env.data.site_xpos[task.grasp_site[p.side]]
    if pos[2] - p.start[2] >= LIFT_HEIGHT and np.linalg.norm(site - pos) <= HELD_DISTANCE:
        return "held"
    walls = np.all(np.abs(pos[:2] - task.box_centre[p.box]) <= task.box_half[p.box])
    if walls and pos[2] < scene.TABLE_TOP + task.box_height + 0.01:
        return "placed"
    return "on_table"


class ReplanningOperator(EmulatedOperator):
    """The emulated operator, able to take over a cube take from the state it is in.

    :meth:`take_over` replaces :meth:`reset`: it plans from the scene now, the robot holding the
    last executed ``command``, and :meth:`act` then runs the plan as for a take from the start.
    """

    def take_over(self, command: np.ndarray) -> str:
        """Plan the rest of the take from now; returns the phase it starts in (:func:`cube_phase`).

        Args:
            command: The 30-D action the robot executed last (the policy's): the operator's
                commands start from it, so that nothing jumps at the switch.
        """
        phase = cube_phase(self.env)
        st, rng, env = self.style, self.rng, self.env
        self.speed = float(rng.uniform(*st.speed))
        self.offset = rng.normal(0.0, st.approach_offset, 3) * np.array([1, 1, 0.3])
        self.command = np.clip(np.asarray(command, dtype=float), env.ctrl_lo, env.ctrl_hi)
        self.head = HeadGaze(self.command[layout.action_slice("camera")], self.dt, self.gaze_rng, st.gaze)
        self.tremor = np.zeros(3)
        self.segments, self.done, self._current = [], False, None
        self.scene = env.privileged_state()
        # the plan starts where the last command put the hands (not where they lag behind it), so
        # that the commands go on from it without a jump
        commanded = self._qpos_from_command()
        self.site_pos, self.site_rot = {}, {}
        for s in layout.SIDES:
            self.site_pos[s], self.site_rot[s] = self.ik[s].site_pose(commanded)
        specs = self._cube_specs(yaw=cube_yaw(env))
        names = [spec[0] for spec in specs]
        rest = specs[names.index(PHASES[phase]) :]
        self._add_spec(self._lead_in(phase, rest[0]))
        for spec in rest:
            self._add_spec(spec)
        return phase

    def _lead_in(self, phase: str, first: tuple) -> tuple:
        """The segment before the plan's rest: rise above the cube with the hand open (``on_table``),
        rise with the cube to the carry height (``held``), or hold still (``placed``)."""
        side = self.scene.objects[0].side
        here = self.site_pos[side].copy()
        _, _, target, hand, gaze, rot, obj = first
        if phase == "placed":
            return ("lead_in", LEAD_IN_S, here, None, gaze, rot, obj)
        up = np.array([here[0], here[1], max(here[2], target[2])])
        return ("lead_in", LEAD_IN_S, up, hand, gaze, rot, obj)


class TakeoverAgent:
    """A take that a policy begins and the re-planning operator finishes (an agent of
    :func:`uaf_mini.rollout.rollout`).

    The switch tick is drawn from the take's seed (its own stream), uniformly in
    ``window_s``; a take whose trial ends before it is left to the policy to the end.

    Args:
        env: The cube environment.
        policy: An agent with ``reset(seed)`` and ``act(observation)``: the policy whose states
            are visited.
        window_s: Seconds into the take between which the switch is drawn.
        style: The operator's movement parameters.

    Attributes:
        switch: The tick at which the operator takes over (at least 1: the policy acts first).
        phase_at_switch: :func:`cube_phase` at the switch (``None`` before it).
        expert_ticks: The ticks the operator has acted (the frames a recorder keeps).
    """

    cameras = None  # a recorder stores all six

    def __init__(
        self,
        env: G1TaskEnv,
        policy,
        window_s: tuple[float, float] = SWITCH_WINDOW_S,
        style: OperatorStyle | None = None,
    ) -> None:
        lo, hi = window_s
        if not 0 <= lo <= hi:
            raise ValueError(f"the switch window must be 0 <= start <= end seconds, got {window_s}")
        self.env, self.policy, self.window_s, self.style = env, policy, (float(lo), float(hi)), style
        self.operator: ReplanningOperator | None = None
        self.switch = 0
        self.phase_at_switch: str | None = None

    def reset(self, seed: int | None = None) -> None:
        """Start a take: the policy acts, and the switch tick is drawn from ``seed``."""
        seed = 0 if seed is None else int(seed)
        self.seed = seed
        rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[2])  # DART: [1], head: [0]
        self.switch = max(1, int(round(rng.uniform(*self.window_s) * self.env.fps)))
        self.tick, self.last, self.expert_ticks = 0, None, 0
        self.operator, self.phase_at_switch = None, None
        self.policy.reset(seed)

    @property
    def expert_acting(self) -> bool:
        """Whether the last action was the operator's (the frames a DAgger round keeps)."""
        return self.operator is not None

    def act(self, observation=None) -> np.ndarray:
        """The policy's action before the switch, the re-planning operator's from it on."""
        if self.tick < self.switch:
            self.tick += 1
            self.last = np.asarray(self.policy.act(observation), dtype=np.float32)
            return self.last
        if self.operator is None:
            self.operator = ReplanningOperator(self.env, seed=self.seed, style=self.style)
            self.phase_at_switch = self.operator.take_over(self.last)
        self.tick += 1
        self.expert_ticks += 1
        return self.operator.act()

    @property
    def done(self) -> bool:
        return self.operator is not None and self.operator.done

    @property
    def phase(self) -> str:
        return "policy" if self.operator is None else self.operator.phase
