"""Failed takes are skipped, logged and reproducible; cube start regions per scale."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uaf_mini.dataset.metadata import (
    EPISODE_META_FILE,
    SKIPPED_FILE,
    episode_seed,
    load_episode_metadata,
    load_skipped_takes,
)
from uaf_mini.recording.record import record_dataset, take_failure
from uaf_mini.scale import SCALES
from uaf_mini.sim import scene
from uaf_mini.sim.tasks import in_region, region_rects, sample_region

SIZE = (24, 32)
# With 8 s to do the task, takes 0 and 1 of dataset seed 5 run out of time (the operator drops
# the cube short of the box), take 3 fails without a time limit too (half a grasp; the cube
# never reaches the box), and takes 2, 4 and 5 complete: real failures, not a mocked rule.
SHORT = {"max_duration": 8.0}


def _record(root, episodes, resume=False, **kw):
    return record_dataset(
        "cube_in_box", root, episodes=episodes, seed=5, image_size=SIZE, progress=False,
        resume=resume, env_options=SHORT, **kw,
    )  # fmt: skip


@pytest.fixture(scope="module")
def short_ds(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("takes") / "ds", 2)


def test_failed_takes_are_skipped_and_logged(short_ds):
    meta = load_episode_metadata(short_ds)
    assert [m["seed"] for m in meta] == [episode_seed(5, 2), episode_seed(5, 4)]
    assert all(m["expert_success"] == 1.0 for m in meta)
    skipped = load_skipped_takes(short_ds)
    assert [s["take"] for s in skipped] == [0, 1, 3]
    assert [s["seed"] for s in skipped] == [episode_seed(5, t) for t in (0, 1, 3)]
    for s in skipped:
        assert s["expert_success"] < 1.0 and "expert success" in s["reason"] and "in_box" in s["reason"]
    assert [s["before_episode"] for s in skipped] == [0, 0, 1]  # take 3 failed after the first episode
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset("uaf_mini/cube_in_box_master", root=short_ds)
    assert ds.meta.total_episodes == 2  # nothing of the failed takes reached lerobot's files
    assert ds.meta.total_frames == sum(m["steps"] for m in meta)
    rec = json.loads((short_ds / "meta" / "uaf_recording.json").read_text())
    assert rec["keep_failed"] is False and rec["cube_region"] == "course"


def test_resume_after_skipped_takes_gives_the_same_dataset(short_ds, tmp_path):
    root = _record(tmp_path / "ds", 1)
    _record(root, 2, resume=True)
    assert (root / EPISODE_META_FILE).read_text() == (short_ds / EPISODE_META_FILE).read_text()
    assert (root / SKIPPED_FILE).read_text() == (short_ds / SKIPPED_FILE).read_text()


def test_keep_failed_writes_every_take(tmp_path):
    root = _record(tmp_path / "keep", 1, keep_failed=True)
    meta = load_episode_metadata(root)
    assert [m["seed"] for m in meta] == [episode_seed(5, 0)] and meta[0]["expert_success"] < 1.0
    assert load_skipped_takes(root) == []


def test_an_operator_that_always_fails_stops_with_a_clear_error(tmp_path):
    with pytest.raises(RuntimeError, match="failed 4 takes .* --keep-failed"):
        record_dataset(
            "cube_in_box", tmp_path / "never", episodes=1, seed=5, image_size=SIZE, progress=False,
            env_options={"max_duration": 3.0},
        )  # fmt: skip
    assert len(load_skipped_takes(tmp_path / "never")) == 4


def test_take_failure_names_what_was_missed():
    ok = {"success": 1.0, "subtasks": [{"move_to_object": 1.0, "grasp": 1.0}]}
    assert take_failure(ok) is None
    bad = {"success": 0.5, "subtasks": [{"move_to_object": 1.0, "grasp": 0.0}, {"in_box": 0.0}]}
    reason = take_failure(bad)
    assert "0.50" in reason and "object 0 grasp 0.00" in reason and "object 1 in_box" in reason


# ------------------------------------------------------------------ regions
def _area(name):
    return sum((x1 - x0) * (y1 - y0) for (x0, x1), (y0, y1) in region_rects(name))


def test_every_scale_names_a_region_and_paper_covers_the_workspace():
    for sc in SCALES.values():
        region_rects(sc.cube_region)
    assert SCALES["paper"].cube_region == "workspace"
    assert SCALES["course"].cube_region == "course"
    assert _area("course") < 0.5 * _area("workspace")


def test_held_out_region_is_disjoint_from_every_training_region():
    rng = np.random.default_rng(0)
    pts = [sample_region(rng, "held_out") for _ in range(2000)]
    for name in {sc.cube_region for sc in SCALES.values()}:
        assert not any(in_region(p, name) for p in pts), name
    course = [sample_region(rng, "course") for _ in range(2000)]
    assert all(in_region(p, "workspace") for p in course)  # the course patches lie in the workspace
    assert all(in_region(p, "course") for p in course)
    # both hands: the course region has cubes on the robot's left and right
    assert min(p[1] for p in course) < 0 < max(p[1] for p in course)


def test_no_region_overlaps_the_box():
    (cx, cy), (hx, hy) = scene.CUBE_BOX
    for name in scene.CUBE_REGIONS:
        for (x0, x1), (y0, y1) in region_rects(name):
            overlap_x = x0 < cx + hx + scene.BOX_WALL and x1 > cx - hx - scene.BOX_WALL
            overlap_y = y0 < cy + hy + scene.BOX_WALL and y1 > cy - hy - scene.BOX_WALL
            assert not (overlap_x and overlap_y), name


def test_env_places_the_cube_in_the_chosen_region():
    from uaf_mini.env import make_env

    for name in ("course", "held_out", "workspace"):
        env = make_env("cube_in_box", scale="smoke", render_cameras=False, cube_region=name)
        for s in range(5):
            env.reset(seed=s)
            pos = env.episode_meta["object_positions"][0]
            assert in_region(pos, name) and env.episode_meta["cube_region"] == name
        env.close()
    with pytest.raises(ValueError, match="unknown cube region 'nowhere'.*held_out"):
        make_env("cube_in_box", scale="smoke", render_cameras=False, cube_region="nowhere")


def test_skips_logged_after_lost_episodes_do_not_shift_a_resume(short_ds, tmp_path):
    """A cut-back dataset may keep skip records of takes after its last episode; a resume ignores them."""
    root = _record(tmp_path / "ds", 1)
    with open(root / SKIPPED_FILE, "a") as fh:  # as if episodes 1-4 had been recorded, then cut back
        stale = {"take": 9, "seed": episode_seed(5, 9), "before_episode": 4, "reason": "x"}
        fh.write(json.dumps(stale) + "\n")
    _record(root, 2, resume=True)
    assert (root / EPISODE_META_FILE).read_text() == (short_ds / EPISODE_META_FILE).read_text()
    assert [s["take"] for s in load_skipped_takes(root)] == [0, 1, 3]
