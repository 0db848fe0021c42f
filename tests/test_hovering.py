"""The stall detector of the hovering analysis, on synthetic trials and on the operator's committed ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uaf_mini.analysis.hovering import (
    HoverParams,
    attention_while_hovering,
    detect_hover,
    hover_of_evaluation,
    hover_of_trajectory,
)

ROOT = Path(__file__).resolve().parents[1]
FPS = 10
CUBE = np.array([0.30, -0.15, 0.7675])


def _trial(distance, lift_at=None):
    """A right hand whose grasp point approaches the cube along x as ``distance(t)``; the left stays home."""
    t = np.arange(len(distance)) / FPS
    cube = np.tile(CUBE, (len(t), 1))
    if lift_at is not None:
        cube[int(lift_at * FPS) :, 2] += 0.05
    right = cube - np.outer(distance, [1.0, 0.0, 0.0])
    left = np.tile(CUBE + [0.0, 0.35, 0.1], (len(t), 1))
    return t, left, right, cube


def _ramp(a, b, seconds):
    return np.linspace(a, b, int(seconds * FPS), endpoint=False)


def test_a_hand_that_stops_short_of_the_cube_and_oscillates_hovers():
    d = np.concatenate(
        [
            np.full(10, 0.25),  # at home for a second
            _ramp(0.25, 0.08, 2.0),  # the approach
            0.08
            + 0.01 * np.sin(np.linspace(0, 8 * np.pi, 50)),  # five seconds back and forth, no net approach
            _ramp(0.08, 0.25, 1.0),  # and away
        ]
    )
    h = detect_hover(*_trial(d))
    assert h.hovered and h.lifted_s is None
    assert 4.0 <= h.hover_time_s <= 5.5
    assert 3.0 <= h.first_hover_s <= 3.5  # where the approach ended
    assert h.frames[:30].sum() == 0  # never during the approach


def test_the_operators_grasp_does_not_hover():
    d = np.concatenate(
        [
            np.full(20, 0.22),  # two seconds at home (the operator looks first)
            _ramp(0.22, 0.07, 1.5),
            np.full(10, 0.07),  # one second at the pre-grasp point
            _ramp(0.07, 0.006, 0.5),
            np.full(25, 0.006),  # the fingers close for 2.5 s, then the cube rises
            np.full(30, 0.006),
        ]
    )
    h = detect_hover(*_trial(d, lift_at=7.5))
    assert not h.hovered and h.hover_time_s == 0.0 and h.first_hover_s is None
    assert h.lifted_s == pytest.approx(7.5) and h.closest_m == pytest.approx(0.006)


def test_a_policy_that_never_moves_is_frozen_not_hovering():
    h = detect_hover(*_trial(np.full(80, 0.12)))  # within the radius, but the hand never left home
    assert not h.hovered


def test_a_slow_but_steady_approach_does_not_hover():
    h = detect_hover(*_trial(np.concatenate([np.full(10, 0.3), _ramp(0.3, 0.005, 12.0), np.full(20, 0.005)])))
    assert not h.hovered  # 2.5 cm per second is slow, but it closes in


def test_the_detector_fires_on_no_trial_of_the_current_operator():
    folders = sorted((ROOT / "data" / "course_eval" / "cube_in_box").glob("expert*"))
    assert len(folders) >= 3
    trials = [row for f in folders for row in hover_of_evaluation(f)]
    assert len(trials) >= 150
    assert not any(r["hovered"] for r in trials)


def test_bad_input_is_refused():
    t, left, right, cube = _trial(np.full(30, 0.1))
    with pytest.raises(ValueError, match="the same T"):
        detect_hover(t, left[:-1], right, cube)
    with pytest.raises(ValueError, match="grasp_m < radius_m"):
        HoverParams(grasp_m=0.2, radius_m=0.1)
    cans = next((ROOT / "data" / "course_eval" / "sort_cans" / "expert" / "trajectories").glob("*.npz"))
    with pytest.raises(ValueError, match="holds no cube"):
        hover_of_trajectory(cans)


def test_attention_is_split_into_hovering_and_other_ticks(tmp_path):
    fps = 10
    d = np.concatenate(
        [np.full(10, 0.25), np.linspace(0.25, 0.08, 20), 0.08 + 0.01 * np.sin(np.linspace(0, 8 * np.pi, 50))]
    )
    t = np.arange(len(d)) / fps
    cube = np.tile([0.30, -0.15, 0.7675], (len(t), 1))
    right = cube - np.outer(d, [1.0, 0.0, 0.0])
    left = np.tile([0.30, 0.20, 0.87], (len(t), 1))
    frames = detect_hover(t, left, right, cube).frames
    assert frames.any() and not frames.all()
    # the static camera takes 0.6 of the attention while hovering, 0.1 otherwise
    static = np.where(frames[:-1], 0.6, 0.1)
    att = np.stack([0.1 * np.ones_like(static), 0.9 - static, static], axis=1).astype(np.float32)
    f = tmp_path / "seed_1.npz"
    np.savez(
        f,
        t=t,
        ee_left=left,
        ee_right=right,
        object_cube=cube,
        attention=att,
        attention_groups=np.array(["latent", "cam_left_active", "cam_left_high"]),
    )
    out = attention_while_hovering(f)
    assert out["hovered"] and out["groups"][-1] == "cam_left_high"
    assert out["hovering"]["cam_left_high"] == pytest.approx(0.6)
    assert out["other"]["cam_left_high"] == pytest.approx(0.1)
    g = tmp_path / "seed_2.npz"
    np.savez(g, t=t, ee_left=left, ee_right=right, object_cube=cube)
    assert attention_while_hovering(g) is None  # no attention recorded (the operator)
