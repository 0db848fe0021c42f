"""Sensor models that make the simulated G1 report what the real one reports.

* :class:`PressureSensor`: the Dex3-1 fingertip pressure arrays, 12 values
  per hand (4 taxels on each of the thumb, middle and index pads). The real
  sensor is binary-tending: a reading is either exactly 3.0 ("no value") or a
  valid value of at least 10.0, it switches on near 0.1 N, and it drops out and
  fires falsely now and then. The model reproduces that from the simulated
  contact forces.
* :class:`TorqueEstimator`: ``tau_est`` as the motor drivers report it, an
  estimate from actuator effort with a per-joint gain error, noise and
  quantisation rather than the simulator's exact joint torque.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from uaf_mini import layout
from uaf_mini.sim import robot
from uaf_mini.sim.robot import joint_dof_addr

NO_READING = 3.0
VALID_FLOOR = 10.0
TAXELS_PER_PAD = 4


@dataclass(frozen=True)
class PressureConfig:
    """Parameters of the Dex3-like pressure model.

    Attributes:
        threshold: Force (N) at which a taxel is on half the time (about 10 g,
            the sensor's lower range).
        softness: Width (N) of the on/off sigmoid.
        dropout: Probability that a loaded taxel reads "no value".
        false_positive: Probability that an unloaded taxel reads valid.
        value_noise: Standard deviation of a valid reading's value.
        tau: Low-pass time constant of the force (s).
        kernel: Spatial width (m) of a contact's footprint on the taxels.
        max_force: Saturation force (N), about 2.5 kg.
    """

    threshold: float = 0.098
    softness: float = 0.025
    dropout: float = 0.03
    false_positive: float = 0.005
    value_noise: float = 0.15
    tau: float = 0.02
    kernel: float = 0.007
    max_force: float = 24.5

    def scaled(self, noise: float) -> PressureConfig:
        """A copy with dropout, false positives and value noise multiplied by ``noise``.

        ``noise=0`` gives an ideal thresholded sensor; ``noise=1`` the default
        model; larger values lower the signal-to-noise ratio.
        """
        return PressureConfig(
            threshold=self.threshold,
            softness=self.softness,
            dropout=min(self.dropout * noise, 1.0),
            false_positive=min(self.false_positive * noise, 1.0),
            value_noise=self.value_noise * noise,
            tau=self.tau,
            kernel=self.kernel,
            max_force=self.max_force,
        )


def pressure_from_force(force: np.ndarray, cfg: PressureConfig, rng: np.random.Generator) -> np.ndarray:
    """Map taxel forces (N) to Dex3-like readings (3.0 = none, >= 10 = valid).

    Args:
        force: Non-negative forces, any shape.
        cfg: The sensor parameters.
        rng: Random generator for dropouts, false positives and noise.
    """
    f = np.clip(np.asarray(force, dtype=float), 0.0, cfg.max_force)
    z = np.clip((f - cfg.threshold) / max(cfg.softness, 1e-9), -60, 60)
    p_on = 1.0 / (1.0 + np.exp(-z))
    p = p_on * (1.0 - cfg.dropout) + cfg.false_positive
    on = rng.random(f.shape) < p
    value = VALID_FLOOR + 2.0 * np.log1p(f / cfg.threshold) + rng.normal(0.0, 1.0, f.shape) * cfg.value_noise
    out = np.where(on, np.maximum(VALID_FLOOR, value), NO_READING)
    return np.round(out, 2).astype(np.float32)


class PressureSensor:
    """Synthesises 12 taxel readings per hand from the contacts on the pads.

    Each pad carries a 2x2 grid of taxels on its palmar side. Every contact on
    a pad spreads its normal force over the taxels with a Gaussian footprint,
    the forces are low-passed, and :func:`pressure_from_force` turns them into
    readings.

    Args:
        model: The compiled model.
        cfg: Sensor parameters.
    """

    def __init__(self, model: mujoco.MjModel, cfg: PressureConfig | None = None):
        self.model = model
        self.cfg = cfg or PressureConfig()
        self.pad_geoms: dict[str, list[int]] = {}
        self.taxels_local: dict[int, np.ndarray] = {}
        for side in layout.SIDES:
            s = 1.0 if side == "left" else -1.0
            ids = []
            for finger in robot.PAD_FINGERS:
                gid = model.geom(f"{side}_{finger}_pad").id
                ids.append(gid)
                # Palmar direction in the distal body's frame.
                normal = np.array([1.0, 0.0, 0.0]) if finger == "thumb" else np.array([0.0, -s, 0.0])
                centre = model.geom_pos[gid]
                r = model.geom_size[gid][0]
                # Two tangent directions spanning the pad.
                t1 = np.array([0.0, 0.0, 1.0])
                t2 = np.cross(normal, t1)
                pts = []
                for a in (-0.5, 0.5):
                    for b in (-0.5, 0.5):
                        d = normal * np.cos(0.6) + (a * t1 + b * t2) * np.sin(0.6) * 1.4
                        pts.append(centre + r * d / np.linalg.norm(d))
                self.taxels_local[gid] = np.array(pts)
            self.pad_geoms[side] = ids
        self._gid_to_slot = {}
        for side in layout.SIDES:
            for k, gid in enumerate(self.pad_geoms[side]):
                self._gid_to_slot[gid] = (side, k)
        self.filtered = {side: np.zeros(layout.N_PRESSURE) for side in layout.SIDES}
        self._f6 = np.zeros(6)

    def reset(self) -> None:
        """Forget the low-pass state (call at episode start)."""
        for side in layout.SIDES:
            self.filtered[side][:] = 0.0

    def taxel_forces(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """The true (noise-free, unfiltered) normal force on every taxel, in N."""
        m = self.model
        out = {side: np.zeros(layout.N_PRESSURE) for side in layout.SIDES}
        sigma2 = 2.0 * self.cfg.kernel**2
        for i in range(data.ncon):
            c = data.contact[i]
            for gid in (c.geom1, c.geom2):
                slot = self._gid_to_slot.get(gid)
                if slot is None:
                    continue
                mujoco.mj_contactForce(m, data, i, self._f6)
                fn = abs(self._f6[0])
                if fn <= 0.0:
                    continue
                side, k = slot
                bid = m.geom_bodyid[gid]
                R = data.xmat[bid].reshape(3, 3)
                local = R.T @ (c.pos - data.xpos[bid])
                d2 = np.sum((self.taxels_local[gid] - local) ** 2, axis=1)
                w = np.exp(-d2 / sigma2)
                w = w / max(w.sum(), 1e-12)
                out[side][k * TAXELS_PER_PAD : (k + 1) * TAXELS_PER_PAD] += fn * w
        return out

    def read(self, data: mujoco.MjData, dt: float, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Update the filter over ``dt`` seconds and return 12 readings per hand."""
        forces = self.taxel_forces(data)
        alpha = 1.0 - np.exp(-dt / max(self.cfg.tau, 1e-9))
        out = {}
        for side in layout.SIDES:
            self.filtered[side] += alpha * (forces[side] - self.filtered[side])
            out[side] = pressure_from_force(self.filtered[side], self.cfg, rng)
        return out


@dataclass(frozen=True)
class TorqueConfig:
    """Parameters of the ``tau_est`` model.

    Attributes:
        gain_error: Standard deviation of the per-joint, per-episode gain error.
        noise_frac: Noise standard deviation as a fraction of the torque limit.
        quantum_frac: Quantisation step as a fraction of the torque limit.
    """

    gain_error: float = 0.08
    noise_frac: float = 0.01
    quantum_frac: float = 0.004


class TorqueEstimator:
    """Estimated joint torques of the 28 arm and hand joints (``tau_est``).

    The estimate starts from the effort the position actuators apply
    (including the gravity compensation they carry), then applies a per-joint
    gain error drawn per episode, Gaussian noise and quantisation.

    Args:
        model: The compiled model.
        cfg: Model parameters.
    """

    PARTS = ("left_arm", "right_arm", "left_hand", "right_hand")

    def __init__(self, model: mujoco.MjModel, cfg: TorqueConfig | None = None):
        self.model = model
        self.cfg = cfg or TorqueConfig()
        self.dof = {p: joint_dof_addr(model, layout.PART_JOINTS[p]) for p in self.PARTS}
        self.limit = {}
        for p in self.PARTS:
            ids = [model.actuator(j).id for j in layout.PART_JOINTS[p]]
            self.limit[p] = model.actuator_forcerange[ids, 1].copy()
        self.gain = {p: np.ones(len(self.dof[p])) for p in self.PARTS}

    def reset(self, rng: np.random.Generator) -> None:
        """Draw new per-joint gain errors (call at episode start)."""
        for p in self.PARTS:
            self.gain[p] = 1.0 + rng.normal(0.0, self.cfg.gain_error, len(self.dof[p]))

    def true_torque(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """The exact actuator torque per joint (N m), for comparison plots."""
        return {p: data.qfrc_actuator[self.dof[p]].copy() for p in self.PARTS}

    def read(self, data: mujoco.MjData, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """Return ``tau_est`` per part (float32)."""
        out = {}
        for p, true in self.true_torque(data).items():
            lim = self.limit[p]
            est = true * self.gain[p] + rng.normal(0.0, 1.0, true.shape) * lim * self.cfg.noise_frac
            q = lim * self.cfg.quantum_frac
            out[p] = (np.round(est / q) * q).astype(np.float32)
        return out
