"""Task-relevant SNR of the fingertip pressure readings across the noise knob.

For each task the emulated operator demonstrates ``--seeds`` trials at every
level of ``PressureConfig.scaled`` (``--levels``); :mod:`uaf_mini.analysis.pressure_snr`
measures how clearly the working hand's 12 readings separate "holding the
object" from "reaching for it". The results are written with a manifest; the
"Simulated G1" chapter reads them.

    python scripts/pressure_snr.py --scale course --out data/pressure_snr.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", default="course")
    ap.add_argument(
        "--seeds",
        type=int,
        nargs=2,
        default=(20, 10),
        metavar=("CUBE", "CANS"),
        help="demonstrations per level for cube_in_box and sort_cans",
    )
    ap.add_argument("--levels", type=float, nargs="+", default=[0.0, 0.5, 1.0, 2.0, 4.0, 8.0])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if min(args.seeds) < 1 or min(args.levels) < 0:
        ap.error("--seeds must be at least 1 and --levels non-negative")

    import uaf_mini
    from uaf_mini.analysis.pressure_snr import snr_sweep
    from uaf_mini.dataset.metadata import episode_seed
    from uaf_mini.fingerprint import safe_fingerprint
    from uaf_mini.utils.manifest import command_line, make_manifest, write_result

    scale = uaf_mini.get_scale(args.scale)
    t0 = time.time()
    out = {"levels": args.levels, "tasks": {}}
    for task, n in zip(("cube_in_box", "sort_cans"), args.seeds):
        out["tasks"][task] = snr_sweep(task, [episode_seed(0, k) for k in range(n)], args.levels, scale.name)
        for r in out["tasks"][task]:
            print(
                f"{task} noise x{r['noise_level']:g}: SNR {r['snr']:.2f} (signal {r['signal']:.1f}, "
                f"noise {r['noise']:.1f}; valid readings held {r['held_on']:.0%}, free {r['free_on']:.1%})"
            )
    out["manifest"] = make_manifest(
        command_line(prog="python scripts/pressure_snr.py", argv=argv),
        scale.name,
        f"episode_seed(0, k), k < {args.seeds[0]} (cube_in_box) and < {args.seeds[1]} (sort_cans)",
        time.time() - t0,
        sim_fingerprint=safe_fingerprint(scale.name),
    )
    if args.out:
        write_result(args.out, out, indent=1)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
