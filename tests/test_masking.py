"""The masking loader: masked features, agreement with LeRobotDataset, no masked decoding."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uaf_mini import layout
from uaf_mini.ablation import masking
from uaf_mini.ablation.naming import TABLE_I_POLICIES, parse
from uaf_mini.dataset.synthetic import make_synthetic_master_dataset
from uaf_mini.learn import loader

CHUNK = 5
DELTA = {"action": [i / 10 for i in range(CHUNK)]}


@pytest.fixture(scope="module")
def lerobot_ds(master_dataset):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset(
        "synthetic/master", root=master_dataset, delta_timestamps=DELTA, video_backend="pyav"
    )


@pytest.fixture(scope="module")
def views(master_dataset):
    return {
        name: loader.MaskedDataset(master_dataset, name, delta_timestamps=DELTA, verbose=False)
        for name in TABLE_I_POLICIES
    }


@pytest.mark.parametrize("name", TABLE_I_POLICIES)
def test_masked_features_match_the_grammar(views, lerobot_ds, name):
    cfg = parse(name)
    view = views[name]
    feats = view.features
    image_keys = sorted(k for k in feats if k.startswith(layout.IMAGE_KEY_PREFIX))
    assert image_keys == sorted(cfg.image_keys)
    assert tuple(feats[layout.STATE_KEY]["shape"]) == (cfg.state_dim,)
    assert tuple(feats[layout.STATE_KEY]["names"]) == cfg.state_names
    assert tuple(feats[layout.ACTION_KEY]["shape"]) == (30,)
    # policy features for lerobot: the same keys, CHW images
    inp, out = masking.policy_features(cfg, lerobot_ds.meta.features)
    assert set(inp) == set(cfg.image_keys) | {layout.STATE_KEY}
    assert inp[layout.STATE_KEY].shape == (cfg.state_dim,)
    assert all(inp[k].shape == (3, 24, 32) for k in cfg.image_keys)
    assert list(out) == [layout.ACTION_KEY] and out[layout.ACTION_KEY].shape == (30,)
    # statistics: sliced by name, cameras filtered
    idx = [layout.STATE_NAMES.index(n) for n in cfg.state_names]
    full = lerobot_ds.meta.stats
    for stat in ("mean", "std", "min", "max"):
        np.testing.assert_array_equal(
            view.stats[layout.STATE_KEY][stat], np.asarray(full[layout.STATE_KEY][stat])[idx]
        )
        np.testing.assert_array_equal(
            view.stats[layout.ACTION_KEY][stat], np.asarray(full[layout.ACTION_KEY][stat])
        )
    assert {k for k in view.stats if k.startswith(layout.IMAGE_KEY_PREFIX)} == set(cfg.image_keys)


@pytest.mark.parametrize("name", ["A", "WA-PV_AT_A", "S_LWA-P", "W_RA", "S"])
def test_items_agree_with_lerobot_getitem(views, lerobot_ds, name):
    view = views[name]
    idx = torch.tensor([layout.STATE_NAMES.index(n) for n in parse(name).state_names])
    assert len(view) == len(lerobot_ds)
    # first frame, frames near an episode end (padded chunks), and the very last frame
    for i in [0, 3, 12, 14, 15, 16, 47, len(view) - 1]:
        mine, ref = view[i], lerobot_ds[i]
        expected_keys = set(parse(name).image_keys) | {
            layout.STATE_KEY,
            "action",
            "action_is_pad",
            "task",
            *masking.INDEX_COLUMNS,
        }
        assert set(mine) == expected_keys
        for key, val in mine.items():
            want = ref[key]
            if key == "task":
                assert val == want
                continue
            if key == layout.STATE_KEY:
                want = want[idx]
            assert val.dtype == want.dtype, key
            assert val.shape == want.shape, key
            assert torch.equal(val, want), (key, i)
    # the padding really happens at episode ends
    assert view[15]["action_is_pad"].tolist() == [False, True, True, True, True]


def test_batches_equal_stacked_items(views):
    view = views["WA-P"]
    rows = [2, 30, 17, 5]
    batch = view.get_batch(rows)
    for j, r in enumerate(rows):
        item = view[r]
        for key, val in item.items():
            if key == "task":
                assert batch["task"][j] == val
            else:
                assert torch.equal(batch[key][j], val)


def test_resampled_images_are_area_averages(master_dataset, lerobot_ds):
    view = loader.MaskedDataset(
        master_dataset, "A", delta_timestamps=DELTA, verbose=False, image_size=(12, 16)
    )
    assert view.features["observation.images.cam_left_active"]["shape"] == (12, 16, 3)
    ref = lerobot_ds[7]["observation.images.cam_left_active"]
    want = torch.nn.functional.avg_pool2d(ref[None], 2)[0]
    torch.testing.assert_close(view[7]["observation.images.cam_left_active"], want, rtol=0, atol=1e-6)


def test_same_actions_and_frames_for_every_configuration(views):
    ref = views["A"]
    for name, view in views.items():
        assert len(view) == len(ref)
        for i in [0, 9, 15, 40, len(ref) - 1]:
            a, b = view[i], ref[i]
            assert torch.equal(a["action"], b["action"]), name
            assert torch.equal(a["action_is_pad"], b["action_is_pad"]), name
            assert torch.equal(a["index"], b["index"]) and torch.equal(a["episode_index"], b["episode_index"])
        # a camera both configurations use shows the same pixels
        shared = set(parse(name).image_keys) & set(parse("A").image_keys)
        for key in shared:
            assert torch.equal(view[21][key], ref[21][key])


def test_episode_split_is_deterministic_and_shared():
    s1 = masking.split_episodes(20, 0.1, seed=0)
    assert s1 == masking.split_episodes(20, 0.1, seed=0)
    assert len(s1.val) == 2 and len(s1.train) == 18
    assert set(s1.train).isdisjoint(s1.val) and set(s1.train) | set(s1.val) == set(range(20))
    others = {masking.split_episodes(20, 0.1, seed=s).val for s in range(10)}
    assert len(others) > 1  # the seed matters
    assert masking.split_episodes(1, 0.1).val == ()
    assert masking.split_episodes(5, 0.0).val == ()
    with pytest.raises(ValueError):
        masking.split_episodes(0)


def test_masked_cameras_are_never_read_or_decoded(master_dataset, monkeypatch, caplog):
    import logging

    import pyarrow.parquet as pq

    caplog.set_level(logging.INFO, logger="uaf_mini.learn.loader")
    decoded, read_columns = [], []
    real_decode, real_read = loader._decode_png_column, pq.read_table

    def spy_decode(key, blobs, threads=2):
        decoded.append(key)
        return real_decode(key, blobs, threads)

    def spy_read(path, columns=None, **kw):
        if "/data/" in str(path):  # frame data (metadata files are read too, but hold no images)
            read_columns.append(list(columns) if columns is not None else None)
        return real_read(path, columns=columns, **kw)

    monkeypatch.setattr(loader, "_decode_png_column", spy_decode)
    monkeypatch.setattr(pq, "read_table", spy_read)
    view = loader.MaskedDataset(master_dataset, "W_RA", delta_timestamps=DELTA)
    for i in range(len(view)):
        view[i]
    want = set(parse("W_RA").image_keys)
    assert set(decoded) == want and len(decoded) == len(want)  # each camera decoded once, into the cache
    assert read_columns and all(c is not None for c in read_columns)
    read_images = {c for cols in read_columns for c in cols if c.startswith(layout.IMAGE_KEY_PREFIX)}
    assert read_images == want
    out = caplog.text  # the cache size is reported (logging; uaf commands show it on stderr)
    assert "caching 3 camera(s)" in out and "3 masked camera(s)" in out
    assert view.cache_bytes == len(view) * 3 * 24 * 32 * 3


def test_mask_observation_on_a_full_observation():
    rng = np.random.default_rng(0)
    obs = {layout.image_key(c): rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for c in layout.CAMERAS}
    obs[layout.STATE_KEY] = rng.normal(size=110).astype(np.float32)
    cfg = parse("S_LWA-PV_AT_A")
    out = masking.mask_observation(obs, cfg)
    assert set(out) == set(cfg.image_keys) | {layout.STATE_KEY}
    names = cfg.state_names
    want = np.array([obs[layout.STATE_KEY][layout.STATE_NAMES.index(n)] for n in names], np.float32)
    np.testing.assert_array_equal(out[layout.STATE_KEY].numpy(), want)
    img = out["observation.images.cam_left_high"]
    assert img.shape == (3, 24, 32) and img.dtype == torch.float32
    np.testing.assert_allclose(
        img.permute(1, 2, 0).numpy() * 255, obs["observation.images.cam_left_high"], atol=1e-4
    )
    # batched input gives the same as one at a time
    batch = {k: np.stack([v, v]) for k, v in obs.items()}
    outb = masking.mask_observation(batch, cfg)
    assert torch.equal(outb[layout.STATE_KEY][1], out[layout.STATE_KEY])
    # only the needed cameras have to be present
    slim = {k: v for k, v in obs.items() if k in cfg.image_keys or k == layout.STATE_KEY}
    assert torch.equal(masking.mask_observation(slim, cfg)[layout.STATE_KEY], out[layout.STATE_KEY])
    with pytest.raises(ValueError, match="cam_left_high"):
        masking.mask_observation(
            {k: v for k, v in obs.items() if k != "observation.images.cam_left_high"}, cfg
        )
    with pytest.raises(ValueError, match="110"):
        masking.mask_observation({**obs, layout.STATE_KEY: np.zeros(50, np.float32)}, cfg)
    with pytest.raises(ValueError, match="uint8"):
        masking.mask_observation({**obs, "observation.images.cam_left_high": np.zeros((24, 32, 3))}, cfg)


@pytest.fixture(scope="module")
def lacking_dataset(tmp_path_factory):
    """A master-like dataset recorded without wrist cameras and without pressure."""
    from lerobot.datasets import LeRobotDataset

    feats = layout.dataset_features((8, 8))
    for cam in layout.WRIST_CAMERAS:
        del feats[layout.image_key(cam)]
    names = [n for n in layout.STATE_NAMES if "pressure" not in n]
    feats[layout.STATE_KEY] = {"dtype": "float32", "shape": (len(names),), "names": names}
    root = tmp_path_factory.mktemp("lacking") / "lacking"
    ds = LeRobotDataset.create(
        "t/lacking",
        fps=10,
        features=feats,
        root=root,
        robot_type=layout.ROBOT_TYPE,
        use_videos=False,
        video_backend="pyav",
    )
    for _ in range(2):
        for t in range(4):
            frame = {
                k: np.full((8, 8, 3), 10 * t, np.uint8)
                for k in feats
                if k.startswith(layout.IMAGE_KEY_PREFIX)
            }
            frame[layout.STATE_KEY] = np.arange(len(names), dtype=np.float32) + t
            frame[layout.ACTION_KEY] = np.full(30, t, np.float32)
            frame["task"] = "t"
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root, names


def test_missing_streams_are_named(lacking_dataset):
    root, _ = lacking_dataset
    with pytest.raises(ValueError) as err:
        loader.MaskedDataset(root, "WA-P", verbose=False)
    msg = str(err.value)
    assert "observation.images.cam_left_wrist" in msg and "observation.images.cam_right_wrist" in msg
    assert "left_hand_pressure_*" in msg and "WA-P" in msg


def test_state_is_sliced_by_name_not_position(lacking_dataset):
    root, names = lacking_dataset
    view = loader.MaskedDataset(root, "A-V_A", verbose=False)
    got = view[1][layout.STATE_KEY].numpy()
    want = np.array([names.index(n) + 1 for n in parse("A-V_A").state_names], np.float32)
    np.testing.assert_array_equal(got, want)


def test_video_dataset_agrees_with_lerobot(tmp_path):
    from lerobot.datasets import LeRobotDataset

    root = make_synthetic_master_dataset(
        tmp_path / "vid", n_episodes=2, frames_per_episode=6, image_size=(24, 32), use_videos=True
    )
    ref = LeRobotDataset("synthetic/vid", root=root, delta_timestamps=DELTA, video_backend="pyav")
    view = loader.MaskedDataset(root, "A", delta_timestamps=DELTA, verbose=False)
    for i in [0, 5, 6, 11]:
        for key in ("observation.images.cam_left_active", "observation.images.cam_right_active", "action"):
            assert torch.equal(view[i][key], ref[i][key]), (i, key)
