"""Kinematics (arm IK, hand shapes, home pose) and the ACT presets, unit by unit."""

from __future__ import annotations

import numpy as np
import pytest

import uaf_mini
from uaf_mini import layout
from uaf_mini.sim.kinematics import (
    ArmIK,
    HandShaper,
    home_action,
    open_pose,
    palm_down_rotation,
    rest_posture,
)
from uaf_mini.sim.tasks import HOME_SITE


@pytest.fixture(scope="module")
def env():
    e = uaf_mini.make_env("cube_in_box", scale="smoke", render_cameras=False)
    yield e
    e.close()


def test_palm_down_rotation_is_a_rotation():
    for side in layout.SIDES:
        for yaw in (-0.5, 0.0, 0.5):
            R = palm_down_rotation(side, yaw=yaw)
            np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
            assert np.linalg.det(R) == pytest.approx(1.0)
            assert R[2, 0] < 0  # the fingers point forward and slightly down


@pytest.mark.parametrize("side", layout.SIDES)
def test_ik_reaches_a_reachable_target(env, side):
    ik = ArmIK(env.model, side, site=f"{side}_pinch")
    q0 = env.data.qpos.copy()
    target = HOME_SITE[side] + np.array([0.08, 0.0, -0.10])
    res = ik.solve(q0, target, palm_down_rotation(side), q_rest=rest_posture(side), iterations=200)
    assert res.pos_error < 2e-3, res
    assert res.rot_error < 0.05, res
    # The model's data is not touched by a solve.
    np.testing.assert_array_equal(env.data.qpos, q0)


def test_home_action_puts_the_hands_home(env):
    a = home_action(env.model, "cube_in_box")
    assert a.shape == (layout.ACTION_DIM,) and a.dtype == np.float32
    np.testing.assert_array_equal(a, env.home_action)
    env.reset(seed=0)
    assert env.task.at_home(env.data)
    for side in layout.SIDES:
        np.testing.assert_allclose(a[layout.action_slice(f"{side}_hand")], open_pose(side), rtol=1e-6)


def test_hand_shapes_close_with_the_width(env):
    shaper = HandShaper(env.model)
    for side in layout.SIDES:
        wide, narrow = shaper.shape(side, "can", 0.094), shaper.shape(side, "can", 0.046)
        assert wide.shape == narrow.shape == (7,)
        assert np.linalg.norm(wide - narrow) > 0.1  # a narrower object closes the fingers further
        lo = env.model.jnt_range[[env.model.joint(n).id for n in layout.PART_JOINTS[f"{side}_hand"]], 0]
        hi = env.model.jnt_range[[env.model.joint(n).id for n in layout.PART_JOINTS[f"{side}_hand"]], 1]
        assert np.all(narrow >= lo - 1e-6) and np.all(narrow <= hi + 1e-6)


def test_every_preset_is_valid_and_bad_fields_are_refused():
    from uaf_mini.learn.presets import PRESETS, get_preset

    for name, p in PRESETS.items():
        assert get_preset(name) == p
    with pytest.raises(ValueError, match="n_action_steps"):
        get_preset("course", n_action_steps=50)
    with pytest.raises(ValueError, match="`n_action_steps` must be 1 when using temporal ensembling"):
        get_preset("smoke", temporal_ensemble_coeff=0.01)
    with pytest.raises(ValueError, match="multiple of n_heads"):
        get_preset("course", dim_model=130)
    with pytest.raises(ValueError, match="unknown preset field"):
        get_preset("course", chunks=3)
    # Out-of-range training settings are refused by the preset itself, not only by the CLI.
    for field, value, words in [
        ("optimizer_lr", -1e-4, "optimizer_lr must be a finite number > 0"),
        ("optimizer_lr", 0.0, "optimizer_lr must be a finite number > 0"),
        ("kl_weight", -1.0, "kl_weight must be a finite number >= 0"),
        ("grad_clip", 0.0, "grad_clip must be a finite number > 0"),
        ("optimizer_weight_decay", float("nan"), "optimizer_weight_decay must be a finite number >= 0"),
        ("dropout", 1.0, r"dropout must be in \[0, 1\)"),
        ("n_vae_encoder_layers", 0, "n_vae_encoder_layers must be at least 1"),
    ]:
        with pytest.raises(ValueError, match=words):
            get_preset("smoke", **{field: value})
    with pytest.raises(ValueError, match="temporal_ensemble_coeff must be None or a finite number >= 0"):
        get_preset("smoke", temporal_ensemble_coeff=float("inf"), n_action_steps=1)


def test_weights_resolution_offline(monkeypatch, tmp_path):
    """Without cached ImageNet weights and without permission to download: a random start, no network."""
    import socket

    import torch

    from uaf_mini.learn import policy

    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    monkeypatch.delenv(policy.DOWNLOAD_ENV, raising=False)

    def no_network(*a, **k):
        raise AssertionError("a network connection was attempted")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    monkeypatch.setattr(policy, "_WARNED", False)
    with pytest.warns(UserWarning, match="starts from scratch"):
        assert policy.resolve_backbone_weights(True) is None
    assert policy.resolve_backbone_weights(False) is None
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / policy.RESNET18_FILE).write_bytes(b"cached")
    assert policy.resolve_backbone_weights(True) == policy.RESNET18_IMAGENET
