"""The attention read-out of ACT (forward hooks on lerobot's modules) on a small trained policy."""

from __future__ import annotations

import pytest
import torch

from uaf_mini.analysis.attention import attention_shares, blank_cameras, token_groups


@pytest.fixture(scope="module")
def trained(master_dataset, tmp_path_factory):
    from uaf_mini.learn import train
    from uaf_mini.learn.loader import MaskedDataset
    from uaf_mini.learn.policy import load_checkpoint

    out = tmp_path_factory.mktemp("attn") / "WA-P"
    res = train.train_policy(
        "WA-P",
        master_dataset,
        out,
        scale="smoke",
        steps=6,
        overrides=dict(batch_size=4, log_every=2, val_every=6, val_batches=1, checkpoint_every=6),
        threads=1,
        progress=False,
        verbose=False,
    )
    policy, pre, _ = load_checkpoint(res.final_dir)
    data = MaskedDataset(master_dataset, "WA-P", verbose=False, image_size=policy_image_size(policy))
    batch = pre(data.get_batch(list(range(5))))
    return policy, batch


def policy_image_size(policy):
    return tuple(next(iter(policy.config.image_features.values())).shape[1:])


def test_the_shares_of_every_sample_sum_to_one(trained):
    policy, batch = trained
    shares = attention_shares(policy, batch)
    cams = ["cam_left_wrist", "cam_right_wrist", "cam_left_active", "cam_right_active"]
    assert list(shares) == ["latent", "state", *cams]
    assert [g for g, _ in token_groups(policy)] == list(shares)
    total = torch.stack(list(shares.values())).sum(dim=0)
    assert total.shape == (5,)
    torch.testing.assert_close(total, torch.ones(5), atol=1e-5, rtol=0)
    assert all(bool((s >= 0).all()) for s in shares.values())
    assert all(float(shares[c].mean()) > 0 for c in cams)  # every camera gets some attention


def test_blanking_a_cameras_tokens_changes_its_share(trained):
    policy, batch = trained
    before = attention_shares(policy, batch)
    with blank_cameras(policy, ["cam_left_active"]):
        blanked = attention_shares(policy, batch)
    after = attention_shares(policy, batch)  # the hook is gone again
    assert not torch.allclose(blanked["cam_left_active"], before["cam_left_active"], atol=1e-4)
    torch.testing.assert_close(after["cam_left_active"], before["cam_left_active"])
    total = torch.stack(list(blanked.values())).sum(dim=0)
    torch.testing.assert_close(total, torch.ones(5), atol=1e-5, rtol=0)
    with pytest.raises(ValueError, match="not cam_left_high"):
        with blank_cameras(policy, ["cam_left_high"]):
            pass
