"""Trainable BatchNorm in a randomly initialised backbone, folded back for plain lerobot."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torchvision.ops.misc import FrozenBatchNorm2d

from uaf_mini import layout
from uaf_mini.evaluation.runner import PolicyRunner
from uaf_mini.learn import train
from uaf_mini.learn.backbone_norm import frozen_batchnorm, has_trainable_batchnorm, use_trainable_batchnorm
from uaf_mini.learn.policy import act_config, build_policy

QUICK = dict(batch_size=4, log_every=2, val_every=4, val_batches=1, checkpoint_every=4)


def _obs(seed: int, image_size=(24, 32)) -> dict:
    rng = np.random.default_rng(seed)
    obs = {
        layout.image_key(c): rng.integers(0, 256, (*image_size, 3), dtype=np.uint8) for c in layout.CAMERAS
    }
    obs[layout.STATE_KEY] = rng.normal(size=layout.STATE_DIM).astype(np.float32)
    return obs


def test_swap_and_fold_compute_the_same_function():
    features = layout.dataset_features((48, 64))
    policy, _, _ = build_policy(act_config("A_L", "smoke", features=features), None, backbone_norm="frozen")
    assert not has_trainable_batchnorm(policy)
    n = use_trainable_batchnorm(policy)
    assert n == 20  # ResNet18: the stem, 16 in the blocks, 3 in the downsample paths
    assert has_trainable_batchnorm(policy)
    # Give the layers non-trivial statistics by a few training-mode passes.
    policy.model.backbone.train()
    with torch.no_grad():
        for _ in range(3):
            policy.model.backbone(torch.rand(4, 3, 48, 64) * 3 + 1)
    policy.model.backbone.eval()
    x = torch.rand(2, 3, 48, 64)
    with torch.no_grad():
        want = policy.model.backbone(x)["feature_map"]
        with frozen_batchnorm(policy):
            assert not has_trainable_batchnorm(policy)
            assert any(isinstance(m, FrozenBatchNorm2d) for m in policy.model.backbone.modules())
            got = policy.model.backbone(x)["feature_map"]
    assert has_trainable_batchnorm(policy)  # restored after the block
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_running_stats_move_during_training(master_dataset, tmp_path):
    res = train.train_policy(
        "A_L",
        master_dataset,
        tmp_path / "bn",
        scale="smoke",
        seed=0,
        steps=4,
        overrides=QUICK,
        threads=1,
        progress=False,
        verbose=False,
    )
    info = json.loads((res.run_dir / "run.json").read_text())
    assert info["backbone_norm_trained"] is True
    assert info["backbone_pretrained"] is False
    from lerobot.policies.act import ACTPolicy

    loaded = ACTPolicy.from_pretrained(res.final_dir)
    frozen = [m for m in loaded.model.backbone.modules() if isinstance(m, FrozenBatchNorm2d)]
    assert len(frozen) == 20
    # The saved statistics are the trained ones, not lerobot's identity defaults.
    assert any(not torch.allclose(m.running_var, torch.ones_like(m.running_var)) for m in frozen)


def test_plain_lerobot_reload_gives_the_trained_policys_actions(master_dataset, tmp_path):
    """The checkpoint, reloaded with plain lerobot, acts exactly like the policy that was trained."""
    captured = {}

    def keep(step, info):
        captured["step"] = step

    res = train.train_policy(
        "A_L-P",
        master_dataset,
        tmp_path / "run",
        scale="smoke",
        seed=1,
        steps=4,
        overrides=QUICK,
        threads=1,
        progress=False,
        verbose=False,
        callback=keep,
    )
    # The in-memory trained policy: rebuild it as training did and load the trained weights
    # into its trainable BatchNorm layers.
    from lerobot.policies import make_pre_post_processors
    from lerobot.policies.act import ACTPolicy

    from uaf_mini.ablation.masking import mask_observation
    from uaf_mini.learn.backbone_norm import load_into_trainable

    loaded = ACTPolicy.from_pretrained(res.final_dir)
    trained, _, _ = build_policy(loaded.config, None, backbone_norm="batchnorm")
    assert has_trainable_batchnorm(trained)
    load_into_trainable(trained, loaded.state_dict())
    trained.eval()
    pre, post = make_pre_post_processors(loaded.config, pretrained_path=str(res.final_dir))
    runner = PolicyRunner(res.final_dir)
    for k in range(3):
        obs = _obs(k)
        with torch.no_grad():
            want = post(trained.predict_action_chunk(pre(mask_observation(obs, "A_L-P"))))
            got = runner.post(runner.policy.predict_action_chunk(runner.pre(mask_observation(obs, "A_L-P"))))
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)


def test_frozen_preset_keeps_lerobots_layers(master_dataset, tmp_path):
    res = train.train_policy(
        "A_L",
        master_dataset,
        tmp_path / "frozen",
        scale="smoke",
        seed=0,
        steps=2,
        overrides=dict(QUICK, backbone_norm="frozen"),
        threads=1,
        progress=False,
        verbose=False,
    )
    assert json.loads((res.run_dir / "run.json").read_text())["backbone_norm_trained"] is False


def test_bad_backbone_norm_is_refused():
    from uaf_mini.learn.presets import get_preset

    with pytest.raises(ValueError, match="backbone_norm"):
        get_preset("smoke", backbone_norm="group")
