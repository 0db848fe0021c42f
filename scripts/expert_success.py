"""Expert success of the emulated VR operator over many seeds.

Runs the operator (cameras off: the operator does not look at pixels) on
``--seeds`` trials per task and prints the mean success rate (mean of the four
subtask scores per object), the share of perfect trials and the mean execution
time. With ``--out`` it also writes the results with a manifest (command,
scale, seeds, code version, machine, wall time) for the book to quote.

    python scripts/expert_success.py --seeds 50 --out data/expert_success.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["sort_cans", "cube_in_box"])
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--scale", default=None)
    ap.add_argument("--n-cans", type=int, default=None, help="cans per sort_cans trial (default: scale)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)

    from tqdm import tqdm

    import uaf_mini
    from uaf_mini.dataset.metadata import episode_seed
    from uaf_mini.teleop.operator import run_demonstration

    scale = uaf_mini.get_scale(args.scale)
    results = {}
    t_all = time.time()
    for task in args.tasks:
        opts = {"n_cans": args.n_cans} if (args.n_cans and task == "sort_cans") else {}
        env = uaf_mini.make_env(task, scale=scale.name, render_cameras=False, **opts)
        rows = []
        t0 = time.time()
        for k in tqdm(range(args.seeds), desc=task, unit="trial"):
            s = episode_seed(0, k)
            out = run_demonstration(env, s)
            rows.append(
                {
                    "seed": s,
                    "success": out["success"],
                    "execution_time": out["execution_time"],
                    "returned_home": out["returned_home"],
                    "steps": out["steps"],
                    "event_counts": out["event_counts"],
                }
            )
        succ = np.array([r["success"] for r in rows])
        times = [r["execution_time"] for r in rows if r["execution_time"] is not None]
        results[task] = {
            "trials": len(rows),
            "n_cans": env.n_cans if task == "sort_cans" else None,
            "mean_success": float(succ.mean()),
            "perfect_trials": float(np.mean(succ >= 1.0)),
            "min_success": float(succ.min()),
            "mean_execution_time_s": float(np.mean(times)) if times else None,
            "returned_home": float(np.mean([r["returned_home"] for r in rows])),
            "events_per_trial": {
                k: float(np.mean([r["event_counts"].get(k, 0) for r in rows]))
                for k in rows[0]["event_counts"]
            },
            "wall_time_s": round(time.time() - t0, 1),
            "per_trial": rows,
        }
        env.close()
        r = results[task]
        print(
            f"{task}: mean success {100 * r['mean_success']:.1f} % over {r['trials']} seeds "
            f"(perfect trials {100 * r['perfect_trials']:.0f} %, worst {100 * r['min_success']:.0f} %, "
            f"mean execution time {r['mean_execution_time_s'] or float('nan'):.1f} s)"
        )
    if args.out:
        from uaf_mini.fingerprint import safe_fingerprint
        from uaf_mini.utils.manifest import make_manifest, write_result

        manifest = make_manifest(
            "python scripts/expert_success.py " + " ".join(argv if argv is not None else sys.argv[1:]),
            scale.name,
            f"episode_seed(0, k) for k in range({args.seeds})",
            time.time() - t_all,
            sim_fingerprint=safe_fingerprint(scale.name),
        )
        write_result(args.out, {"manifest": manifest, "results": results})
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
