#!/usr/bin/env python
"""Benchmark: lerobot's Diffusion Policy against ACT, on the same inputs and the same training code.

Trains ``A`` with each policy class on a master dataset and its frozen encoder (the campaign's
recipe, through :func:`uaf_mini.learn.train.train_policy`), alternating the two classes so that
both see the same load, and runs each trained policy as the evaluation does
(:class:`uaf_mini.evaluation.runner.PolicyRunner`, one robot, the scale's execution). Prints per
class the median time of a training step and of a control step, their ratios (Diffusion Policy
over ACT), and, from a committed ACT cell's training and evaluation times, the projected cost of a
Diffusion Policy cell of the registry's group ``diffusion``. With ``--out`` it writes the figures
and a manifest as JSON.

Usage::

    python scripts/bench_diffusion.py --dataset runs/course/sort_cans \\
        --encoder runs/course/encoder/sort_cans --reference data/course_eval/sort_cans/T1_A_s0 \\
        --out data/bench/diffusion_cost.json

This is a benchmark, not a test: the times depend on the machine and on what else runs on it (the
load average is printed with the results); the ratios are measured in one run.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def _train_step_s(
    dataset: Path, encoder: Path, out: Path, policy_class: str, scale: str, steps: int
) -> float:
    """Median seconds per training step (from the run's log rows, so loading is not counted)."""
    from uaf_mini.learn.train import train_policy

    train_policy(
        "A",
        dataset,
        out,
        scale=scale,
        steps=steps,
        overrides={"log_every": 5, "val_every": 10 * steps, "checkpoint_every": 10 * steps},
        progress=False,
        verbose=False,
        encoder=encoder,
        policy_class=policy_class,
    )
    rows = [r.split(",") for r in (out / "log.csv").read_text().splitlines()[1:]]
    batch_per_s = [float(r[6]) for r in rows[1:]]  # samples_per_s; the first interval warms up
    from uaf_mini.learn.presets import get_preset

    batch = get_preset(scale, cached_maps=True).batch_size
    return float(np.median([batch / v for v in batch_per_s]))


def _control_step_ms(checkpoint: Path, dataset: Path, calls: int) -> float:
    """Mean milliseconds per control step of one robot over ``calls`` steps (a whole number of chunks
    for a Diffusion Policy), on observations made from the dataset's frames."""
    from uaf_mini import layout
    from uaf_mini.evaluation.runner import PolicyRunner
    from uaf_mini.learn.loader import MaskedDataset

    runner = PolicyRunner(checkpoint)
    data = MaskedDataset(dataset, "A", verbose=False)
    batch = data.get_batch(np.arange(calls))
    state = np.zeros((calls, layout.STATE_DIM), np.float32)
    state[:, : batch[layout.STATE_KEY].shape[1]] = batch[layout.STATE_KEY].numpy()
    frames = {
        k: (255 * v.permute(0, 2, 3, 1).numpy()).astype(np.uint8)
        for k, v in batch.items()
        if k.startswith(layout.IMAGE_KEY_PREFIX)
    }
    runner.reset([0])
    runner.act_batch({layout.STATE_KEY: state[:1], **{k: v[:1] for k, v in frames.items()}})  # warm-up
    runner.reset([0])
    t = time.perf_counter()
    for i in range(calls):
        runner.act_batch({layout.STATE_KEY: state[i : i + 1], **{k: v[i : i + 1] for k, v in frames.items()}})
    return 1000 * (time.perf_counter() - t) / calls


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", type=Path, required=True, help="a master dataset of sort_cans")
    ap.add_argument("--encoder", type=Path, required=True, help="its frozen encoder (uaf encoder)")
    ap.add_argument("--scale", default="course")
    ap.add_argument("--steps", type=int, default=40, help="timed training steps per class and repeat")
    ap.add_argument("--repeats", type=int, default=2, help="alternations of the two classes")
    ap.add_argument("--calls", type=int, default=60, help="control steps timed per class")
    ap.add_argument("--reference", type=Path, default=None, help="a committed ACT cell (summary.json)")
    ap.add_argument("--out", type=Path, default=None, help="write the figures and a manifest here")
    args = ap.parse_args(argv)
    from uaf_mini.learn.policy import set_torch_threads

    threads = set_torch_threads()
    started = time.perf_counter()
    train = {"act": [], "diffusion": []}
    control = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for cls in ("act", "diffusion"):
                out = Path(tmp) / f"{cls}{r}"
                train[cls].append(_train_step_s(args.dataset, args.encoder, out, cls, args.scale, args.steps))
                if r == 0:
                    control[cls] = _control_step_ms(out / "final", args.dataset, args.calls)
    step = {k: float(np.median(v)) for k, v in train.items()}
    res = {
        "train_step_s": step,
        "control_step_ms": control,
        "train_ratio": step["diffusion"] / step["act"],
        "control_ratio": control["diffusion"] / control["act"],
        "threads": threads,
        "load_average": list(os.getloadavg()),
    }
    print(f"training step (median of {args.repeats} x {args.steps} steps, batch on cached maps):")
    for k in step:
        print(f"  {k:9s} {1000 * step[k]:7.1f} ms")
    print(f"  ratio diffusion / act: {res['train_ratio']:.2f}")
    print(f"control step (one robot, {args.calls} steps):")
    for k in control:
        print(f"  {k:9s} {control[k]:7.2f} ms")
    print(f"  ratio diffusion / act: {res['control_ratio']:.2f}")
    if args.reference is not None:
        s = json.loads((args.reference / "summary.json").read_text())
        train_min = float(s["manifest"]["training"]["wall_time_s"]) / 60
        eval_min = float(s["manifest"]["wall_time_s"]) / 60
        res["reference"] = {"cell": str(args.reference), "train_min": train_min, "eval_min": eval_min}
        # the evaluation's time outside the policy (the simulator, rendering) is the same for both
        res["projected_cell_min"] = train_min * res["train_ratio"] + eval_min * max(1.0, res["control_ratio"])
        print(
            f"projected Diffusion Policy cell: {res['projected_cell_min']:.0f} min (the ACT cell: "
            f"{train_min:.0f} min training, {eval_min:.0f} min evaluation; an upper bound on the evaluation)"
        )
    print(f"torch threads {threads}; load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    if args.out is not None:
        from uaf_mini.utils.files import write_json_atomic
        from uaf_mini.utils.manifest import command_line, make_manifest

        res["manifest"] = make_manifest(
            command_line(prog="python scripts/bench_diffusion.py"),
            args.scale,
            f"training seed 0; {args.repeats} x {args.steps} steps per class; {args.calls} control steps",
            time.perf_counter() - started,
            sim_fingerprint=None,  # no simulator runs here
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(args.out, res, indent=2)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
