"""Training: overfitting, checkpoint-resume equality, reload with lerobot alone, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from uaf_mini import cli, layout
from uaf_mini.ablation.naming import TABLE_I_POLICIES, parse
from uaf_mini.evaluation.runner import PolicyRunner
from uaf_mini.learn import engine, train
from uaf_mini.learn.policy import SENSOR_FILE

# tiny runs: a 1-camera policy, few steps, frequent checkpoints
QUICK = dict(batch_size=4, log_every=2, val_every=4, val_batches=1, checkpoint_every=4)


def _state(path):
    from lerobot.policies.act import ACTPolicy

    return ACTPolicy.from_pretrained(path).state_dict()


@pytest.fixture(scope="module")
def full_run(master_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "full"
    res = train.train_policy(
        "A_L-P",
        master_dataset,
        out,
        scale="smoke",
        seed=3,
        steps=8,
        overrides=QUICK,
        threads=1,
        progress=False,
        verbose=False,
    )
    return res


def test_overfit_loss_falls_by_a_large_factor(overfit_dataset, tmp_path):
    l1 = []
    res = train.train_policy(
        "A_L",
        overfit_dataset,
        tmp_path / "overfit",
        scale="smoke",
        seed=0,
        steps=50,
        overrides=dict(
            batch_size=8,
            val_fraction=0.0,
            log_every=10,
            checkpoint_every=1000,
            optimizer_lr=1e-3,
            optimizer_lr_backbone=1e-4,
        ),
        threads=1,
        progress=False,
        verbose=False,
        callback=lambda step, info: l1.append(info["l1_loss"]),
    )
    assert len(l1) == 50
    first, last = l1[0], float(np.mean(l1[-5:]))
    assert last < first / 4, (first, last)
    log = train.read_log(res.run_dir)
    assert list(log.columns) == list(train.LOG_COLUMNS)
    assert log["step"].tolist() == [10, 20, 30, 40, 50]
    assert (log["samples_per_s"] > 0).all() and (log["wall_time_s"].diff().dropna() > 0).all()
    summary = json.loads((res.run_dir / "summary.json").read_text())
    assert summary["steps"] == 50 and summary["wall_time_s"] > 0
    assert summary["final_l1"] == pytest.approx(log["l1"].iloc[-1])
    assert summary["state_dim"] == parse("A_L").state_dim == 30


def test_run_folder_contents(full_run):
    run = full_run.run_dir
    info = json.loads((run / "run.json").read_text())
    assert info["policy"] == "A_L-P" and info["state_dim"] == 54 and info["seed"] == 3
    assert set(info["split"]["train"]).isdisjoint(info["split"]["val"])
    assert len(info["split"]["val"]) == 1  # smoke holds out 20 % of 6 episodes
    ckpts = sorted(p.name for p in (run / "checkpoints").iterdir())
    assert ckpts == ["000004", "000008"]
    for name in (
        "config.json",
        "model.safetensors",
        "policy_preprocessor.json",
        "policy_postprocessor.json",
        SENSOR_FILE,
        train.STATE_FILE,
    ):
        assert (run / "checkpoints" / "000008" / name).is_file(), name
    log = train.read_log(run)
    assert log["val_l1"].notna().sum() == 2  # validation at steps 4 and 8
    assert json.loads((run / "summary.json").read_text())["final_val_l1"] == pytest.approx(
        log["val_l1"].iloc[-1]
    )


def test_resume_reaches_identical_weights(full_run, master_dataset, tmp_path):
    out = tmp_path / "interrupted"

    def stop(step, info):
        if step == 6:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train.train_policy(
            "A_L-P",
            master_dataset,
            out,
            scale="smoke",
            seed=3,
            steps=8,
            overrides=QUICK,
            threads=1,
            progress=False,
            verbose=False,
            callback=stop,
        )
    assert train.latest_checkpoint(out).name == "000004"
    assert not (out / "final").exists()
    res = train.train_policy(
        "A_L-P",
        master_dataset,
        out,
        scale="smoke",
        seed=3,
        steps=8,
        resume=True,
        overrides=QUICK,
        threads=1,
        progress=False,
        verbose=False,
    )
    a, b = _state(full_run.final_dir), _state(res.final_dir)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    # the log of the resumed run has the same losses as the uninterrupted one
    la, lb = train.read_log(full_run.run_dir), train.read_log(res.run_dir)
    assert la["step"].tolist() == lb["step"].tolist()
    np.testing.assert_array_equal(la["l1"].to_numpy(), lb["l1"].to_numpy())
    # and a run with another seed really differs
    other = train.train_policy(
        "A_L-P",
        master_dataset,
        tmp_path / "seed4",
        scale="smoke",
        seed=4,
        steps=2,
        overrides=QUICK,
        threads=1,
        progress=False,
        verbose=False,
    )
    c = _state(other.final_dir)
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_reload_with_lerobot_alone_and_run(full_run, master_dataset):
    from lerobot.policies import make_pre_post_processors
    from lerobot.policies.act import ACTPolicy

    from uaf_mini.ablation.masking import mask_observation
    from uaf_mini.learn.loader import MaskedDataset

    path = full_run.final_dir
    policy = ACTPolicy.from_pretrained(path)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(path))
    assert policy.config.pretrained_backbone_weights is None  # loading never asks for a download
    assert set(policy.config.image_features) == {"observation.images.cam_left_active"}
    assert policy.config.robot_state_feature.shape == (54,)

    # a full 110-D / 6-camera observation, as the simulator gives it
    view = MaskedDataset(master_dataset, "SWA-PVT", verbose=False)
    item = view[3]
    obs = {
        k: (v.permute(1, 2, 0) * 255).round().to(torch.uint8).numpy()
        for k, v in item.items()
        if k.startswith(layout.IMAGE_KEY_PREFIX)
    }
    obs[layout.STATE_KEY] = item[layout.STATE_KEY].numpy()

    policy.reset()
    with torch.no_grad():
        want = post(policy.select_action(pre(mask_observation(obs, "A_L-P"))))[0].numpy()
    runner = PolicyRunner(path)
    runner.reset()
    got = runner(obs)
    assert got.shape == (30,) and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # the action is in the dataset's (unnormalised) units, not the normalised ones
    assert np.isfinite(got).all()


def test_policy_runner_steps_the_simulated_robot(full_run):
    from uaf_mini.env import make_env

    env = make_env("cube_in_box", seed=0, image_size=(24, 32), scale="smoke")
    obs, _ = env.reset(seed=0)
    runner = PolicyRunner(full_run.final_dir)
    runner.reset()
    for _ in range(3):
        action = runner(obs)
        assert action.shape == (30,)
        obs, *_ = env.step(action)
    env.close()


def test_refuses_to_overwrite_and_checks_resume(full_run, master_dataset):
    with pytest.raises(FileExistsError, match="--resume"):
        train.train_policy(
            "A_L-P",
            master_dataset,
            full_run.run_dir,
            scale="smoke",
            seed=3,
            steps=8,
            overrides=QUICK,
            threads=1,
            progress=False,
            verbose=False,
        )
    with pytest.raises(ValueError, match="different settings"):
        train.train_policy(
            "WA",
            master_dataset,
            full_run.run_dir,
            scale="smoke",
            seed=3,
            steps=8,
            resume=True,
            overrides=QUICK,
            threads=1,
            progress=False,
            verbose=False,
        )


def test_missing_stream_fails_before_training(tmp_path, monkeypatch):
    from lerobot.datasets import LeRobotDataset

    feats = layout.dataset_features((8, 8))
    del feats["observation.images.cam_right_active"]
    root = tmp_path / "noact"
    ds = LeRobotDataset.create(
        "t/noact", fps=10, features=feats, root=root, use_videos=False, video_backend="pyav"
    )
    for t in range(3):
        frame = {k: np.zeros((8, 8, 3), np.uint8) for k in feats if k.startswith(layout.IMAGE_KEY_PREFIX)}
        frame.update(
            {
                layout.STATE_KEY: np.zeros(110, np.float32),
                layout.ACTION_KEY: np.zeros(30, np.float32),
                "task": "t",
            }
        )
        ds.add_frame(frame)
    ds.save_episode()
    ds.finalize()

    def no_model(*a, **k):
        raise AssertionError("a model was built although a stream is missing")

    monkeypatch.setattr(train, "build_policy", no_model)
    with pytest.raises(ValueError, match="observation.images.cam_right_active"):
        train.train_policy("A", root, tmp_path / "run", scale="smoke", progress=False, verbose=False)
    assert not (tmp_path / "run").exists()


@pytest.fixture
def uaf_cli(monkeypatch):
    """``uaf_mini.cli.main``, with a stub ``uaf_mini.recording.record`` while the recorder is not there."""
    import importlib
    import sys
    import types

    try:
        importlib.import_module("uaf_mini.recording.record")
    except ImportError:
        stub = types.ModuleType("uaf_mini.recording.record")
        stub.add_cli = lambda sub: None
        monkeypatch.setitem(sys.modules, "uaf_mini.recording.record", stub)
        import uaf_mini

        monkeypatch.setattr(uaf_mini, "record", stub, raising=False)
    return cli.main


def test_cli_errors_are_clean(master_dataset, tmp_path, capsys, uaf_cli):
    assert (
        uaf_cli(
            [
                "train",
                "--policy",
                "WA-X",
                "--dataset",
                str(master_dataset),
                "--out",
                str(tmp_path / "x"),
                "--scale",
                "smoke",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "uaf train: error: invalid policy name 'WA-X'" in err and "grammar" in err
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "file").write_text("x")
    assert (
        uaf_cli(
            [
                "train",
                "--policy",
                "A",
                "--dataset",
                str(master_dataset),
                "--out",
                str(tmp_path / "busy"),
                "--scale",
                "smoke",
            ]
        )
        == 2
    )
    assert "already exists" in capsys.readouterr().err


def test_cli_trains_every_table_i_policy_at_smoke_scale(master_dataset, tmp_path, uaf_cli):
    out = tmp_path / "table1"
    rc = uaf_cli(
        [
            "train",
            "--policy",
            "table-i",
            "--dataset",
            str(master_dataset),
            "--out",
            str(out),
            "--scale",
            "smoke",
            "--steps",
            "1",
            "--batch-size",
            "2",
            "--threads",
            "1",
            "--no-progress",
        ]
    )
    assert rc == 0
    for name in TABLE_I_POLICIES:
        summary = json.loads((out / name / "summary.json").read_text())
        assert summary["policy"] == name and summary["steps"] == 1
        assert summary["state_dim"] == parse(name).state_dim
        assert summary["n_cameras"] == len(parse(name).cameras)
        assert (out / name / "final" / "model.safetensors").is_file()


def test_resume_with_another_preset_is_refused(full_run, master_dataset):
    """The resume identity covers the whole preset (only the step count may grow)."""
    with pytest.raises(ValueError, match="preset.batch_size"):
        train.train_policy(
            "A_L-P",
            master_dataset,
            full_run.run_dir,
            scale="smoke",
            seed=3,
            steps=8,
            resume=True,
            overrides=dict(QUICK, batch_size=2),
            threads=1,
            progress=False,
            verbose=False,
        )
    with pytest.raises(ValueError, match="preset.optimizer_lr"):
        train.train_policy(
            "A_L-P",
            master_dataset,
            full_run.run_dir,
            scale="smoke",
            seed=3,
            steps=8,
            resume=True,
            overrides=dict(QUICK, optimizer_lr=5e-4),
            threads=1,
            progress=False,
            verbose=False,
        )


def test_table_i_is_the_datasets_task(tmp_path):
    from uaf_mini.ablation.naming import TABLE_I_RUNS
    from uaf_mini.dataset.metadata import RECORDING_FILE

    for task in ("sort_cans", "cube_in_box"):
        root = tmp_path / task
        (root / "meta").mkdir(parents=True)
        (root / RECORDING_FILE).write_text(json.dumps({"task": task}))
        assert train.policy_list("table-i", root) == list(TABLE_I_RUNS[task])
    assert len(train.policy_list("table-i", tmp_path / "sort_cans")) == 8
    assert len(train.policy_list("table-i", tmp_path / "cube_in_box")) == 7
    assert train.policy_list("table-i", tmp_path / "unknown") == list(TABLE_I_POLICIES)
    assert train.policy_list("A, WA-P") == ["A", "WA-P"]


def test_build_policy_leaves_the_callers_config_alone():
    from uaf_mini.learn.policy import act_config, build_policy

    pc = act_config("A_L", "smoke", features=layout.dataset_features((24, 32)))
    pc.pretrained_backbone_weights = None
    policy, _, _ = build_policy(pc, None)
    assert policy.config is not pc


def test_preset_flags_reach_the_run(master_dataset, tmp_path, uaf_cli):
    out = tmp_path / "flags"
    rc = uaf_cli(
        [
            "train",
            "--policy",
            "A_L",
            "--dataset",
            str(master_dataset),
            "--out",
            str(out),
            "--scale",
            "smoke",
            "--steps",
            "2",
            "--batch-size",
            "2",
            "--chunk-size",
            "4",
            "--n-action-steps",
            "4",
            "--backbone-norm",
            "frozen",
            "--threads",
            "1",
            "--no-progress",
        ]
    )
    assert rc == 0
    preset = json.loads((out / "run.json").read_text())["preset"]
    assert preset["chunk_size"] == 4 and preset["batch_size"] == 2 and preset["backbone_norm"] == "frozen"
    assert (
        uaf_cli(
            [
                "train",
                "--policy",
                "A_L",
                "--dataset",
                str(master_dataset),
                "--out",
                str(tmp_path / "bad"),
                "--scale",
                "smoke",
                "--batch-size",
                "0",
            ]
        )
        == 2
    )
    assert not (tmp_path / "bad").exists()


def test_resume_with_fewer_steps_than_done_is_refused(full_run, master_dataset):
    with pytest.raises(ValueError, match="already trained 8 steps; --steps 4 is fewer"):
        train.train_policy(
            "A_L-P",
            master_dataset,
            full_run.run_dir,
            scale="smoke",
            seed=3,
            steps=4,
            resume=True,
            overrides=QUICK,
            threads=1,
            progress=False,
            verbose=False,
        )


def test_zero_threads_is_refused():
    from uaf_mini.learn.policy import set_torch_threads

    with pytest.raises(ValueError, match="at least 1"):
        set_torch_threads(0)


# ------------------------------------------------------- full disk, atomic writes
def _old_folder(tmp_path):
    target = tmp_path / "checkpoints" / "000004"
    target.mkdir(parents=True)
    (target / "model.safetensors").write_text("old")
    return target


def test_a_full_disk_is_refused_before_writing(tmp_path, monkeypatch):
    target = _old_folder(tmp_path)
    monkeypatch.setattr(engine, "free_bytes", lambda d: 5_000_000)
    written = []
    with pytest.raises(train.DiskFullError, match=r"not enough disk space to write checkpoint 4.*--resume"):
        engine.write_folder_atomically(target, "checkpoint 4", 50_000_000, written.append)
    assert written == [] and (target / "model.safetensors").read_text() == "old"


def test_a_disk_filling_up_during_a_write_is_a_clear_error_and_leaves_no_half_folder(tmp_path, monkeypatch):
    target = _old_folder(tmp_path)
    free = iter([10**12, 1_000])  # enough before the write, full after it

    def torch_like_failure(tmp):
        (tmp / "training_state.pt").write_bytes(b"x" * 100)
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 22694080 vs 22693972")

    monkeypatch.setattr(engine, "free_bytes", lambda d: next(free))
    with pytest.raises(train.DiskFullError, match="MB are free") as info:
        engine.write_folder_atomically(target, "checkpoint 4", 50_000_000, torch_like_failure)
    assert "unexpected pos" in str(info.value.__cause__)
    assert sorted(p.name for p in target.parent.iterdir()) == ["000004"]
    assert (target / "model.safetensors").read_text() == "old"


@pytest.mark.parametrize("error", [RuntimeError("some other failure"), KeyboardInterrupt()])
def test_other_failures_propagate_and_leave_the_old_folder(tmp_path, monkeypatch, error):
    target = _old_folder(tmp_path)
    monkeypatch.setattr(engine, "free_bytes", lambda d: 10**12)

    def fail(tmp):
        (tmp / "model.safetensors").write_text("new, half written")
        raise error

    with pytest.raises(type(error)):
        engine.write_folder_atomically(target, "checkpoint 4", 1000, fail)
    assert sorted(p.name for p in target.parent.iterdir()) == ["000004"]
    assert (target / "model.safetensors").read_text() == "old"


def test_train_on_a_full_disk_is_one_line(master_dataset, tmp_path, capsys, uaf_cli, monkeypatch):
    monkeypatch.setattr(engine, "free_bytes", lambda d: 1_000_000)
    out = tmp_path / "full"
    args = ["train", "--policy", "A_L", "--dataset", str(master_dataset), "--out", str(out)]
    args += ["--scale", "smoke", "--steps", "1", "--batch-size", "2", "--threads", "1", "--no-progress"]
    assert uaf_cli(args) == 2
    err = capsys.readouterr().err
    assert "uaf train: error: not enough disk space to write checkpoint 1" in err
    assert "Traceback" not in err
    assert not (out / "checkpoints").exists() or not any((out / "checkpoints").iterdir())


def test_cli_messages_follow_a_replaced_stderr(monkeypatch):
    """The CLI's log handler writes to the current sys.stderr, not the one it was made with."""
    import io
    import logging

    logger = logging.getLogger("uaf_mini")
    monkeypatch.setattr(logger, "handlers", [])
    first, second = io.StringIO(), io.StringIO()
    monkeypatch.setattr("sys.stderr", first)
    cli._show_library_messages()
    first.close()  # what pytest does to a finished test's captured stream
    monkeypatch.setattr("sys.stderr", second)
    logging.getLogger("uaf_mini.learn.train").info("hello")
    assert second.getvalue() == "hello\n"


def test_a_rewritten_folder_replaces_the_old_one_and_leaves_nothing_else(tmp_path, monkeypatch):
    target = _old_folder(tmp_path)
    monkeypatch.setattr(engine, "free_bytes", lambda d: 10**12)
    write = lambda tmp: (tmp / "model.safetensors").write_text("new")  # noqa: E731
    engine.write_folder_atomically(target, "checkpoint 4", 1000, write)
    assert sorted(p.name for p in target.parent.iterdir()) == ["000004"]
    assert (target / "model.safetensors").read_text() == "new"


def test_a_damaged_recording_record_is_one_line_naming_it(master_dataset, tmp_path):
    """A damaged meta/uaf_recording.json is not read as 'no task' (which would train all 11 policies)."""
    import shutil

    from uaf_mini.dataset.metadata import RECORDING_FILE
    from uaf_mini.learn.train import dataset_task
    from uaf_mini.utils.files import DamagedFileError

    root = tmp_path / "ds"
    shutil.copytree(master_dataset, root)
    (root / RECORDING_FILE).write_text('{"task": "cube_in_box", ')
    with pytest.raises(DamagedFileError, match=r"uaf_recording\.json is not valid JSON") as err:
        dataset_task(root)
    assert "\n" not in str(err.value)
    (root / RECORDING_FILE).unlink()
    assert dataset_task(root) is None
