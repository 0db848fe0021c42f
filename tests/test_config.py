"""One configuration tree per scale: every scale defines every part, and each tree validates."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import pytest

from uaf_mini import layout
from uaf_mini.config import PRIVILEGED, ActPreset, DiffusionPreset, EncoderPreset, NotebookSizes, field_docs
from uaf_mini.scale import PARTS, SCALE_NAMES, SCALES, TASKS, Scale, get_scale

ROOT = Path(__file__).resolve().parents[1]
PART_TYPES = {
    "act": ActPreset,
    "encoder": EncoderPreset,
    "privileged": ActPreset,
    "notebook": NotebookSizes,
    "diffusion": DiffusionPreset,
}


def test_every_scale_defines_every_part_and_the_keys_agree():
    from uaf_mini.learn.encoder import ENCODER_PRESETS
    from uaf_mini.learn.presets import ON_CACHED_MAPS, PRESETS

    assert list(SCALES) == list(SCALE_NAMES) == ["smoke", "course", "paper"]
    assert set(PARTS) == set(PART_TYPES) | {"act_on_cached_maps"}
    for name, sc in SCALES.items():
        assert sc.name == name and get_scale(name) is sc
        assert set(sc.episodes) == set(sc.eval_trials) == set(TASKS)
        for part, kind in PART_TYPES.items():
            assert isinstance(getattr(sc, part), kind), (name, part)
        assert set(sc.act_on_cached_maps) <= {f.name for f in dataclasses.fields(ActPreset)}
        assert set(sc.sizes()) == {f.name for f in dataclasses.fields(Scale)} - set(PARTS)
    # the former tables are views of the tree, with the same keys
    for view in (PRESETS, ON_CACHED_MAPS, ENCODER_PRESETS):
        assert list(view) == list(SCALES)
    assert all(PRESETS[n] is sc.act and ENCODER_PRESETS[n] is sc.encoder for n, sc in SCALES.items())
    assert all(ON_CACHED_MAPS[n] == sc.act_on_cached_maps for n, sc in SCALES.items())


@pytest.mark.parametrize("name", list(SCALES))
def test_each_scales_tree_validates_lerobots_checks_included(name):
    from lerobot.policies.act import ACTConfig

    from uaf_mini.learn.presets import build_act_config, get_preset

    sc = SCALES[name]
    for cached in (False, True):
        p = get_preset(name, cached_maps=cached)  # runs ACTConfig(**fields): lerobot's checks
        assert p == sc.act_preset(cached)
        pc = build_act_config(p)
        assert isinstance(pc, ACTConfig)
        assert all(getattr(pc, k) == v for k, v in p.act_fields().items())
    # the cached-map preset reads maps of the encoder's resolution
    assert sc.encoder.image_downsample == sc.act_preset(cached_maps=True).image_downsample
    # a tree is checked when it is built
    assert dataclasses.replace(sc) == sc


def test_act_fields_are_named_as_lerobots_act_config_names_them():
    from lerobot.policies.act import ACTConfig

    act_names = {f.name for f in dataclasses.fields(ACTConfig)}
    fields = SCALES["course"].act.act_fields()
    assert set(fields) <= act_names
    assert {"chunk_size", "optimizer_lr", "optimizer_lr_backbone", "optimizer_weight_decay"} <= set(fields)
    # the training loop's fields are not passed to lerobot
    assert not {"batch_size", "steps", "grad_clip", "image_downsample", "backbone_norm"} & set(fields)
    # every field is documented (the flags' help comes from the docstring)
    assert set(field_docs(ActPreset)) == {f.name for f in dataclasses.fields(ActPreset)}


@pytest.mark.parametrize(
    "change, words",
    [
        (dict(episodes={"cube_in_box": 3}), "episodes must name every task"),
        (dict(eval_trials={"sort_cans": 0, "cube_in_box": 2}), "eval_trials must be whole numbers >= 1"),
        (dict(image_size=(48,)), "image_size must be two whole numbers"),
        (dict(fps=0), "fps must be a whole number >= 1"),
        (dict(act_on_cached_maps={"chunks": 3}), r"unknown ACT preset field\(s\) \['chunks'\]"),
        (dict(act_on_cached_maps={"image_downsample": 2}), "encoder.image_downsample"),
        (dict(act_on_cached_maps={"batch_size": 0}), "batch_size must be at least 1"),
        (dict(encoder=None), "encoder must be a EncoderPreset"),
        (dict(name="tiny"), "name must be one of smoke, course, paper"),
    ],
)
def test_a_bad_tree_is_refused_naming_what_is_wrong(change, words):
    with pytest.raises(ValueError, match=words):
        dataclasses.replace(SCALES["smoke"], **change)


def test_bad_parts_are_refused():
    with pytest.raises(ValueError, match="optimizer_lr must be a finite number > 0"):
        dataclasses.replace(PRIVILEGED, optimizer_lr=0.0)
    with pytest.raises(ValueError, match="invalid notebook sizes: g1_demos must be at least 1"):
        dataclasses.replace(SCALES["smoke"].notebook, g1_demos=0)
    with pytest.raises(ValueError, match="val_batches must be at least 0"):
        dataclasses.replace(SCALES["smoke"].act, val_batches=-1)
    with pytest.raises(ValueError, match="pretrained_backbone must be true or false"):
        dataclasses.replace(SCALES["smoke"].act, pretrained_backbone="yes")


def test_the_values_are_those_of_before_the_tree():
    """The defaults of every scale, as the four tables held them."""
    smoke, course, paper = SCALES["smoke"], SCALES["course"], SCALES["paper"]
    assert smoke.act.to_dict() == {
        "chunk_size": 5,
        "n_action_steps": 5,
        "temporal_ensemble_coeff": None,
        "dim_model": 32,
        "n_heads": 2,
        "dim_feedforward": 64,
        "n_encoder_layers": 1,
        "n_decoder_layers": 1,
        "n_vae_encoder_layers": 1,
        "latent_dim": 8,
        "kl_weight": 10.0,
        "dropout": 0.0,
        "optimizer_lr": 1e-3,
        "optimizer_lr_backbone": 1e-4,
        "optimizer_weight_decay": 1e-4,
        "batch_size": 4,
        "steps": 30,
        "pretrained_backbone": False,
        "grad_clip": 10.0,
        "log_every": 5,
        "val_every": 15,
        "val_batches": 2,
        "checkpoint_every": 15,
        "val_fraction": 0.2,
        "image_downsample": 1,
        "backbone_norm": "batchnorm",
        "action_frame": "absolute",
    }
    c = course.act
    assert (c.chunk_size, c.n_action_steps, c.temporal_ensemble_coeff, c.dim_model, c.n_heads) == (
        20,
        1,
        0.015,
        128,
        4,
    )
    assert (c.optimizer_lr, c.optimizer_lr_backbone, c.batch_size, c.steps, c.image_downsample) == (
        1e-4,
        1e-4,
        8,
        3000,
        2,
    )
    assert (c.log_every, c.val_every, c.val_batches, c.checkpoint_every, c.dropout) == (25, 250, 4, 500, 0.1)
    assert course.act_on_cached_maps == {"batch_size": 32, "steps": 4000, "checkpoint_every": 1000}
    p = paper.act
    assert (p.chunk_size, p.temporal_ensemble_coeff, p.dim_model, p.dim_feedforward, p.n_decoder_layers) == (
        60,
        0.005,
        512,
        3200,
        7,
    )
    assert (p.optimizer_lr, p.optimizer_lr_backbone, p.batch_size, p.steps, p.pretrained_backbone) == (
        5e-5,
        1e-5,
        12,
        80_000,
        True,
    )
    assert smoke.act_on_cached_maps == paper.act_on_cached_maps == {}
    assert smoke.encoder == EncoderPreset(
        steps=6, batch_size=4, image_downsample=1, checkpoint_every=3, val_frames=8
    )
    assert course.encoder == EncoderPreset(steps=900, batch_size=32, image_downsample=2, lr=1e-3)
    assert paper.encoder == EncoderPreset(
        steps=20_000, batch_size=64, lr=3e-4, image_downsample=1, checkpoint_every=1000
    )
    for sc in SCALES.values():
        assert sc.privileged is PRIVILEGED
    assert dataclasses.asdict(PRIVILEGED) == {
        "chunk_size": 20,
        "n_action_steps": 10,
        "temporal_ensemble_coeff": None,
        "dim_model": 128,
        "n_heads": 4,
        "dim_feedforward": 512,
        "n_encoder_layers": 2,
        "n_decoder_layers": 1,
        "n_vae_encoder_layers": 4,  # what the privileged runs have always trained (lerobot's default)
        "latent_dim": 16,
        "kl_weight": 10.0,
        "dropout": 0.1,
        "optimizer_lr": 1e-4,
        "optimizer_lr_backbone": 1e-5,
        "optimizer_weight_decay": 1e-4,
        "batch_size": 32,
        "steps": 3000,
        "pretrained_backbone": False,
        "grad_clip": 10.0,
        "log_every": 25,
        "val_every": 3000,
        "val_batches": 8,
        "checkpoint_every": 500,
        "val_fraction": 0.1,
        "image_downsample": 1,
        "backbone_norm": "frozen",
        "action_frame": "absolute",
    }
    sizes = [
        (s.image_size, s.fps, s.episodes, s.n_cans, s.eval_trials, s.cube_region) for s in SCALES.values()
    ]
    assert sizes == [
        ((48, 64), 10, {"sort_cans": 2, "cube_in_box": 3}, 2, {"sort_cans": 1, "cube_in_box": 2}, "course"),
        (
            (96, 128),
            10,
            {"sort_cans": 10, "cube_in_box": 60},
            4,
            {"sort_cans": 5, "cube_in_box": 10},
            "course",
        ),
        (
            (240, 320),
            30,
            {"sort_cans": 20, "cube_in_box": 242},
            6,
            {"sort_cans": 10, "cube_in_box": 15},
            "workspace",
        ),
    ]
    # the sizes that were inline in the notebooks
    nb = {n: dataclasses.asdict(s.notebook) for n, s in SCALES.items()}
    assert [nb[n]["g1_layouts"] for n in SCALES] == [3, 8, 20]
    assert [nb[n]["g1_demos"] for n in SCALES] == [1, 3, 6]
    assert [nb[n]["recording_cube_episodes"] for n in SCALES] == [1, 2, 3]
    assert [nb[n]["recording_sort_episodes"] for n in SCALES] == [2, 3, 4]
    assert [nb[n]["recording_mode_trials"] for n in SCALES] == [8, 16, 24]
    assert [nb[n]["masking_train_steps"] for n in SCALES] == [40, None, None]
    assert [nb[n]["encoder_demo_steps"] for n in SCALES] == [None, 100, 100]
    assert [nb[n]["cost_scale"] for n in SCALES] == ["course", "course", "paper"]
    assert [(nb[n]["cost_train_steps"], nb[n]["cost_latency_calls"]) for n in SCALES] == [
        (1, 3),
        (5, 20),
        (5, 20),
    ]


@pytest.mark.filterwarnings("ignore:ImageNet ResNet18 weights")
@pytest.mark.parametrize("name", list(SCALES))
def test_the_built_act_config_is_the_one_built_field_by_field_before(name):
    """``act_config`` through ``ACTConfig(**fields)`` gives the config the explicit call gave."""
    from lerobot.policies.act import ACTConfig

    from uaf_mini.ablation.masking import policy_features, policy_image_size
    from uaf_mini.learn.policy import act_config

    sc = SCALES[name]
    p = sc.act
    features = layout.dataset_features(sc.image_size)
    inp, out = policy_features("WA-P", features, policy_image_size(features, p.image_downsample))
    before = ACTConfig(
        input_features=inp,
        output_features=out,
        device="cpu",
        push_to_hub=False,
        chunk_size=p.chunk_size,
        n_action_steps=p.n_action_steps,
        temporal_ensemble_coeff=p.temporal_ensemble_coeff,
        vision_backbone="resnet18",
        pretrained_backbone_weights=None,
        dim_model=p.dim_model,
        n_heads=p.n_heads,
        dim_feedforward=p.dim_feedforward,
        n_encoder_layers=p.n_encoder_layers,
        n_decoder_layers=p.n_decoder_layers,
        use_vae=True,
        n_vae_encoder_layers=p.n_vae_encoder_layers,
        latent_dim=p.latent_dim,
        kl_weight=p.kl_weight,
        dropout=p.dropout,
        optimizer_lr=p.optimizer_lr,
        optimizer_lr_backbone=p.optimizer_lr_backbone,
        optimizer_weight_decay=p.optimizer_weight_decay,
    )
    now = act_config("WA-P", name, features=features, allow_download=False)
    if p.pretrained_backbone:  # the weights are not in this machine's cache: a random start
        now.pretrained_backbone_weights = None
    assert dataclasses.asdict(now) == dataclasses.asdict(before)


def test_lerobots_refusal_is_one_line_naming_the_fields():
    from uaf_mini.learn.presets import get_preset

    for overrides, words in (
        (dict(chunk_size=4, n_action_steps=6), "`n_action_steps`"),
        (dict(temporal_ensemble_coeff=0.01), "must be 1 when using temporal ensembling"),
    ):
        with pytest.raises(ValueError, match=words) as err:
            get_preset("smoke", **overrides)
        assert "\n" not in str(err.value) and "ACTConfig refuses it" in str(err.value)


def _parser(module):
    top = argparse.ArgumentParser(prog="uaf")
    module.add_cli(top.add_subparsers())
    return top


def test_the_train_flags_are_generated_from_the_tree():
    from uaf_mini.learn import train
    from uaf_mini.learn.presets import PRESET_FLAGS

    assert set(PRESET_FLAGS) == {f.name for f in dataclasses.fields(ActPreset)} - {"steps"}
    sub = _parser(train)._subparsers._group_actions[0].choices["train"]
    by_dest = {a.dest: a for a in sub._actions}
    for f in dataclasses.fields(ActPreset):
        action = by_dest[f.name]
        assert action.default is None
        kind = str(f.type).replace(" | None", "")
        assert f"[{kind}" in action.help, (f.name, action.help)
        for name, sc in SCALES.items():
            assert f"{name} {getattr(sc.act, f.name)}" in action.help, (f.name, action.help)
    assert "on cached maps course 4000" in by_dest["steps"].help
    assert "float >= 0, or off" in by_dest["temporal_ensemble_coeff"].help
    # ranges come from the field metadata: the same bounds as the preset's own checks
    with pytest.raises(argparse.ArgumentTypeError):
        by_dest["optimizer_lr"].type("0")
    assert by_dest["optimizer_lr"].type("0.5") == 0.5
    assert by_dest["temporal_ensemble_coeff"].type("off") == "off"
    assert by_dest["val_batches"].type("0") == 0
    with pytest.raises(argparse.ArgumentTypeError):
        by_dest["dropout"].type("1")
    assert by_dest["backbone_norm"].choices == ("batchnorm", "frozen")


def test_the_encoder_defaults_come_from_the_tree(monkeypatch):
    from uaf_mini.learn import encoder

    sub = _parser(encoder)._subparsers._group_actions[0].choices["encoder"]
    by_dest = {a.dest: a for a in sub._actions}
    for key in ("steps", "batch_size"):
        assert all(f"{n} {getattr(sc.encoder, key)}" in by_dest[key].help for n, sc in SCALES.items())
    for name, sc in SCALES.items():
        assert encoder.get_encoder_preset(name) == sc.encoder
        monkeypatch.setenv("UAF_SCALE", name)
        assert encoder.get_encoder_preset(None, steps=None, batch_size=None) == sc.encoder


def test_runs_written_with_the_former_field_names_read_as_now():
    from uaf_mini.learn.presets import upgrade_preset_dict

    old = {"lr": 1e-4, "lr_backbone": 1e-5, "weight_decay": 1e-4, "chunk_size": 20}
    assert upgrade_preset_dict(old) == {
        "optimizer_lr": 1e-4,
        "optimizer_lr_backbone": 1e-5,
        "optimizer_weight_decay": 1e-4,
        "chunk_size": 20,
    }
    committed = json.loads((ROOT / "data" / "course_runs" / "cube_in_box" / "A" / "run.json").read_text())
    preset = upgrade_preset_dict(committed["preset"])  # a course run of an earlier preset
    assert "optimizer_lr" in preset and set(preset) <= {f.name for f in dataclasses.fields(ActPreset)}


def test_no_notebook_holds_a_size_table_of_its_own():
    """``UAF_SCALE`` alone sets the sizes: the chapters read them from the tree."""
    for path in sorted((ROOT / "book").rglob("*.ipynb")):
        nb = json.loads(path.read_text())
        for cell in nb["cells"]:
            src = "".join(cell["source"])
            assert '"smoke":' not in src and 'if SCALE.name == "smoke" else' not in src, (
                path.name,
                cell.get("id"),
            )


def test_bounds_are_described_and_checked_alike():
    from uaf_mini.config import describe_bounds, in_bounds

    assert describe_bounds((0.0, math.inf, True, True)) == "> 0"
    assert describe_bounds((0.0, 1.0, False, True)) == "in [0, 1)"
    assert in_bounds(0.5, (0.0, 1.0, False, True)) and not in_bounds(1.0, (0.0, 1.0, False, True))
    assert not in_bounds(float("nan"), (0.0, math.inf, False, True))
