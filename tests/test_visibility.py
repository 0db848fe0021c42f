"""Per-phase visibility: invariants of the segmentation measurements."""

from __future__ import annotations

import math

import pytest

import uaf_mini
from uaf_mini import layout
from uaf_mini.analysis.visibility import PHASES, phase_visibility, summarize


@pytest.fixture(scope="module")
def cube_rows():
    env = uaf_mini.make_env("cube_in_box", scale="smoke", render_cameras=False)
    rows = phase_visibility(env, [3], image_size=(48, 64), every=2)
    env.close()
    return rows


def test_every_phase_and_camera_is_measured(cube_rows):
    assert {r["phase"] for r in cube_rows} == set(PHASES)
    assert {r["camera"] for r in cube_rows} == set(layout.CAMERAS)
    assert sum(r["phase"] == "reset" for r in cube_rows) == len(layout.CAMERAS)  # the first tick only


def test_hiding_the_robot_never_hides_the_object(cube_rows):
    for r in cube_rows:
        assert 0 <= r["pixels"] <= r["unoccluded_pixels"] or r["unoccluded_pixels"] == 0
        if r["pixels"]:
            assert 0.0 <= r["centre_dist"] <= 1.0
        else:
            assert math.isnan(r["centre_dist"])
        if r["unoccluded_pixels"]:
            assert 0.0 <= r["occluded"] <= 1.0


def test_the_hand_hides_the_cube_at_the_grasp_not_at_the_reset(cube_rows):
    s = summarize(cube_rows).set_index(["phase", "camera"])
    for cam in ("cam_left_active", "cam_right_active"):
        assert s.loc[("reset", cam), "occluded"] == 0.0
        assert s.loc[("grasp", cam), "occluded"] > 0.3
        # the gaze is on the cube while reaching: it is nearer the image centre than at the reset
        assert s.loc[("approach", cam), "centre_dist"] < s.loc[("reset", cam), "centre_dist"]
