"""The two transport modes of ``sort_cans`` and what averaging them would do.

In ``sort_cans`` the colour of a can decides its box, so a hand carries the
can in the same place of the row along one of two paths: to the box on its
own side, or across the body to the other box. The paper's mode-averaging
failure is a policy that does not commit to one of them and follows their
mean instead. This module measures that mean against the demonstrations:

* :func:`operator_carries` runs the emulated operator (no cameras) and keeps
  the path of the carried can, from lift-off to release, for one can of the
  row over many trials;
* :func:`transport_modes` resamples the carries in normalised time, groups
  them by box, and compares each mode's mean and the pointwise mean of the
  two modes (the path an averaging policy would take) with the
  demonstrations' envelope and with the obstacles: the box rims and the cans
  standing in the boxes and in the row.

The carried can is treated as an upright cylinder hanging below the hand, so
the clearance of a path is the distance between that cylinder and the
nearest rim (an axis-aligned box) or standing can (a cylinder); a negative
clearance is a collision.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uaf_mini.sim import scene

#: The operator's phases from lift-off to release.
CARRY_PHASES = ("lift", "transport", "lower", "settle")
#: Points per carry after resampling in normalised time.
N_POINTS = 100


@dataclass
class Carry:
    """The path of one carried can.

    Attributes:
        seed: Trial seed.
        side: The hand that carried it.
        box: The box it went to (``box_red`` or ``box_green``).
        path: Centre of the can (T, 3), from lift-off to release.
        obstacles: The cans standing elsewhere when the carry began, as
            ``(x, y, z_bottom, z_top)`` rows (the row and the boxes).
    """

    seed: int
    side: str
    box: str
    path: np.ndarray
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))


def operator_carries(seeds, can_index: int = 0, n_cans: int | None = None, scale: str | None = None):
    """Run the operator on each seed and keep the carry of one can of the row.

    Args:
        seeds: Trial seeds.
        can_index: Which can of the row (0 is the robot's leftmost).
        n_cans: Cans per trial (default: the scale's).
        scale: The scale (default: the current one).

    Returns:
        A list of :class:`Carry`, one per seed, and the environment's rim
        boxes as an array of ``(centre xyz, half-size xyz)`` rows (R, 6).
    """
    import uaf_mini
    from uaf_mini.rollout import rollout
    from uaf_mini.teleop.operator import OperatorAgent

    opts = {} if n_cans is None else {"n_cans": n_cans}
    env = uaf_mini.make_env("sort_cans", scale=scale, render_cameras=False, **opts)
    try:
        if can_index >= env.n_cans:
            raise ValueError(f"can_index {can_index} is not a can of a {env.n_cans}-can trial")
        m = env.model
        env.reset(seed=0)  # the rims' world poses are known once the model has been forwarded
        rims = np.array(
            [
                np.r_[env.data.geom_xpos[g], m.geom_size[g]]
                for g in range(m.ngeom)
                if "_rim_" in (m.geom(g).name or "")
            ]
        )
        agent = OperatorAgent(env)
        carries = []
        for seed in seeds:
            rec: dict = {"path": [], "obstacles": None}

            def watch(obs, action, info, rec=rec):
                op = agent.operator
                if op is None or op.object_index != can_index:
                    return
                if op.phase in CARRY_PHASES:
                    if rec["obstacles"] is None:
                        rec["obstacles"] = _standing_cans(env, exclude=can_index)
                    rec["path"].append(env.data.xpos[m.body(f"can_{can_index}").id].copy())

            rollout(env, agent, int(seed), callback=watch)
            p = env.task.progress[can_index]
            rec["path"] = np.array(rec["path"])
            carries.append(Carry(int(seed), p.side, p.box, rec["path"], rec["obstacles"]))
    finally:
        env.close()
    return carries, rims


def _standing_cans(env, exclude: int) -> np.ndarray:
    rows = []
    for i, p in enumerate(env.task.progress):
        if i == exclude:
            continue
        c = env.data.xpos[env.model.body(p.name).id]
        if c[2] < scene.TABLE_TOP - 0.05:  # a can off the table
            continue
        rows.append([c[0], c[1], c[2] - scene.CAN_HALF_HEIGHT, c[2] + scene.CAN_HALF_HEIGHT])
    return np.array(rows).reshape(-1, 4)


def resample(path: np.ndarray, n: int = N_POINTS) -> np.ndarray:
    """A path (T, 3) at ``n`` points evenly spaced in normalised time."""
    path = np.asarray(path, dtype=float)
    t = np.linspace(0.0, 1.0, len(path))
    u = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(u, t, path[:, k]) for k in range(path.shape[1])], axis=1)


def clearance(centres: np.ndarray, rims: np.ndarray, cans: np.ndarray = None) -> np.ndarray:
    """Distance (m) from a carried upright can at each centre to the nearest obstacle.

    Args:
        centres: Centres of the carried can (T, 3).
        rims: Axis-aligned boxes as ``(centre xyz, half-size xyz)`` rows.
        cans: Standing cans as ``(x, y, z_bottom, z_top)`` rows.

    Returns:
        The clearance per point (T,); negative where the can would overlap
        an obstacle.
    """
    c = np.asarray(centres, dtype=float)
    r, h = scene.CAN_RADIUS, scene.CAN_HALF_HEIGHT
    zb, zt = c[:, 2] - h, c[:, 2] + h
    best = np.full(len(c), np.inf)
    for box in np.asarray(rims).reshape(-1, 6):
        lo, hi = box[:3] - box[3:], box[:3] + box[3:]
        dxy = np.linalg.norm(np.maximum(np.maximum(lo[:2] - c[:, :2], c[:, :2] - hi[:2]), 0.0), axis=1) - r
        dz = np.maximum(np.maximum(lo[2] - zt, zb - hi[2]), 0.0)
        best = np.minimum(best, _combine(dxy, dz))
    for can in np.asarray(cans if cans is not None else np.zeros((0, 4))).reshape(-1, 4):
        dxy = np.linalg.norm(c[:, :2] - can[:2], axis=1) - 2 * r
        dz = np.maximum(np.maximum(can[2] - zt, zb - can[3]), 0.0)
        best = np.minimum(best, _combine(dxy, dz))
    return best


def _combine(dxy: np.ndarray, dz: np.ndarray) -> np.ndarray:
    # apart sideways and in height: the corner distance; overlapping in height: the sideways gap
    return np.where(dz > 0, np.where(dxy > 0, np.hypot(dxy, dz), dz), dxy)


@dataclass
class ModeComparison:
    """Each transport mode, their pointwise mean and how they clear the obstacles.

    Attributes:
        modes: Box -> the resampled carries of that mode (K, N, 3).
        mode_means: Box -> the mean path of the mode (N, 3).
        average: The pointwise mean of the two mode means (N, 3): the path
            of a policy that averages the modes.
        outside: Distance (m) from each point of ``average`` to the nearest
            demonstrated point of either mode at the same normalised time
            (N,); larger than the modes' spread means outside the envelope.
        spread: The largest distance (m) of any carry from its mode's mean.
        clearance: Box (or ``"average"``) -> the smallest clearance (m)
            along the path, over the carries of the mode (for the average:
            against every carry's obstacles).
    """

    modes: dict
    mode_means: dict
    average: np.ndarray
    outside: np.ndarray
    spread: float
    clearance: dict


def transport_modes(carries, rims, n: int = N_POINTS) -> ModeComparison:
    """Compare the two transport modes of one can and their pointwise mean.

    Args:
        carries: :class:`Carry` objects of one can of the row, from
            :func:`operator_carries`; both boxes must occur.
        rims: The rim boxes from :func:`operator_carries`.
        n: Points per resampled path.
    """
    boxes = sorted({c.box for c in carries})
    if len(boxes) != 2:
        raise ValueError(
            f"the carries go to {boxes or 'no box'}; both boxes are needed to compare the two modes "
            "(use more seeds)"
        )
    modes = {b: np.stack([resample(c.path, n) for c in carries if c.box == b]) for b in boxes}
    means = {b: v.mean(axis=0) for b, v in modes.items()}
    average = 0.5 * (means[boxes[0]] + means[boxes[1]])
    demo = np.concatenate(list(modes.values()))  # (K, N, 3)
    outside = np.linalg.norm(demo - average[None], axis=2).min(axis=0)
    spread = max(float(np.linalg.norm(v - means[b][None], axis=2).max()) for b, v in modes.items())
    clear = {}
    for b in boxes:
        clear[b] = min(
            float(clearance(resample(c.path, n), rims, c.obstacles).min()) for c in carries if c.box == b
        )
    clear["average"] = min(float(clearance(average, rims, c.obstacles).min()) for c in carries)
    return ModeComparison(modes, means, average, outside, spread, clear)
