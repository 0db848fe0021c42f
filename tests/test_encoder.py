"""The frozen per-task encoder: pretext targets, folding, the feature cache, and training on it."""

from __future__ import annotations

import json

import numpy as np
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
