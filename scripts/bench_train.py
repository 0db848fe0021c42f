#!/usr/bin/env python
"""Benchmark of the masking loader and of augmented-ACT training at course scale.

Prints

1. samples per second of the masked loader (in-memory uint8 cache) against
   plain ``LeRobotDataset.__getitem__`` on the same data, and their ratio
   (target: at least 5x);
2. per Table I policy: the fraction of each training step spent waiting for
   data (target: below 5 %), the training step time, and the inference latency
   of one control step (masking + pre-processor + ``select_action`` +
   post-processor) on a full 6-camera / 110-D observation;
3. the projected wall time of the 15 policy-task runs of Table I with the
   course preset.

Usage::

    python scripts/bench_train.py                   # synthetic dataset at course image size
    python scripts/bench_train.py --dataset DIR     # a recorded master dataset
    python scripts/bench_train.py --dataset DIR --encoder ENC --batch-size 32 --train-steps 10000
                                                    # the frozen-encoder recipe (uaf encoder), on cached maps

This is a benchmark, not a test: the numbers depend on the machine and on
what else runs on it (the load average is printed with the results).
"""

from __future__ import annotations

import os

# Before torch is imported: idle OpenMP threads sleep instead of spinning, which
# matters a lot on a CPU shared with other jobs (override by setting the variable).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from uaf_mini import layout
from uaf_mini.ablation.masking import VIDEO_BACKEND, policy_image_size
from uaf_mini.ablation.naming import TABLE_I_POLICIES, TABLE_I_RUNS, parse
from uaf_mini.dataset.synthetic import make_synthetic_master_dataset
from uaf_mini.learn.loader import MaskedDataset
from uaf_mini.learn.policy import (
    act_config,
    build_policy,
    count_parameters,
    gradient_step,
    make_optimizer,
    set_torch_threads,
    token_count,
)
from uaf_mini.learn.presets import get_preset
from uaf_mini.learn.timing import control_latencies
from uaf_mini.scale import get_scale


def _load() -> str:
    try:
        return "load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:  # pragma: no cover
        return "load average n/a"


def bench_loader(
    root: Path, policy: str, chunk: int, fps: int, n_items: int, batch_size: int, seed: int
) -> dict:
    """Samples/s of plain LeRobotDataset items vs. the masked view (items and batches)."""
    from lerobot.datasets import LeRobotDataset

    delta = {layout.ACTION_KEY: [i / fps for i in range(chunk)]}
    rng = np.random.default_rng(seed)
    plain = LeRobotDataset(
        f"local/{root.name}", root=root, delta_timestamps=delta, video_backend=VIDEO_BACKEND
    )
    idx = rng.integers(0, len(plain), n_items)
    plain[int(idx[0])]  # warm-up (opens the arrow files)
    t = time.perf_counter()
    for i in idx:
        plain[int(i)]
    plain_sps = n_items / (time.perf_counter() - t)

    t = time.perf_counter()
    view = MaskedDataset(root, policy, delta_timestamps=delta, verbose=True)
    fill_s = time.perf_counter() - t
    t = time.perf_counter()
    for i in idx:
        view[int(i)]
    item_sps = n_items / (time.perf_counter() - t)
    n_batches = max(1, n_items // batch_size)
    t = time.perf_counter()
    for b in range(n_batches):
        view.get_batch(idx[b * batch_size : (b + 1) * batch_size] % len(view))
    batch_sps = n_batches * batch_size / (time.perf_counter() - t)
    return {
        "policy": policy,
        "plain_sps": plain_sps,
        "item_sps": item_sps,
        "batch_sps": batch_sps,
        "fill_s": fill_s,
        "cache_mb": view.cache_bytes / 2**20,
        "frames": len(view),
    }


def bench_policy(
    root: Path, name: str, scale, steps: int, latency_calls: int, seed: int, encoder=None, **overrides
) -> dict:
    """Training step time, data-wait fraction and inference latency of one policy.

    With ``encoder`` (a trained encoder folder) the steps run on its cached
    maps with the backbone frozen, as ``uaf train --encoder`` does.
    """
    from contextlib import nullcontext

    from lerobot.datasets import LeRobotDatasetMetadata

    from uaf_mini.learn.encoder import FeatureCache, cached_backbone, use_encoder

    preset = get_preset(scale, cached_maps=encoder is not None, **overrides)
    meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
    torch.manual_seed(seed)
    pc = act_config(name, scale, features=meta.features, preset=preset)
    image_size = policy_image_size(meta.features, preset.image_downsample)
    delta = {layout.ACTION_KEY: [i / meta.fps for i in pc.action_delta_indices]}
    data = MaskedDataset(
        root, name, delta_timestamps=delta, verbose=False, image_size=image_size, images=encoder is None
    )
    cache = None
    if encoder is not None:
        policy, pre, post = build_policy(pc, data.stats, backbone_norm="frozen")
        use_encoder(policy, encoder)
        cache = FeatureCache(encoder, data.cfg.image_keys, data._index.numpy())
    else:
        policy, pre, post = build_policy(pc, data.stats)
    opt = make_optimizer(policy)
    policy.train()
    g = torch.Generator().manual_seed(seed)
    data_s, step_s, cpu_s = [], [], []
    for s in range(steps + 1):  # the first step is a warm-up
        c0 = time.process_time()
        t0 = time.perf_counter()
        rows = torch.randint(0, len(data), (preset.batch_size,), generator=g)
        batch = pre(data.get_batch(rows))
        if cache is not None:
            batch.update(cache.lookup(rows))
        t1 = time.perf_counter()
        with cached_backbone(policy) if cache is not None else nullcontext():
            gradient_step(policy, opt, batch, preset.grad_clip)
        t2 = time.perf_counter()
        if s > 0:
            data_s.append(t1 - t0)
            step_s.append(t2 - t0)
            cpu_s.append(time.process_time() - c0)

    # inference on a full observation (all six cameras, 110-D state), as from the simulator
    h, w = meta.features[data.cfg.image_keys[0]]["shape"][:2]
    rng = np.random.default_rng(seed)
    obs = {layout.image_key(c): rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for c in layout.CAMERAS}
    obs[layout.STATE_KEY] = rng.normal(size=layout.STATE_DIM).astype(np.float32)
    lat = control_latencies(policy, pre, post, obs, name, image_size, latency_calls)
    cfg = parse(name)
    return {
        "policy": name,
        "cams": len(cfg.cameras),
        "state": cfg.state_dim,
        "tokens": token_count(policy.config)["total"],
        "params_m": count_parameters(policy)["total"] / 1e6,
        "step_s": float(np.median(step_s)),
        "cpu_s": float(np.median(cpu_s)),
        "data_frac": float(np.sum(data_s) / np.sum(step_s)),
        "sps": preset.batch_size / float(np.median(step_s)),
        "latency_ms": 1000 * float(np.median(lat)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", type=Path, default=None, help="master LeRobotDataset (default: synthetic)")
    ap.add_argument("--scale", default="course")
    ap.add_argument("--episodes", type=int, default=4, help="synthetic episodes")
    ap.add_argument("--frames", type=int, default=50, help="synthetic frames per episode")
    ap.add_argument("--policies", default=",".join(TABLE_I_POLICIES), help="comma list (default: Table I)")
    ap.add_argument("--steps", type=int, default=6, help="timed training steps per policy")
    ap.add_argument("--latency-calls", type=int, default=20)
    ap.add_argument("--loader-items", type=int, default=200)
    ap.add_argument("--loader-policy", default="WA-P")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--encoder", type=Path, default=None, help="a trained encoder of --dataset (uaf encoder)")
    ap.add_argument("--batch-size", type=int, default=None, help="override the preset's batch size")
    ap.add_argument("--train-steps", type=int, default=None, help="override the preset's step count")
    args = ap.parse_args(argv)
    if args.encoder is not None and args.dataset is None:
        ap.error("--encoder needs the --dataset it was trained on")

    warnings.filterwarnings("ignore", message="ImageNet ResNet18 weights")
    scale = get_scale(args.scale)
    overrides = {"batch_size": args.batch_size, "steps": args.train_steps}
    overrides = {k: v for k, v in overrides.items() if v is not None}
    preset = get_preset(scale, cached_maps=args.encoder is not None, **overrides)
    threads = set_torch_threads(args.threads)
    tmp = None
    if args.dataset is None:
        tmp = tempfile.TemporaryDirectory(prefix="uaf_bench_")
        root = Path(tmp.name) / "synthetic_master"
        t = time.perf_counter()
        make_synthetic_master_dataset(
            root,
            n_episodes=args.episodes,
            frames_per_episode=args.frames,
            image_size=scale.image_size,
            fps=scale.fps,
            seed=args.seed,
        )
        print(
            f"synthetic master dataset: {args.episodes} episodes x {args.frames} frames, "
            f"{scale.image_size[0]}x{scale.image_size[1]} px, 6 cameras (PNG), built in "
            f"{time.perf_counter() - t:.1f} s",
            flush=True,
        )
    else:
        root = args.dataset
        print(f"master dataset: {root}", flush=True)
    print(f"torch {torch.__version__}, {threads} thread(s), {os.cpu_count()} CPU(s), {_load()}", flush=True)

    # 1. loader
    lo = bench_loader(
        root,
        args.loader_policy,
        preset.chunk_size,
        scale.fps,
        args.loader_items,
        preset.batch_size,
        args.seed,
    )
    print(f"\n== loader (action chunk {preset.chunk_size}) ==")
    print(f"plain LeRobotDataset.__getitem__ (decodes all 6 cameras): {lo['plain_sps']:8.1f} samples/s")
    print(
        f"masked view {lo['policy']}, __getitem__ from cache:       {lo['item_sps']:8.1f} samples/s "
        f"({lo['item_sps'] / lo['plain_sps']:.1f}x)"
    )
    print(
        f"masked view {lo['policy']}, get_batch (training path):   {lo['batch_sps']:8.1f} samples/s "
        f"({lo['batch_sps'] / lo['plain_sps']:.1f}x)"
    )
    print(f"one-time cache fill: {lo['fill_s']:.2f} s for {lo['frames']} frames ({lo['cache_mb']:.1f} MB)")

    # 2. per policy
    names = [n.strip() for n in args.policies.split(",") if n.strip()]
    print(
        f"\n== training and inference at {scale.name} scale "
        f"(batch {preset.batch_size}, chunk {preset.chunk_size}, images /{preset.image_downsample}, "
        f"dim {preset.dim_model}, median of {args.steps} steps"
        + (f"; frozen encoder {args.encoder}, cached maps" if args.encoder else "")
        + ") =="
    )
    head = (
        f"{'policy':15s} {'cams':>4s} {'state':>5s} {'tokens':>6s} {'params M':>8s} {'step s':>7s} "
        f"{'cpu s':>6s} {'samples/s':>9s} {'data wait':>9s} {'infer ms':>8s}"
    )
    print(head)
    print("-" * len(head))
    rows = {}
    for name in names:
        r = bench_policy(
            root, name, scale, args.steps, args.latency_calls, args.seed, args.encoder, **overrides
        )
        rows[name] = r
        print(
            f"{name:15s} {r['cams']:4d} {r['state']:5d} {r['tokens']:6d} {r['params_m']:8.2f} "
            f"{r['step_s']:7.3f} {r['cpu_s']:6.3f} {r['sps']:9.1f} {100 * r['data_frac']:8.2f}% "
            f"{r['latency_ms']:8.1f}",
            flush=True,
        )
    worst = max(r["data_frac"] for r in rows.values())
    print(f"max data-wait fraction: {100 * worst:.2f} % (target < 5 %)")

    # 3. projection of the 15 Table I runs
    if all(n in rows for runs in TABLE_I_RUNS.values() for n in runs):
        val_frac = preset.val_batches / preset.val_every  # validation forward passes per step (no backward)
        wall = cpu = 0.0
        for runs in TABLE_I_RUNS.values():
            for n in runs:
                wall += preset.steps * rows[n]["step_s"] * (1 + val_frac / 3)
                cpu += preset.steps * rows[n]["cpu_s"] * (1 + val_frac / 3)
        once = ""
        if args.encoder is not None:  # the encoder is trained once per task (and its maps cached)
            from uaf_mini.utils.files import read_json

            enc = read_json(args.encoder / "encoder.json", "give the folder of a uaf encoder run")
            enc_s = float(enc["wall_time_s"]) + float(enc.get("cache_wall_time_s") or 0.0)
            wall += 2 * enc_s
            cpu += 2 * enc_s * threads
            once = f" (incl. 2 x {enc_s / 60:.1f} min for the two tasks' encoders, as measured for this one)"
        print(
            f"\nprojected training time of the 15 Table I runs at {preset.steps} steps, batch "
            f"{preset.batch_size}: {wall / 3600:.2f} h from the measured wall time per step{once};"
        )
        print(
            f"  {cpu / threads / 3600:.2f} h if the process had its {threads} thread(s) to itself "
            f"(CPU time per step / threads, an optimistic bound on a shared machine); "
            f"+ dataset caching and checkpoints"
        )
    print(f"\n{_load()}")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
