"""Recording master datasets: round trip through lerobot, determinism, resume, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from uaf_mini import layout
from uaf_mini.dataset.metadata import EPISODE_META_FILE, load_episode_metadata
from uaf_mini.recording.record import record_dataset

SIZE = (24, 32)
OPTS = {"n_cans": 2}


def _load(root, task):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset(f"uaf_mini/{task}_master", root=root, video_backend="pyav")


def _arrays(ds):
    hf = ds.hf_dataset.with_format("numpy")
    return (np.stack(hf[layout.STATE_KEY]), np.stack(hf[layout.ACTION_KEY]), np.asarray(hf["episode_index"]))


@pytest.fixture(scope="module")
def cube_ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("rec") / "cube"
    record_dataset("cube_in_box", root, episodes=2, seed=5, image_size=SIZE, progress=False)
    return root


def test_round_trip_through_lerobot(cube_ds):
    ds = _load(cube_ds, "cube_in_box")
    assert ds.meta.total_episodes == 2
    assert ds.meta.robot_type == layout.ROBOT_TYPE
    feats = ds.meta.features
    assert feats[layout.STATE_KEY]["names"] == list(layout.STATE_NAMES)
    assert feats[layout.ACTION_KEY]["names"] == list(layout.ACTION_NAMES)
    for cam in layout.CAMERAS:
        assert tuple(feats[layout.image_key(cam)]["shape"]) == (*SIZE, 3)
    item = ds[3]
    assert item[layout.STATE_KEY].shape == (110,)
    assert item[layout.ACTION_KEY].shape == (30,)
    assert item[layout.image_key("cam_left_active")].shape == (3, *SIZE)
    assert item["task"].startswith("Pick up")
    meta = load_episode_metadata(cube_ds)
    lengths = [ds.meta.episodes[i]["length"] for i in range(2)]
    assert [m["steps"] for m in meta] == lengths
    assert all(m["expert_success"] >= 0.75 for m in meta)
    assert "object_positions" in meta[0] and "subtasks" in meta[0]


def test_action_leads_state(cube_ds):
    """The action stored with a frame is the target the next state moves toward."""
    states, actions, ep = _arrays(_load(cube_ds, "cube_in_box"))
    q = states[:, layout.state_slice("left_arm", "qpos")]
    a = actions[:, layout.action_slice("left_arm")]
    moving = np.linalg.norm(np.diff(q, axis=0), axis=1) > 1e-3
    err_now = np.linalg.norm(a[:-1] - q[:-1], axis=1)[moving]
    err_next = np.linalg.norm(a[:-1] - q[1:], axis=1)[moving]
    assert np.mean(err_next) < np.mean(err_now)


def test_same_seed_same_dataset(cube_ds, tmp_path):
    root = tmp_path / "again"
    record_dataset("cube_in_box", root, episodes=2, seed=5, image_size=SIZE, progress=False)
    s1, a1, _ = _arrays(_load(cube_ds, "cube_in_box"))
    s2, a2, _ = _arrays(_load(root, "cube_in_box"))
    np.testing.assert_array_equal(s1, s2)
    np.testing.assert_array_equal(a1, a2)
    img1 = _load(cube_ds, "cube_in_box")[10][layout.image_key("cam_right_wrist")]
    img2 = _load(root, "cube_in_box")[10][layout.image_key("cam_right_wrist")]
    assert torch.equal(img1, img2)


def test_interrupt_keeps_saved_episodes_and_resume_finishes(tmp_path, monkeypatch, cube_ds):
    import uaf_mini.teleop.operator as op

    real = op.run_demonstration
    calls = {"n": 0}

    def flaky(env, seed, callback=None, **kw):
        calls["n"] += 1
        if calls["n"] == 2:  # Ctrl-C in the middle of the second episode
            ticks = {"n": 0}

            def cb(*a):
                ticks["n"] += 1
                callback(*a)
                if ticks["n"] == 20:
                    raise KeyboardInterrupt

            return real(env, seed, callback=cb, **kw)
        return real(env, seed, callback=callback, **kw)

    monkeypatch.setattr(op, "run_demonstration", flaky)
    root = tmp_path / "ds"
    with pytest.raises(KeyboardInterrupt):
        record_dataset("cube_in_box", root, episodes=2, seed=5, image_size=SIZE, progress=False)
    ds = _load(root, "cube_in_box")
    assert ds.meta.total_episodes == 1  # the finished episode survived
    assert len(load_episode_metadata(root)) == 1
    monkeypatch.setattr(op, "run_demonstration", real)
    # Without --resume the folder is refused and left as it was.
    with pytest.raises(FileExistsError, match="--resume"):
        record_dataset("cube_in_box", root, episodes=2, seed=5, image_size=SIZE, progress=False)
    assert _load(root, "cube_in_box").meta.total_episodes == 1
    # Resume finishes the job and gives exactly the uninterrupted dataset.
    record_dataset("cube_in_box", root, episodes=2, seed=5, image_size=SIZE, progress=False, resume=True)
    s1, a1, e1 = _arrays(_load(cube_ds, "cube_in_box"))
    s2, a2, e2 = _arrays(_load(root, "cube_in_box"))
    np.testing.assert_array_equal(e1, e2)
    np.testing.assert_array_equal(s1, s2)
    np.testing.assert_array_equal(a1, a2)
    assert len(load_episode_metadata(root)) == 2


def test_resume_recomputes_lost_metadata(cube_ds, tmp_path):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(cube_ds, root)
    lines = (root / EPISODE_META_FILE).read_text().splitlines()
    (root / EPISODE_META_FILE).write_text(lines[0] + "\n")  # lost in a crash
    record_dataset("cube_in_box", root, episodes=2, seed=5, image_size=SIZE, progress=False, resume=True)
    meta = load_episode_metadata(root)
    assert meta == load_episode_metadata(cube_ds)


def test_resume_with_other_settings_is_refused(cube_ds):
    with pytest.raises(ValueError, match="seed"):
        record_dataset(
            "cube_in_box", cube_ds, episodes=3, seed=6, image_size=SIZE, progress=False, resume=True
        )
    with pytest.raises(ValueError, match="env_options"):
        record_dataset(
            "cube_in_box",
            cube_ds,
            episodes=3,
            seed=5,
            image_size=SIZE,
            progress=False,
            resume=True,
            env_options={"pressure_noise": 2.0},
        )
    with pytest.raises(ValueError, match="dart_noise"):
        record_dataset(
            "cube_in_box", cube_ds, episodes=3, seed=5, image_size=SIZE, progress=False, resume=True,
            dart_noise=0.02,
        )  # fmt: skip
    with pytest.raises(ValueError, match="use_videos"):
        record_dataset(
            "cube_in_box",
            cube_ds,
            episodes=3,
            seed=5,
            image_size=SIZE,
            progress=False,
            resume=True,
            use_videos=True,
        )


def test_bad_input_changes_nothing(tmp_path, cube_ds):
    before = sorted(p.name for p in cube_ds.rglob("*"))
    with pytest.raises(FileExistsError, match="already holds a dataset"):
        record_dataset("cube_in_box", cube_ds, episodes=1, image_size=SIZE, progress=False)
    assert sorted(p.name for p in cube_ds.rglob("*")) == before
    other = tmp_path / "notempty"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="not empty"):
        record_dataset("cube_in_box", other, episodes=1, image_size=SIZE, progress=False)
    assert (other / "notes.txt").read_text() == "keep me"
    with pytest.raises(ValueError, match="unknown task"):
        record_dataset("stack_cups", tmp_path / "x", episodes=1, progress=False)
    with pytest.raises(ValueError, match="impossible"):
        record_dataset("cube_in_box", tmp_path / "y", episodes=1, image_size=(2, 2), progress=False)
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    with pytest.raises(FileNotFoundError, match="no dataset"):
        record_dataset("cube_in_box", tmp_path / "z", episodes=1, progress=False, resume=True)


def test_cli_reports_errors_cleanly(tmp_path, capsys, cube_ds):
    from uaf_mini.cli import main

    rc = main(["record", "--task", "cube_in_box", "--root", str(cube_ds), "--episodes", "1"])
    assert rc == 2
    assert "already holds a dataset" in capsys.readouterr().err


def test_sort_cans_metadata_has_colours(tmp_path):
    root = tmp_path / "cans"
    record_dataset("sort_cans", root, episodes=1, seed=0, image_size=SIZE, progress=False, env_options=OPTS)
    meta = load_episode_metadata(root)[0]
    assert sorted(meta["colours"]) == ["green", "red"]
    info = json.loads((root / "meta" / "uaf_recording.json").read_text())
    assert info["task"] == "sort_cans" and info["n_cans"] == 2
    import mujoco

    # the simulator's version is part of where the data came from
    assert info["libraries"]["mujoco"] == mujoco.__version__ and info["libraries"]["lerobot"] == "0.6.1"


def test_one_writer_per_folder(tmp_path):
    """A second writer of the same folder fails at once with one clear line; the lock goes with the writer."""
    from uaf_mini.recording.record import DatasetBusyError, writer_lock

    root = tmp_path / "ds"
    with writer_lock(root):
        with pytest.raises(DatasetBusyError, match=r"another uaf record \(pid \d+\) is writing"):
            record_dataset("cube_in_box", root, episodes=1, scale="smoke", image_size=SIZE, progress=False)
        assert not root.exists()
    assert not (tmp_path / ".ds.uaf-lock").exists()
    # Free again: a writer gets the folder.
    record_dataset("cube_in_box", root, episodes=1, scale="smoke", image_size=SIZE, progress=False)
    assert not (tmp_path / ".ds.uaf-lock").exists()


@pytest.mark.slow
def test_two_recorders_started_together(tmp_path):
    import subprocess
    import sys

    root = tmp_path / "ds"
    cmd = [
        sys.executable,
        "-m",
        "uaf_mini.cli",
        "record",
        "--task",
        "cube_in_box",
        "--scale",
        "smoke",
        "--episodes",
        "1",
        "--root",
        str(root),
        "--image-size",
        *map(str, SIZE),
    ]
    a = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    b = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    outs = [p.communicate(timeout=300) for p in (a, b)]
    codes = sorted(p.returncode for p in (a, b))
    assert codes == [0, 2], outs
    err = next(e for (o, e), p in zip(outs, (a, b)) if p.returncode == 2)
    # Usually the lock answers; on a very busy machine the first writer may even finish first.
    assert ("is writing" in err or "already holds a dataset" in err) and "Traceback" not in err
    assert len(load_episode_metadata(root)) == 1


def test_a_file_as_root_is_refused(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(NotADirectoryError, match="is a file"):
        record_dataset("cube_in_box", f, episodes=1, scale="smoke", image_size=SIZE, progress=False)
    assert f.read_text() == "x"


def test_fps_zero_is_refused_not_replaced(tmp_path):
    with pytest.raises(ValueError, match="fps must be between 1 and 100"):
        record_dataset("cube_in_box", tmp_path / "ds", episodes=1, scale="smoke", fps=0, progress=False)
    assert not (tmp_path / "ds").exists()


@pytest.mark.slow
def test_opening_a_dataset_prints_no_errors(cube_ds):
    """With FFmpeg's shared libraries installed (scripts/bootstrap.sh), torchcodec loads and stays quiet."""
    import subprocess
    import sys

    code = (
        "from lerobot.datasets import LeRobotDataset\n"
        f"ds = LeRobotDataset('local/ds', root={str(cube_ds)!r})\n"
        "print(len(ds), ds._video_backend)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stderr.strip() == "", p.stderr[:2000]
    assert p.stdout.split()[-1] == "torchcodec"


def test_dart_noise_records_the_operators_own_actions_from_states_that_stray(tmp_path):
    """With DART noise the robot executes other targets than the operator's, so the recorded states
    stray from the noise-free recording's, while every recorded action (the label) is the action the
    operator gives without noise: its plan does not read the arm's state."""
    arrays = {}
    for noise in (0.0, 0.02):
        root = tmp_path / f"dart{noise}"
        record_dataset(
            "cube_in_box", root, episodes=1, seed=5, image_size=SIZE, progress=False, dart_noise=noise,
            keep_failed=True,
        )  # fmt: skip
        arrays[noise] = _arrays(_load(root, "cube_in_box"))
        assert json.loads((root / "meta" / "uaf_recording.json").read_text())["dart_noise"] == noise
    (clean_s, clean_a, _), (noisy_s, noisy_a, _) = arrays[0.0], arrays[0.02]
    n = min(len(noisy_a), len(clean_a))
    assert n > 50
    np.testing.assert_allclose(noisy_a[:n], clean_a[:n], atol=1e-6)  # the labels are the operator's
    arm = [i for i, name in enumerate(layout.STATE_NAMES) if "arm" in name]
    stray = np.abs(noisy_s[:n, arm] - clean_s[:n, arm]).max(axis=1)
    assert stray[10:].max() > 0.01  # the arm went where the noise took it, not where the labels say


def test_a_larger_carry_clearance_carries_the_cans_higher():
    """``OperatorStyle.carry_clearance`` raises every carried can by the difference."""
    import uaf_mini
    from uaf_mini.teleop.operator import CAN_CARRY_CLEARANCE, OperatorStyle, run_demonstration

    env = uaf_mini.make_env("sort_cans", image_size=SIZE, render_cameras=False, **OPTS)
    top = {}
    for clearance in (CAN_CARRY_CLEARANCE, CAN_CARRY_CLEARANCE + 0.02):
        z = []

        def watch(obs, action, info, z=z):
            z.append(max(o.position[2] for o in env.privileged_state().objects))

        out = run_demonstration(
            env, 5, style=OperatorStyle(carry_clearance=clearance), cameras=(), callback=watch
        )
        assert all(sub["grasp"] == 1.0 for sub in out["subtasks"]), out["subtasks"]
        top[clearance] = max(z)
    low, high = top.values()
    assert 0.015 < high - low < 0.025, (low, high)  # carried 2 cm higher
    env.close()


def test_the_carry_clearance_is_recorded_and_kept_for_a_resume(tmp_path):
    """A recording with another clearance notes it and holds other actions; a resume with another
    clearance is refused; a default recording's files do not mention it."""
    actions = {}
    for clearance in (None, 0.06):
        root = tmp_path / f"c{clearance}"
        record_dataset(
            "sort_cans", root, episodes=1, seed=5, image_size=SIZE, progress=False, env_options=OPTS,
            carry_clearance=clearance, keep_failed=True,
        )  # fmt: skip
        info = json.loads((root / "meta" / "uaf_recording.json").read_text())
        assert info.get("carry_clearance", "absent") == (clearance or "absent")
        actions[clearance] = _arrays(_load(root, "sort_cans"))[1]
    n = min(len(a) for a in actions.values())
    assert np.abs(actions[None][:n] - actions[0.06][:n]).max() > 0.05
    for root, other in ((tmp_path / "cNone", 0.06), (tmp_path / "c0.06", None)):
        with pytest.raises(ValueError, match="carry_clearance"):
            record_dataset(
                "sort_cans", root, episodes=2, seed=5, image_size=SIZE, progress=False, env_options=OPTS,
                keep_failed=True, resume=True, carry_clearance=other,
            )  # fmt: skip


@pytest.mark.parametrize("bad", [0.0, -0.02, 0.5, float("nan"), "high"])
def test_a_bad_carry_clearance_is_refused_before_any_file(tmp_path, bad):
    with pytest.raises(ValueError, match="--carry-clearance"):
        record_dataset(
            "sort_cans", tmp_path / "x", episodes=1, image_size=SIZE, progress=False, carry_clearance=bad
        )
    with pytest.raises(ValueError, match="--carry-clearance applies to sort_cans only"):
        record_dataset(
            "cube_in_box", tmp_path / "x", episodes=1, image_size=SIZE, progress=False, carry_clearance=0.06
        )
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), "lots"])
def test_a_bad_dart_noise_is_refused_before_any_file(tmp_path, bad):
    with pytest.raises(ValueError, match="--dart-noise"):
        record_dataset(
            "cube_in_box", tmp_path / "x", episodes=1, image_size=SIZE, progress=False, dart_noise=bad
        )
    assert not (tmp_path / "x").exists()


def test_the_pressure_noise_changes_the_pressure_readings_and_nothing_else(tmp_path):
    """The sweep over the pressure noise records one master dataset per factor; the rows without
    pressure are read from the campaign's cells at the default factor. That holds only if the
    factor changes the pressure readings alone: the same images, the same other state, the same
    operator actions."""
    ds = {}
    for k in (0.0, 8.0):
        root = tmp_path / f"pn{k:g}"
        record_dataset(
            "sort_cans", root, episodes=1, seed=3, image_size=SIZE, progress=False,
            env_options={"pressure_noise": k}, keep_failed=True,
        )  # fmt: skip
        ds[k] = _load(root, "sort_cans")
    (s0, a0, _), (s8, a8, _) = _arrays(ds[0.0]), _arrays(ds[8.0])
    pressure = np.array(["pressure" in name for name in layout.STATE_NAMES])
    np.testing.assert_array_equal(a0, a8)
    np.testing.assert_array_equal(s0[:, ~pressure], s8[:, ~pressure])
    assert np.abs(s0[:, pressure] - s8[:, pressure]).max() > 0  # the readings themselves differ
    for key in (layout.image_key(c) for c in layout.CAMERAS):
        for i in (0, len(ds[0.0]) // 2, len(ds[0.0]) - 1):
            assert torch.equal(ds[0.0][i][key], ds[8.0][i][key])
