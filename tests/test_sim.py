"""The simulated G1: model structure, names, sensors."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from uaf_mini import layout
from uaf_mini.sim import robot, scene
from uaf_mini.sim.sensors import (
    NO_READING,
    VALID_FLOOR,
    PressureConfig,
    PressureSensor,
    pressure_from_force,
)


@pytest.fixture(scope="module", params=["sort_cans", "cube_in_box"])
def model(request):
    spec, info = scene.build_spec(request.param, n_cans=4)
    return spec.compile()


def test_model_compiles_with_all_actuated_joints(model):
    names = [model.actuator(i).name for i in range(model.nu)]
    assert sorted(names) == sorted(layout.ACTUATED_JOINTS)
    assert model.nu == 30
    for j in layout.ACTUATED_JOINTS:
        assert model.joint(j).type == mujoco.mjtJoint.mjJNT_HINGE


def test_joint_order_limits_and_torques_follow_g1(model):
    assert layout.PART_JOINTS["left_arm"][0] == "left_shoulder_pitch"
    assert layout.HAND_JOINTS == (
        "thumb_0",
        "thumb_1",
        "thumb_2",
        "middle_0",
        "middle_1",
        "index_0",
        "index_1",
    )
    # Left elbow range and torque limits as on the G1 (rad, N m).
    np.testing.assert_allclose(model.joint("left_elbow").range, [-1.0472, 2.0944])
    assert model.actuator("left_wrist_pitch").forcerange[1] == pytest.approx(5.0)
    assert model.actuator("left_shoulder_pitch").forcerange[1] == pytest.approx(25.0)
    assert model.actuator("left_hand_thumb_0").forcerange[1] == pytest.approx(2.45)
    assert model.actuator("right_hand_index_1").forcerange[1] == pytest.approx(1.4)
    # Right shoulder roll mirrors the left.
    np.testing.assert_allclose(model.joint("right_shoulder_roll").range, [-2.2515, 1.5882])
    # Shoulders 0.2 m apart at about 1.085 m.
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    ls, rs = d.body("left_shoulder_pitch_link").xpos, d.body("right_shoulder_pitch_link").xpos
    assert ls[1] - rs[1] == pytest.approx(0.2004, abs=1e-3)
    assert ls[2] == pytest.approx(1.085, abs=5e-3)


def test_six_dataset_cameras_and_overview(model):
    cams = {model.camera(i).name for i in range(model.ncam)}
    assert set(layout.CAMERAS) <= cams and layout.OVERVIEW_CAMERA in cams
    d = mujoco.MjData(model)
    mujoco.mj_forward(model, d)
    base = d.cam_xpos[model.camera("cam_left_active").id] - d.cam_xpos[model.camera("cam_right_active").id]
    assert np.linalg.norm(base) == pytest.approx(robot.ACTIVE_BASELINE, abs=1e-6)
    # The active pair rides on the pan-tilt, the static pair does not.
    assert model.body(model.cam_bodyid[model.camera("cam_left_active").id]).name == "camera_pitch_link"
    assert model.body(model.cam_bodyid[model.camera("cam_left_high").id]).name == "static_cam_mount"


def test_pads_for_pressure(model):
    """Each hand has a touching pad on the tip of each of its three fingers, four taxels each."""
    for side in layout.SIDES:
        for f in robot.PAD_FINGERS:
            pad = model.geom(f"{side}_{f}_pad")
            assert model.body(pad.bodyid[0]).name == f"{side}_hand_{f}_distal"
            assert pad.type[0] == mujoco.mjtGeom.mjGEOM_SPHERE
            assert pad.contype[0] or pad.conaffinity[0], "a pad that collides with nothing feels nothing"
            assert pad.condim[0] >= 3  # it takes friction, so that it can hold what it presses
    sensor = PressureSensor(model)
    for side in layout.SIDES:
        taxels = [sensor.taxels_local[g] for g in sensor.pad_geoms[side]]
        assert sum(len(t) for t in taxels) == layout.N_PRESSURE
        for gid, t in zip(sensor.pad_geoms[side], taxels):  # the taxels lie on the pad's surface
            dist = np.linalg.norm(t - model.geom_pos[gid], axis=1)
            np.testing.assert_allclose(dist, model.geom_size[gid][0], rtol=1e-9)


def test_pressure_statistics_match_the_dex3_model():
    rng = np.random.default_rng(0)
    cfg = PressureConfig()
    zero = pressure_from_force(np.zeros(20000), cfg, rng)
    one = pressure_from_force(np.ones(20000), cfg, rng)
    p0 = np.mean(zero >= VALID_FLOOR)
    p1 = np.mean(one >= VALID_FLOOR)
    assert p0 < 0.1, p0
    assert p1 > 0.9, p1
    # Binary-tending: every reading is either "no value" (3.0) or valid (>= 10).
    both = np.concatenate([zero, one])
    assert np.all((both == NO_READING) | (both >= VALID_FLOOR))
    # Larger forces give larger valid values.
    five = pressure_from_force(np.full(5000, 5.0), cfg, rng)
    assert five[five >= VALID_FLOOR].mean() > one[one >= VALID_FLOOR].mean()


def test_pressure_noise_parameter_changes_snr():
    rng = np.random.default_rng(1)
    ideal, noisy = PressureConfig().scaled(0.0), PressureConfig().scaled(4.0)
    # More false positives at rest ...
    fp_ideal = np.mean(pressure_from_force(np.zeros(20000), ideal, rng) >= VALID_FLOOR)
    fp_noisy = np.mean(pressure_from_force(np.zeros(20000), noisy, rng) >= VALID_FLOOR)
    assert fp_noisy > fp_ideal + 0.01
    # ... and more spread in the valid values under a constant load.
    v_ideal = pressure_from_force(np.ones(5000), ideal, rng)
    v_noisy = pressure_from_force(np.ones(5000), noisy, rng)
    assert v_ideal[v_ideal >= VALID_FLOOR].std() < 0.05 < v_noisy[v_noisy >= VALID_FLOOR].std()
