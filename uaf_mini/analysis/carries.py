"""Every carried can of a ``sort_cans`` evaluation, measured against the operator's two transport modes.

The boxes stand side by side in front of the can row (red on the robot's left, green on its right,
sharing one wall), so every carry enters the boxes over their far rim, the line
:data:`FAR_RIM_X`. Where a carry crosses that line says which mode it follows: the operator's carries
to the red box cross it in one band of the lateral coordinate, those to the green box in another,
and a policy that averages the two modes crosses it in the gap between the bands, over the shared
wall. For each carry this module gives:

* ``rim_y``: the lateral position (m) where the carried can crosses the far rim;
* ``min_clearance_m``: the smallest clearance of the carried can (an upright cylinder) to the box
  rims and to the cans standing when the carry began (:func:`uaf_mini.analysis.modes.clearance`;
  negative is a collision);
* ``mode``: ``box_red`` or ``box_green`` (inside that mode's band of the operator), ``between the
  modes`` (in the gap between the bands), ``outside`` (beyond both) or ``no crossing`` (the can never
  reached the rim).

A carry is the first stretch of a trial during which the can is lifted more than ``lift_m`` above
its start.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uaf_mini.analysis.modes import clearance
from uaf_mini.sim import scene

#: The far rim of both sort boxes (m, along x): the line every carry from the row crosses.
FAR_RIM_X = max(c[0] + h[0] for c, h in scene.SORT_BOXES.values()) + scene.BOX_WALL
#: The side of the robot (sign of y) of each box.
BOX_SIDE = {f"box_{colour}": float(np.sign(centre[1])) for colour, (centre, _) in scene.SORT_BOXES.items()}
MODES = tuple(sorted(BOX_SIDE))


@dataclass(frozen=True)
class CanCarry:
    """One carried can of one trial.

    Attributes:
        seed: Trial seed.
        can: Index of the can in the row.
        path: The can's centre (T, 3) while it is carried.
        start_s: When the carry began.
        obstacles: The other cans standing when it began, as ``(x, y, z_bottom, z_top)`` rows.
    """

    seed: int
    can: int
    path: np.ndarray
    start_s: float
    obstacles: np.ndarray


def carries_of_trajectory(z, seed: int, lift_m: float = 0.03) -> list[CanCarry]:
    """The carried cans of one trial's trajectory (``trajectories/seed_<s>.npz`` of a ``sort_cans`` eval).

    Raises:
        ValueError: The trajectory holds no can.
    """
    names = sorted(
        (k for k in z.files if k.startswith("object_can_")), key=lambda k: int(k.rsplit("_", 1)[1])
    )
    if not names:
        raise ValueError("the trajectory holds no can (object_can_*); carries are measured on sort_cans")
    t = np.asarray(z["t"], dtype=float)
    cans = {int(k.rsplit("_", 1)[1]): np.asarray(z[k], dtype=float) for k in names}
    out = []
    for i, p in cans.items():
        up = p[:, 2] > p[0, 2] + lift_m
        if not up.any():
            continue
        a = int(np.argmax(up))
        b = a + int(np.argmax(~up[a:])) if (~up[a:]).any() else len(t)
        standing = [
            [q[a, 0], q[a, 1], q[a, 2] - scene.CAN_HALF_HEIGHT, q[a, 2] + scene.CAN_HALF_HEIGHT]
            for j, q in cans.items()
            if j != i and abs(q[a, 2] - q[0, 2]) < lift_m
        ]
        out.append(CanCarry(int(seed), i, p[a:b], float(t[a]), np.array(standing).reshape(-1, 4)))
    return out


def rim_crossing_y(path: np.ndarray, x_rim: float = FAR_RIM_X) -> float | None:
    """The lateral position where a path from the row first crosses the far rim line (``None``: never)."""
    path = np.asarray(path, dtype=float)
    inside = path[:, 0] <= x_rim
    if not inside.any():
        return None
    k = int(np.argmax(inside))
    if k == 0:
        return float(path[0, 1])
    (x0, y0), (x1, y1) = path[k - 1, :2], path[k, :2]
    f = (x0 - x_rim) / (x0 - x1) if x0 != x1 else 1.0
    return float(y0 + f * (y1 - y0))


def sort_rims() -> np.ndarray:
    """The rims of the two sort boxes as ``(centre xyz, half-size xyz)`` rows, from the compiled scene."""
    import mujoco

    spec, _ = scene.build_spec("sort_cans", n_cans=1, image_size=(8, 8))
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return np.array(
        [np.r_[d.geom_xpos[g], m.geom_size[g]] for g in range(m.ngeom) if "_rim_" in (m.geom(g).name or "")]
    )


def measure(carry: CanCarry, rims: np.ndarray) -> dict:
    """``rim_y`` and ``min_clearance_m`` of one carry."""
    return {
        "seed": carry.seed,
        "can": carry.can,
        "start_s": carry.start_s,
        "rim_y": rim_crossing_y(carry.path),
        "min_clearance_m": float(clearance(carry.path, rims, carry.obstacles).min()),
    }


def operator_bands(rows: list[dict]) -> dict[str, tuple[float, float]]:
    """Per mode, the band of ``rim_y`` the operator's carries cross the rim in (their min and max).

    Args:
        rows: :func:`measure` rows of the operator's carries.

    Raises:
        ValueError: A mode that no operator carry follows.
    """
    ys = np.array([r["rim_y"] for r in rows if r["rim_y"] is not None])
    bands = {}
    for mode, side in BOX_SIDE.items():
        own = ys[np.sign(ys) == side]
        if not own.size:
            raise ValueError(
                f"no operator carry crosses the rim towards {mode}; evaluate the operator on more trials"
            )
        bands[mode] = (float(own.min()), float(own.max()))
    return bands


def classify(rim_y: float | None, bands: dict[str, tuple[float, float]]) -> str:
    """Which mode a carry follows, from where it crosses the rim (see the module docs)."""
    if rim_y is None:
        return "no crossing"
    for mode, (lo, hi) in bands.items():
        if lo <= rim_y <= hi:
            return mode
    (lo_a, hi_a), (lo_b, hi_b) = sorted(bands.values())
    if hi_a < rim_y < lo_b:
        return "between the modes"
    return "outside"


def carries_of_evaluation(folder: str | Path, rims: np.ndarray, bands: dict | None = None) -> list[dict]:
    """:func:`measure` for every carry of a ``sort_cans`` evaluation folder (with ``mode`` when ``bands``)."""
    folder = Path(folder)
    paths = sorted(folder.glob("trajectories/seed_*.npz"))
    if not paths:
        raise ValueError(f"{folder} has no trajectories/seed_*.npz; evaluate with `uaf eval` to write them")
    rows = []
    for p in paths:
        seed = int(p.stem.split("_")[1])
        for c in carries_of_trajectory(np.load(p), seed):
            row = measure(c, rims)
            if bands is not None:
                row["mode"] = classify(row["rim_y"], bands)
            rows.append(row)
    return rows


def _per_trial(folder: str | Path, rows: list[dict], counted) -> tuple[np.ndarray, np.ndarray]:
    """Per trajectory file of ``folder``, in seed order: the carries of ``rows`` for which ``counted``
    holds, and all its carries (0 of 0 for a trial that carried nothing)."""
    seeds = sorted(int(p.stem.split("_")[1]) for p in Path(folder).glob("trajectories/seed_*.npz"))
    num = {s: 0 for s in seeds}
    total = {s: 0 for s in seeds}
    for r in rows:
        total[r["seed"]] += 1
        num[r["seed"]] += bool(counted(r))
    return np.array([num[s] for s in seeds]), np.array([total[s] for s in seeds])


def mode_counts(folder: str | Path, rims: np.ndarray, bands: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per trial of a ``sort_cans`` evaluation, the carries between the modes and all its carries.

    Every trial counts, also one that carried nothing (0 of 0), so that a fraction over trials is
    resampled by trial (:func:`uaf_mini.analysis.stats.nested_ratio_bootstrap`).

    Returns:
        ``(between, carries)``: two integer arrays, one entry per trajectory file, in seed order.
    """
    rows = carries_of_evaluation(folder, rims, bands)
    return _per_trial(folder, rows, lambda r: r["mode"] == "between the modes")


def contact_counts(folder: str | Path, rims: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per trial of a ``sort_cans`` evaluation, the carries that touch a rim or a standing can
    (``min_clearance_m`` below 0) and all its carries, as :func:`mode_counts` counts them.

    Returns:
        ``(touching, carries)``: two integer arrays, one entry per trajectory file, in seed order.
    """
    return _per_trial(folder, carries_of_evaluation(folder, rims), lambda r: r["min_clearance_m"] < 0)
