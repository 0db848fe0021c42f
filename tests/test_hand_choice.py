"""diagnostics.hand_choice reads which hand went for the cube from logged trajectories."""

from __future__ import annotations

import numpy as np

from uaf_mini.evaluation.diagnostics import hand_choice


def _trial(folder, seed, cube_y, moving, other=None):
    """One trial: the ``moving`` hand goes to 1 cm above the cube, ``other`` (if given) to that point."""
    t = np.arange(50) * 0.1
    cube = np.tile([0.3, cube_y, 0.77], (50, 1))
    home = {"left": np.array([0.2, 0.2, 0.9]), "right": np.array([0.2, -0.2, 0.9])}
    ee = {s: np.tile(home[s], (50, 1)) for s in home}
    ee[moving] = home[moving] + np.linspace(0, 1, 50)[:, None] * (cube[0] + [0, 0, 0.01] - home[moving])
    if other is not None:
        s = "right" if moving == "left" else "left"
        ee[s] = home[s] + np.linspace(0, 1, 50)[:, None] * (np.asarray(other) - home[s])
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


def test_hand_choice_reports_both_hands_when_the_idle_one_moves_as_well(tmp_path):
    traj = tmp_path / "trajectories"
    traj.mkdir()
    # the left hand reaches the cube on the left; the right one goes 30 cm out as well
    _trial(traj, 1, 0.12, "left", other=[0.35, 0.02, 0.95])
    # the right hand goes only 3 cm: the left one is still the moving hand
    _trial(traj, 2, 0.12, "left", other=[0.2, -0.17, 0.9])
    rows = {r["seed"]: r for r in hand_choice(tmp_path)}
    assert rows[1]["moving_hand"] == "both" and not rows[1]["right_hand"]
    assert rows[1]["moved_m"]["right"] > 0.1
    assert abs(rows[1]["closest_m"] - 0.01) < 1e-9  # of the hand that came closer (the left)
    assert np.allclose(rows[1]["reach_xy"], [0.3, 0.12])
    assert rows[2]["moving_hand"] == "left" and rows[2]["right_hand"]


def test_hand_choice_does_not_call_two_idle_hands_both(tmp_path):
    traj = tmp_path / "trajectories"
    traj.mkdir()
    # the left hand goes 2 cm toward the cube, the right one 1.5 cm: neither reaches
    _trial(traj, 1, 0.12, "right", other=[0.2, 0.18, 0.9])
    z = dict(np.load(traj / "seed_1.npz"))
    z["ee_right"] = z["ee_right"][0] + np.linspace(0, 1, 50)[:, None] * [0.0, 0.015, 0.0]
    np.savez(traj / "seed_1.npz", **z)
    (row,) = hand_choice(tmp_path)
    assert row["moving_hand"] == "left" and row["right_hand"]


def _carry(start, drop, n=60):
    """A can lifted 15 cm from ``start``, carried over and set down at ``drop``."""
    up = np.linspace(start, start + [0, 0, 0.15], n // 3)
    over = np.linspace(up[-1], np.r_[drop[:2], start[2] + 0.15], n // 3)
    down = np.linspace(over[-1], np.r_[drop[:2], start[2] + 0.005], n - 2 * (n // 3))
    return np.concatenate([up, over, down])


def test_can_drops_classifies_where_each_carried_can_came_down(tmp_path):
    import uaf_mini
    from uaf_mini.evaluation.diagnostics import can_drops
    from uaf_mini.sim import scene

    env = uaf_mini.make_env("sort_cans", scale="smoke", render_cameras=False, n_cans=2)
    traj = tmp_path / "trajectories"
    traj.mkdir()
    want = {}
    for seed, target in ((7, "correct box"), (8, "between the boxes"), (9, "wrong box")):
        env.reset(seed=seed)
        colour = env.episode_meta["colours"][0]
        start = np.array(env.episode_meta["object_positions"][0])
        own = np.array(scene.SORT_BOXES[colour][0])
        other = np.array(scene.SORT_BOXES["green" if colour == "red" else "red"][0])
        drop = {"correct box": own, "between the boxes": np.array([own[0], 0.0]), "wrong box": other}[target]
        can0 = _carry(start, drop)
        can1 = np.tile(env.episode_meta["object_positions"][1], (len(can0), 1))  # never lifted
        np.savez(
            traj / f"seed_{seed}.npz", t=np.arange(len(can0)) * 0.1, object_can_0=can0, object_can_1=can1
        )
        want[seed] = target
    env.close()
    rows = can_drops(tmp_path, scale="smoke")
    assert [r["can"] for r in rows] == [0, 0, 0]  # the can that stayed in the row is not reported
    assert {r["seed"]: r["where"] for r in rows} == want
