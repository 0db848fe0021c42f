"""The Gymnasium environments, the operator and determinism."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import uaf_mini
from uaf_mini import layout
from uaf_mini.teleop.operator import run_demonstration

SIZE = (32, 40)


@pytest.fixture(scope="module")
def cube_env():
    env = uaf_mini.make_env("cube_in_box", image_size=SIZE, fps=10)
    yield env
    env.close()


def test_spaces_match_the_master_layout(cube_env):
    obs, info = cube_env.reset(seed=3)
    assert set(obs) == {layout.STATE_KEY} | {layout.image_key(c) for c in layout.CAMERAS}
    assert obs[layout.STATE_KEY].shape == (110,) and obs[layout.STATE_KEY].dtype == np.float32
    for c in layout.CAMERAS:
        img = obs[layout.image_key(c)]
        assert img.shape == (*SIZE, 3) and img.dtype == np.uint8
        assert img.std() > 1.0, f"{c} rendered a blank image"
    assert cube_env.observation_space.contains(obs)
    assert cube_env.action_space.shape == (30,)
    for key in ("subtasks", "success", "elapsed_time", "events", "event_counts", "returned_home"):
        assert key in info


def test_registered_ids():
    env = gym.make("uaf_mini/SortCans-v0", image_size=SIZE, n_cans=2)
    obs, _ = env.reset(seed=0)
    assert obs[layout.STATE_KEY].shape == (110,)
    env.close()
    assert "uaf_mini/CubeInBox-v0" in gym.registry


def test_state_names_line_up_with_the_simulator(cube_env):
    obs, _ = cube_env.reset(seed=0)
    s = obs[layout.STATE_KEY]
    d = cube_env.data
    np.testing.assert_allclose(
        s[layout.state_slice("left_arm", "qpos")], d.qpos[cube_env.qadr["left_arm"]], atol=1e-6
    )
    np.testing.assert_allclose(
        s[layout.state_slice("camera", "qpos")], d.qpos[cube_env.qadr["camera"]], atol=1e-6
    )
    pres = s[layout.state_slice("right_hand", "pressure")]
    assert pres.shape == (12,) and np.all((pres == 3.0) | (pres >= 10.0))


def test_torque_is_an_estimate_not_the_exact_value(cube_env):
    cube_env.reset(seed=0)
    for _ in range(3):
        obs, *_ = cube_env.step(cube_env.home_action)
    est = obs[layout.STATE_KEY][layout.state_slice("left_arm", "torque")]
    true = cube_env.torque.true_torque(cube_env.data)["left_arm"]
    assert not np.allclose(est, true, atol=1e-6)
    assert np.corrcoef(est, true)[0, 1] > 0.9


@pytest.mark.parametrize("task,seeds", [("cube_in_box", [0, 1, 2]), ("sort_cans", [0, 1])])
def test_expert_succeeds(task, seeds):
    env = uaf_mini.make_env(task, render_cameras=False, n_cans=2)
    scores = [run_demonstration(env, s)["success"] for s in seeds]
    env.close()
    assert np.mean(scores) >= 0.9, scores


def test_same_seed_same_trial():
    env = uaf_mini.make_env("sort_cans", image_size=SIZE, n_cans=2)
    a = []
    for _ in range(2):
        states = []
        run_demonstration(
            env, 11, callback=lambda o, act, i, states=states: states.append(o[layout.STATE_KEY].copy())
        )
        a.append(np.stack(states))
    env.close()
    assert a[0].shape == a[1].shape
    np.testing.assert_array_equal(a[0], a[1])
    b = []
    env = uaf_mini.make_env("sort_cans", image_size=SIZE, n_cans=2)
    run_demonstration(env, 12, callback=lambda o, act, i: b.append(o[layout.STATE_KEY].copy()))
    env.close()
    assert not (len(b) == len(a[0]) and np.array_equal(np.stack(b), a[0]))


def test_truncation_after_max_duration():
    env = uaf_mini.make_env("cube_in_box", image_size=SIZE, render_cameras=False, max_duration=1.0)
    env.reset(seed=0)
    truncated = False
    for k in range(50):
        _, _, terminated, truncated, info = env.step(env.home_action)
        if truncated or terminated:
            break
    assert truncated and not terminated
    assert info["elapsed_time"] == pytest.approx(1.0, abs=0.11)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        ({"task": "sort_bottles"}, "unknown task"),
        ({"task": "cube_in_box", "image_size": (0, 64)}, "impossible"),
        ({"task": "cube_in_box", "image_size": (5000, 64)}, "impossible"),
        ({"task": "cube_in_box", "image_size": "big"}, "height, width"),
        ({"task": "cube_in_box", "scale": "huge"}, "unknown scale"),
    ],
)
def test_bad_input_is_refused_clearly(kwargs, match):
    with pytest.raises(ValueError, match=match):
        uaf_mini.make_env(**kwargs)


def test_bad_action_is_refused(cube_env):
    cube_env.reset(seed=0)
    with pytest.raises(ValueError, match="30 values"):
        cube_env.step(np.zeros(7))
    with pytest.raises(ValueError, match="NaN"):
        cube_env.step(np.full(30, np.nan))


def test_constructor_seed_and_reset_seed_give_the_same_trial():
    """reset(seed=...) goes through gymnasium's seeding; a constructor seed takes the same path."""
    a = uaf_mini.make_env("cube_in_box", seed=21, image_size=SIZE, render_cameras=False)
    b = uaf_mini.make_env("cube_in_box", image_size=SIZE, render_cameras=False)
    oa, _ = a.reset()
    ob, _ = b.reset(seed=21)
    np.testing.assert_array_equal(oa[layout.STATE_KEY], ob[layout.STATE_KEY])
    assert a.episode_meta == b.episode_meta
    assert a.np_random_seed == b.np_random_seed == 21
    a.close()
    b.close()


def test_privileged_state_is_the_true_scene():
    import numpy as np

    from uaf_mini import make_env

    env = make_env("cube_in_box", scale="smoke", render_cameras=False)
    env.reset(seed=3)
    ps = env.privileged_state()
    assert ps.task == "cube_in_box" and len(ps.objects) == 1
    cube = ps.objects[0]
    assert cube.name == "cube" and cube.side in ("left", "right")
    np.testing.assert_allclose(cube.position, env.data.xpos[env.task.obj_body["cube"]])
    np.testing.assert_allclose(cube.start, cube.position)  # nothing moved it yet
    assert ps.cube_yaw == env.episode_meta["cube_yaw"]
    ps.qpos[:] = 0  # a copy: changing it does not touch the simulation
    assert np.any(env.data.qpos != 0)
    env.close()


def test_environment_state_is_the_cubes_current_pose_and_the_hands_offsets():
    import mujoco
    import numpy as np

    from uaf_mini import layout, make_env

    env = make_env("cube_in_box", scale="smoke", render_cameras=False)
    env.reset(seed=3)
    names = layout.ENV_STATE_NAMES["cube_in_box"]
    s = env.environment_state()
    assert s.dtype == np.float32 and s.shape == (len(names),)
    v = dict(zip(names, s.astype(float)))
    start = env.episode_meta["object_positions"][0]
    np.testing.assert_allclose([v["cube_x"], v["cube_y"], v["cube_z"]], start, atol=5e-4)  # it has settled
    yaw = env.episode_meta["cube_yaw"]
    np.testing.assert_allclose(
        [v["cube_yaw_sin4"], v["cube_yaw_cos4"]], [np.sin(4 * yaw), np.cos(4 * yaw)], atol=1e-5
    )
    for side in layout.SIDES:
        site = env.data.site_xpos[env.task.grasp_site[side]]
        got = [v[f"{side}_grasp_to_cube_{a}"] for a in "xyz"]
        np.testing.assert_allclose(got, s[:3] - site, atol=1e-5)
    # Move the cube a quarter turn plus 0.1 rad and 3 cm: the state follows it, the yaw entries see 0.1 rad.
    j = env.model.body("cube").jntadr[0]
    adr = env.model.jnt_qposadr[j]
    env.data.qpos[adr : adr + 3] += (0.03, 0.0, 0.0)
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.array([0.0, 0.0, 1.0]), np.pi / 2 + 0.1)
    env.data.qpos[adr + 3 : adr + 7] = q
    mujoco.mj_forward(env.model, env.data)
    moved = dict(zip(names, env.environment_state().astype(float)))
    assert abs(moved["cube_x"] - (start[0] + 0.03)) < 1e-5
    np.testing.assert_allclose(
        [moved["cube_yaw_sin4"], moved["cube_yaw_cos4"]], [np.sin(0.4), np.cos(0.4)], atol=1e-5
    )
    assert layout.ENV_STATE_KEY not in env._observe()  # privileged: recorded, never observed
    env.close()
    cans = make_env("sort_cans", scale="smoke", render_cameras=False)
    cans.reset(seed=0)
    assert cans.environment_state() is None and "sort_cans" not in layout.ENV_STATE_NAMES
    cans.close()


def test_the_operator_sees_the_world_only_through_privileged_state():
    """No ``env.data``, ``env.task`` or ``env.episode_meta`` in the operator (its view is explicit)."""
    import ast
    from pathlib import Path

    import uaf_mini.teleop.operator as op

    tree = ast.parse(Path(op.__file__).read_text())
    bad = [
        f"line {n.lineno}: env.{n.attr}"
        for n in ast.walk(tree)
        if isinstance(n, ast.Attribute)
        and n.attr in ("data", "task", "episode_meta")
        and isinstance(n.value, (ast.Name, ast.Attribute))
        and (getattr(n.value, "id", None) == "env" or getattr(n.value, "attr", None) == "env")
    ]
    assert not bad, bad
