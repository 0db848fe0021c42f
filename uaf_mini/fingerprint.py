"""A fingerprint of the simulator and the operator, so that results know when they are stale.

A committed result (expert success, a dataset's manifest, a training or an
evaluation run) was made by one version of the simulated workcell and of the
emulated operator. :func:`sim_fingerprint` hashes what decides the data:

* the compiled MuJoCo model of each task (its binary ``mjModel``: geometry,
  masses, joints, actuators, cameras, options);
* the operator's parameters (:class:`~uaf_mini.teleop.operator.OperatorStyle`
  and the module's choreography constants);
* the sensor parameters (:class:`~uaf_mini.sim.sensors.PressureConfig`,
  :class:`~uaf_mini.sim.sensors.TorqueConfig`).

:func:`stale_reason` compares a stored fingerprint with the current code's; a
chapter that reads a committed result shows a warning when they differ.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from functools import lru_cache

from uaf_mini.scale import TASKS


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _model_hash(task: str, scale: str) -> str:
    import mujoco
    import numpy as np

    from uaf_mini.env import make_env

    env = make_env(task, scale=scale, render_cameras=False)
    buf = np.zeros(mujoco.mj_sizeModel(env.model), np.uint8)
    mujoco.mj_saveModel(env.model, None, buf)
    env.close()
    return hashlib.sha256(buf.tobytes()).hexdigest()[:16]


@lru_cache(maxsize=8)
def _cached(scale: str) -> tuple:
    from uaf_mini.sim.sensors import PressureConfig, TorqueConfig
    from uaf_mini.teleop import operator

    constants = {k: getattr(operator, k) for k in dir(operator) if k.isupper() and not k.startswith("_")}
    fp = {
        "scale": scale,
        "model": {task: _model_hash(task, scale) for task in TASKS},
        "operator": _hash({"style": asdict(operator.OperatorStyle()), "constants": constants}),
        "sensors": _hash({"pressure": asdict(PressureConfig()), "torque": asdict(TorqueConfig())}),
    }
    return tuple(sorted((k, json.dumps(v, sort_keys=True)) for k, v in fp.items()))


def sim_fingerprint(scale: str) -> dict:
    """The fingerprint of the simulator and operator at a scale (a small dict of hashes)."""
    return {k: json.loads(v) for k, v in _cached(scale)}


def stale_reason(stored: dict | None) -> str | None:
    """Why a result with fingerprint ``stored`` is stale, or ``None`` if it matches the current code.

    A result without a fingerprint (made before fingerprints existed) is
    reported as unknown, not as stale.
    """
    if not stored:
        return "it carries no simulator fingerprint (made before fingerprints were recorded)"
    now = sim_fingerprint(stored.get("scale", "course"))
    changed = [k for k in ("model", "operator", "sensors") if stored.get(k) != now.get(k)]
    if not changed:
        return None
    return "the simulator has changed since it was made (" + ", ".join(changed) + " differ)"
