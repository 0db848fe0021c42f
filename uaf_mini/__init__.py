"""uaf_mini: a small reproduction of the Unified Ablation Framework study.

The library under the book: a simulated Unitree G1 with Dex3-1 hands in MuJoCo
(:mod:`uaf_mini.sim`), an emulated VR operator (:mod:`uaf_mini.teleop`), the
master-dataset layout (:mod:`uaf_mini.layout`), recording to LeRobotDataset
(:mod:`uaf_mini.recording.record`), and the scale switch (:mod:`uaf_mini.scale`).
"""

from __future__ import annotations

import os
import platform
import warnings

# Headless OpenGL for MuJoCo's offscreen renderer; must be chosen before mujoco
# is imported. ``egl`` (Mesa on CPU or a GPU driver) unless the user chose.
os.environ.setdefault("MUJOCO_GL", "egl")

# torch picks its CPU kernels by the CPU's instruction set: oneDNN's convolutions and ATen's own
# vectorised kernels (softmax, layer norm, ...). The AVX-512 kernels round differently from the
# AVX2 ones, so the same seed trains other weights on another machine: on an AVX-512 CPU the
# cans encoder made again from the same recording differed from the committed one from its
# first logged step, and so did an ACT run's losses. Capped at AVX2, which every x86-64 CPU of
# the last decade has, both are made again bit for bit. Both must be set before torch's first
# operation; a user who sets either keeps theirs (environment.md, "The same numbers on any CPU").
if platform.machine().lower() in ("x86_64", "amd64"):  # the names are x86 instruction sets
    os.environ.setdefault("ONEDNN_MAX_CPU_ISA", "AVX2")
    os.environ.setdefault("ATEN_CPU_CAPABILITY", "avx2")

# The datasets library (under lerobot) imports tqdm.auto, which warns in a Jupyter
# kernel without ipywidgets; the library shows no notebook bars, so the warning
# (which prints a file path of the installation) is noise.
warnings.filterwarnings("ignore", message="IProgress not found")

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


def __getattr__(name: str):
    # make_env lives in uaf_mini.env (which imports MuJoCo); load it on first use.
    if name == "make_env":
        from uaf_mini.env import make_env

        return make_env
    raise AttributeError(f"module 'uaf_mini' has no attribute {name!r}")


register_envs()
