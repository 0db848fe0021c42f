"""Where does a policy fail? The open-loop rung of the diagnostic ladder.

Before tuning a recipe, find out *where* the failure lies:

1. **Open loop**: on recorded frames, how far is the policy's action from the
   operator's, per body part, in radians (:func:`open_loop_errors`)? A policy
   that cannot even reproduce the demonstrations' actions on their own states
   will not do so in closed loop.
2. **Closed loop**: the same policy in the simulator (:mod:`uaf_mini.evaluation.evaluate`),
   where errors compound.

The error is measured on the first action of each predicted chunk -- the one
a policy without ensembling executes first -- against the recorded action of
that frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from uaf_mini import layout


@torch.no_grad()
def open_loop_errors(
    checkpoint: str | Path,
    dataset_root: str | Path,
    episodes: Sequence[int] | None = None,
    max_frames: int = 2000,
    batch_size: int = 32,
    seed: int = 0,
) -> dict:
    """Mean absolute action error of a checkpoint on recorded frames, per body part.

    Args:
        checkpoint: A checkpoint folder (loaded with plain lerobot through
            :class:`uaf_mini.evaluation.runner.PolicyRunner`).
        dataset_root: The master dataset the frames come from.
        episodes: Episodes to use (default: all).
        max_frames: At most this many frames (a fixed random subset).
        batch_size: Frames per forward pass.
        seed: Seed of the subset.

    Returns:
        ``{"frames": n, "per_part_rad": {part: error}, "per_joint_rad": array}``;
        errors are mean absolute differences in the action's units (rad).
    """
    from uaf_mini.evaluation.runner import PolicyRunner
    from uaf_mini.learn.loader import MaskedDataset

    runner = PolicyRunner(checkpoint)
    data = MaskedDataset(
        dataset_root, runner.cfg, episodes=episodes, verbose=False, image_size=runner.image_size
    )
    rows = np.arange(len(data))
    if len(rows) > max_frames:
        rows = np.sort(np.random.default_rng(seed).choice(rows, max_frames, replace=False))
    errs = []
    for s in range(0, len(rows), batch_size):
        batch = data.get_batch(rows[s : s + batch_size])
        inputs = {k: batch[k] for k in (*runner.cfg.image_keys, layout.STATE_KEY)}
        chunk = runner.policy.predict_action_chunk(runner.pre(inputs))
        first = runner.post(chunk[:, 0]).reshape(-1, layout.ACTION_DIM).cpu().numpy()
        errs.append(np.abs(first - batch[layout.ACTION_KEY].numpy()))
    err = np.concatenate(errs)
    per_joint = err.mean(axis=0)
    per_part = {p: float(per_joint[layout.action_slice(p)].mean()) for p in layout.PARTS}
    return {"frames": int(len(err)), "per_part_rad": per_part, "per_joint_rad": per_joint}


#: In :func:`hand_choice`, both hands count as moving when the one that moved
#: less went at least this fraction as far from its start as the other (the
#: operator's idle hand stays within a centimetre) and the other went at least
#: :data:`MIN_REACH_M` (a trial in which neither hand goes anywhere is not one
#: that uses both).
BOTH_HANDS_FRACTION = 0.5
MIN_REACH_M = 0.05


def hand_choice(eval_dir: str | Path) -> list[dict]:
    """Which hand went for the cube in each trial of a ``cube_in_box`` evaluation.

    The operator picks the cube with the hand on its side (``y > 0``: left).
    A policy that does not see where the cube is cannot make that choice: it
    tends to use one hand, aimed at where cubes usually are, or to send both
    hands out. This reads the committed trajectories
    (``trajectories/seed_<seed>.npz``) and, per trial, reports the cube's
    side, the hand that moved from its start (``"both"`` when the other hand
    moved at least :data:`BOTH_HANDS_FRACTION` as far), and how close the
    moving hand's pinch point came to the cube.

    Args:
        eval_dir: An evaluation folder written by ``uaf eval`` with trajectories.

    Returns:
        One dict per trial: ``seed``, ``cube_xy``, ``cube_side``, ``moving_hand``
        (``"left"``, ``"right"`` or ``"both"``), ``right_hand`` (only the hand
        on the cube's side moved), ``moved_m`` (each hand's largest distance
        from its start), ``closest_m`` (of the moving hand to the cube; with
        both hands moving, of the one that came closer) and ``reach_xy``
        (where it came closest).
    """
    out = []
    for path in sorted(Path(eval_dir, "trajectories").glob("seed_*.npz")):
        z = np.load(path)
        cube = z["object_cube"][0]
        moved = {s: float(np.linalg.norm(z[f"ee_{s}"] - z[f"ee_{s}"][0], axis=1).max()) for s in layout.SIDES}
        hand = max(moved, key=moved.get)
        both = moved[hand] >= MIN_REACH_M and min(moved.values()) >= BOTH_HANDS_FRACTION * moved[hand]
        dist = {s: np.linalg.norm(z[f"ee_{s}"] - z["object_cube"], axis=1) for s in layout.SIDES}
        near = min(layout.SIDES, key=lambda s: dist[s].min()) if both else hand
        i = int(dist[near].argmin())
        side = "left" if cube[1] > 0 else "right"
        out.append(
            {
                "seed": int(path.stem.split("_")[1]),
                "cube_xy": [float(cube[0]), float(cube[1])],
                "cube_side": side,
                "moving_hand": "both" if both else hand,
                "right_hand": not both and hand == side,
                "moved_m": moved,
                "closest_m": float(dist[near][i]),
                "reach_xy": [float(z[f"ee_{near}"][i, 0]), float(z[f"ee_{near}"][i, 1])],
            }
        )
    return out


#: Where a lifted can came down, in the order of the tables.
DROP_PLACES = ("correct box", "wrong box", "between the boxes", "elsewhere")


def classify_drops(trajectory, colours: Sequence[str]) -> list[dict]:
    """Where each lifted can of one ``sort_cans`` trial came down.

    For every can that rose at least :data:`~uaf_mini.sim.tasks.LIFT_HEIGHT`
    above its start, the place is taken where the can first came down below
    the boxes' rims after its highest point (or where it ended, if it never
    came down): in its own box, in the other box, between the boxes (the can
    overlaps their shared wall), or elsewhere.

    Args:
        trajectory: A trial's logged trajectory (``np.load`` of
            ``trajectories/seed_<s>.npz``, or its dict of arrays), with
            ``object_can_<k>`` of shape ``(T, 3)``.
        colours: The colour of each can in the trial (``env.episode_meta["colours"]``).

    Returns:
        One dict per lifted can: ``can``, ``colour``, ``drop_xy`` and ``where``
        (one of :data:`DROP_PLACES`).
    """
    from uaf_mini.sim import scene
    from uaf_mini.sim.tasks import LIFT_HEIGHT

    rim_top = scene.TABLE_TOP + scene.BOX_HEIGHT + scene.CAN_HALF_HEIGHT  # can centre, bottom at the rims
    shared = scene.BOX_WALL + scene.CAN_RADIUS  # a can centred this close to y = 0 stands on the shared wall
    boxes = _sort_boxes(scene)
    cans = sorted((k for k in trajectory.keys() if k.startswith("object_can_")), key=lambda k: int(k[11:]))
    if len(cans) != len(colours):
        raise ValueError(f"the trajectory holds {len(cans)} cans, but {len(colours)} colours were given")
    out = []
    for k, key in enumerate(cans):
        p = np.asarray(trajectory[key])
        if p[:, 2].max() - p[0, 2] < LIFT_HEIGHT:
            continue  # never lifted
        top = int(p[:, 2].argmax())
        below = np.flatnonzero(p[top:, 2] < rim_top)
        xy = p[top + below[0], :2] if below.size else p[-1, :2]
        inside = {b: bool(np.all(np.abs(xy - c) <= h)) for b, (c, h) in boxes.items()}
        if abs(xy[1]) < shared and scene.TABLE_X[0] < xy[0] < scene.TABLE_X[0] + 0.2:
            where = "between the boxes"
        elif inside[f"box_{colours[k]}"]:
            where = "correct box"
        elif any(inside.values()):
            where = "wrong box"
        else:
            where = "elsewhere"
        out.append({"can": k, "colour": colours[k], "drop_xy": [float(v) for v in xy], "where": where})
    return out


def can_drops(eval_dir: str | Path, scale: str | None = None) -> list[dict]:
    """Where each carried can came down in the trials of a ``sort_cans`` evaluation.

    The operator lowers every can straight into a slot of its box. A policy
    that averages the two transport modes of a hand (to the box on its own
    side, or across the body to the other) brings the can down between the
    boxes, onto their shared wall, or into the wrong box. This reads the
    trajectories (``trajectories/seed_<seed>.npz``), replays each trial's
    reset to learn the cans' colours, and classifies every lifted can with
    :func:`classify_drops`.

    Args:
        eval_dir: An evaluation folder written by ``uaf eval`` with trajectories.
        scale: The scale the evaluation ran at (default: the one in its ``eval.json``).

    Returns:
        One dict per lifted can: ``seed``, ``can``, ``colour``, ``drop_xy``
        and ``where``: ``correct box``, ``wrong box``, ``between the boxes``
        (the can overlaps their shared wall) or ``elsewhere``.
    """
    eval_dir = Path(eval_dir)
    if scale is None:
        from uaf_mini.utils.files import read_json

        scale = read_json(eval_dir / "eval.json", "pass scale= or rerun the evaluation").get("scale")
    paths = sorted(eval_dir.glob("trajectories/seed_*.npz"))
    if not paths:
        raise ValueError(f"{eval_dir} has no trajectories/seed_*.npz; evaluate with `uaf eval` to write them")
    trajectories = {int(p.stem.split("_")[1]): np.load(p) for p in paths}
    n_cans = sum(k.startswith("object_can_") for k in next(iter(trajectories.values())).files)
    colours = trial_colours(list(trajectories), scale, n_cans)
    return [{"seed": s, **d} for s, z in trajectories.items() for d in classify_drops(z, colours[s])]


def trial_colours(seeds: Sequence[int], scale: str, n_cans: int) -> dict[int, list[str]]:
    """The cans' colours of the ``sort_cans`` trials on ``seeds`` (their resets, replayed)."""
    from uaf_mini.env import make_env

    env = make_env("sort_cans", scale=scale, render_cameras=False, n_cans=n_cans)
    try:
        out = {}
        for seed in seeds:
            env.reset(seed=int(seed))
            out[int(seed)] = list(env.episode_meta["colours"])
        return out
    finally:
        env.close()


def _sort_boxes(scene) -> dict:
    return {f"box_{c}": (np.array(centre), np.array(half)) for c, (centre, half) in scene.SORT_BOXES.items()}
