"""Hovering: a hand that comes near the cube and then stops approaching it, before any grasp.

The paper reports that the policies which combine the static wide-angle cameras with the active
ones "hover": the hand reaches the cube's neighbourhood and stays there, moving little or back and
forth, without closing in. This module finds that in a trial's trajectory
(``trajectories/seed_<s>.npz`` of ``uaf eval``: the grasp points of both hands and the cube, at the
control rate):

* the *approach distance* at a step is the distance from the nearer hand's grasp point to the cube;
* a step *stalls* when, before the cube is first lifted and after a hand has left its start by
  ``moved_m`` (a policy that never moves is frozen, not hovering), that distance lies between the
  grasp radius and the hover radius, has stayed below the hover radius for the last ``window_s``
  seconds, and has shrunk by less than ``min_approach_m`` over them (a hand that holds still and
  one that oscillates both make no net approach);
* the steps of those windows are *hovering*; a trial hovers when it has any.

The grasp radius excludes the operator's own pause while its fingers close on the cube, and the
window its short pause at the pre-grasp point. :data:`DEFAULT` is chosen so that it fires on no
trial of the operator (a test keeps it so, on every committed operator evaluation).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class HoverParams:
    """The stall detector's parameters.

    Attributes:
        radius_m: The hover radius: a hand farther from the cube is still on its way.
        grasp_m: The grasp radius: a hand this close is grasping, not hovering.
        window_s: How long a hand must make no net approach to stall.
        min_approach_m: The net approach over the window below which it stalls.
        lift_m: The cube's rise above its start that ends the search (it has been grasped).
        moved_m: How far a hand's grasp point must have left its start before a stall counts.
    """

    radius_m: float = 0.15
    grasp_m: float = 0.03
    window_s: float = 2.0
    min_approach_m: float = 0.01
    lift_m: float = 0.02
    moved_m: float = 0.05

    def __post_init__(self) -> None:
        if not 0 < self.grasp_m < self.radius_m:
            raise ValueError(f"need 0 < grasp_m < radius_m, got {self.grasp_m} and {self.radius_m}")
        if self.window_s <= 0 or self.min_approach_m < 0 or self.lift_m <= 0:
            raise ValueError("window_s and lift_m must be positive, min_approach_m at least 0")


DEFAULT = HoverParams()


@dataclass(frozen=True)
class Hover:
    """What the detector found in one trial.

    Attributes:
        hovered: Whether any step hovered.
        hover_time_s: Seconds of hovering steps.
        first_hover_s: Time of the first hovering step (``None`` if none).
        lifted_s: When the cube was first lifted (``None`` if never).
        closest_m: The smallest approach distance before the lift.
        frames: The hovering steps, as a boolean array over the trial.
    """

    hovered: bool
    hover_time_s: float
    first_hover_s: float | None
    lifted_s: float | None
    closest_m: float
    frames: np.ndarray

    def as_dict(self) -> dict:
        d = asdict(self)
        d.pop("frames")
        return d


def detect_hover(
    t: np.ndarray, ee_left: np.ndarray, ee_right: np.ndarray, cube: np.ndarray, params: HoverParams = DEFAULT
) -> Hover:
    """Find the hovering steps of one trial.

    Args:
        t: Times (T,), seconds, evenly spaced.
        ee_left, ee_right: The grasp points of the hands (T, 3).
        cube: The cube's centre (T, 3).
        params: The detector's parameters.

    Raises:
        ValueError: Arrays of different lengths or shapes, or fewer than two steps.
    """
    t = np.asarray(t, dtype=float)
    arrays = [np.asarray(a, dtype=float) for a in (ee_left, ee_right, cube)]
    if t.ndim != 1 or len(t) < 2 or any(a.shape != (len(t), 3) for a in arrays):
        raise ValueError("detect_hover needs times (T,) and three (T, 3) arrays of the same T >= 2")
    left, right, obj = arrays
    d = np.minimum(np.linalg.norm(left - obj, axis=1), np.linalg.norm(right - obj, axis=1))
    up = obj[:, 2] > obj[0, 2] + params.lift_m
    lift = int(np.argmax(up)) if up.any() else len(t)
    dt = float(np.median(np.diff(t)))
    w = max(1, int(round(params.window_s / dt)))
    frames = np.zeros(len(t), dtype=bool)
    near = d < params.radius_m
    travel = np.maximum(np.linalg.norm(left - left[0], axis=1), np.linalg.norm(right - right[0], axis=1))
    moved = np.maximum.accumulate(travel) >= params.moved_m
    for i in range(w, min(lift, len(t))):
        window = slice(i - w, i + 1)
        if (
            moved[i - w]
            and near[window].all()
            and d[i] > params.grasp_m
            and d[i - w] - d[i] < params.min_approach_m
            and (d[window] > params.grasp_m).all()
        ):
            frames[window] = True
    frames[lift:] = False
    hover_time = float(frames.sum() * dt)
    first = float(t[np.argmax(frames)]) if frames.any() else None
    return Hover(
        hovered=bool(frames.any()),
        hover_time_s=hover_time,
        first_hover_s=first,
        lifted_s=float(t[lift]) if lift < len(t) else None,
        closest_m=float(d[:lift].min()) if lift > 0 else float(d[0]),
        frames=frames,
    )


def hover_of_trajectory(path: str | Path, params: HoverParams = DEFAULT) -> Hover:
    """:func:`detect_hover` on one ``trajectories/seed_<s>.npz`` of a ``cube_in_box`` evaluation.

    Raises:
        ValueError: The file holds no cube (another task's trajectory).
    """
    return _hover_of_arrays(np.load(path), path, params)


def _hover_of_arrays(z, path, params: HoverParams) -> Hover:
    if "object_cube" not in z.files:
        raise ValueError(
            f"{path} holds no cube trajectory (object_cube); hovering is measured on cube_in_box"
        )
    return detect_hover(z["t"], z["ee_left"], z["ee_right"], z["object_cube"], params)


def hover_of_evaluation(folder: str | Path, params: HoverParams = DEFAULT) -> list[dict]:
    """One row per trial of an evaluation folder: its seed, success and what the detector found."""
    import json

    folder = Path(folder)
    rows = []
    for line in (folder / "trials.jsonl").read_text().splitlines():
        if not line.strip():
            continue
        trial = json.loads(line)
        h = hover_of_trajectory(folder / trial["trajectory"], params)
        rows.append({"seed": trial["seed"], "success": trial["success"], **h.as_dict()})
    return rows


def attention_while_hovering(path: str | Path, params: HoverParams = DEFAULT) -> dict | None:
    """Where a trial's policy looked while it hovered and while it did not.

    ``uaf eval`` stores, for a vision policy, each action's share of the decoder's attention per
    token group (``attention``, ``attention_groups`` in the trajectory file; the action at tick
    ``k`` was predicted from the observation of tick ``k``). This averages those shares over the
    ticks the detector marks as hovering and over the others.

    Returns:
        ``{"hovered", "groups", "hovering", "other"}`` (the two are ``{group: mean share}``, ``None``
        where there are no such ticks), or ``None`` for a trajectory without attention (the operator,
        the privileged rung, an evaluation made before attention was recorded).
    """
    z = np.load(path)
    if "attention" not in z.files:
        return None
    h = _hover_of_arrays(z, path, params)
    a, groups = z["attention"], [str(g) for g in z["attention_groups"]]
    frames = h.frames[: len(a)]

    def mean(mask):
        return {g: float(v) for g, v in zip(groups, a[mask].mean(axis=0))} if mask.any() else None

    return {"hovered": h.hovered, "groups": groups, "hovering": mean(frames), "other": mean(~frames)}
