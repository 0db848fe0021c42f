"""Demonstrations with recoveries: noise injected into the operator's executed actions (DART).

Disturbances Augmented with Robust Training (Laskey et al., 2017): while a
demonstration is recorded, the robot executes the operator's action plus
noise, so the recorded states stray from the plan, while the recorded label
stays the operator's own action, which leads back to it. The dataset then
holds recoveries, as a person's teleoperation does and a perfect script does
not. The emulated operator commands joint targets from its own plan, not from
the arm's measured state, so its next action is the correction.

The noise is a first-order autoregressive (Ornstein-Uhlenbeck) process per
arm joint target, so that it moves the arm instead of jittering it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uaf_mini import layout

#: The action dimensions the noise perturbs: both arms' joint targets.
NOISY_PARTS = ("left_arm", "right_arm")


@dataclass(frozen=True)
class ActionNoise:
    """Noise on the executed arm targets.

    Attributes:
        std: Standard deviation (rad) of the noise on each arm joint target.
        tau: Correlation time (s).
    """

    std: float
    tau: float = 0.3

    def __post_init__(self) -> None:
        if not (np.isfinite(self.std) and self.std >= 0):
            raise ValueError(f"the DART noise must be a finite number of radians >= 0, got {self.std}")
        if not (np.isfinite(self.tau) and self.tau > 0):
            raise ValueError(f"the DART noise's correlation time must be > 0 s, got {self.tau}")


class NoisyAgent:
    """An agent whose actions are executed with :class:`ActionNoise`; its own actions are the labels.

    An agent of :func:`uaf_mini.rollout.rollout` around another one: :meth:`act`
    returns the inner agent's action plus the noise, and :attr:`label` the inner
    agent's action, which the rollout hands to a recorder's callback. The noise
    is drawn from its own stream of the trial seed, so the inner agent's
    variability is the same with and without it.

    Args:
        agent: The agent that chooses the actions (the emulated operator).
        noise: The noise on the executed arm targets.
    """

    def __init__(self, agent, noise: ActionNoise):
        self.agent = agent
        self.noise = noise
        self.env = agent.env
        self.cameras = getattr(agent, "cameras", None)
        #: The inner agent's action of the last tick (what a recorder stores as the label).
        self.label: np.ndarray | None = None
        self._dims = np.concatenate(
            [np.arange(layout.ACTION_DIM)[layout.action_slice(p)] for p in NOISY_PARTS]
        )

    def reset(self, seed: int | None = None) -> None:
        """Reset the inner agent and start the noise at zero, seeded by ``seed``."""
        self.agent.reset(seed)
        self.label = None
        # the seed's second child (the operator's head draws from its first)
        self._rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(2)[1])
        self._n = np.zeros(len(self._dims))
        self._rho = float(np.exp(-1.0 / (self.env.fps * self.noise.tau)))

    def act(self, observation=None) -> np.ndarray:
        """The inner agent's action plus the noise, within the actuators' range."""
        self.label = np.asarray(self.agent.act(observation), dtype=np.float32)
        rho = self._rho
        eps = self._rng.standard_normal(len(self._dims))
        self._n = rho * self._n + self.noise.std * np.sqrt(1.0 - rho * rho) * eps
        out = self.label.astype(float)
        out[self._dims] += self._n
        return np.clip(out, self.env.ctrl_lo, self.env.ctrl_hi).astype(np.float32)

    @property
    def done(self) -> bool:
        return bool(getattr(self.agent, "done", False))

    @property
    def phase(self) -> str:
        return getattr(self.agent, "phase", "idle")
