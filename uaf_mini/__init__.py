"""uaf_mini: a small reproduction of the Unified Ablation Framework study.

The library under the book: a simulated Unitree G1 with Dex3-1 hands in MuJoCo
(:mod:`uaf_mini.sim`), an emulated VR operator (:mod:`uaf_mini.teleop`), the
master-dataset layout (:mod:`uaf_mini.layout`), recording to LeRobotDataset
(:mod:`uaf_mini.record`), and the scale switch (:mod:`uaf_mini.scale`).
"""

from __future__ import annotations

import os

# Headless OpenGL for MuJoCo's offscreen renderer; must be chosen before mujoco
# is imported. ``egl`` (Mesa on CPU or a GPU driver) unless the user chose.
os.environ.setdefault("MUJOCO_GL", "egl")

from uaf_mini.scale import get_scale  # noqa: E402

__version__ = "0.1.0"

__all__ = ["make_env", "get_scale", "register_envs", "__version__"]

ENV_IDS = {"sort_cans": "uaf_mini/SortCans-v0", "cube_in_box": "uaf_mini/CubeInBox-v0"}


def register_envs() -> None:
    """Register ``uaf_mini/SortCans-v0`` and ``uaf_mini/CubeInBox-v0`` with Gymnasium."""
    import gymnasium as gym

    for task, env_id in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="uaf_mini.env:G1TaskEnv", kwargs={"task": task})


def make_env(task: str, seed: int | None = None, image_size=None, fps=None, **options):
    """Create a simulated G1 task environment (see :func:`uaf_mini.env.make_env`)."""
    from uaf_mini.env import make_env as _make_env

    return _make_env(task, seed=seed, image_size=image_size, fps=fps, **options)


register_envs()
