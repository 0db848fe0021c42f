"""One rollout loop for every agent: the emulated operator and trained policies.

An *agent* is anything with

* ``reset(seed)``: called once at the start of a trial, after the environment
  was reset with the same seed;
* ``act(observation) -> action``: the 30-D action for one control tick, from
  the full master-layout observation;
* ``done`` (optional): ``True`` once the agent has nothing more to do (the
  operator's plan has ended); the loop then lets the scene settle for
  :data:`SETTLE_S` seconds and stops;
* ``cameras`` (optional): the dataset cameras the agent looks at; the others
  are not rendered (rendering is about a third of a control step);
* ``label`` (optional): the action a recorder stores for the tick, where it
  differs from the one executed (the operator with DART noise).

:func:`rollout` runs one trial of one agent; recording, the expert-success
script, evaluation, the benchmarks and the notebooks all go through it.
:func:`rollout_batch` runs several trials in lockstep so that a policy answers
all of them with one batched forward pass (see :mod:`uaf_mini.evaluation.evaluate`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from uaf_mini import layout

#: Seconds the scene may settle after an agent reports ``done``.
SETTLE_S = 1.5


@dataclass
class Trajectory:
    """What the failure analyses need of a trial, one row per control tick.

    Attributes:
        t: Time of the tick (s).
        ee: ``{side: (T, 3)}`` positions of the task's grasp sites (the grasp
            point for cans, the pinch point for the cube), in metres.
        gaze: ``(T, 2)`` pan-tilt joint positions (pitch, yaw) in rad.
        objects: ``{name: (T, 3)}`` object positions.
        success: ``(T,)`` running success score.
    """

    t: list = field(default_factory=list)
    ee: dict = field(default_factory=lambda: {s: [] for s in layout.SIDES})
    gaze: list = field(default_factory=list)
    objects: dict = field(default_factory=dict)
    success: list = field(default_factory=list)

    def add(self, env, info: dict) -> None:
        d = env.data
        self.t.append(float(env.t))
        for s in layout.SIDES:
            self.ee[s].append(d.site_xpos[env.task.grasp_site[s]].copy())
        self.gaze.append(d.qpos[env.qadr["camera"]].copy())
        for name, bid in env.task.obj_body.items():
            self.objects.setdefault(name, []).append(d.xpos[bid].copy())
        self.success.append(float(info["success"]))

    def arrays(self) -> dict[str, np.ndarray]:
        """Flat ``{name: array}`` for ``np.savez``."""
        out = {
            "t": np.asarray(self.t, np.float32),
            "gaze": np.asarray(self.gaze, np.float32).reshape(-1, 2),
            "success": np.asarray(self.success, np.float32),
        }
        for s in layout.SIDES:
            out[f"ee_{s}"] = np.asarray(self.ee[s], np.float32).reshape(-1, 3)
        for name, rows in self.objects.items():
            out[f"object_{name}"] = np.asarray(rows, np.float32).reshape(-1, 3)
        return out


@dataclass
class RolloutResult:
    """The outcome of one trial.

    Attributes:
        seed: Trial seed.
        steps: Control ticks executed.
        info: The environment's last ``info`` (subtask scores, success,
            return home, execution time, event counts).
        terminated: The task finished (all objects placed, hands home).
        truncated: The task's maximum duration ran out.
        metadata: The environment's episode metadata (object layout).
        trajectory: Filled when asked for.
        frames: Overview video frames when asked for.
    """

    seed: int
    steps: int
    info: dict
    terminated: bool
    truncated: bool
    metadata: dict
    trajectory: Trajectory | None = None
    frames: list | None = None

    @property
    def success(self) -> float:
        return float(self.info["success"])

    def as_dict(self) -> dict:
        """The final ``info`` plus ``steps``, ``terminated``, ``truncated`` and ``metadata``."""
        out = dict(self.info)
        out.update(
            steps=self.steps,
            terminated=self.terminated,
            truncated=self.truncated,
            metadata=dict(self.metadata),
        )
        return out


def agent_cameras(agent) -> tuple[str, ...] | None:
    """Cameras an agent needs rendered (``None``: all six)."""
    cams = getattr(agent, "cameras", None)
    return None if cams is None else tuple(cams)


def rollout(
    env,
    agent,
    seed: int,
    callback: Callable[[dict, np.ndarray, dict], None] | None = None,
    trajectory: bool = False,
    video_every: int = 0,
    video_size: tuple[int, int] = (120, 160),
    settle_s: float = SETTLE_S,
) -> RolloutResult:
    """Run one trial of ``agent`` in ``env``.

    Args:
        env: A :class:`uaf_mini.env.G1TaskEnv`.
        agent: An agent (see the module docstring).
        seed: Trial seed: object layout and sensor noise (and the operator's
            variability).
        callback: Called as ``callback(obs, action, info)`` for every tick
            *before* the action is applied, with the observation the action
            was chosen from; this is what a recorder stores (the agent's
            ``label`` where it has one).
        trajectory: Log the end effectors, gaze and objects (:class:`Trajectory`).
        video_every: Keep an overview frame every this many ticks (0: none).
        video_size: ``(height, width)`` of the overview frames.
        settle_s: Seconds to let the scene settle once ``agent.done``.

    Returns:
        A :class:`RolloutResult`.
    """
    results = rollout_batch(
        [env],
        agent_batch=None,
        agents=[agent],
        seeds=[seed],
        callbacks=[callback] if callback else None,
        trajectory=trajectory,
        video_every=video_every,
        video_size=video_size,
        settle_s=settle_s,
    )
    return results[0]


def rollout_batch(
    envs: Sequence,
    seeds: Sequence[int],
    agents: Sequence | None = None,
    agent_batch: Any = None,
    callbacks: Sequence | None = None,
    trajectory: bool = False,
    video_every: int = 0,
    video_size: tuple[int, int] = (120, 160),
    settle_s: float = SETTLE_S,
    on_step: Callable[[int], None] | None = None,
) -> list[RolloutResult]:
    """Run ``len(envs)`` trials in lockstep.

    Either one agent per environment (``agents``), or one *batched* agent
    (``agent_batch``) with ``reset(seeds)`` and ``act_batch(observations) ->
    (B, 30)`` that answers every environment with one forward pass. Finished
    trials stop stepping; a batched agent keeps receiving their last
    observation (its answer is ignored), so its batch never changes shape and
    the result of a trial does not depend on when its neighbours finish.

    Args:
        envs: Environments, one per trial.
        seeds: Trial seeds, one per environment.
        agents: One agent per environment.
        agent_batch: A batched agent instead of ``agents``.
        callbacks: Per-environment ``callback(obs, action, info)`` (see :func:`rollout`).
        trajectory: Log :class:`Trajectory` per trial.
        video_every: Keep an overview frame every this many ticks (0: none).
        video_size: ``(height, width)`` of the overview frames.
        settle_s: Seconds to let the scene settle once an agent is ``done``.
        on_step: Called with the tick number after every lockstep tick.

    Returns:
        One :class:`RolloutResult` per environment, in order.
    """
    n = len(envs)
    if len(seeds) != n or (agents is not None and len(agents) != n):
        raise ValueError("envs, seeds and agents must have the same length")
    if (agents is None) == (agent_batch is None):
        raise ValueError("pass either agents or agent_batch")
    batch_cams = agent_cameras(agent_batch) if agent_batch is not None else None

    def cameras(i: int) -> tuple[str, ...] | None:
        return batch_cams if agent_batch is not None else agent_cameras(agents[i])

    trials = _start_trials(envs, seeds, agents, agent_batch, cameras)
    for i, t in enumerate(trials):
        t.trajectory = Trajectory() if trajectory else None
        t.frames = [] if video_every else None
        t.log(None, video_size, cameras(i))
    tick = 0
    while any(t.active for t in trials):
        if agent_batch is not None:
            actions = agent_batch.act_batch([t.obs for t in trials])
        else:
            actions = [agents[i].act(t.obs) if t.active else None for i, t in enumerate(trials)]
        for i, t in enumerate(trials):
            if not t.active:
                continue
            a = np.asarray(actions[i], dtype=np.float32)
            if callbacks is not None and callbacks[i] is not None:
                # an agent that executes other than it would record (DART noise) names its label
                label = getattr(agents[i], "label", None) if agents is not None else None
                callbacks[i](t.obs, a if label is None else np.asarray(label, np.float32), t.info)
            t.step(a)
            t.log(video_every, video_size, cameras(i))
            agent_done = agents is not None and bool(getattr(agents[i], "done", False))
            if agent_done:
                t.tail += 1
            if t.terminated or t.truncated or (agent_done and t.tail / t.env.fps >= settle_s):
                t.active = False
        tick += 1
        if on_step is not None:
            on_step(tick)
    return [t.result() for t in trials]


@dataclass
class _Trial:
    """The running state of one trial of :func:`rollout_batch`."""

    env: Any
    seed: int
    obs: dict
    info: dict
    trajectory: Trajectory | None = None
    frames: list | None = None
    steps: int = 0
    tail: int = 0  # ticks since the agent reported done
    active: bool = True
    terminated: bool = False
    truncated: bool = False

    def step(self, action: np.ndarray) -> None:
        self.obs, _, self.terminated, self.truncated, self.info = self.env.step(action)
        self.steps += 1

    def log(self, video_every: int | None, size: tuple[int, int], cameras) -> None:
        """Log the tick in the trajectory, and keep a frame every ``video_every`` steps (``None``: now)."""
        if self.trajectory is not None:
            self.trajectory.add(self.env, self.info)
        if self.frames is not None and (video_every is None or self.steps % video_every == 0):
            self.frames.append(_frame(self.env, self.obs, size, cameras))

    def result(self) -> RolloutResult:
        return RolloutResult(
            seed=self.seed,
            steps=self.steps,
            info=self.info,
            terminated=bool(self.terminated),
            truncated=bool(self.truncated),
            metadata=dict(self.env.episode_meta),
            trajectory=self.trajectory,
            frames=self.frames,
        )


def _start_trials(envs, seeds, agents, agent_batch, cameras) -> list[_Trial]:
    """Reset every environment (rendering only the cameras its agent needs), then the agents."""
    trials = []
    for i, env in enumerate(envs):
        env.set_rendered_cameras(cameras(i))
        o, info = env.reset(seed=int(seeds[i]))
        trials.append(_Trial(env=env, seed=int(seeds[i]), obs=o, info=info))
    if agent_batch is not None:
        agent_batch.reset([int(s) for s in seeds])
    else:
        for agent, s in zip(agents, seeds):
            agent.reset(int(s))
    return trials


def _frame(env, obs: dict, size: tuple[int, int], cameras: Sequence[str] | None) -> np.ndarray:
    """Overview camera beside the agent's own cameras, all at ``size``."""
    import torch

    tiles = [env.render()]
    for cam in cameras or ():
        tiles.append(obs[layout.image_key(cam)])
    out = []
    for img in tiles:
        t = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1)[None].float()
        t = torch.nn.functional.interpolate(t, size=tuple(size), mode="area")
        out.append(t[0].permute(1, 2, 0).round().clamp(0, 255).byte().numpy())
    return np.concatenate(out, axis=1)
