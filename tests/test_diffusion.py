"""lerobot's Diffusion Policy as the second policy class: its preset, training, resume, encoder recipe,
reload with plain lerobot, deterministic execution, and the registry's cells."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from uaf_mini import layout
from uaf_mini.dataset.synthetic import make_synthetic_master_dataset
from uaf_mini.learn import diffusion
from uaf_mini.learn.train import train_policy
from uaf_mini.scale import get_scale

QUICK = dict(batch_size=4, log_every=2, val_every=4, val_batches=1, checkpoint_every=4)


def _train(root, out, steps=8, **kw):
    return train_policy(
        "A",
        root,
        out,
        scale="smoke",
        steps=steps,
        overrides=QUICK,
        progress=False,
        verbose=False,
        policy_class=kw.pop("policy_class", "diffusion"),
        **kw,
    )


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("dp") / "ds"
    return make_synthetic_master_dataset(
        root, n_episodes=6, frames_per_episode=16, image_size=(24, 32), seed=3
    )


@pytest.fixture(scope="module")
def trained(dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("dp") / "run"
    return _train(dataset, out)


@pytest.mark.parametrize(
    "change, words",
    [
        ({"horizon": 10}, "multiple of 4"),
        ({"n_action_steps": 9}, "at most horizon"),
        ({"num_inference_steps": 30}, "at most num_train_timesteps"),
        ({"down_dims": (16, 30)}, "multiple of n_groups"),
        ({"horizon": 0}, "horizon must be at least 1"),
    ],
)
def test_preset_refuses_what_lerobot_would_refuse_later(change, words):
    base = get_scale("smoke").diffusion
    with pytest.raises(ValueError, match=words) as err:
        replace(base, **change)
    assert "\n" not in str(err.value)


def test_every_scale_builds_a_lerobot_diffusion_config():
    for name in ("smoke", "course", "paper"):
        c = diffusion.diffusion_config("WA-P", name, encoder=True)
        head = get_scale(name).diffusion
        assert (c.type, c.n_obs_steps, c.horizon, c.n_action_steps) == (
            "diffusion",
            1,
            head.horizon,
            head.n_action_steps,
        )
        assert c.noise_scheduler_type == "DDIM" and c.crop_shape is None
        assert set(c.image_features) == {
            f"observation.images.{k}"
            for k in ("cam_left_wrist", "cam_right_wrist", "cam_left_active", "cam_right_active")
        }


def test_training_writes_a_run_that_plain_lerobot_reloads(trained):
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    run = json.loads((trained.run_dir / "run.json").read_text())
    assert run["policy_class"] == "diffusion"
    assert run["diffusion"] == get_scale("smoke").diffusion.to_dict()
    assert "tokens" not in run
    s = trained.summary
    assert s["policy_class"] == "diffusion" and s["first_loss"] > 0 and np.isfinite(s["final_val_l1"])
    assert s["first_l1"] is None  # no action L1 in training: the loss is the denoising error
    rows = (trained.run_dir / "log.csv").read_text().splitlines()
    lrs = [float(r.split(",")[5]) for r in rows[1:]]
    assert lrs[-1] < lrs[0]  # the cosine schedule decays to 0 at the last step
    loaded = DiffusionPolicy.from_pretrained(trained.final_dir)
    saved = load_file(str(trained.final_dir / "model.safetensors"))
    assert all(torch.equal(loaded.state_dict()[k], v) for k, v in saved.items())


def test_an_interrupted_run_resumes_to_the_same_weights(dataset, trained, tmp_path):
    def stop(step, info):
        if step == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _train(dataset, tmp_path / "r", callback=stop)
    _train(dataset, tmp_path / "r", resume=True)
    a = load_file(str(trained.final_dir / "model.safetensors"))
    b = load_file(str(tmp_path / "r" / "final" / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    log_a = [r.split(",")[2] for r in (trained.run_dir / "log.csv").read_text().splitlines()]
    log_b = [r.split(",")[2] for r in (tmp_path / "r" / "log.csv").read_text().splitlines()]
    assert log_a == log_b  # the same losses, the learning-rate schedule included


def test_a_resume_with_the_other_policy_class_is_refused(dataset, tmp_path):
    _train(dataset, tmp_path / "r", steps=4)
    with pytest.raises(ValueError, match="policy_class: run has 'diffusion', asked 'act'"):
        _train(dataset, tmp_path / "r", steps=8, resume=True, policy_class="act")
    with pytest.raises(ValueError, match="--policy-class 'unet'"):
        _train(dataset, tmp_path / "other", policy_class="unet")


def _observations(cfg_root, n):
    """Full master-layout observations from the dataset's first frames."""
    from uaf_mini.learn.loader import MaskedDataset

    data = MaskedDataset(cfg_root, "WA-P", verbose=False)  # WA-P loads every camera A needs and more
    batch = data.get_batch(np.arange(n))
    obs = {layout.STATE_KEY: np.zeros((n, layout.STATE_DIM), np.float32)}
    for key in batch:
        if key.startswith(layout.IMAGE_KEY_PREFIX):
            obs[key] = (255 * batch[key].permute(0, 2, 3, 1).numpy()).astype(np.uint8)
    return obs


def test_the_runner_draws_its_noise_from_the_trials_seeds(dataset, trained):
    from uaf_mini.evaluation.runner import PolicyRunner

    runner = PolicyRunner(trained.final_dir)
    assert runner.execution == {
        "policy_class": "diffusion",
        "horizon": 8,
        "n_action_steps": 4,
        "num_inference_steps": 4,
        "noise_seed": 0,
    }
    obs = _observations(dataset, 2)

    def actions(seed, steps=5):
        runner.reset([seed, seed + 1])
        return np.stack([runner.act_batch(obs) for _ in range(steps)])

    first, again, other = actions(7), actions(7), actions(8)
    assert np.array_equal(first, again)
    assert not np.allclose(first, other)  # another draw of noise denoises into another chunk
    assert runner.attention_trace() is None  # a U-Net has no tokens to attend to
    runner.set_execution("off", 2)
    assert runner.execution["n_action_steps"] == 2
    with pytest.raises(ValueError, match="open loop"):
        runner.set_execution(0.01)
    with pytest.raises(ValueError, match="no CVAE latent"):
        PolicyRunner(trained.final_dir, latent="sample")


def test_registry_cells_of_the_diffusion_policy():
    from uaf_mini.experiments import registry
    from uaf_mini.experiments.registry import Cell, CellError

    cells = registry.select(patterns=["diffusion"])
    assert [c.name for c in cells] == ["dp_A_s0", "dp_A_s1"]
    cmd = cells[0].train_command(registry.ROOT / "runs")
    assert cmd[cmd.index("--policy-class") + 1] == "diffusion" and "--encoder" in cmd
    ok = dict(name="x", task="sort_cans", policy="A", trials=2, recipe="encoder", policy_class="diffusion")
    for bad, field in (
        ({"policy_class": "unet"}, "policy_class"),
        ({"latent": "sample"}, "policy_class"),
        ({"ensemble": "0.01"}, "policy_class"),
        ({"policy": "privileged"}, "policy_class"),
    ):
        with pytest.raises(CellError, match=f"cell 'x': {field}:"):
            Cell(**(ok | bad))
    assert Cell(**(ok | {"ensemble": "off", "n_action_steps": 2})).policy_class == "diffusion"


@pytest.fixture(scope="module")
def cube_with_encoder(tmp_path_factory):
    """A recorded smoke cube dataset at 48 x 64 (2 x 2 ``layer4`` maps) and a tiny frozen encoder of it."""
    from uaf_mini.learn.encoder import EncoderPreset, train_encoder
    from uaf_mini.recording.record import record_dataset

    base = tmp_path_factory.mktemp("dpenc")
    root = base / "ds"
    record_dataset("cube_in_box", root, episodes=3, scale="smoke", progress=False)
    tiny = EncoderPreset(steps=4, batch_size=4, image_downsample=1, checkpoint_every=2, val_frames=8)
    train_encoder(root, base / "encoder", scale="smoke", preset=tiny, progress=False, verbose=False)
    return root, base / "encoder"


def test_on_cached_maps_the_encoder_stays_and_images_give_what_the_maps_gave(cube_with_encoder, tmp_path):
    from lerobot.policies import make_pre_post_processors
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    from uaf_mini.learn import encoder
    from uaf_mini.learn.encoder import FeatureCache
    from uaf_mini.learn.loader import MaskedDataset

    root, enc = cube_with_encoder
    res = _train(root, tmp_path / "dp", encoder=enc)
    loaded = DiffusionPolicy.from_pretrained(res.final_dir).eval()
    saved = load_file(str(enc / encoder.BACKBONE_FILE))
    bb = loaded.diffusion.rgb_encoder.backbone.state_dict()
    for key, value in saved.items():  # frozen, under Diffusion Policy's names
        child, rest = key.split(".", 1)
        assert torch.equal(bb[f"{diffusion.RESNET_CHILDREN.index(child)}.{rest}"], value)
    pre, _ = make_pre_post_processors(loaded.config, pretrained_path=str(res.final_dir))
    data = MaskedDataset(root, "A", verbose=False)
    rows = np.arange(2, 8)
    cache = FeatureCache(enc, data.cfg.image_keys, data._index.numpy())

    def conditioning(batch):
        b = diffusion.with_time_axis(batch)
        b["observation.images"] = torch.stack([b[k] for k in loaded.config.image_features], dim=1)[:, None]
        return loaded.diffusion._prepare_global_conditioning(b)

    with torch.no_grad():
        from_images = conditioning(pre(data.get_batch(rows)))
        cached = pre(data.get_batch(rows))
        cached.update(cache.lookup(rows))
        with diffusion.cached_backbone(loaded):
            from_maps = conditioning(cached)
    torch.testing.assert_close(from_maps, from_images, rtol=1e-3, atol=1e-3)


@pytest.mark.slow
def test_the_command_line_trains_and_evaluates_a_diffusion_policy(cube_with_encoder, tmp_path, capsys):
    """``uaf train --policy-class diffusion`` then ``uaf eval``: twice on the same seeds, the same trials."""
    from uaf_mini.cli import main

    root, enc = cube_with_encoder
    run = tmp_path / "run"
    argv = ["train", "--policy", "A", "--policy-class", "diffusion", "--dataset", str(root)]
    argv += ["--encoder", str(enc), "--scale", "smoke", "--steps", "6", "--out", str(run), "--no-progress"]
    assert main(argv) == 0
    assert json.loads((run / "run.json").read_text())["policy_class"] == "diffusion"
    for out in ("e1", "e2"):
        argv = ["eval", "--checkpoint", str(run / "final"), "--task", "cube_in_box", "--scale", "smoke"]
        assert (
            main(argv + ["--trials", "2", "--out", str(tmp_path / out), "--no-progress", "--no-video"]) == 0
        )
    execution = json.loads((tmp_path / "e1" / "eval.json").read_text())["execution"]
    assert execution["policy_class"] == "diffusion" and execution["noise_seed"] == 0
    for f in sorted((tmp_path / "e1" / "trajectories").glob("*.npz")):
        a, b = np.load(f), np.load(tmp_path / "e2" / "trajectories" / f.name)
        assert all(np.array_equal(a[k], b[k]) for k in a.files)
    capsys.readouterr()
    argv = ["eval", "--checkpoint", str(run / "final"), "--task", "cube_in_box", "--scale", "smoke"]
    assert main(argv + ["--trials", "1", "--out", str(tmp_path / "e3"), "--ensemble", "0.01"]) == 2
    assert "open loop" in capsys.readouterr().err


def test_a_checkpoint_of_another_lerobot_policy_type_is_refused_in_one_line(trained, tmp_path):
    import shutil

    from uaf_mini.evaluation.runner import PolicyRunner
    from uaf_mini.utils.files import DamagedFileError

    ck = tmp_path / "ck"
    shutil.copytree(trained.final_dir, ck)
    config = json.loads((ck / "config.json").read_text())
    (ck / "config.json").write_text(json.dumps(config | {"type": "pi0"}))
    with pytest.raises(DamagedFileError, match="names a lerobot 'pi0' policy") as err:
        PolicyRunner(ck)
    assert "\n" not in str(err.value)
