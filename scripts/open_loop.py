"""Open-loop action error of a checkpoint on its master dataset, per body part (rung 1 of the ladder).

    python scripts/open_loop.py --checkpoint runs/course/train/cube_in_box/A/final \
        --dataset runs/course/cube_in_box --out data/course_eval/cube_in_box/A/open_loop.json

Prints the mean absolute error (rad) of the first action of each predicted
chunk against the recorded action, on training and on validation episodes,
and with ``--out`` writes them with a manifest.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True, type=Path)
    ap.add_argument("--dataset", required=True, type=Path)
    ap.add_argument("--max-frames", type=int, default=2000)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)

    from uaf_mini.evaluation.diagnostics import open_loop_errors
    from uaf_mini.fingerprint import safe_fingerprint
    from uaf_mini.utils.files import read_json, write_json_atomic
    from uaf_mini.utils.manifest import command_line, make_manifest

    run = read_json(args.checkpoint.parent / "run.json", "give a checkpoint folder of a training run")
    t0 = time.time()
    out = {}
    for name in ("train", "val"):
        r = open_loop_errors(
            args.checkpoint, args.dataset, episodes=run["split"][name], max_frames=args.max_frames
        )
        out[name] = {"frames": r["frames"], "per_part_rad": r["per_part_rad"]}
        parts = ", ".join(f"{k} {v:.3f}" for k, v in r["per_part_rad"].items())
        print(f"{name} episodes ({r['frames']} frames): {parts} rad")
    if args.out:
        out["manifest"] = make_manifest(
            command_line(argv, prog="python scripts/open_loop.py"),
            run["scale"],
            "first max-frames of a fixed random subset (seed 0)",
            time.time() - t0,
            sim_fingerprint=safe_fingerprint(run["scale"]),
            checkpoint=str(args.checkpoint),
            dataset=str(args.dataset),
        )
        write_json_atomic(args.out, out, indent=1)
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
