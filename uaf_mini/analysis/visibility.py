"""What each camera shows of the object being handled, phase by phase.

The paper's first finding rests on the active camera keeping the target in
sight and large. :func:`phase_visibility` measures that in the simulator: it
lets the emulated operator demonstrate a task and, at every control tick,
renders MuJoCo's segmentation image of each dataset camera twice -- as it is,
and with the robot's own geoms hidden -- to get, for the object being
handled,

* ``pixels``: how many pixels show it;
* ``centre_dist``: how far the centroid of those pixels lies from the image
  centre, as a fraction of the half-diagonal (0: centre, 1: a corner);
* ``occluded``: the fraction of the object's unoccluded footprint that the
  robot (mostly the hand) hides.

Ticks are grouped into the phases of :data:`PHASES`; the figure in the
"Simulated G1" chapter shows the means. Nothing here changes the simulation:
the renders are extra views of the same state.
"""

from __future__ import annotations

import mujoco
import numpy as np

from uaf_mini import layout

#: Measured phases and the operator segments that belong to each.
PHASES: dict[str, tuple[str, ...]] = {
    "reset": (),  # the first tick only
    "search": ("search",),
    "approach": ("approach",),
    "pre-grasp": ("descend",),
    "grasp": ("grasp",),
    "transport": ("lift", "transport"),
    "place": ("lower", "settle", "release"),
}
_HIDDEN_GROUP = 5  # a geom group no camera shows: the robot goes there for the unoccluded render


def _segment(renderer: mujoco.Renderer, data, camera: str, option=None) -> np.ndarray:
    renderer.update_scene(data, camera=camera, scene_option=option)
    out = renderer.render()
    return np.where(out[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), out[..., 0], -1)


def _phase_of(segment: str) -> str | None:
    return next((p for p, segs in PHASES.items() if segment in segs), None)


def phase_visibility(env, seeds, image_size: tuple[int, int] | None = None, every: int = 1) -> list[dict]:
    """Per tick, camera and handled object: pixels, distance from the centre, occlusion by the robot.

    Args:
        env: A :class:`uaf_mini.env.G1TaskEnv` (made with ``render_cameras=False``
            is fine: the segmentation renders are separate).
        seeds: Trial seeds; each runs one operator demonstration.
        image_size: ``(height, width)`` of the renders (default: the env's).
        every: Measure every this many ticks (the reset tick is always measured).

    Returns:
        One dict per measured tick and camera: ``seed``, ``tick``, ``phase``,
        ``camera``, ``object``, ``pixels``, ``unoccluded_pixels``,
        ``centre_dist`` (``nan`` when nothing is visible) and ``occluded``
        (``nan`` when the object is outside the view).
    """
    from uaf_mini.teleop.operator import EmulatedOperator

    h, w = image_size or env.image_size
    renderer = mujoco.Renderer(env.model, h, w)
    renderer.enable_segmentation_rendering()
    robot_geoms = np.array(sorted(env.task.robot_geom_side) + [env.model.geom("head").id])
    saved_groups = env.model.geom_group[robot_geoms].copy()
    hidden = mujoco.MjvOption()
    hidden.geomgroup[_HIDDEN_GROUP] = 0
    yy, xx = np.mgrid[0:h, 0:w]
    half_diag = np.hypot((h - 1) / 2, (w - 1) / 2)
    rows: list[dict] = []
    try:
        for seed in seeds:
            env.reset(seed=int(seed))
            op = EmulatedOperator(env, seed=int(seed))
            op.reset()
            for tick in range(100_000):
                action = op.act()
                phase = "reset" if tick == 0 else _phase_of(op.phase)
                if phase is not None and (tick == 0 or tick % every == 0):
                    target = env.task.progress[min(op.object_index or 0, len(env.task.progress) - 1)].name
                    gid = env.task.obj_geom[target]
                    for cam in layout.CAMERAS:
                        ids = _segment(renderer, env.data, cam)
                        env.model.geom_group[robot_geoms] = _HIDDEN_GROUP
                        bare = _segment(renderer, env.data, cam, hidden)
                        env.model.geom_group[robot_geoms] = saved_groups
                        mask = ids == gid
                        n, n_bare = int(mask.sum()), int((bare == gid).sum())
                        dist = (
                            float(np.hypot(yy[mask].mean() - (h - 1) / 2, xx[mask].mean() - (w - 1) / 2))
                            / half_diag
                            if n
                            else float("nan")
                        )
                        rows.append(
                            {
                                "seed": int(seed),
                                "tick": tick,
                                "phase": phase,
                                "camera": cam,
                                "object": target,
                                "pixels": n,
                                "unoccluded_pixels": n_bare,
                                "centre_dist": dist,
                                "occluded": 1.0 - n / n_bare if n_bare else float("nan"),
                            }
                        )
                if op.done:
                    break
                _, _, terminated, truncated, _ = env.step(action)
                if terminated or truncated:
                    break
    finally:
        env.model.geom_group[robot_geoms] = saved_groups
        renderer.close()
    return rows


def summarize(rows: list[dict]):
    """Means per phase and camera (a pandas DataFrame with one row per phase and camera)."""
    import pandas as pd

    df = pd.DataFrame(rows)
    order = [p for p in PHASES if p in set(df.phase)]
    out = (
        df.groupby(["phase", "camera"])[["pixels", "centre_dist", "occluded"]]
        .mean()
        .reset_index()
        .assign(phase=lambda d: pd.Categorical(d.phase, order, ordered=True))
        .sort_values(["phase", "camera"])
    )
    return out.reset_index(drop=True)
