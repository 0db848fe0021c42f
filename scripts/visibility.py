"""Per-phase visibility of the handled object in every dataset camera, over many demonstrations.

For each task, the emulated operator demonstrates ``--seeds`` trials; at
every ``--every``-th tick each dataset camera is rendered as a segmentation
image with and without the robot (:func:`uaf_mini.analysis.visibility.phase_visibility`).
The means per phase and camera -- visible pixels, distance from the image
centre, fraction hidden by the robot -- and the per-seed means are written
with a manifest; the "Simulated G1" chapter reads them.

    python scripts/visibility.py --scale course --seeds 20 --out data/visibility.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", default="course")
    ap.add_argument("--seeds", type=int, default=20, help="demonstrations per task")
    ap.add_argument("--every", type=int, default=2, help="measure every this many ticks")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.every < 1:
        ap.error("--seeds and --every must be at least 1")

    import pandas as pd
    from tqdm import tqdm

    import uaf_mini
    from uaf_mini.analysis.visibility import phase_visibility, summarize
    from uaf_mini.dataset.metadata import episode_seed
    from uaf_mini.fingerprint import safe_fingerprint
    from uaf_mini.utils.manifest import command_line, make_manifest, write_result

    scale = uaf_mini.get_scale(args.scale)
    t0 = time.time()
    out = {"image_size": list(scale.image_size), "tasks": {}}
    for task in ("cube_in_box", "sort_cans"):
        env = uaf_mini.make_env(task, scale=scale.name, render_cameras=False)
        rows = []
        for k in tqdm(range(args.seeds), desc=f"visibility {task}", unit="demo"):
            rows += phase_visibility(env, [episode_seed(0, k)], every=args.every)
        env.close()
        per_seed = (
            pd.DataFrame(rows)
            .groupby(["seed", "phase", "camera"])[["pixels", "centre_dist", "occluded"]]
            .mean()
        )
        out["tasks"][task] = {
            "means": summarize(rows).astype({"phase": str}).to_dict(orient="records"),
            "per_seed": per_seed.reset_index().to_dict(orient="records"),
        }
    out["manifest"] = make_manifest(
        command_line(prog="python scripts/visibility.py", argv=argv),
        scale.name,
        f"episode_seed(0, k) for k in range({args.seeds}), per task",
        time.time() - t0,
        sim_fingerprint=safe_fingerprint(scale.name),
    )
    print(f"{args.seeds} demonstrations per task in {time.time() - t0:.0f} s")
    if args.out:
        write_result(args.out, out, indent=0)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
