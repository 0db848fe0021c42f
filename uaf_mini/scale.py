"""The one scale switch: ``smoke``, ``course`` or ``paper``.

Every episode count, image size, control rate, model size and training length
in the project is read from the :class:`Scale` returned by :func:`get_scale`.
The environment variable ``UAF_SCALE`` selects it everywhere (CI sets
``UAF_SCALE=smoke``); command-line tools also take ``--scale``.

* ``smoke``: seconds to minutes, for CI and for checking that things run.
* ``course``: sized for a laptop CPU (2 cores): the policies learn the tasks in
  minutes per run.
* ``paper``: the paper's own episode counts and ACT settings; meant for a GPU.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

SCALE_ENV = "UAF_SCALE"
DEFAULT_SCALE = "course"
TASKS = ("sort_cans", "cube_in_box")


@dataclass(frozen=True)
class Scale:
    """Sizes that depend on the scale.

    Attributes:
        name: ``smoke``, ``course`` or ``paper``.
        image_size: ``(height, width)`` of every dataset camera.
        fps: Control and recording rate in Hz.
        episodes: Master-dataset episodes per task.
        n_cans: Cans per ``sort_cans`` trial.
        eval_trials: Evaluation trials per policy and task.
        cube_region: Name of the cube's start region in
            :data:`uaf_mini.sim.scene.CUBE_REGIONS` (``workspace``: the whole
            reachable table; ``course``: two small patches, one per hand).
    """

    name: str
    image_size: tuple[int, int]
    fps: int
    episodes: dict[str, int] = field(default_factory=dict)
    n_cans: int = 6
    eval_trials: dict[str, int] = field(default_factory=dict)
    cube_region: str = "workspace"


SCALES: dict[str, Scale] = {
    "smoke": Scale(
        name="smoke",
        image_size=(48, 64),
        fps=10,
        episodes={"sort_cans": 2, "cube_in_box": 3},
        n_cans=2,
        eval_trials={"sort_cans": 1, "cube_in_box": 2},
        cube_region="course",
    ),
    "course": Scale(
        name="course",
        image_size=(96, 128),
        fps=10,
        episodes={"sort_cans": 10, "cube_in_box": 60},
        n_cans=4,
        eval_trials={"sort_cans": 5, "cube_in_box": 10},
        cube_region="course",
    ),
    "paper": Scale(
        name="paper",
        image_size=(240, 320),
        fps=30,
        episodes={"sort_cans": 20, "cube_in_box": 242},
        n_cans=6,
        eval_trials={"sort_cans": 10, "cube_in_box": 15},
    ),
}


def get_scale(name: str | None = None) -> Scale:
    """Return the scale named ``name``, or the one ``UAF_SCALE`` selects.

    Args:
        name: ``smoke``, ``course`` or ``paper``; ``None`` reads ``UAF_SCALE``
            (default ``course``).

    Raises:
        ValueError: For an unknown scale name.
    """
    if name is None:
        name = os.environ.get(SCALE_ENV, DEFAULT_SCALE) or DEFAULT_SCALE
    key = name.strip().lower()
    if key not in SCALES:
        raise ValueError(
            f"unknown scale {name!r}. Use one of {', '.join(SCALES)} (set {SCALE_ENV} or pass --scale)."
        )
    return SCALES[key]


def check_task(task: str) -> str:
    """Return ``task`` if it names a task, else raise a ``ValueError`` listing them."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}. Available tasks: {', '.join(TASKS)}.")
    return task
