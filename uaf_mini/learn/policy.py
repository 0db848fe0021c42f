"""The augmented ACT: lerobot's ``ACTPolicy`` built from masked features.

ACT (Action Chunking with Transformers) receives

* one token per ResNet18 feature-map cell of every selected camera (one shared
  backbone, tokens concatenated over cameras),
* one token for the *augmented state* ``s_t = [q, q_dot, tau, f_pres]`` -- the
  masked ``observation.state`` of :mod:`uaf_mini.ablation.masking`, projected to the
  model width by ACT's state projection,
* one token for the CVAE latent ``z`` (the encoder's posterior sample in
  training, zero at inference),

and predicts a chunk of future 30-D actions. This module builds the lerobot
config, policy, processors and optimiser from a preset
(:mod:`uaf_mini.learn.presets`), counts tokens and parameters, and writes the sensor
file of a checkpoint. :mod:`uaf_mini.learn.timing` times training steps and control
latency; :class:`uaf_mini.evaluation.runner.PolicyRunner` loads a checkpoint with lerobot
alone and drives a robot.

Presets:

``paper``
    The OpenTelevision set that the paper's code (the UAF lerobot fork) uses:
    chunk 60 at 30 fps, one action step with temporal ensembling (coefficient
    0.005, the fork's ``OpenTelevisionACTConfig``), ``dim_model`` 512, 8 heads,
    feed-forward 3200, 4 encoder layers, 7 decoder layers (the fork's
    ``cluster_run_config.yaml``; the fork's config class says 3 -- we follow the
    cluster file because it is the one that also sets batch 12, the value the
    paper's runs used), latent 32, 4 VAE encoder layers, KL weight 10, lr 5e-5,
    backbone lr 1e-5, weight decay 1e-4, batch 12, 80 000 steps (the step count
    of the paper's loss logs and Table I), ResNet18 with ImageNet weights.
``course``
    A CPU-sized version for the 2-core course machine (see :data:`uaf_mini.scale.SCALES` and
    the book chapter *The augmented ACT* for the reasoning).
``smoke``
    Tiny, for CI: it only checks that everything runs.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uaf_mini import layout
from uaf_mini.ablation.masking import as_config, policy_features, policy_image_size
from uaf_mini.ablation.naming import SensorConfig
from uaf_mini.learn.presets import ActPreset, build_act_config, get_preset
from uaf_mini.scale import Scale, get_scale

#: File written next to lerobot's files in every checkpoint folder.
SENSOR_FILE = "uaf_sensor_config.json"
#: The environment-state input of the privileged diagnostic (:mod:`uaf_mini.learn.privileged`).
ENV_STATE_KEY = layout.ENV_STATE_KEY
RESNET18_IMAGENET = "ResNet18_Weights.IMAGENET1K_V1"
RESNET18_FILE = "resnet18-f37072fd.pth"  # torchvision's file name for IMAGENET1K_V1
DOWNLOAD_ENV = "UAF_DOWNLOAD_WEIGHTS"
#: The lerobot policy types the project trains and runs (``uaf train --policy-class``).
POLICY_CLASSES = ("act", "diffusion")


def set_torch_threads(n: int | None = None) -> int:
    """Set torch's intra-op threads (default: all cores, at most 8) and return it.

    ``UAF_TORCH_THREADS`` overrides the default.
    """
    if n is None:
        env = os.environ.get("UAF_TORCH_THREADS")
        n = int(env) if env else min(8, os.cpu_count() or 1)
    n = int(n)
    if n < 1:
        raise ValueError(f"the number of torch threads must be at least 1, got {n}")
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return n


# --------------------------------------------------------- backbone weights
_WARNED = False


def resnet18_cache_file() -> Path:
    """Path where torchvision keeps the ImageNet ResNet18 weights."""
    return Path(torch.hub.get_dir()) / "checkpoints" / RESNET18_FILE


def resolve_backbone_weights(want_pretrained: bool, allow_download: bool | None = None) -> str | None:
    """Decide which ResNet18 weights the policy starts from, without hanging.

    The weights are used if the file is in the torch cache. A download is
    tried only when allowed (``allow_download=True`` or
    ``UAF_DOWNLOAD_WEIGHTS=1``), because on a closed network it could hang.
    Otherwise the backbone starts from scratch and one warning is issued per
    process.

    Args:
        want_pretrained: The preset asks for ImageNet weights.
        allow_download: Try to download missing weights (default: read
            ``UAF_DOWNLOAD_WEIGHTS``).

    Returns:
        The torchvision weights name, or ``None`` for a random init.
    """
    global _WARNED
    if not want_pretrained:
        return None
    path = resnet18_cache_file()
    if path.is_file():
        return RESNET18_IMAGENET
    if allow_download is None:
        allow_download = os.environ.get(DOWNLOAD_ENV, "") in ("1", "true", "yes")
    if allow_download:
        try:
            from torchvision.models import ResNet18_Weights

            path.parent.mkdir(parents=True, exist_ok=True)
            import socket

            old = socket.getdefaulttimeout()
            socket.setdefaulttimeout(20)
            try:
                torch.hub.download_url_to_file(ResNet18_Weights.IMAGENET1K_V1.url, str(path), progress=False)
            finally:
                socket.setdefaulttimeout(old)
            return RESNET18_IMAGENET
        except Exception as err:  # network errors of every kind: fall back
            path.unlink(missing_ok=True)
            reason = f"download failed ({type(err).__name__}: {err})"
    else:
        reason = f"not in the torch cache ({path}); set {DOWNLOAD_ENV}=1 to download"
    if not _WARNED:
        warnings.warn(
            f"ImageNet ResNet18 weights {reason}. The backbone starts from scratch.",
            stacklevel=2,
        )
        _WARNED = True
    return None


# ------------------------------------------------------------- building
def act_config(
    cfg: SensorConfig | str,
    scale: str | Scale | None = None,
    features: Mapping | None = None,
    preset: ActPreset | None = None,
    device: str = "cpu",
    allow_download: bool | None = None,
    *,
    images: bool = True,
    env_state_dim: int | None = None,
    **overrides: Any,
):
    """Build lerobot's ``ACTConfig`` for one sensor configuration.

    Args:
        cfg: Sensor configuration or policy name.
        scale: Scale name (``None`` reads ``UAF_SCALE``).
        features: The master dataset's ``meta.features``; default: the layout
            at the scale's image size.
        preset: Use this preset instead of the scale's.
        device: Torch device for the policy.
        allow_download: See :func:`resolve_backbone_weights`.
        images: ``False`` drops the configuration's cameras: the policy sees its state alone (and
            the environment state), and lerobot builds no backbone.
        env_state_dim: Size of an :data:`ENV_STATE_KEY` input (the privileged diagnostic's object
            pose, normalised to mean 0 and std 1 like the state); ``None``: none.
        **overrides: Preset fields to replace.

    Returns:
        An ``ACTConfig`` whose inputs are the masked features.
    """
    from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature

    cfg = as_config(cfg)
    sc = scale if isinstance(scale, Scale) else get_scale(scale)
    p = (
        replace(preset, **{k: v for k, v in overrides.items() if v is not None})
        if preset
        else get_preset(sc, **overrides)
    )
    if features is None:
        features = layout.dataset_features(sc.image_size)
    inp, out = policy_features(cfg, features, policy_image_size(features, p.image_downsample))
    extra = {}
    if not images:
        inp = {k: f for k, f in inp.items() if f.type is not FeatureType.VISUAL}
    if env_state_dim is not None:
        inp[ENV_STATE_KEY] = PolicyFeature(FeatureType.ENV, (int(env_state_dim),))
        modes = ("VISUAL", "STATE", "ENV", "ACTION")
        extra["normalization_mapping"] = {m: NormalizationMode.MEAN_STD for m in modes}
    return build_act_config(
        p,
        pretrained_backbone_weights=resolve_backbone_weights(p.pretrained_backbone, allow_download),
        input_features=inp,
        output_features=out,
        device=device,
        **extra,
    )


def ensemble_setting(value) -> float | str | None:
    """Check a temporal-ensembling setting: ``None`` (the checkpoint's), ``"off"``, or a coefficient.

    Args:
        value: ``None``; ``"off"`` (or ``"none"``); or a finite number of at least 0, as a
            number or text (``--ensemble``).

    Returns:
        ``None``, ``"off"`` or the coefficient as a float.

    Raises:
        ValueError: Anything else (text that is no number, a negative, nan or inf coefficient).
    """
    if value is None or (isinstance(value, str) and value.strip().lower() in ("off", "none")):
        return None if value is None else "off"
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if not (math.isfinite(number) and number >= 0.0):
        raise ValueError(
            "--ensemble takes a coefficient (a finite number of at least 0: 0 weighs every prediction "
            f"of a step equally, lerobot's default 0.01 the older ones a little more) or 'off', got {value!r}"
        )
    return number


def chunk_execution(policy) -> dict:
    """How an ACT policy executes its chunks.

    Returns:
        ``temporal_ensemble_coeff``, ``n_action_steps`` and ``chunk_size`` of its config.
    """
    c = policy.config
    return {
        "temporal_ensemble_coeff": c.temporal_ensemble_coeff,
        "n_action_steps": c.n_action_steps,
        "chunk_size": c.chunk_size,
    }


def set_chunk_execution(
    policy, temporal_ensemble_coeff: float | str | None, n_action_steps: int | None = None
) -> None:
    """Change how a loaded ACT policy executes its chunks (``uaf eval --ensemble / --n-action-steps``).

    Args:
        policy: A lerobot ``ACTPolicy`` (a Diffusion Policy's:
            :func:`uaf_mini.learn.diffusion.set_chunk_execution`).
        temporal_ensemble_coeff: ``None`` keeps the checkpoint's setting, ``"off"`` executes chunks open
            loop (``n_action_steps`` actions per query, default the whole chunk), a coefficient
            ensembles every step's overlapping predictions (one action per query).
        n_action_steps: Actions executed per query, with ensembling off.

    Raises:
        ValueError: A setting out of range, or ``n_action_steps`` with ensembling on.
    """
    from lerobot.policies.act.modeling_act import ACTTemporalEnsembler

    c = policy.config
    temporal_ensemble_coeff = ensemble_setting(temporal_ensemble_coeff)
    if n_action_steps is not None and not 1 <= int(n_action_steps) <= c.chunk_size:
        raise ValueError(
            f"--n-action-steps must be between 1 and {c.chunk_size} (the checkpoint's chunk size), "
            f"got {n_action_steps}"
        )
    if temporal_ensemble_coeff == "off":
        c.temporal_ensemble_coeff = None
        c.n_action_steps = c.chunk_size if n_action_steps is None else int(n_action_steps)
    elif temporal_ensemble_coeff is not None:
        c.temporal_ensemble_coeff = float(temporal_ensemble_coeff)
        c.n_action_steps = 1
        policy.temporal_ensembler = ACTTemporalEnsembler(c.temporal_ensemble_coeff, c.chunk_size)
    elif n_action_steps is not None:
        if c.temporal_ensemble_coeff is not None:
            raise ValueError("--n-action-steps applies only with temporal ensembling off; add --ensemble off")
        c.n_action_steps = int(n_action_steps)
    policy.reset()


def build_policy(policy_config, stats: Mapping | None = None, backbone_norm: str = "frozen"):
    """Build ``ACTPolicy`` and its processors from an ``ACTConfig``.

    After construction the policy's own copy of the config has
    ``pretrained_backbone_weights = None``: the backbone is already
    initialised, and a saved checkpoint then never asks torchvision for a
    download when it is loaded. The ``policy_config`` passed in is left as it
    is, so callers can still read which weights the backbone started from.

    Args:
        policy_config: From :func:`act_config`.
        stats: Masked normalisation statistics (``MaskedDataset.stats``).
        backbone_norm: ``"batchnorm"`` swaps trainable BatchNorm layers into a
            backbone that starts from random weights
            (:func:`uaf_mini.learn.backbone_norm.use_trainable_batchnorm`);
            ``"frozen"`` keeps lerobot's layers.

    Returns:
        ``(policy, preprocessor, postprocessor)``.
    """
    import copy

    from lerobot.policies import make_pre_post_processors
    from lerobot.policies.act import ACTPolicy

    random_start = policy_config.pretrained_backbone_weights is None
    policy = ACTPolicy(copy.deepcopy(policy_config))
    policy.config.pretrained_backbone_weights = None
    if backbone_norm == "batchnorm" and random_start:
        from uaf_mini.learn.backbone_norm import use_trainable_batchnorm

        use_trainable_batchnorm(policy)
    pre, post = make_pre_post_processors(policy.config, dataset_stats=_stats_to_torch(stats))
    return policy, pre, post


def make_optimizer(policy) -> torch.optim.Optimizer:
    """Build the AdamW optimizer of lerobot's ACT preset, fused where torch supports it.

    Same parameter groups (backbone at ``optimizer_lr_backbone``) and the same
    hyper-parameters as ``policy.config.get_optimizer_preset().build(...)``;
    only the implementation differs: torch's fused AdamW kernel is several
    times faster on CPU than the default per-parameter loop, and for a 12 M
    parameter model with a small batch that step is a large part of the time.
    """
    preset = policy.config.get_optimizer_preset()
    kwargs = dict(lr=preset.lr, betas=tuple(preset.betas), eps=preset.eps, weight_decay=preset.weight_decay)
    try:
        return torch.optim.AdamW(policy.get_optim_params(), fused=True, **kwargs)
    except (RuntimeError, TypeError, ValueError):  # a device or dtype without a fused kernel
        return torch.optim.AdamW(policy.get_optim_params(), **kwargs)


def _stats_to_torch(stats: Mapping | None) -> dict | None:
    if stats is None:
        return None
    return {
        k: {n: torch.as_tensor(np.asarray(v), dtype=torch.float32) for n, v in st.items()}
        for k, st in stats.items()
    }


def count_parameters(policy: torch.nn.Module) -> dict[str, int]:
    """Count parameters: ``total``, ``backbone`` and ``other``."""
    total = sum(p.numel() for p in policy.parameters())
    backbone = sum(p.numel() for n, p in policy.named_parameters() if "backbone" in n)
    return {"total": total, "backbone": backbone, "other": total - backbone}


def token_count(policy_config) -> dict[str, int]:
    """Count the transformer-encoder tokens of an ACT config.

    ResNet18 downsamples by 32, so a camera of ``H x W`` gives
    ``ceil(H/32) * ceil(W/32)`` tokens; plus one latent and one state token.
    """
    per_cam = {}
    for key, feat in policy_config.image_features.items():
        _, h, w = feat.shape
        per_cam[key] = math.ceil(h / 32) * math.ceil(w / 32)
    n_state = 1 if policy_config.robot_state_feature is not None else 0
    return {
        "latent": 1,
        "state": n_state,
        "image": sum(per_cam.values()),
        "per_camera": per_cam,
        "total": 1 + n_state + sum(per_cam.values()),
    }


def gradient_step(policy, optimizer, batch: dict, grad_clip: float | None) -> tuple[torch.Tensor, dict]:
    """One optimisation step of ACT: forward, backward, gradient clipping, update.

    Args:
        policy: An ``ACTPolicy`` in train mode.
        optimizer: Its optimizer.
        batch: A pre-processed batch.
        grad_clip: Maximum gradient norm, or ``None`` for no clipping.

    Returns:
        The loss tensor and lerobot's info dict (``l1_loss``, ``kld_loss``).
    """
    loss, info = policy.forward(batch)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if grad_clip:
        torch.nn.utils.clip_grad_norm_(policy.parameters(), grad_clip)
    optimizer.step()
    return loss, info


def checkpoint_policy_class(path: str | Path, fix: str):
    """lerobot's policy class of a checkpoint folder, from the ``type`` of its ``config.json``.

    Raises:
        uaf_mini.utils.files.DamagedFileError: ``config.json`` is unreadable, or names a policy type
            other than :data:`POLICY_CLASSES` (one line, ending with ``fix``).
    """
    from lerobot.policies.factory import get_policy_class

    from uaf_mini.utils.files import DamagedFileError, read_json

    config = Path(path) / "config.json"
    kind = read_json(config, fix).get("type", "act")
    if kind not in POLICY_CLASSES:
        raise DamagedFileError(
            f"{config} names a lerobot {kind!r} policy; this project runs {' and '.join(POLICY_CLASSES)} "
            f"checkpoints; {fix}"
        )
    return get_policy_class(kind)


def load_checkpoint(checkpoint: str | Path, preprocessor_overrides: Mapping | None = None):
    """Reload a trained checkpoint folder with plain lerobot: the policy (ACT or Diffusion Policy, as
    its ``config.json`` says) and its processors.

    Every way the folder's files can be damaged (``config.json``, ``model.safetensors``,
    the processor files) is one line naming the file (:mod:`uaf_mini.utils.files`).

    Args:
        checkpoint: A folder written by training (``final`` or ``checkpoints/<step>``).
        preprocessor_overrides: Passed to lerobot's ``make_pre_post_processors``
            (e.g. the device of the device processor).

    Returns:
        ``(policy, preprocessor, postprocessor)``; the policy is not yet moved or put in eval mode.
    """
    from lerobot.policies import make_pre_post_processors

    from uaf_mini.utils.files import reading

    path = Path(checkpoint)
    fix = "the checkpoint is damaged or incomplete: retrain it or restore the folder"
    cls = checkpoint_policy_class(path, fix)
    with reading(path / "model.safetensors", fix):
        policy = cls.from_pretrained(path)
    extra = {} if preprocessor_overrides is None else {"preprocessor_overrides": dict(preprocessor_overrides)}
    with reading(path, f"its processor files cannot be loaded; {fix}"):
        pre, post = make_pre_post_processors(policy.config, pretrained_path=str(path), **extra)
    return policy, pre, post


def write_sensor_file(directory: str | Path, cfg: SensorConfig, extra: Mapping | None = None) -> None:
    """Write :data:`SENSOR_FILE` (policy name, cameras, state names) into a folder."""
    data = {
        "policy": str(cfg),
        "cameras": list(cfg.cameras),
        "state_names": list(cfg.state_names),
        "source_state_names": list(layout.STATE_NAMES),
    }
    if extra:
        data.update(extra)
    Path(directory, SENSOR_FILE).write_text(json.dumps(data, indent=2))
