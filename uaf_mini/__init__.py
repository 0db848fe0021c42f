"""uaf_mini: a small reproduction of the Unified Ablation Framework study.

The library under the book: a simulated Unitree G1 with Dex3-1 hands in MuJoCo
(:mod:`uaf_mini.sim`), an emulated VR operator (:mod:`uaf_mini.teleop`), the
master-dataset layout (:mod:`uaf_mini.layout`), recording to LeRobotDataset
(:mod:`uaf_mini.record`), and the scale switch (:mod:`uaf_mini.scale`).
"""

from __future__ import annotations

from uaf_mini.scale import get_scale

__version__ = "0.1.0"

__all__ = ["make_env", "get_scale", "__version__"]


def make_env(task: str, seed: int | None = None, image_size=None, fps=None, **options):
    """Create a simulated G1 task environment (see :func:`uaf_mini.env.make_env`)."""
    from uaf_mini.env import make_env as _make_env

    return _make_env(task, seed=seed, image_size=image_size, fps=fps, **options)
