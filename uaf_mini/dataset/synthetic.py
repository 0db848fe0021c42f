"""Small synthetic master datasets for tests, benchmarks and smoke-scale chapters.

:func:`make_synthetic_master_dataset` writes a LeRobotDataset in the exact
master layout (:mod:`uaf_mini.layout`) without the simulator: the data are
learnable but not physical, so tests of the loader and of training run in
seconds.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from uaf_mini import layout
from uaf_mini.ablation.masking import VIDEO_BACKEND


def make_synthetic_master_dataset(
    root: str | Path,
    n_episodes: int = 4,
    frames_per_episode: int = 30,
    image_size: tuple[int, int] = (24, 32),
    fps: int = 10,
    seed: int = 0,
    use_videos: bool = False,
    task: str = "synthetic reach",
    repo_id: str | None = None,
) -> Path:
    """Write a small master-layout LeRobotDataset with learnable synthetic data.

    Not a simulation: each episode draws a random 2-D goal; the 30-D action
    moves smoothly from a start pose towards a goal-dependent pose, the state
    follows the action with a one-step lag (plus velocities, torques and
    pressures derived from it), and every camera shows a coloured square whose
    position encodes the goal and the phase of the motion. A policy can thus
    learn the action from the images and the state, which makes the data
    suitable for tests, benchmarks and smoke-scale book chapters.

    Args:
        root: Folder to create (must not exist).
        n_episodes: Number of episodes.
        frames_per_episode: Frames per episode (all episodes have this length).
        image_size: ``(height, width)`` of the six cameras.
        fps: Frame rate written to the metadata.
        seed: Random seed.
        use_videos: Store the cameras as videos instead of PNG images.
        task: Task string stored with every frame.
        repo_id: Repository id (default ``synthetic/<folder>``).

    Returns:
        ``root`` as a ``Path``.
    """
    import datasets

    root = Path(root)
    rng = np.random.default_rng(seed)
    bars_were_on = datasets.utils.logging.is_progress_bar_enabled()
    datasets.utils.logging.disable_progress_bar()  # one "Map" bar per episode otherwise
    ds = _create(root, repo_id, fps, image_size, use_videos)
    basis = rng.normal(0.0, 0.5, size=(2, layout.ACTION_DIM)).astype(np.float32)
    offset = rng.normal(0.0, 0.2, size=layout.ACTION_DIM).astype(np.float32)
    try:
        for _ in range(n_episodes):
            goal = rng.uniform(-1.0, 1.0, size=2).astype(np.float32)
            target = offset + goal @ basis
            prev = offset.copy()
            prev_vel = np.zeros_like(prev)
            for t in range(frames_per_episode):
                phase = t / max(1, frames_per_episode - 1)
                smooth = 0.5 - 0.5 * math.cos(math.pi * phase)
                action = (offset + smooth * (target - offset)).astype(np.float32)
                vel = (action - prev) * fps
                state = _state(prev, prev_vel, vel, smooth, rng)
                frame = {layout.STATE_KEY: state, layout.ACTION_KEY: action, "task": task}
                for ci, cam in enumerate(layout.CAMERAS):
                    frame[layout.image_key(cam)] = _image(ci, goal, smooth, image_size)
                ds.add_frame(frame)
                prev_vel = vel
                prev = action
            ds.save_episode()
    finally:
        ds.finalize()
        if bars_were_on:
            datasets.utils.logging.enable_progress_bar()
    return root


def _create(root: Path, repo_id: str | None, fps: int, image_size: tuple[int, int], use_videos: bool):
    """The empty master-layout LeRobotDataset at ``root``."""
    from lerobot.datasets import LeRobotDataset

    h, w = image_size
    if use_videos and min(h, w) < 24:
        # SVT-AV1 (lerobot's default codec) crashed the encoder process on 16x16 frames.
        raise ValueError(f"video datasets need frames of at least 24x24 pixels, got {h}x{w}")
    return LeRobotDataset.create(
        repo_id or f"synthetic/{root.name}",
        fps=fps,
        features=layout.dataset_features(image_size, use_videos=use_videos),
        root=root,
        robot_type=layout.ROBOT_TYPE,
        use_videos=use_videos,
        video_backend=VIDEO_BACKEND,
    )


def _state(
    prev: np.ndarray, prev_vel: np.ndarray, vel: np.ndarray, smooth: float, rng: np.random.Generator
) -> np.ndarray:
    """The state of one frame: the previous action as joint positions, velocities, torques, pressures."""
    state = np.zeros(layout.STATE_DIM, np.float32)
    for part in layout.PARTS:
        state[layout.state_slice(part, "qpos")] = prev[layout.action_slice(part)]
    for part in layout.PARTS[:4]:
        ac = layout.action_slice(part)
        state[layout.state_slice(part, "qvel")] = vel[ac]
        state[layout.state_slice(part, "torque")] = 0.1 * (vel[ac] - prev_vel[ac]) + 0.05 * prev[ac]
    for part in ("left_hand", "right_hand"):
        grip = float(np.clip(smooth * 2 - 0.5, 0, 1))
        state[layout.state_slice(part, "pressure")] = grip * (1 + 0.1 * rng.normal(size=layout.N_PRESSURE))
    return state


def _image(ci: int, goal: np.ndarray, smooth: float, image_size: tuple[int, int]) -> np.ndarray:
    """Camera ``ci``'s frame: a square whose place encodes the goal and the phase, on a faint grid."""
    h, w = image_size
    yy, xx = np.mgrid[0:h, 0:w]
    side = max(2, min(h, w) // 5)
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 2] = 40 + 20 * ci
    cy = int((0.5 + 0.35 * goal[0] * (1 - 0.5 * smooth)) * (h - side))
    cx = int((0.1 + 0.8 * smooth) * (w - side)) if ci % 2 == 0 else int((0.5 + 0.35 * goal[1]) * (w - side))
    cy, cx = int(np.clip(cy, 0, h - side)), int(np.clip(cx, 0, w - side))
    img[cy : cy + side, cx : cx + side, 0] = 255
    img[cy : cy + side, cx : cx + side, 1] = int(128 + 100 * goal[1])
    img[..., 1] = np.maximum(img[..., 1], ((xx + yy + 7 * ci) % 16 == 0) * 60).astype(np.uint8)
    return img
