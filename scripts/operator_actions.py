"""A hash of the emulated operator's action stream, to check that two code versions drive it alike.

Runs the operator (no cameras) on ``--seeds`` trials (``episode_seed(0, k)``)
and prints each trial's success and length and one hash over all actions
(float32 bytes). Two checkouts that print the same hash drive the operator
exactly alike on those trials:

    python scripts/operator_actions.py --task cube_in_box --seeds 4
    PYTHONPATH=<other checkout> python scripts/operator_actions.py --task cube_in_box --seeds 4

With ``--dataset ROOT`` it instead replays the seeds of the first ``--seeds``
episodes of a recorded master dataset and prints how far the current
operator's actions are from the recorded ones (0 when it reproduces them):

    python scripts/operator_actions.py --task cube_in_box --seeds 6 --dataset runs/course/cube_in_box
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="cube_in_box", choices=["cube_in_box", "sort_cans"])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--scale", default="course")
    ap.add_argument("--dataset", type=Path, default=None, help="a recorded master dataset to compare with")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error("--seeds must be at least 1")

    import numpy as np

    import uaf_mini
    from uaf_mini.dataset.metadata import episode_seed
    from uaf_mini.rollout import rollout
    from uaf_mini.teleop.operator import OperatorAgent

    env = uaf_mini.make_env(args.task, scale=args.scale, render_cameras=False)
    if args.dataset is not None:
        return _compare(env, args)
    digest = hashlib.sha256()
    for k in range(args.seeds):
        n = [0]

        def record(obs, action, info, n=n):
            digest.update(np.asarray(action, np.float32).tobytes())
            n[0] += 1

        out = rollout(env, OperatorAgent(env), episode_seed(0, k), callback=record).as_dict()
        print(f"seed {episode_seed(0, k)}: success {out['success']:.3f}, {n[0]} actions")
    env.close()
    print(f"{uaf_mini.__file__}: action-stream hash {digest.hexdigest()[:16]}")
    return 0


def _compare(env, args) -> int:
    import numpy as np
    import pandas as pd

    from uaf_mini.dataset.metadata import load_episode_metadata
    from uaf_mini.rollout import rollout
    from uaf_mini.teleop.operator import OperatorAgent

    meta = args.dataset / "meta" / "uaf_episodes.jsonl"
    if not meta.is_file():
        raise SystemExit(
            f"{meta} not found: --dataset must be the root of a master dataset recorded by uaf record"
        )
    episodes = load_episode_metadata(args.dataset)[: args.seeds]
    files = sorted((args.dataset / "data").rglob("*.parquet"))
    frames = pd.concat(
        [pd.read_parquet(f, columns=["episode_index", "frame_index", "action"]) for f in files]
    )
    worst = 0.0
    for e in episodes:
        rec = frames[frames.episode_index == e["episode_index"]].sort_values("frame_index")
        recorded = np.stack(rec["action"].to_numpy())
        acts: list = []
        rollout(
            env, OperatorAgent(env), e["seed"], callback=lambda o, a, i, acts=acts: acts.append(np.float32(a))
        )
        now = np.stack(acts)
        n = min(len(now), len(recorded))
        diff = float(np.abs(now[:n] - recorded[:n]).max()) if n else float("inf")
        diff = diff if len(now) == len(recorded) else float("inf")
        worst = max(worst, diff)
        print(
            f"episode {e['episode_index']} (seed {e['seed']}): {len(recorded)} recorded, "
            f"{len(now)} now, max |diff| {diff}"
        )
    env.close()
    print(f"largest difference over {len(episodes)} episodes: {worst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
