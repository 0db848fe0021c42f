"""Where the emulated operator can do ``cube_in_box``: its success on a grid of cube start points.

The cube is placed at each point of a 2 cm grid over the table in front of
the robot (with ``--seeds`` trials per point, which vary the cube's yaw, the
sensor noise and the operator's timing) and the operator's mean success is
written with a manifest. The regions in :data:`uaf_mini.sim.scene.CUBE_REGIONS`
were drawn on this map; the book's chapter *Course-scale results* shows it.

    python scripts/cube_reach.py --out data/cube_reach.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", default="course")
    ap.add_argument("--seeds", type=int, default=2, help="trials per grid point")
    ap.add_argument("--step", type=float, default=0.02, help="grid spacing (m)")
    ap.add_argument("--x", type=float, nargs=2, default=(0.16, 0.40), help="x range (m, forward)")
    ap.add_argument("--y", type=float, nargs=2, default=(-0.30, 0.30), help="y range (m, robot's left > 0)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.seeds < 1 or args.step <= 0:
        ap.error("--seeds must be at least 1 and --step positive")

    from tqdm import tqdm

    import uaf_mini
    from uaf_mini.fingerprint import safe_fingerprint
    from uaf_mini.teleop.operator import run_demonstration
    from uaf_mini.utils.manifest import command_line, make_manifest, write_result

    scale = uaf_mini.get_scale(args.scale)
    xs = np.round(np.arange(args.x[0], args.x[1] + 1e-9, args.step), 4)
    ys = np.round(np.arange(args.y[0], args.y[1] + 1e-9, args.step), 4)
    success = np.zeros((len(xs), len(ys)))
    t0 = time.time()
    env = uaf_mini.make_env("cube_in_box", scale=scale.name, render_cameras=False)
    bar = tqdm(total=len(xs) * len(ys), desc="cube reach map", unit="point")
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            env.cube_region = (((float(x), float(x)), (float(y), float(y))),)  # a region of one point
            trials = [run_demonstration(env, 800_000_000 + s)["success"] for s in range(args.seeds)]
            success[i, j] = np.mean(trials)
            bar.update(1)
    bar.close()
    env.close()
    out = {
        "x": xs.tolist(),
        "y": ys.tolist(),
        "success": success.round(4).tolist(),
        "manifest": make_manifest(
            command_line(prog="python scripts/cube_reach.py", argv=argv),
            scale.name,
            f"800000000 + s, s < {args.seeds}, at every grid point",
            time.time() - t0,
            sim_fingerprint=safe_fingerprint(scale.name),
            task="cube_in_box",  # the map is about the cube alone: a change to the can task leaves it current
        ),
    }
    print(
        f"{len(xs)} x {len(ys)} points, {args.seeds} trials each: "
        f"{np.mean(success >= 0.9):.0%} of the grid at >= 90 % success ({time.time() - t0:.0f} s)"
    )
    if args.out:
        write_result(args.out, out, indent=1)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
