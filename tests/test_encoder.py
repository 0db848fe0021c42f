"""The frozen per-task encoder: pretext targets, folding, the feature cache, and training on it."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import torch
from safetensors.torch import load_file

from uaf_mini import layout
from uaf_mini.learn import encoder
from uaf_mini.learn.encoder import EncoderPreset, FeatureCache, pretext_targets, train_encoder
from uaf_mini.learn.loader import MaskedDataset
from uaf_mini.learn.train import train_policy
from uaf_mini.recording.record import record_dataset

TINY = EncoderPreset(steps=4, batch_size=4, image_downsample=1, checkpoint_every=2, val_frames=8)
QUICK = dict(batch_size=4, log_every=2, val_every=4, val_batches=1, checkpoint_every=4)


@pytest.fixture(scope="module")
def cube(tmp_path_factory):
    root = tmp_path_factory.mktemp("enc") / "ds"
    record_dataset("cube_in_box", root, episodes=3, scale="smoke", image_size=(24, 32), progress=False)
    return root


@pytest.fixture(scope="module")
def trained(cube, tmp_path_factory):
    out = tmp_path_factory.mktemp("enc") / "encoder"
    info = train_encoder(cube, out, scale="smoke", preset=TINY, progress=False, verbose=False)
    return out, info


def _train_on_maps(cube, encoder_dir, run_dir):
    """A smoke-sized A run on the encoder's cached maps."""
    return train_policy(
        "A",
        cube,
        run_dir,
        scale="smoke",
        steps=4,
        overrides=QUICK,
        progress=False,
        verbose=False,
        encoder=encoder_dir,
    )


def test_pretext_targets_of_cubes_and_cans():
    cube = [{"object_positions": [[0.3, -0.1, 0.77]]}, {"object_positions": [[0.28, 0.15, 0.77]]}]
    t, names = pretext_targets(cube)
    assert names == ["object0_x", "object0_y"]
    np.testing.assert_allclose(t, [[0.3, -0.1], [0.28, 0.15]], rtol=1e-6)
    cans = [{"object_positions": [[0.4, 0.1, 0.8], [0.4, -0.1, 0.8]], "colours": ["red", "green"]}]
    t, names = pretext_targets(cans)
    assert names == ["object0_x", "object0_y", "object1_x", "object1_y", "object0_red", "object1_red"]
    np.testing.assert_allclose(t[0], [0.4, 0.1, 0.4, -0.1, 1.0, 0.0], rtol=1e-6)
    with pytest.raises(ValueError, match="same objects"):
        pretext_targets([cans[0], {"object_positions": [[0.4, 0.1, 0.8]], "colours": ["red"]}])


def test_encoder_folder_and_lerobot_backbone(trained, cube):
    out, info = trained
    assert info["targets"] == ["object0_x", "object0_y"] and info["task"] == "cube_in_box"
    assert info["image_size"] == [24, 32] and info["map_size"] == [1, 1]
    assert set(info["validation"]) == set(layout.CAMERAS)
    assert info["manifest"]["command"] and info["manifest"]["sim_fingerprint"]
    assert not (out / encoder.STATE_FILE).exists()  # the resumable state is removed once done
    # the saved state is lerobot's ACT backbone, key for key (FrozenBatchNorm2d, no num_batches_tracked)
    state = load_file(str(out / encoder.BACKBONE_FILE))
    assert set(state) == set(encoder.lerobot_backbone("frozen").state_dict())
    assert not any(k.endswith("num_batches_tracked") for k in state)
    # training moved the BatchNorm statistics away from the identity
    assert float(state["bn1.running_var"].sub(1).abs().max()) > 1e-3


def test_cached_maps_are_the_frozen_backbone_on_normalised_images(trained, cube):
    out, info = trained
    data = MaskedDataset(cube, "A", verbose=False)
    cache = FeatureCache(out, data.cfg.image_keys, data._index.numpy())
    pre = encoder._normaliser(data.meta.features, data.stats, 1)
    bb = encoder.load_frozen_backbone(out)
    rows = np.arange(0, len(data), 7)
    batch = pre(data.get_batch(rows))
    got = cache.lookup(rows)
    with torch.no_grad():
        for key in data.cfg.image_keys:
            want = bb(batch[key])["feature_map"]
            assert got[key].shape == want.shape == (len(rows), 512, 1, 1)
            torch.testing.assert_close(got[key], want, rtol=2e-3, atol=2e-3)  # float16 storage


def test_cache_refuses_other_frames(trained):
    out, _ = trained
    index = np.load(out / encoder.FEATURES_DIR / "index.npy")
    with pytest.raises(ValueError, match="other frames"):
        FeatureCache(out, [layout.image_key("cam_left_active")], index[:-1])
    with pytest.raises(FileNotFoundError, match="uaf encoder"):
        FeatureCache(out.parent / "nothing", [layout.image_key("cam_left_active")], index)


def test_rerun_is_a_no_op_and_other_settings_are_refused(trained, cube):
    out, info = trained
    again = train_encoder(cube, out, scale="smoke", preset=TINY, progress=False, verbose=False)
    assert again["backbone_sha256"] == info["backbone_sha256"]
    with pytest.raises(FileExistsError, match="other settings"):
        train_encoder(
            cube, out, scale="smoke", preset=EncoderPreset(steps=5, batch_size=4, image_downsample=1)
        )


@pytest.mark.slow
def test_interrupted_encoder_resumes_to_the_same_weights(cube, tmp_path, monkeypatch):
    whole = train_encoder(
        cube, tmp_path / "whole", scale="smoke", preset=TINY, progress=False, verbose=False, build_cache=False
    )
    calls = {"n": 0}
    real = torch.optim.AdamW.step

    def stop_after_two(self, *a, **k):
        calls["n"] += 1
        if calls["n"] > 2:
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(torch.optim.AdamW, "step", stop_after_two)
    with pytest.raises(KeyboardInterrupt):
        train_encoder(cube, tmp_path / "cut", scale="smoke", preset=TINY, progress=False, verbose=False)
    assert (tmp_path / "cut" / encoder.STATE_FILE).is_file()
    monkeypatch.setattr(torch.optim.AdamW, "step", real)
    with pytest.raises(FileExistsError, match="--resume"):
        train_encoder(cube, tmp_path / "cut", scale="smoke", preset=TINY, progress=False, verbose=False)
    resumed = train_encoder(
        cube,
        tmp_path / "cut",
        scale="smoke",
        preset=TINY,
        resume=True,
        progress=False,
        verbose=False,
        build_cache=False,
    )
    assert resumed["backbone_sha256"] == whole["backbone_sha256"]


def test_policy_on_cached_maps_keeps_the_encoder_and_reloads_with_plain_lerobot(trained, cube, tmp_path):
    from lerobot.policies import make_pre_post_processors
    from lerobot.policies.act import ACTPolicy

    out, info = trained
    res = _train_on_maps(cube, out, tmp_path / "A")
    run = json.loads((tmp_path / "A" / "run.json").read_text())
    assert run["encoder"] == {"dir": str(out.resolve()), "backbone_sha256": info["backbone_sha256"]}
    assert res.summary["encoder"] == run["encoder"]
    loaded = ACTPolicy.from_pretrained(res.final_dir)
    enc = load_file(str(out / encoder.BACKBONE_FILE))
    bb = loaded.model.backbone.state_dict()
    assert all(torch.equal(bb[k], enc[k]) for k in enc)  # frozen: training did not move it
    # the transformer side did learn something
    assert res.summary["final_l1"] != res.summary["first_l1"]
    # the reloaded policy computes from images what training computed from the cached maps
    loaded.eval()
    pre, _ = make_pre_post_processors(loaded.config, pretrained_path=str(res.final_dir))
    data = MaskedDataset(cube, "A", verbose=False)
    rows = np.arange(3, 11)
    cache = FeatureCache(out, data.cfg.image_keys, data._index.numpy())
    with torch.no_grad():
        from_images = loaded.model(_stack(loaded, pre(data.get_batch(rows))))[0]
        cached = pre(data.get_batch(rows))
        cached.update(cache.lookup(rows))
        with encoder.cached_backbone(loaded):
            from_maps = loaded.model(_stack(loaded, cached))[0]
    torch.testing.assert_close(from_maps, from_images, rtol=1e-2, atol=1e-2)


def _stack(policy, batch):
    b = dict(batch)
    b["observation.images"] = [b[k] for k in policy.config.image_features]
    return b


def test_resume_with_another_encoder_is_refused(trained, cube, tmp_path):
    out, _ = trained
    _train_on_maps(cube, out, tmp_path / "A")
    with pytest.raises(ValueError, match="encoder"):  # the same run without the encoder: refused
        train_policy(
            "A",
            cube,
            tmp_path / "A",
            scale="smoke",
            steps=8,
            overrides=QUICK,
            progress=False,
            verbose=False,
            resume=True,
        )


# ------------------------------------------------- one engine for the three trainers
PRIV = dict(batch_size=4, log_every=2, checkpoint_every=4, val_every=4)


def _privileged(cube, out, **kw):
    from uaf_mini.learn.privileged import train_privileged

    args = dict(steps=8, overrides=PRIV, threads=1, scale="smoke", progress=False, verbose=False)
    return train_privileged(cube, out, **{**args, **kw})


def test_every_trainer_writes_the_same_log_layout(trained, cube, tmp_path):
    """ACT, the encoder and the privileged diagnostic: one header, empty cells where a column is moot."""
    from uaf_mini.learn.engine import LOG_COLUMNS, read_log

    out, _ = trained
    act = _train_on_maps(cube, out, tmp_path / "A").run_dir
    _privileged(cube, tmp_path / "priv", steps=4)
    logs = {"act": read_log(act), "encoder": read_log(out), "privileged": read_log(tmp_path / "priv")}
    for name, log in logs.items():
        assert list(log.columns) == list(LOG_COLUMNS), name
        assert (log["loss"] > 0).all() and (log["samples_per_s"] > 0).all(), name
    assert logs["act"]["step"].tolist() == [2, 4] and logs["privileged"]["step"].tolist() == [2, 4]
    assert logs["encoder"]["step"].tolist() == [TINY.steps]  # a row every 25 steps and after the last
    enc = logs["encoder"]
    assert enc[["epoch", "l1", "kl", "val_l1"]].isna().all().all()  # no L1, KL, epoch or validation
    for name in ("act", "privileged"):
        log = logs[name]
        assert log[["epoch", "l1", "kl"]].notna().all().all(), name
        assert log["val_l1"].isna().tolist() == [True, False], name  # validated at step 4


def test_interrupted_privileged_run_resumes_to_the_same_weights(cube, tmp_path):
    from uaf_mini.learn.engine import latest_checkpoint

    whole = _privileged(cube, tmp_path / "whole")

    def stop(step, info):
        if step == 6:
            raise KeyboardInterrupt

    cut = tmp_path / "cut"
    with pytest.raises(KeyboardInterrupt):
        _privileged(cube, cut, callback=stop)
    assert latest_checkpoint(cut / "checkpoints").name == "000004" and not (cut / "final").exists()
    with pytest.raises(FileExistsError, match="--resume"):
        _privileged(cube, cut)
    with pytest.raises(ValueError, match=r"cannot resume .*preset\.batch_size: run has 4, asked 2"):
        _privileged(cube, cut, resume=True, overrides=dict(PRIV, batch_size=2))
    resumed = _privileged(cube, cut, resume=True)
    a, b = _state(tmp_path / "whole" / "final"), _state(cut / "final")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert resumed["final_val_l1"] == whole["final_val_l1"] and resumed["steps"] == 8
    la, lb = (pd.read_csv(d / "log.csv") for d in (tmp_path / "whole", cut))
    assert la["step"].tolist() == lb["step"].tolist() == [2, 4, 6, 8]
    np.testing.assert_array_equal(la["l1"].to_numpy(), lb["l1"].to_numpy())


def _state(path):
    from lerobot.policies.act import ACTPolicy

    return ACTPolicy.from_pretrained(path).state_dict()


def test_privileged_honours_the_train_flags_and_refuses_bad_values(cube, tmp_path, capsys):
    from lerobot.policies.act import ACTPolicy

    from uaf_mini import cli

    out = tmp_path / "priv"
    base = ["train", "--policy", "privileged", "--dataset", str(cube), "--no-progress"]
    flags = ["--device", "cpu", "--threads", "1", "--batch-size", "4", "--steps", "2", "--seed", "5"]
    assert cli.main([*base, "--out", str(out), *flags, "--scale", "smoke", "--chunk-size", "12"]) == 0
    run = json.loads((out / "run.json").read_text())
    assert (run["threads"], run["device"], run["scale"], run["seed"]) == (1, "cpu", "smoke", 5)
    assert run["preset"]["batch_size"] == 4 and run["preset"]["chunk_size"] == 12
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 2 and summary["batch_size"] == 4
    config = ACTPolicy.from_pretrained(out / "final").config
    assert config.chunk_size == 12 and not config.image_features  # the one ACT builder, no backbone
    capsys.readouterr()
    for bad, words in (
        (["--batch-size", "0"], "--batch-size"),
        (["--batch-size", "100000"], "a --batch-size of at most"),
        (["--image-downsample", "2"], "--image-downsample: not a setting of the privileged"),
        (["--device", "tpu"], "--device"),
    ):
        assert cli.main([*base, "--out", str(tmp_path / "bad"), *bad]) == 2, bad
        err = [line for line in capsys.readouterr().err.splitlines() if ": error: " in line]
        assert len(err) == 1 and words in err[0], (bad, err)
    assert not (tmp_path / "bad" / "final").exists()


def test_an_encoder_of_the_first_episodes_serves_a_policy_of_the_same_episodes(cube, tmp_path):
    """A data-scaling point: the encoder and the policy both take the first 2 of the 3 episodes."""
    enc = tmp_path / "enc2"
    info = train_encoder(cube, enc, scale="smoke", preset=TINY, progress=False, verbose=False, episodes=2)
    whole = json.loads((cube / "meta" / "info.json").read_text())
    lengths = [
        json.loads(line)["steps"] for line in (cube / "meta" / "uaf_episodes.jsonl").read_text().splitlines()
    ]
    assert info["episodes"] == 2 and info["identity"]["episodes"] == 2
    assert info["n_frames"] == sum(lengths[:2]) < whole["total_frames"]  # the frames of the first two
    assert len(np.load(enc / "features" / "index.npy")) == info["n_frames"]
    assert len(info["split"]["train"]) + len(info["split"]["val"]) == 2
    run = train_policy(
        "A",
        cube,
        tmp_path / "A2",
        scale="smoke",
        steps=4,
        overrides=QUICK,
        progress=False,
        verbose=False,
        encoder=enc,
        episodes=2,
    )
    assert run.summary["n_episodes"] == 2
    with pytest.raises(ValueError, match="the encoder took the first 2 episodes"):
        _train_on_maps(cube, enc, tmp_path / "A3")  # every episode against an encoder of two
