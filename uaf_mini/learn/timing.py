"""Timers for the benchmarks and the ACT chapter: training-step time and control latency.

:func:`time_policy` builds one configuration's policy at a scale and measures
a training step on random inputs and the latency of a control step
(masking, pre-processing, ``select_action``, post-processing);
:func:`control_latencies` times the control step of a policy that exists.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from uaf_mini import layout
from uaf_mini.ablation.masking import as_config, mask_observation, policy_image_size
from uaf_mini.ablation.naming import SensorConfig
from uaf_mini.learn.policy import (
    act_config,
    build_policy,
    count_parameters,
    gradient_step,
    make_optimizer,
    token_count,
)
from uaf_mini.learn.presets import get_preset
from uaf_mini.scale import Scale, get_scale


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
        image_size: Image size the policy takes (see :func:`uaf_mini.ablation.masking.policy_image_size`).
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
    :func:`~uaf_mini.ablation.masking.mask_observation`, the pre-processor,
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
