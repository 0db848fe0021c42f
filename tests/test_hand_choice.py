"""diagnostics.hand_choice reads which hand went for the cube from logged trajectories."""

from __future__ import annotations

import numpy as np

from uaf_mini.diagnostics import hand_choice


def _trial(folder, seed, cube_y, moving):
    t = np.arange(50) * 0.1
    cube = np.tile([0.3, cube_y, 0.77], (50, 1))
    home = {"left": np.array([0.2, 0.2, 0.9]), "right": np.array([0.2, -0.2, 0.9])}
    ee = {s: np.tile(home[s], (50, 1)) for s in home}
    ee[moving] = home[moving] + np.linspace(0, 1, 50)[:, None] * (cube[0] + [0, 0, 0.01] - home[moving])
    np.savez(folder / f"seed_{seed}.npz", t=t, ee_left=ee["left"], ee_right=ee["right"], object_cube=cube)


def test_hand_choice_reports_side_hand_and_reach(tmp_path):
    traj = tmp_path / "trajectories"
    traj.mkdir()
    _trial(traj, 1, 0.12, "left")  # correct hand
    _trial(traj, 2, -0.10, "left")  # the left hand reaches across for a cube on the right
    rows = {r["seed"]: r for r in hand_choice(tmp_path)}
    assert rows[1]["cube_side"] == "left" and rows[1]["moving_hand"] == "left" and rows[1]["right_hand"]
    assert abs(rows[1]["closest_m"] - 0.01) < 1e-9
    assert rows[2]["cube_side"] == "right" and rows[2]["moving_hand"] == "left" and not rows[2]["right_hand"]
    assert np.allclose(rows[2]["reach_xy"], [0.3, -0.10])
