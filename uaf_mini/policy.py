"""The augmented ACT: lerobot's ``ACTPolicy`` built from masked features.

ACT (Action Chunking with Transformers) receives

* one token per ResNet18 feature-map cell of every selected camera (one shared
  backbone, tokens concatenated over cameras),
* one token for the *augmented state* ``s_t = [q, q_dot, tau, f_pres]`` -- the
  masked ``observation.state`` of :mod:`uaf_mini.masking`, projected to the
  model width by ACT's state projection,
* one token for the CVAE latent ``z`` (the encoder's posterior sample in
  training, zero at inference),

and predicts a chunk of future 30-D actions. This module holds the presets by
scale (:data:`PRESETS`), builds the lerobot config, policy and processors, and
times training steps and control latency. :class:`uaf_mini.runner.PolicyRunner`
loads a checkpoint with lerobot alone and drives a robot.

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
    A CPU-sized version for the 2-core course machine (see :data:`PRESETS` and
    the book chapter *The augmented ACT* for the reasoning).
``smoke``
    Tiny, for CI: it only checks that everything runs.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uaf_mini import layout
from uaf_mini.masking import as_config, mask_observation, policy_features, policy_image_size
from uaf_mini.naming import SensorConfig
from uaf_mini.scale import Scale, get_scale

#: File written next to lerobot's files in every checkpoint folder.
SENSOR_FILE = "uaf_sensor_config.json"
RESNET18_IMAGENET = "ResNet18_Weights.IMAGENET1K_V1"
RESNET18_FILE = "resnet18-f37072fd.pth"  # torchvision's file name for IMAGENET1K_V1
DOWNLOAD_ENV = "UAF_DOWNLOAD_WEIGHTS"


@dataclass(frozen=True)
class ActPreset:
    """ACT and training hyper-parameters for one scale.

    Attributes:
        chunk_size: Actions predicted per forward pass.
        n_action_steps: Actions executed from each chunk (1 with ensembling).
        temporal_ensemble_coeff: ``k`` of the exponential ensembling weights
            ``exp(-k i)``; ``None`` executes chunks open-loop.
        dim_model: Transformer width.
        n_heads: Attention heads.
        dim_feedforward: Feed-forward width.
        n_encoder_layers: Transformer encoder layers.
        n_decoder_layers: Transformer decoder layers.
        n_vae_encoder_layers: CVAE encoder layers.
        latent_dim: Size of the CVAE latent ``z``.
        kl_weight: Weight of the KL term.
        dropout: Dropout in the transformer.
        lr: AdamW learning rate of everything but the backbone.
        lr_backbone: Learning rate of the ResNet18 backbone.
        weight_decay: AdamW weight decay.
        batch_size: Frames per gradient step.
        steps: Gradient steps.
        pretrained_backbone: Start ResNet18 from ImageNet weights if available.
        grad_clip: Gradient-norm clip.
        log_every: Steps between CSV log rows.
        val_every: Steps between validation losses.
        val_batches: Batches of held-out episodes per validation.
        checkpoint_every: Steps between checkpoints.
        val_fraction: Fraction of episodes held out for validation.
        image_downsample: Integer factor by which camera frames are
            area-downsampled before the backbone (1: native resolution).
        backbone_norm: ``"batchnorm"`` trains real BatchNorm layers in a
            backbone that starts from random weights (folded back into
            lerobot's ``FrozenBatchNorm2d`` on saving, see
            :mod:`uaf_mini.backbone_norm`); ``"frozen"`` keeps lerobot's frozen
            layers as they are (identity statistics from a random start).
            With ImageNet weights the layers always stay frozen.
    """

    chunk_size: int
    n_action_steps: int
    temporal_ensemble_coeff: float | None
    dim_model: int
    n_heads: int
    dim_feedforward: int
    n_encoder_layers: int
    n_decoder_layers: int
    n_vae_encoder_layers: int
    latent_dim: int
    kl_weight: float
    dropout: float
    lr: float
    lr_backbone: float
    weight_decay: float
    batch_size: int
    steps: int
    pretrained_backbone: bool
    grad_clip: float = 10.0
    log_every: int = 50
    val_every: int = 500
    val_batches: int = 8
    checkpoint_every: int = 1000
    val_fraction: float = 0.1
    image_downsample: int = 1
    backbone_norm: str = "batchnorm"

    def __post_init__(self) -> None:
        problems = []
        for name in (
            "chunk_size",
            "n_action_steps",
            "dim_model",
            "n_heads",
            "dim_feedforward",
            "n_encoder_layers",
            "n_decoder_layers",
            "latent_dim",
            "batch_size",
            "steps",
            "log_every",
            "val_every",
            "checkpoint_every",
            "image_downsample",
        ):
            if int(getattr(self, name)) < 1:
                problems.append(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.n_action_steps > self.chunk_size:
            problems.append(
                f"n_action_steps ({self.n_action_steps}) cannot exceed chunk_size ({self.chunk_size})"
            )
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            problems.append(
                "temporal ensembling needs n_action_steps = 1 "
                f"(got {self.n_action_steps}); set temporal_ensemble_coeff to None"
            )
        if self.dim_model % max(int(self.n_heads), 1):
            problems.append(f"dim_model ({self.dim_model}) must be a multiple of n_heads ({self.n_heads})")
        if not 0.0 <= self.val_fraction < 1.0:
            problems.append(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.backbone_norm not in ("batchnorm", "frozen"):
            problems.append(f"backbone_norm must be 'batchnorm' or 'frozen', got {self.backbone_norm!r}")
        if problems:
            raise ValueError("invalid ACT preset: " + "; ".join(problems))

    def to_dict(self) -> dict:
        """Return the preset as a plain dict (for JSON)."""
        return asdict(self)


PRESETS: dict[str, ActPreset] = {
    "paper": ActPreset(
        chunk_size=60,
        n_action_steps=1,
        temporal_ensemble_coeff=0.005,
        dim_model=512,
        n_heads=8,
        dim_feedforward=3200,
        n_encoder_layers=4,
        n_decoder_layers=7,
        n_vae_encoder_layers=4,
        latent_dim=32,
        kl_weight=10.0,
        dropout=0.1,
        lr=5e-5,
        lr_backbone=1e-5,
        weight_decay=1e-4,
        batch_size=12,
        steps=80_000,
        pretrained_backbone=True,
        log_every=100,
        val_every=2000,
        val_batches=20,
        checkpoint_every=5000,
    ),
    # course: 2 s of actions at 10 fps (= the paper's 60 steps at 30 fps); the
    # ensembling coefficient is scaled by 3 so the weights fall off equally fast
    # per second; a narrow transformer and half-size images because the ResNet18
    # dominates CPU time; lr 1e-4 for the backbone too, and trained BatchNorm,
    # because it starts from scratch here (no ImageNet weights offline); 3000
    # steps of batch 8 (1200 were far too few, see the book's evaluation
    # chapter for the closed-loop figures).
    "course": ActPreset(
        chunk_size=20,
        n_action_steps=1,
        temporal_ensemble_coeff=0.015,
        dim_model=128,
        n_heads=4,
        dim_feedforward=512,
        n_encoder_layers=2,
        n_decoder_layers=1,
        n_vae_encoder_layers=2,
        latent_dim=16,
        kl_weight=10.0,
        dropout=0.1,
        lr=1e-4,
        lr_backbone=1e-4,
        weight_decay=1e-4,
        batch_size=8,
        steps=3000,
        pretrained_backbone=False,
        log_every=25,
        val_every=250,
        val_batches=4,
        checkpoint_every=500,
        image_downsample=2,
    ),
    "smoke": ActPreset(
        chunk_size=5,
        n_action_steps=5,
        temporal_ensemble_coeff=None,
        dim_model=32,
        n_heads=2,
        dim_feedforward=64,
        n_encoder_layers=1,
        n_decoder_layers=1,
        n_vae_encoder_layers=1,
        latent_dim=8,
        kl_weight=10.0,
        dropout=0.0,
        lr=1e-3,
        lr_backbone=1e-4,
        weight_decay=1e-4,
        batch_size=4,
        steps=30,
        pretrained_backbone=False,
        log_every=5,
        val_every=15,
        val_batches=2,
        checkpoint_every=15,
        val_fraction=0.2,
    ),
}


def get_preset(scale: str | Scale | None = None, **overrides: Any) -> ActPreset:
    """Return the preset of a scale, with optional field overrides.

    Args:
        scale: Scale name or :class:`~uaf_mini.scale.Scale`; ``None`` reads
            ``UAF_SCALE``.
        **overrides: Preset fields to replace (e.g. ``steps=200``); ``None``
            values are ignored.

    Raises:
        ValueError: For an unknown scale or preset field.
    """
    sc = scale if isinstance(scale, Scale) else get_scale(scale)
    preset = PRESETS[sc.name]
    overrides = {k: v for k, v in overrides.items() if v is not None}
    unknown = set(overrides) - set(ActPreset.__dataclass_fields__)
    if unknown:
        raise ValueError(f"unknown preset field(s) {sorted(unknown)}")
    return replace(preset, **overrides)


# ------------------------------------------------------------ torch threads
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
        **overrides: Preset fields to replace.

    Returns:
        An ``ACTConfig`` whose inputs are the masked features.
    """
    from lerobot.policies.act import ACTConfig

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
    return ACTConfig(
        input_features=inp,
        output_features=out,
        device=device,
        push_to_hub=False,
        chunk_size=p.chunk_size,
        n_action_steps=p.n_action_steps,
        temporal_ensemble_coeff=p.temporal_ensemble_coeff,
        vision_backbone="resnet18",
        pretrained_backbone_weights=resolve_backbone_weights(p.pretrained_backbone, allow_download),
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
        optimizer_lr=p.lr,
        optimizer_lr_backbone=p.lr_backbone,
        optimizer_weight_decay=p.weight_decay,
    )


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
            (:func:`uaf_mini.backbone_norm.use_trainable_batchnorm`);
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
        from uaf_mini.backbone_norm import use_trainable_batchnorm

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


def control_latencies(
    policy, pre, post, obs: dict, cfg: SensorConfig | str, image_size, calls: int, warmup: int = 2
) -> list[float]:
    """Seconds per control step (mask, pre-process, ``select_action``, post-process).

    Args:
        policy: An ``ACTPolicy``; it is put in eval mode and reset.
        pre: Its pre-processor.
        post: Its post-processor.
        obs: One full observation (six cameras, 110-D state), as from the simulator.
        cfg: The policy's sensor configuration.
        image_size: Image size the policy takes (see :func:`uaf_mini.masking.policy_image_size`).
        calls: Timed calls after ``warmup`` untimed ones.
    """
    policy.eval()
    policy.reset()
    out = []
    with torch.no_grad():
        for i in range(calls + warmup):
            t = time.perf_counter()
            post(policy.select_action(pre(mask_observation(obs, cfg, image_size=image_size))))
            if i >= warmup:
                out.append(time.perf_counter() - t)
    return out


def time_policy(
    cfg: SensorConfig | str,
    scale: str | Scale | None = None,
    train_steps: int = 3,
    latency_calls: int = 10,
    seed: int = 0,
    **overrides: Any,
) -> dict:
    """Measure one configuration's training step and inference latency on random inputs.

    No dataset is needed: the policy is built from the layout at the scale's
    image size, trained for ``train_steps`` steps on random batches (after one
    warm-up step) and then queried ``latency_calls`` times through
    :func:`~uaf_mini.masking.mask_observation`, the pre-processor,
    ``select_action`` and the post-processor, as in a control loop.

    Returns:
        ``policy``, ``cameras``, ``state_dim``, ``tokens``, ``parameters``,
        ``backbone_parameters``, ``train_step_s`` (median) and ``latency_ms``
        (median).
    """
    cfg = as_config(cfg)
    sc = scale if isinstance(scale, Scale) else get_scale(scale)
    torch.manual_seed(seed)
    features = layout.dataset_features(sc.image_size)
    p = get_preset(sc, **overrides)
    pc = act_config(cfg, sc, features=features, preset=p)
    policy, pre, post = build_policy(pc, None, backbone_norm=p.backbone_norm)
    opt = make_optimizer(policy)
    img_size = policy_image_size(features, p.image_downsample)
    rng = np.random.default_rng(seed)
    h, w = sc.image_size
    full = {
        layout.image_key(c): rng.integers(0, 256, (p.batch_size, h, w, 3), dtype=np.uint8)
        for c in layout.CAMERAS
    }
    full[layout.STATE_KEY] = rng.normal(size=(p.batch_size, layout.STATE_DIM)).astype(np.float32)
    batch = mask_observation(full, cfg, image_size=img_size)
    batch[layout.ACTION_KEY] = torch.randn(p.batch_size, p.chunk_size, layout.ACTION_DIM)
    batch[f"{layout.ACTION_KEY}_is_pad"] = torch.zeros(p.batch_size, p.chunk_size, dtype=torch.bool)
    policy.train()
    steps = []
    for i in range(train_steps + 1):
        t = time.perf_counter()
        gradient_step(policy, opt, batch, grad_clip=None)
        if i > 0:
            steps.append(time.perf_counter() - t)
    one = {k: v[0] for k, v in full.items()}
    lat = control_latencies(policy, pre, post, one, cfg, img_size, latency_calls)
    params = count_parameters(policy)
    return {
        "policy": str(cfg),
        "cameras": len(cfg.cameras),
        "state_dim": cfg.state_dim,
        "tokens": token_count(policy.config)["total"],
        "parameters": params["total"],
        "backbone_parameters": params["backbone"],
        "train_step_s": float(np.median(steps)) if steps else float("nan"),
        "latency_ms": 1000 * float(np.median(lat)) if lat else float("nan"),
    }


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
